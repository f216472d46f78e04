"""Write simulated datasets (format v1) from the simulated rig."""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

import numpy as np

from voke.config import BoardConfig, RigConfig, RobotConfig
from voke.data.dataset import DatasetError, DatasetMeta, DatasetWriter
from voke.progress import progress_bar
from voke.sim.rig import SimOptions, SimRig, scene_description


def write_sim_dataset(
    out: str | os.PathLike,
    robot: RobotConfig,
    rig: RigConfig,
    board: BoardConfig,
    n_frames: int,
    rate_hz: float = 30.0,
    options: SimOptions | None = None,
    progress: bool = True,
    on_frame: Callable[[int, int], None] | None = None,
    *,
    resume: bool = False,
) -> Path:
    """Render ``n_frames`` frame pairs of the robot's simulated motion into a new dataset.

    Frames are taken at ``rate_hz`` from t = 0; key points and per-section PCC parameters
    (kappa, phi) are the simulator's exact ground truth (a PCC fit to the section ends when the
    backbone is not PCC). Sections that lengthen (``options.backbone.lengthening``) add each
    section's length of the frame (``s<i>_length``).

    Args:
        out: the new dataset's folder (its name is the dataset's name).
        robot: the simulated robot.
        rig: the simulated rig's cameras.
        board: the tag board in the scene.
        n_frames: frame pairs to render.
        rate_hz: frame rate, Hz.
        options: rendering and world options (default: ``SimOptions()``).
        progress: show a progress bar.
        on_frame: called as ``on_frame(frames_written, n_frames)`` after each frame pair is
            written (e.g. to report progress in a UI); an exception it raises stops the
            rendering, leaving every finished frame readable.
        resume: continue an unfinished dataset in ``out`` (one a stopped call with the same
            arguments left) from its first missing frame; the simulator is deterministic, so
            the result equals an uninterrupted rendering.

    Returns:
        The dataset folder.
    """
    if n_frames < 1:
        raise ValueError(f"n_frames must be >= 1, got {n_frames}")
    sizes = {cam.image_size for cam in rig.cameras}
    if len(sizes) != 1:
        raise ValueError(f"rig {rig.name!r}: all cameras must share one image size, got {sizes}")
    options = options or SimOptions()
    with_length = options.backbone.lengthening > 0
    meta = DatasetMeta(
        name=Path(out).name,
        robot=robot,
        cameras=rig.camera_names,
        image_size=sizes.pop(),
        keypoints=robot.keypoint_names,
        rate_hz=float(rate_hz),
        source=scene_description(options),
        rig=rig,
    )
    with (
        SimRig(robot, rig, board, options) as sim,
        DatasetWriter(
            out, meta, pcc_sections=robot.n_sections, pcc_length=with_length, resume=resume
        ) as writer,
    ):
        if writer.count > n_frames:
            raise DatasetError(f"{out}: already holds {writer.count} frames, more than {n_frames}")
        todo = range(writer.count, n_frames)
        for i in progress_bar(todo, desc="render", unit="frame", disable=not progress):
            t = i / rate_hz
            frame = sim.render(t)
            pcc = [frame.kappa, frame.phi, frame.section_lengths_m][: 3 if with_length else 2]
            writer.add(frame.images, t, frame.keypoints, np.column_stack(pcc))
            if on_frame is not None:
                on_frame(i + 1, n_frames)
    return Path(out)
