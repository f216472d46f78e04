"""Each camera's image of the empty scene, for the ``background`` mask method.

``voke preprocess background`` (:func:`make_backgrounds`) takes the per-pixel median of evenly
spaced frames of a dataset per camera (:func:`dataset_backgrounds`,
:func:`voke.preprocess.median_background`) and writes ``OUT/CAMERA.png`` and, with a rig,
``OUT/rig.yaml``: the rig with each camera's ``background_file`` naming its image, relative to
``OUT``.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from voke.config import RigConfig, dump_config
from voke.data.dataset import Dataset
from voke.io import atomic_write_bytes
from voke.preprocess import median_background
from voke.progress import progress_bar

#: the rig file :func:`make_backgrounds` writes beside the images
RIG_FILENAME = "rig.yaml"


def dataset_backgrounds(
    dataset: Dataset, n_frames: int, progress: bool = True
) -> dict[str, np.ndarray]:
    """Each camera's median over ``n_frames`` evenly spaced frames of ``dataset``.

    Args:
        dataset: frames of the empty scene (or of the moving robot: see
            :func:`voke.preprocess.median_background`).
        n_frames: frames to take per camera (all when the dataset has fewer).
        progress: show a progress bar over the frames.

    Returns:
        ``{camera: (H, W, 3) uint8 RGB}`` in the dataset's camera order.
    """
    if n_frames < 1:
        raise ValueError(f"need at least one frame per camera, got {n_frames}")
    rows = np.unique(np.linspace(0, len(dataset) - 1, min(n_frames, len(dataset))).round())
    frames: dict[str, list[np.ndarray]] = {cam: [] for cam in dataset.meta.cameras}
    for row in progress_bar(rows, desc="backgrounds", unit="frame", disable=not progress):
        for cam, images in frames.items():
            images.append(dataset.load_image(cam, int(row)))
    return {cam: median_background(images) for cam, images in frames.items()}


def rig_with_backgrounds(
    rig: RigConfig, cameras: Sequence[str], image_size: tuple[int, int]
) -> RigConfig:
    """``rig`` with ``background_file: CAMERA.png`` for each of ``cameras``.

    Args:
        rig: the cameras.
        cameras: the cameras that get a background image.
        image_size: (width, height) of the background images, pixels.

    Raises:
        ValueError: a camera is not in the rig, or the rig's ``image_size`` for it differs.
    """
    missing = [cam for cam in cameras if cam not in rig.camera_names]
    if missing:
        raise ValueError(
            f"rig {rig.name!r} has no camera {missing[0]!r} (cameras: {list(rig.camera_names)})"
        )
    updated = []
    for cam in rig.cameras:
        if cam.name in cameras:
            if tuple(cam.image_size) != tuple(image_size):
                raise ValueError(
                    f"camera {cam.name!r}: the frames are {image_size[0]}x{image_size[1]}, rig "
                    f"{rig.name!r} says {cam.image_size[0]}x{cam.image_size[1]}"
                )
            cam = dataclasses.replace(cam, background_file=f"{cam.name}.png")
        updated.append(cam)
    return dataclasses.replace(rig, cameras=tuple(updated))


def make_backgrounds(
    dataset: Dataset,
    out_dir: str | os.PathLike,
    n_frames: int,
    rig: RigConfig | None = None,
    force: bool = False,
    progress: bool = True,
) -> list[Path]:
    """``voke preprocess background``: ``OUT/CAMERA.png`` per camera and ``OUT/rig.yaml``.

    The images are :func:`dataset_backgrounds`; ``rig.yaml`` (with ``rig`` only) is ``rig``
    with each camera's ``background_file`` naming its image, relative to ``out_dir``. The
    outputs and the rig are checked before any frame is read; every file is written
    atomically, and only into ``out_dir`` (made when missing).

    Args:
        dataset: frames of the empty scene, from the cameras' places.
        out_dir: the folder to write into.
        n_frames: frames per camera, evenly spaced.
        rig: the cameras to write with their ``background_file``, or None: images only.
        force: replace files of these names that exist.
        progress: show a progress bar.

    Returns:
        The files written.

    Raises:
        ValueError: a file exists (without ``force``), or ``rig`` does not fit the dataset
            (:func:`rig_with_backgrounds`).
    """
    out_dir = Path(out_dir)
    cameras = dataset.meta.cameras
    images = [out_dir / f"{cam}.png" for cam in cameras]
    written = [*images, out_dir / RIG_FILENAME] if rig is not None else images
    existing = [path for path in written if path.exists()]
    if existing and not force:
        raise ValueError(f"{existing[0]}: already exists; choose another --out or add --force")
    out_rig = None if rig is None else rig_with_backgrounds(rig, cameras, dataset.meta.image_size)
    backgrounds = dataset_backgrounds(dataset, n_frames, progress)
    for path, background in zip(images, backgrounds.values()):
        ok, png = cv2.imencode(".png", cv2.cvtColor(background, cv2.COLOR_RGB2BGR))
        if not ok:
            raise ValueError(f"{path}: could not encode the background image")
        atomic_write_bytes(path, png.tobytes())
    if out_rig is not None:
        dump_config(out_rig, out_dir / RIG_FILENAME)
    return written
