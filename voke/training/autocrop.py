"""Propose each camera's crop box from a dataset (``voke preprocess auto-crop``).

The union of the robot's silhouette over the frames, plus a margin.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from voke.config import CropConfig, RigConfig
from voke.data.dataset import Dataset
from voke.preprocess import crop_around, moving_foreground, to_gray


def sample_indices(n: int, count: int) -> np.ndarray:
    """At most ``count`` frame indices spread evenly over ``n`` frames."""
    return np.unique(np.linspace(0, n - 1, min(n, count)).round().astype(int))


def silhouette_unions(dataset: Dataset, max_frames: int = 300) -> dict[str, np.ndarray]:
    """``{camera: (H, W) bool}``: the robot's estimated silhouettes over several frames.

    What moves, with the bright body it belongs to (:func:`voke.preprocess.moving_foreground`),
    united over up to ``max_frames`` evenly spaced frames.
    """
    if len(dataset) < 2:
        raise ValueError(f"{dataset.root}: auto-crop needs at least 2 frames, got {len(dataset)}")
    idx = sample_indices(len(dataset), max_frames)
    return {
        cam: moving_foreground([to_gray(dataset.load_image(cam, i)) for i in idx])
        for cam in dataset.meta.cameras
    }


def propose_crops(unions: dict[str, np.ndarray], margin_frac: float = 0.1) -> dict[str, CropConfig]:
    """A square crop per camera around its silhouette union, with ``margin_frac`` on each side."""
    return {cam: crop_around(region, margin_frac) for cam, region in unions.items()}


def rig_with_crops(rig: RigConfig, crops: dict[str, CropConfig]) -> RigConfig:
    """``rig`` with the given cameras' crop boxes replaced."""
    cameras = tuple(
        dataclasses.replace(cam, crop=crops[cam.name]) if cam.name in crops else cam
        for cam in rig.cameras
    )
    return dataclasses.replace(rig, cameras=cameras)


def plot_crops(
    dataset: Dataset, unions: dict[str, np.ndarray], crops: dict[str, CropConfig], path: Path
) -> None:
    """One panel per camera: the first frame, the silhouette union (red) and the crop box."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    from voke.io import save_figure

    cams = list(dataset.meta.cameras)
    fig, axes = plt.subplots(1, len(cams), figsize=(5 * len(cams), 4), squeeze=False)
    for ax, cam in zip(axes[0], cams):
        img = dataset.load_image(cam, 0).astype(float) / 255
        img[unions[cam]] = 0.6 * img[unions[cam]] + 0.4 * np.array([1.0, 0.0, 0.0])
        ax.imshow(img)
        c = crops[cam]
        ax.add_patch(Rectangle((c.x - 0.5, c.y - 0.5), c.size, c.size, fill=False, color="lime"))
        ax.set_title(f"{cam}: crop x={c.x} y={c.y} size={c.size}")
        ax.axis("off")
    save_figure(fig, path)
