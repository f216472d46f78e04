"""Harder simulated scenes and how well each mask method finds the robot in them.

:data:`SCENES` names the scene types of the README's "Harder scenes" table (each a set of
:class:`~voke.sim.rig.SimOptions` changes) and :data:`MASK_METHODS` the mask methods compared
(each a set of :class:`~voke.config.PreprocessConfig` changes). :func:`compare_mask_methods`
renders a few frames of every scene with the simulator's exact robot silhouettes and scores
every method's masks by their intersection over union with the silhouettes, cropped and resized
like the masks (:func:`silhouette_mask`). The ``background`` method compares with each camera's
median of renders of the same scene without the robot at other instants
(:func:`empty_scene_backgrounds`), as ``voke preprocess background`` makes it from a recording
of the empty rig. ``voke preprocess compare-methods`` prints the table.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import cv2
import numpy as np

from voke.config import BoardConfig, CropConfig, PreprocessConfig, RigConfig, RobotConfig
from voke.preprocess import crop_around, median_background, preprocess_image
from voke.sim.rig import SimOptions, SimRig

_CLUTTER = {"background": "textured", "clutter_objects": 12}

#: scene type -> SimOptions changes (the seed is the caller's)
SCENES: dict[str, dict] = {
    "plain": {},
    "textured": {"background": "textured"},
    "cluttered": _CLUTTER,
    "cluttered, coloured orbiting light": {
        **_CLUTTER,
        "light_color_rgb": (1.0, 0.75, 0.5),
        "light_orbit_period_s": 4.0,
    },
    "cluttered, exposure +-1 stop": {**_CLUTTER, "exposure_jitter_stops": 1.0},
    "cluttered, exposure +-0.25 stop": {**_CLUTTER, "exposure_jitter_stops": 0.25},
    "cluttered, motion + defocus blur": {
        **_CLUTTER,
        "motion_blur_s": 1 / 30,
        "defocus_blur_px": 2.0,
    },
    "cluttered, orange robot": {**_CLUTTER, "robot_color_rgb": (0.95, 0.45, 0.1)},
    "cluttered, orange robot, all of the above": {
        **_CLUTTER,
        "robot_color_rgb": (0.95, 0.45, 0.1),
        "light_color_rgb": (1.0, 0.75, 0.5),
        "light_orbit_period_s": 4.0,
        "exposure_jitter_stops": 1.0,
        "motion_blur_s": 1 / 30,
        "defocus_blur_px": 2.0,
    },
}

#: mask method -> PreprocessConfig changes; ``color_key`` gets the scene's robot colour
MASK_METHODS: dict[str, dict] = {
    "paper (adaptive mean)": {},
    "otsu": {"threshold_method": "otsu"},
    "otsu + largest": {"threshold_method": "otsu", "largest_component": True},
    "color key + largest": {"threshold_method": "color_key", "largest_component": True},
    "background + largest": {"threshold_method": "background", "largest_component": True},
}

#: where the frames are taken, seconds of the simulated motion: varied bending states
FRAME_TIMES_S = (0.4, 2.3, 4.2, 6.1, 8.0, 9.9, 11.8, 13.7)
#: when the empty scene is rendered for the background images, seconds: a short recording of
#: the empty rig at other instants than :data:`FRAME_TIMES_S`, over most of the orbiting
#: light's 4 s turn, with its own exposures
BACKGROUND_TIMES_S = (0.0, 0.8, 1.6, 2.4, 3.2)


def method_config(method: str, robot_rgb: Sequence[float]) -> PreprocessConfig:
    """The PreprocessConfig of a :data:`MASK_METHODS` entry.

    ``robot_rgb`` (3 channels 0..1) is the key colour of ``color_key``.
    """
    changes = dict(MASK_METHODS[method])
    if changes.get("threshold_method") == "color_key":
        changes["key_color_rgb"] = tuple(float(c) for c in robot_rgb)
    return dataclasses.replace(PreprocessConfig(), **changes)


def silhouette_mask(silhouette: np.ndarray, crop: CropConfig, size: int) -> np.ndarray:
    """The exact silhouette as the masks see it, (size, size) bool.

    Cut the square ``crop`` out of (H, W) bool ``silhouette``, resize it to (size, size) with
    INTER_AREA and keep pixels more than half covered.
    """
    square = silhouette[crop.y : crop.y + crop.size, crop.x : crop.x + crop.size]
    area = cv2.resize(square.astype(np.float32), (size, size), interpolation=cv2.INTER_AREA)
    return area > 0.5


def mask_iou(mask: np.ndarray, truth: np.ndarray) -> float:
    """Intersection over union of two bool masks of one shape (1.0 when both are empty)."""
    union = np.logical_or(mask, truth).sum()
    return 1.0 if union == 0 else float(np.logical_and(mask, truth).sum() / union)


def render_scene(
    robot: RobotConfig,
    rig: RigConfig,
    board: BoardConfig,
    options: SimOptions,
    times_s: Sequence[float],
) -> list:
    """Render the frames at ``times_s`` with silhouettes; a list of SimFrame."""
    with SimRig(robot, rig, board, options) as sim:
        return [sim.render(t, silhouettes=True) for t in times_s]


def empty_scene_backgrounds(
    robot: RobotConfig,
    rig: RigConfig,
    board: BoardConfig,
    options: SimOptions,
    times_s: Sequence[float] = BACKGROUND_TIMES_S,
) -> dict[str, np.ndarray]:
    """Each camera's image of the scene without the robot, ``{camera: (H, W, 3) uint8 RGB}``.

    The per-pixel median of renders of the empty scene (``options`` with ``empty_scene``) at
    ``times_s`` (:func:`voke.preprocess.median_background`).
    """
    empty = dataclasses.replace(options, empty_scene=True)
    with SimRig(robot, rig, board, empty) as sim:
        frames = [sim.render(t) for t in times_s]
    return {cam: median_background([f.images[cam] for f in frames]) for cam in rig.camera_names}


def scene_crops(frames: Sequence, margin_frac: float = 0.1) -> dict[str, CropConfig]:
    """Per camera the square crop around the union of the frames' silhouettes.

    Like ``voke preprocess auto-crop``.
    """
    cameras = frames[0].silhouettes.keys()
    return {
        cam: crop_around(np.logical_or.reduce([f.silhouettes[cam] for f in frames]), margin_frac)
        for cam in cameras
    }


def method_ious(
    frames: Sequence,
    crops: dict[str, CropConfig],
    cfg: PreprocessConfig,
    backgrounds: dict[str, np.ndarray] | None = None,
) -> np.ndarray:
    """IoU of ``cfg``'s mask with the exact silhouette for every frame and camera.

    ``backgrounds``: each camera's image of the empty scene (:func:`empty_scene_backgrounds`),
    for the ``background`` method. Returns (frames * cameras,) float.
    """
    scores = []
    for frame in frames:
        for cam, crop in crops.items():
            background = None if backgrounds is None else backgrounds[cam]
            mask = preprocess_image(frame.images[cam], crop, cfg, background)
            truth = silhouette_mask(frame.silhouettes[cam], crop, cfg.output_size)
            scores.append(mask_iou(mask, truth))
    return np.array(scores)


def compare_mask_methods(
    robot: RobotConfig,
    rig: RigConfig,
    board: BoardConfig,
    scenes: Sequence[str] = tuple(SCENES),
    methods: Sequence[str] = tuple(MASK_METHODS),
    n_frames: int = 4,
    seed: int = 0,
) -> dict[str, dict[str, np.ndarray]]:
    """Every method's IoU on every scene: ``{scene: {method: (n_frames * cameras,) float}}``.

    Args:
        robot: the simulated robot.
        rig: the simulated rig's cameras.
        board: the tag board in the scene.
        scenes: names in :data:`SCENES`.
        methods: names in :data:`MASK_METHODS`.
        n_frames: frames per scene (at most ``len(FRAME_TIMES_S)``), the same instants of the
            same motion in every scene.
        seed: the scenes' seed (motion, texture, clutter, exposure).
    """
    if not 1 <= n_frames <= len(FRAME_TIMES_S):
        raise ValueError(f"n_frames must be in 1..{len(FRAME_TIMES_S)}, got {n_frames}")
    needs_background = any(MASK_METHODS[m].get("threshold_method") == "background" for m in methods)
    results: dict[str, dict[str, np.ndarray]] = {}
    for scene in scenes:
        options = SimOptions(seed=seed, **SCENES[scene])
        frames = render_scene(robot, rig, board, options, FRAME_TIMES_S[:n_frames])
        crops = scene_crops(frames)
        backgrounds = (
            empty_scene_backgrounds(robot, rig, board, options) if needs_background else None
        )
        robot_rgb = options.robot_color_rgb or robot.color_rgb
        results[scene] = {
            method: method_ious(frames, crops, method_config(method, robot_rgb), backgrounds)
            for method in methods
        }
    return results


def format_iou_table(results: dict[str, dict[str, np.ndarray]]) -> str:
    """A Markdown table: a row per scene, a column per method, mean IoU (worst in brackets)."""
    methods = list(next(iter(results.values())))
    lines = [
        "| scene | " + " | ".join(methods) + " |",
        "| --- |" + " --- |" * len(methods),
    ]
    for scene, by_method in results.items():
        cells = [f"{s.mean():.3f} ({s.min():.2f})" for s in by_method.values()]
        lines.append(f"| {scene} | " + " | ".join(cells) + " |")
    return "\n".join(lines)
