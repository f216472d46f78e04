"""The paper's image pipeline: one camera image -> one binary mask of the robot.

Steps, each a :class:`~voke.config.PreprocessConfig` parameter (defaults: the paper's values):

1. grayscale (``cv2.COLOR_RGB2GRAY``; with ``color_key``: the similarity of each pixel's
   chromaticity to the robot's colour, :func:`key_similarity`; with ``background``: how far
   each pixel is from the camera's image of the empty scene, :func:`background_difference`),
2. square crop around the robot (the camera's ``crop`` in the rig config, else the centred
   square of edge ``min(W, H)``),
3. resize to ``output_size`` x ``output_size`` (``INTER_AREA``),
4. median filter ``median_ksize`` x ``median_ksize``,
5. threshold (:func:`threshold_image`): the paper's adaptive threshold (local mean or
   Gaussian-weighted mean over ``threshold_block_size`` pixels, minus ``threshold_c``), or for
   textured and cluttered scenes one global threshold (``otsu``: Otsu's on the grey levels;
   ``color_key``: half the key similarity; ``background``: ``background_threshold``),
6. erosion, then dilation, with a ``morph_ksize`` square kernel, ``erode_iterations`` and
   ``dilate_iterations`` times.

On a bright robot in front of a dark background the adaptive threshold leaves everything white
except a dark rim just outside the robot's outline and its dark stripes; the erosion merges rim
and stripes into one black blob and the dilation shrinks it back to the robot's outline. With
``invert`` (the default) the mask is True on that blob, i.e. on the robot.

The global thresholds (``otsu``, ``color_key``, ``background``) mark robot-like pixels black
instead (bright ones, those near the key colour, or those unlike the empty scene), so that the
same erosion closes the stripes and the same dilation shrinks the robot back to its outline,
and ``invert`` keeps its meaning. Background that passes a global threshold stays as separate
blobs; ``largest_component`` keeps only the largest region, the robot.

The two cameras' masks stack into the network input, (2, S, S) bool (:func:`preprocess_pair`).
All functions are pure, except the readers of background images (:func:`read_background`,
:func:`rig_backgrounds`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from voke.config import CameraConfig, ConfigError, CropConfig, PreprocessConfig, RigConfig

_ADAPTIVE_METHODS = {
    "mean": cv2.ADAPTIVE_THRESH_MEAN_C,
    "gaussian": cv2.ADAPTIVE_THRESH_GAUSSIAN_C,
}
#: every threshold method :func:`threshold_image` knows
THRESHOLD_METHODS = ("mean", "gaussian", "otsu", "color_key", "background")
#: pixels whose brightest channel is darker than this (grey levels) have no reliable colour:
#: their key similarity is 0
KEY_MIN_VALUE = 40


def default_crop(width: int, height: int) -> CropConfig:
    """The centred square of edge ``min(width, height)`` (used when a camera has no crop)."""
    size = min(width, height)
    return CropConfig(x=(width - size) // 2, y=(height - size) // 2, size=size)


def resolve_crop(crop: CropConfig | None, width: int, height: int) -> CropConfig:
    """``crop``, or the centred square when None; checks that it lies inside the image.

    Raises:
        ValueError: the crop box leaves the ``width`` x ``height`` image or is empty.
    """
    box = default_crop(width, height) if crop is None else crop
    if box.size < 1 or box.x < 0 or box.y < 0 or box.x + box.size > width:
        raise ValueError(
            f"crop box x={box.x}, y={box.y}, size={box.size} does not fit a {width}x{height} image"
        )
    if box.y + box.size > height:
        raise ValueError(
            f"crop box x={box.x}, y={box.y}, size={box.size} does not fit a {width}x{height} image"
        )
    return box


def to_gray(image: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 RGB or (H, W) uint8 gray -> (H, W) uint8 gray."""
    image = np.asarray(image)
    if image.dtype != np.uint8:
        raise ValueError(f"expected a uint8 image, got dtype {image.dtype}")
    if image.ndim == 2:
        return image
    if image.ndim == 3 and image.shape[2] == 3:
        return cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    raise ValueError(f"expected an (H, W, 3) RGB or (H, W) gray image, got shape {image.shape}")


def key_similarity(image: np.ndarray, key_rgb: Sequence[float], tolerance: float) -> np.ndarray:
    """How close each pixel's colour is to the key colour, independent of brightness.

    Chromaticity is RGB over R + G + B. The similarity is 255 at the key's chromaticity and
    falls linearly with the Euclidean chromaticity distance, through 127.5 at ``tolerance``, to 0
    at twice the tolerance; pixels with no channel above :data:`KEY_MIN_VALUE` get 0. Pure per
    pixel, so converting a crop equals cropping the converted image.

    Args:
        image: (H, W, 3) uint8 RGB.
        key_rgb: the robot's colour, 3 channels 0..1 (only its chromaticity matters).
        tolerance: chromaticity distance at which the similarity crosses the middle.

    Returns:
        (H, W) uint8.
    """
    image = np.asarray(image)
    if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(
            f"the colour key needs an (H, W, 3) uint8 RGB image, got {image.shape} {image.dtype}"
        )
    rgb = image.astype(np.float32)
    total = np.maximum(rgb[..., 0] + rgb[..., 1] + rgb[..., 2], np.float32(1))
    key = np.asarray(key_rgb, np.float32)
    key_chroma = key / (key[0] + key[1] + key[2])
    squared = np.zeros(image.shape[:2], np.float32)
    for c in range(3):
        d = rgb[..., c] / total - key_chroma[c]
        squared += d * d
    similarity = np.float32(255) * (np.float32(1) - np.sqrt(squared) / np.float32(2 * tolerance))
    similarity[image.max(axis=2) < KEY_MIN_VALUE] = 0
    return np.clip(similarity, 0, 255).round().astype(np.uint8)


def check_background_shape(image: np.ndarray, background: np.ndarray) -> None:
    """Raise ``ValueError`` unless ``background`` is a uint8 image of ``image``'s shape."""
    if background.dtype != np.uint8 or background.shape != image.shape:
        raise ValueError(
            f"the background image is {background.shape} {background.dtype}; the camera image "
            f"it is compared with is {image.shape} {image.dtype}"
        )


def background_difference(image: np.ndarray, background: np.ndarray) -> np.ndarray:
    """How different each pixel is from the empty scene: the largest per-channel difference.

    Pure per pixel, so the difference of two crops equals the crop of the difference.

    Args:
        image: (H, W, 3) uint8 RGB (or (H, W) uint8 gray).
        background: the camera's image of the empty scene, of ``image``'s shape and dtype.

    Returns:
        (H, W) uint8, ``max_c |image_c - background_c|`` in grey levels.
    """
    check_background_shape(image, background)
    difference = cv2.absdiff(image, background)
    if difference.ndim == 2:
        return difference
    return np.maximum(np.maximum(difference[..., 0], difference[..., 1]), difference[..., 2])


def check_background_given(cfg: PreprocessConfig, background: np.ndarray | None) -> None:
    """Raise ``ValueError`` when ``cfg``'s threshold method needs a background and has none."""
    if cfg.threshold_method == "background" and background is None:
        raise ValueError(
            "threshold_method background needs each camera's image of the empty scene: give "
            "the cameras a background_file in the rig config (voke preprocess background)"
        )


def to_channel(
    image: np.ndarray, cfg: PreprocessConfig, background: np.ndarray | None = None
) -> np.ndarray:
    """Step 1: the one channel the pipeline thresholds, (H, W) uint8.

    The grayscale image, with ``color_key`` the key similarity (:func:`key_similarity`), with
    ``background`` the difference from ``background``, the camera's image of the empty scene
    of ``image``'s shape (:func:`background_difference`); other methods ignore ``background``.
    """
    if cfg.threshold_method == "color_key":
        return key_similarity(image, cfg.key_color_rgb, cfg.key_tolerance)
    if cfg.threshold_method == "background":
        check_background_given(cfg, background)
        return background_difference(image, background)
    return to_gray(image)


def check_threshold_method(method: str) -> None:
    """Raise ``ValueError`` unless ``method`` is one of :data:`THRESHOLD_METHODS`."""
    if method not in THRESHOLD_METHODS:
        raise ValueError(
            f"unknown threshold_method {method!r}; expected one of {THRESHOLD_METHODS}"
        )


def median_filter(image: np.ndarray, ksize: int) -> np.ndarray:
    """Step 4: the ``ksize`` x ``ksize`` median of an (S, S) uint8 image (1: the image itself)."""
    return cv2.medianBlur(image, ksize) if ksize > 1 else image


def threshold_image(median: np.ndarray, cfg: PreprocessConfig) -> np.ndarray:
    """Step 5 on the (S, S) uint8 median-filtered channel -> (S, S) uint8, 0 or 255.

    ``mean``/``gaussian``: the paper's adaptive threshold (white above the local mean minus
    ``threshold_c``). ``otsu``: black above Otsu's global threshold (the bright robot);
    ``color_key``: black where the key similarity exceeds 127 (within ``key_tolerance``);
    ``background``: black where the difference from the empty scene exceeds
    ``background_threshold``.
    """
    method = cfg.threshold_method
    check_threshold_method(method)
    if method in _ADAPTIVE_METHODS:
        return cv2.adaptiveThreshold(
            median,
            255,
            _ADAPTIVE_METHODS[method],
            cv2.THRESH_BINARY,
            cfg.threshold_block_size,
            cfg.threshold_c,
        )
    if method == "otsu":
        return cv2.threshold(median, 0, 255, cv2.THRESH_BINARY_INV | cv2.THRESH_OTSU)[1]
    return cv2.threshold(median, fixed_threshold_level(cfg), 255, cv2.THRESH_BINARY_INV)[1]


def fixed_threshold_level(cfg: PreprocessConfig) -> float | None:
    """The one grey level step 5 compares every pixel with, or None for the other methods.

    ``background``: ``background_threshold``; ``color_key``: 127 (half the key similarity).
    The adaptive methods compare with a local mean, ``otsu`` with a level of the image's own
    histogram.
    """
    if cfg.threshold_method == "background":
        return cfg.background_threshold
    if cfg.threshold_method == "color_key":
        return 127
    return None


def largest_component(mask: np.ndarray) -> np.ndarray:
    """The largest 8-connected region of True pixels of (S, S) bool ``mask``.

    All False when there is none; the first label of equal-sized regions wins.
    """
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    if n <= 1:
        return np.zeros_like(mask, dtype=bool)
    return labels == 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))


def mask_from_median(median: np.ndarray, cfg: PreprocessConfig) -> tuple[np.ndarray, ...]:
    """Steps 5-6 and the output on the (S, S) uint8 median-filtered channel.

    Returns (threshold, eroded, dilated, mask), the mask (S, S) bool.
    """
    thr = threshold_image(median, cfg)
    return (thr, *mask_from_threshold(thr, cfg))


def mask_from_threshold(thr: np.ndarray, cfg: PreprocessConfig) -> tuple[np.ndarray, ...]:
    """Step 6 and the output on the (S, S) uint8 threshold image (0 or 255).

    Returns (eroded, dilated, mask), the mask (S, S) bool.
    """
    kernel = np.ones((cfg.morph_ksize, cfg.morph_ksize), np.uint8)
    eroded = cv2.erode(thr, kernel, iterations=cfg.erode_iterations)
    dilated = cv2.dilate(eroded, kernel, iterations=cfg.dilate_iterations)
    mask = dilated == 0 if cfg.invert else dilated > 0
    if cfg.largest_component:
        mask = largest_component(mask)
    return eroded, dilated, mask


def crop_and_resize(gray: np.ndarray, crop: CropConfig | None, output_size: int) -> np.ndarray:
    """Cut the square ``crop`` (None: the centred square) and resize it with INTER_AREA.

    Args:
        gray: (H, W) uint8.
        crop: the square box in pixels of ``gray``.
        output_size: edge of the result, pixels.

    Returns:
        (output_size, output_size) uint8.
    """
    box = resolve_crop(crop, gray.shape[1], gray.shape[0])
    square = gray[box.y : box.y + box.size, box.x : box.x + box.size]
    if box.size == output_size:
        return np.ascontiguousarray(square)
    return cv2.resize(square, (output_size, output_size), interpolation=cv2.INTER_AREA)


@dataclass(frozen=True)
class PreprocessSteps:
    """Every intermediate image of the pipeline for one camera (for previews and tests).

    Attributes:
        gray: (H, W) uint8, the whole grayscale image (the key similarity with ``color_key``,
            the difference from the empty scene with ``background``).
        crop: the crop box used.
        resized: (S, S) uint8 after crop and resize.
        median: (S, S) uint8 after the median filter.
        threshold: (S, S) uint8 (0 or 255) after the threshold.
        eroded: (S, S) uint8 after the erosion.
        dilated: (S, S) uint8 after the dilation.
        mask: (S, S) bool, the output.
    """

    gray: np.ndarray
    crop: CropConfig
    resized: np.ndarray
    median: np.ndarray
    threshold: np.ndarray
    eroded: np.ndarray
    dilated: np.ndarray
    mask: np.ndarray


def _mask_from_resized(resized: np.ndarray, cfg: PreprocessConfig) -> tuple[np.ndarray, ...]:
    """Steps 4-6 and the output on an (S, S) uint8 image.

    Returns (median, thr, eroded, dilated, mask).
    """
    median = median_filter(resized, cfg.median_ksize)
    return (median, *mask_from_median(median, cfg))


def preprocess_steps(
    image: np.ndarray,
    crop: CropConfig | None,
    cfg: PreprocessConfig,
    background: np.ndarray | None = None,
) -> PreprocessSteps:
    """Run the pipeline on one camera image and keep every intermediate image.

    Args:
        image: (H, W, 3) uint8 RGB (or (H, W) uint8 gray).
        crop: the camera's square crop box, or None for the centred square.
        cfg: the pipeline's parameters.
        background: the camera's image of the empty scene, of ``image``'s shape (needed by
            the ``background`` method only).
    """
    gray = to_channel(image, cfg, background)
    box = resolve_crop(crop, gray.shape[1], gray.shape[0])
    resized = crop_and_resize(gray, box, cfg.output_size)
    median, thr, eroded, dilated, mask = _mask_from_resized(resized, cfg)
    return PreprocessSteps(gray, box, resized, median, thr, eroded, dilated, mask)


def preprocess_image(
    image: np.ndarray,
    crop: CropConfig | None,
    cfg: PreprocessConfig,
    background: np.ndarray | None = None,
) -> np.ndarray:
    """One camera image -> its binary mask.

    Args:
        image: (H, W, 3) uint8 RGB (or (H, W) uint8 gray).
        crop: the camera's square crop box, or None for the centred square.
        cfg: the pipeline's parameters.
        background: the camera's image of the empty scene, of ``image``'s shape (needed by
            the ``background`` method only).

    Returns:
        (S, S) bool, S = ``cfg.output_size``; True on the robot (with ``cfg.invert``).
    """
    resized = crop_and_resize(to_channel(image, cfg, background), crop, cfg.output_size)
    return _mask_from_resized(resized, cfg)[-1]


def preprocess_pair(
    images: Sequence[np.ndarray],
    crops: Sequence[CropConfig | None],
    cfg: PreprocessConfig,
    backgrounds: Sequence[np.ndarray | None] | None = None,
) -> np.ndarray:
    """Both cameras' images -> the network input.

    Args:
        images: one (H, W, 3) uint8 RGB image per camera, in the rig's camera order.
        crops: one crop box (or None) per camera, same order.
        cfg: the pipeline's parameters.
        backgrounds: one image of the empty scene (or None) per camera, same order
            (:func:`rig_backgrounds`); None: none for any camera.

    Returns:
        (C, S, S) bool, C = number of cameras (2 for VOKE).
    """
    if len(images) != len(crops):
        raise ValueError(f"expected one crop per image, got {len(images)} images, {len(crops)}")
    backgrounds = [None] * len(images) if backgrounds is None else backgrounds
    if len(backgrounds) != len(images):
        raise ValueError(
            f"expected one background per image, got {len(images)} images, {len(backgrounds)}"
        )
    return np.stack(
        [
            preprocess_image(image, crop, cfg, background)
            for image, crop, background in zip(images, crops, backgrounds)
        ]
    )


def rig_crops(rig: RigConfig | None, cameras: Sequence[str]) -> list[CropConfig | None]:
    """The crop box of each named camera in ``rig`` (None where the rig has none or no rig)."""
    if rig is None:
        return [None] * len(cameras)
    return [rig.camera(name).crop for name in cameras]


def read_background(camera: CameraConfig) -> np.ndarray:
    """The camera's image of the empty scene, its ``background_file``.

    Returns:
        (H, W, 3) uint8 RGB, (W, H) = the camera's ``image_size``.

    Raises:
        ConfigError: the file is missing, unreadable or of another size than the camera's
            images.
    """
    path = camera.background_file
    image = cv2.imread(path, cv2.IMREAD_COLOR) if Path(path).is_file() else None
    if image is None:
        raise ConfigError(
            f"{path}: cannot read the background_file of camera {camera.name!r} (missing or "
            f"not an image)"
        )
    width, height = camera.image_size
    if image.shape[:2] != (height, width):
        raise ConfigError(
            f"{path}: the background image of camera {camera.name!r} is {image.shape[1]}x"
            f"{image.shape[0]}, its images are {width}x{height}"
        )
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def rig_backgrounds(rig: RigConfig | None, cameras: Sequence[str]) -> list[np.ndarray | None]:
    """The image of the empty scene of each named camera in ``rig`` (:func:`read_background`).

    None where the camera has no ``background_file`` or there is no rig.
    """
    if rig is None:
        return [None] * len(cameras)
    return [
        None if rig.camera(name).background_file is None else read_background(rig.camera(name))
        for name in cameras
    ]


def median_background(images: Sequence[np.ndarray]) -> np.ndarray:
    """The per-pixel median of one camera's frames: its image of the empty scene.

    Frames of the empty scene give it exactly (the median also drops noise and passing
    changes); frames of the moving robot give it wherever the robot is in fewer than half of
    them.

    Args:
        images: N >= 1 frames (H, W, 3) uint8 of one fixed camera.

    Returns:
        (H, W, 3) uint8, the median rounded to whole grey levels.
    """
    if len(images) == 0:
        raise ValueError("need at least one frame for a background image")
    for index, image in enumerate(images):
        if image.shape != images[0].shape or image.dtype != np.uint8:
            raise ValueError(
                f"frame {index} is {image.shape} {image.dtype}, frame 0 {images[0].shape} uint8: "
                f"a background image needs frames of one size"
            )
    return np.median(np.stack(images), axis=0).round().astype(np.uint8)


# --------------------------------------------------------------------------------------------
# Auto-crop
# --------------------------------------------------------------------------------------------


def crop_around(region: np.ndarray, margin_frac: float, min_size: int = 32) -> CropConfig:
    """The square crop box that holds every True pixel of ``region`` plus a margin.

    The box is centred on the region's bounding box, its edge is the bounding box's longer edge
    times ``1 + 2 * margin_frac`` (at least ``min_size``), and it is moved (and if needed shrunk
    to ``min(W, H)``) to lie inside the image.

    Args:
        region: (H, W) bool, e.g. the union of the robot's silhouettes over all frames.
        margin_frac: margin on each side, as a fraction of the bounding box's longer edge.
        min_size: smallest edge, pixels.

    Raises:
        ValueError: ``region`` has no True pixel.
    """
    ys, xs = np.nonzero(region)
    if len(xs) == 0:
        raise ValueError("cannot place a crop: the region holds no pixel of the robot")
    H, W = region.shape
    x0, x1, y0, y1 = xs.min(), xs.max() + 1, ys.min(), ys.max() + 1
    size = int(np.ceil(max(x1 - x0, y1 - y0) * (1 + 2 * margin_frac)))
    size = min(max(size, min_size), W, H)
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    x = int(np.clip(round(cx - size / 2), 0, W - size))
    y = int(np.clip(round(cy - size / 2), 0, H - size))
    return CropConfig(x=x, y=y, size=size)


def moving_foreground(grays: Sequence[np.ndarray], diff_threshold: float = 25.0) -> np.ndarray:
    """Estimate the union of the robot's silhouettes over frames of one fixed camera.

    The static background is the per-pixel median over ``grays``. A frame's robot pixels are the
    bright connected components (Otsu threshold) of that frame that hold at least one pixel
    differing from the background by more than ``diff_threshold`` grey levels: the robot moves,
    and its static base belongs to the same component as its moving part, while static objects
    (the tag board) do not touch anything that moves.

    Args:
        grays: N >= 2 frames (H, W) uint8 of one camera.
        diff_threshold: grey-level change that counts as motion.

    Returns:
        (H, W) bool, the union over the frames.
    """
    stack = np.stack(list(grays))
    if len(stack) < 2:
        raise ValueError(f"need at least 2 frames to find what moves, got {len(stack)}")
    background = np.median(stack, axis=0)
    union = np.zeros(stack.shape[1:], dtype=bool)
    for gray in stack:
        moving = np.abs(gray.astype(np.float32) - background) > diff_threshold
        if not moving.any():
            continue
        _, bright = cv2.threshold(gray, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
        _, labels = cv2.connectedComponents(bright)
        touched = np.unique(labels[moving & (bright > 0)])
        union |= np.isin(labels, touched[touched > 0]) | moving
    return union


# --------------------------------------------------------------------------------------------
# Preview
# --------------------------------------------------------------------------------------------


def preview_image(
    images: Sequence[np.ndarray],
    crops: Sequence[CropConfig | None],
    cfg: PreprocessConfig,
    names: Sequence[str],
    backgrounds: Sequence[np.ndarray | None] | None = None,
) -> np.ndarray:
    """One picture of the pipeline, a row per camera.

    Each row shows the raw image (crop box in green), the cropped channel (grayscale, key
    similarity or difference from the empty scene), the median-filtered image, the threshold
    and the final mask.

    Args:
        images: one (H, W, 3) uint8 RGB image per camera.
        crops: one crop box (or None) per camera.
        cfg: the pipeline's parameters.
        names: camera names for the labels.
        backgrounds: one image of the empty scene (or None) per camera; None: none.

    Returns:
        (rows * S, W', 3) uint8 RGB.
    """
    size = cfg.output_size
    backgrounds = [None] * len(images) if backgrounds is None else backgrounds
    channel = {"color_key": "key crop", "background": "difference crop"}.get(
        cfg.threshold_method, "gray crop"
    )
    rows = []
    for image, crop, name, background in zip(images, crops, names, backgrounds):
        steps = preprocess_steps(image, crop, cfg, background)
        raw = np.ascontiguousarray(
            image if image.ndim == 3 else cv2.cvtColor(image, cv2.COLOR_GRAY2RGB)
        )
        box = steps.crop
        thickness = max(2, raw.shape[0] // 160)
        cv2.rectangle(
            raw,
            (box.x, box.y),
            (box.x + box.size - 1, box.y + box.size - 1),
            (0, 255, 0),
            thickness,
        )
        scale = size / raw.shape[0]
        raw = cv2.resize(raw, (round(raw.shape[1] * scale), size), interpolation=cv2.INTER_AREA)
        panels = [raw] + [
            cv2.cvtColor(p, cv2.COLOR_GRAY2RGB)
            for p in (
                steps.resized,
                steps.median,
                steps.threshold,
                steps.mask.astype(np.uint8) * 255,
            )
        ]
        labels = [f"{name} raw", channel, f"median {cfg.median_ksize}", "threshold", "mask"]
        for panel, label in zip(panels, labels):
            cv2.putText(
                panel, label, (4, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 64, 64), 1, cv2.LINE_AA
            )
        separator = np.full((size, 4, 3), 128, np.uint8)
        row = [panels[0]]
        for panel in panels[1:]:
            row += [separator, panel]
        rows.append(np.hstack(row))
    return np.vstack(rows)
