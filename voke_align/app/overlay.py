"""Images for the web app's panels: tag corners drawn over camera images, masks beside images.

Pure functions on numpy images (no viser): the app encodes what they return. Corner arrays are in
OpenCV's pixel convention (the centre of the top-left pixel is (0, 0)), ``{tag id: (4, 2)}``.
"""

from __future__ import annotations

from collections.abc import Mapping

import cv2
import numpy as np

#: Colours (RGB) shared by the scene and the images: the saved reference and the live pose.
SAVED_RGB = (40, 110, 230)
CURRENT_RGB = (245, 130, 20)
ALIGNED_RGB = SAVED_RGB
ESTIMATE_RGB = (220, 40, 40)
TRUTH_RGB = (30, 170, 60)

#: cv2 drawing with sub-pixel precision: coordinates are scaled by 2**_SHIFT.
_SHIFT = 4


def _fixed(points_px: np.ndarray, scale: float) -> np.ndarray:
    """(N, 2) float pixels of the full image to int32 fixed-point pixels of the scaled image."""
    centres = (np.asarray(points_px, dtype=float) + 0.5) * scale - 0.5
    return np.round(centres * (1 << _SHIFT)).astype(np.int32)


def display_scale(width: int, max_width: int) -> float:
    """The factor that shrinks an image ``width`` pixels wide to at most ``max_width``."""
    if width <= 0 or max_width <= 0:
        raise ValueError(f"expected positive widths, got width={width}, max_width={max_width}")
    return min(1.0, max_width / width)


def draw_tag_overlay(
    image_rgb: np.ndarray,
    current_px: Mapping[int, np.ndarray],
    saved_px: Mapping[int, np.ndarray] | None,
    *,
    max_width: int = 480,
    aligned: bool = False,
) -> np.ndarray:
    """The camera image, shrunk for display, with the saved and current tag corners on it.

    The saved corners (where the reference pose puts the board's tags) are drawn as outlines in
    :data:`SAVED_RGB`; the detected corners as outlines in :data:`CURRENT_RGB` (or
    :data:`ALIGNED_RGB` when aligned) with a line from each detected corner to its saved position,
    so the pixel offset shows directly. Tag ids are written at the detected tags' centres.

    Args:
        image_rgb: (H, W, 3) uint8 RGB camera image.
        current_px: detected corners ``{id: (4, 2)}``, OpenCV pixels of the full image.
        saved_px: the board's corners projected through the saved pose ``{id: (4, 2)}``, or None
            without a reference.
        max_width: width of the returned image at most, pixels.
        aligned: the camera is aligned (changes the detected corners' colour).

    Returns:
        (h, w, 3) uint8 RGB image, ``w <= max_width``.
    """
    image_rgb = np.asarray(image_rgb)
    if image_rgb.ndim != 3 or image_rgb.shape[2] != 3 or image_rgb.dtype != np.uint8:
        raise ValueError(
            f"expected an (H, W, 3) uint8 RGB image, got {image_rgb.shape} {image_rgb.dtype}"
        )
    height, width = image_rgb.shape[:2]
    scale = display_scale(width, max_width)
    size = (max(1, round(width * scale)), max(1, round(height * scale)))
    out = cv2.resize(image_rgb, size, interpolation=cv2.INTER_AREA) if scale < 1 else image_rgb
    out = np.ascontiguousarray(out).copy()
    line = max(1, round(2 * scale))
    current_rgb = ALIGNED_RGB if aligned else CURRENT_RGB
    for corners in (saved_px or {}).values():
        if np.all(np.isfinite(corners)):
            pts = _fixed(corners, scale).reshape(-1, 1, 2)
            cv2.polylines(out, [pts], True, SAVED_RGB, line, cv2.LINE_AA, _SHIFT)
    for tag_id, corners in current_px.items():
        pts = _fixed(corners, scale)
        cv2.polylines(out, [pts.reshape(-1, 1, 2)], True, current_rgb, line, cv2.LINE_AA, _SHIFT)
        saved = (saved_px or {}).get(tag_id)
        if saved is not None and np.all(np.isfinite(saved)):
            for a, b in zip(pts, _fixed(saved, scale)):
                cv2.line(out, tuple(a), tuple(b), (255, 255, 255), 1, cv2.LINE_AA, _SHIFT)
        centre = (np.asarray(corners, dtype=float).mean(axis=0) + 0.5) * scale - 0.5
        cv2.putText(
            out,
            str(tag_id),
            (int(centre[0]) - 4, int(centre[1]) + 4),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.4,
            current_rgb,
            1,
            cv2.LINE_AA,
        )
    return out


def image_with_mask(
    image_rgb: np.ndarray, mask: np.ndarray | None, max_width: int = 480
) -> np.ndarray:
    """The camera image and the network's input mask side by side, for the live view.

    Args:
        image_rgb: (H, W, 3) uint8 RGB camera image.
        mask: (S, S) bool mask of the robot (the preprocessing output), or None.
        max_width: width of the returned image at most, pixels.

    Returns:
        (h, w, 3) uint8 RGB image: the image shrunk to height h, then the mask scaled to h x h
        (white robot on black) when given.
    """
    image_rgb = np.asarray(image_rgb)
    height, width = image_rgb.shape[:2]
    total_width = width + (height if mask is not None else 0)
    scale = display_scale(total_width, max_width)
    h = max(1, round(height * scale))
    parts = [cv2.resize(image_rgb, (max(1, round(width * scale)), h), interpolation=cv2.INTER_AREA)]
    if mask is not None:
        gray = np.asarray(mask, dtype=np.uint8) * 255
        gray = cv2.resize(gray, (h, h), interpolation=cv2.INTER_NEAREST)
        parts.append(np.repeat(gray[:, :, None], 3, axis=2))
    return np.ascontiguousarray(np.concatenate(parts, axis=1))
