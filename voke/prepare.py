"""Preparing what training and estimation need, once and resumably: the one place that does it.

The demo (``voke-align serve --demo``), the accuracy benchmark (``voke bench-accuracy``) and the
commands call these functions; each makes its artefact when it is missing and returns its path:

- :func:`ensure_sim_dataset`: a simulated dataset (rendered by :mod:`voke.sim`);
- :func:`ensure_crop_rig`: a copy of a dataset's rig with crop boxes around the robot
  (:mod:`voke.training.autocrop`);
- :func:`ensure_backgrounds`: each camera's image of the empty scene and a rig naming them
  (:mod:`voke.training.backgrounds`); :func:`ensure_sim_backgrounds` renders the empty scene
  first;
- :func:`ensure_run`: a trained run (:func:`voke.training.loop.train`).

One convention for unfinished work. An artefact that is a folder (a dataset, backgrounds, a run)
is built in ``NAME.partial`` beside it (:func:`partial_path`) and renamed to ``NAME`` when it is
complete, so ``NAME`` exists only complete; an artefact that is one file (a rig) is written
atomically (:mod:`voke.io`). A later call continues ``NAME.partial``: a dataset from its first
missing frame (the simulator is deterministic, so the result equals an uninterrupted
rendering), a training from its last finished epoch (``last.pt``). A partial folder that cannot
be continued (another description, no checkpoint, another recipe) is removed and made again,
and the ``log`` callback says so.
"""

from __future__ import annotations

import csv
import dataclasses
import math
import os
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from voke.config import BoardConfig, ConfigError, RigConfig, RobotConfig, TrainConfig, dump_config

if TYPE_CHECKING:
    from voke.sim.rig import SimOptions
    from voke.training.loop import TrainResult

#: the suffix of an artefact's folder while it is being made
PARTIAL_SUFFIX = ".partial"
#: frames of the empty scene :func:`ensure_sim_backgrounds` renders and takes the median of
BACKGROUND_FRAMES = 25

Log = Callable[[str], None]


def _quiet(message: str) -> None:
    """The default ``log``: say nothing."""


def partial_path(path: str | os.PathLike) -> Path:
    """The folder ``path`` is built in until it is complete: ``NAME.partial`` beside it."""
    path = Path(path)
    return path.with_name(path.name + PARTIAL_SUFFIX)


def _finish(partial: Path, path: Path) -> Path:
    """Rename the complete ``partial`` folder to ``path`` and return ``path``."""
    os.replace(partial, path)
    return path


def _remove_partial(partial: Path, why: str, log: Log) -> None:
    """Remove an unfinished ``partial`` folder that cannot be continued, saying why."""
    if partial.exists():
        log(f"removing {partial} ({why})")
        shutil.rmtree(partial)


def ensure_sim_dataset(
    path: str | os.PathLike,
    robot: RobotConfig,
    rig: RigConfig,
    board: BoardConfig,
    frames: int,
    *,
    rate_hz: float = 30.0,
    options: SimOptions | None = None,
    progress: bool = True,
    on_frame: Callable[[int, int], None] | None = None,
    log: Log = _quiet,
) -> Path:
    """The simulated dataset at ``path`` with ``frames`` frame pairs, rendered when missing.

    Rendered into ``path.partial`` and renamed when the last frame is written; an unfinished
    ``path.partial`` of the same description is continued from its first missing frame, one of
    another description (or a damaged one) is rendered again from the start.

    Args:
        path: the dataset folder (its name is the dataset's name).
        robot: the simulated robot.
        rig: the simulated rig's cameras.
        board: the tag board in the scene.
        frames: frame pairs the dataset holds.
        rate_hz: the rate the motion is sampled at, Hz.
        options: the scene (default: ``SimOptions()``).
        progress: show a progress bar.
        on_frame: ``on_frame(frames_written, frames)`` after each frame pair; an exception it
            raises stops the rendering, and the next call continues it.
        log: called with a line when a rendering is continued or started again.

    Returns:
        ``path``.

    Raises:
        ValueError: ``path`` holds a complete dataset of another number of frames.
    """
    from voke.data.dataset import DatasetError, read_dataset
    from voke.sim.dataset import write_sim_dataset

    path = Path(path)
    if (path / "dataset.yaml").is_file():
        held = len(read_dataset(path))
        if held != frames:
            raise ValueError(
                f"{path}: holds {held} frame pairs, {frames} are asked for; delete the folder "
                "or choose another one"
            )
        return path
    partial = partial_path(path)
    first_frame: list[int] = []

    def report(done: int, total: int) -> None:
        if not first_frame:
            first_frame.append(done)
            if done > 1:
                log(f"continuing the rendering at frame pair {done}")
        if on_frame is not None:
            on_frame(done, total)

    def render(resume: bool) -> None:
        write_sim_dataset(
            partial,
            robot,
            rig,
            board,
            frames,
            rate_hz=rate_hz,
            options=options,
            progress=progress,
            on_frame=report,
            resume=resume,
        )

    try:
        render(resume=True)
    except DatasetError as error:  # another description, or damaged
        _remove_partial(partial, f"it cannot be continued: {error}", log)
        first_frame.clear()
        render(resume=False)
    return _finish(partial, path)


def ensure_crop_rig(
    dataset_path: str | os.PathLike,
    out: str | os.PathLike,
    margin_frac: float,
    *,
    max_frames: int = 300,
    rig: RigConfig | None = None,
) -> Path:
    """A rig file ``out`` with crop boxes around the robot in ``dataset_path``, made when missing.

    The boxes are :func:`voke.training.autocrop.propose_crops` of the robot's silhouettes over
    up to ``max_frames`` evenly spaced frames; the file is written atomically.

    Args:
        dataset_path: the dataset whose frames show the robot's motion.
        out: the rig file to write.
        margin_frac: the margin around the silhouettes, a fraction of the box.
        max_frames: frames the silhouettes are united over.
        rig: the cameras to add the boxes to (default: the dataset's rig).

    Returns:
        ``out``.

    Raises:
        ValueError: no ``rig`` was given and the dataset holds none.
    """
    from voke.data.dataset import read_dataset
    from voke.training.autocrop import propose_crops, rig_with_crops, silhouette_unions

    out = Path(out)
    if out.is_file():
        return out
    dataset = read_dataset(dataset_path)
    rig = rig or dataset.meta.rig
    if rig is None:
        raise ValueError(f"{dataset_path}: dataset.yaml holds no rig to add crop boxes to")
    crops = propose_crops(silhouette_unions(dataset, max_frames), margin_frac)
    dump_config(rig_with_crops(rig, crops), out)
    return out


def ensure_backgrounds(
    dataset_path: str | os.PathLike,
    out_dir: str | os.PathLike,
    n_frames: int = BACKGROUND_FRAMES,
    *,
    rig: RigConfig | None = None,
    progress: bool = True,
) -> Path:
    """Each camera's background image in ``out_dir``, made from a dataset when missing.

    ``out_dir/CAMERA.png`` and ``out_dir/rig.yaml`` (the rig with each camera's
    ``background_file``), as :func:`voke.training.backgrounds.make_backgrounds` writes them,
    built in ``out_dir.partial``.

    Args:
        dataset_path: frames of the empty scene.
        out_dir: the folder of the images.
        n_frames: evenly spaced frames per camera the median is taken over.
        rig: the cameras (default: the dataset's rig; with neither, only the images).
        progress: show a progress bar.

    Returns:
        ``out_dir``.
    """
    from voke.data.dataset import read_dataset
    from voke.training.backgrounds import make_backgrounds

    out_dir = Path(out_dir)
    if out_dir.is_dir():
        return out_dir
    dataset = read_dataset(dataset_path)
    partial = partial_path(out_dir)
    make_backgrounds(
        dataset, partial, n_frames, rig or dataset.meta.rig, force=True, progress=progress
    )
    return _finish(partial, out_dir)


def ensure_sim_backgrounds(
    out_dir: str | os.PathLike,
    robot: RobotConfig,
    rig: RigConfig,
    board: BoardConfig,
    *,
    options: SimOptions | None = None,
    n_frames: int = BACKGROUND_FRAMES,
    progress: bool = True,
    log: Log = _quiet,
) -> Path:
    """The simulated scene's background images in ``out_dir``, rendered when missing.

    Renders ``n_frames`` frame pairs of the scene without the robot (``empty_scene``) into
    ``out_dir``'s sibling ``NAME-empty-scene/`` (:func:`ensure_sim_dataset`), then
    :func:`ensure_backgrounds`; ``out_dir/rig.yaml`` is the rig with each camera's image.

    Args:
        out_dir: the folder of the images.
        robot: the simulated robot (its ground truth only: it is not drawn).
        rig: the simulated rig's cameras.
        board: the tag board in the scene.
        options: the scene (its ``empty_scene`` is set).
        n_frames: frames of the empty scene.
        progress: show progress bars.
        log: as for :func:`ensure_sim_dataset`.

    Returns:
        ``out_dir``.
    """
    from voke.sim.rig import SimOptions

    out_dir = Path(out_dir)
    if out_dir.is_dir():
        return out_dir
    empty = dataclasses.replace(options or SimOptions(), empty_scene=True)
    frames = ensure_sim_dataset(
        out_dir.with_name(out_dir.name + "-empty-scene"),
        robot,
        rig,
        board,
        n_frames,
        options=empty,
        progress=progress,
        log=log,
    )
    return ensure_backgrounds(frames, out_dir, n_frames, rig=rig, progress=progress)


def ensure_run(
    dataset_path: str | os.PathLike,
    cfg: TrainConfig,
    run_dir: str | os.PathLike,
    *,
    rig: RigConfig | None = None,
    cache_dir: str | os.PathLike | None = None,
    progress: bool = True,
    on_epoch: Callable[[dict], None] | None = None,
    log: Log = _quiet,
) -> TrainResult:
    """The run ``run_dir`` trained with recipe ``cfg``, trained when missing.

    Trains into ``run_dir.partial`` (resumed from its ``last.pt`` when an earlier call left one
    with this recipe, up to :data:`voke.training.loop.RESUMABLE_CHANGES`) and renames it when
    the training ends. A complete ``run_dir`` is not trained again: delete it to train anew.

    Args:
        dataset_path: the dataset to train on.
        cfg: the recipe.
        run_dir: the run folder.
        rig: cameras with crop boxes (default: the dataset's; a resumed run keeps its own).
        cache_dir: where the masks are cached (default: the dataset's ``.cache``).
        progress: show progress bars.
        on_epoch: called with each finished epoch's metrics row (as by ``train``); an exception
            it raises stops the training, and the next call resumes it.
        log: called with a line when a training starts, resumes or is started again.

    Returns:
        What the training did; for a complete ``run_dir``, :func:`finished_run_result`.
    """
    from voke.training.loop import train

    run_dir = Path(run_dir)
    if (run_dir / "best.pt").is_file():
        return finished_run_result(run_dir, cfg)
    partial = partial_path(run_dir)
    resume = _resumable(partial, cfg, log)
    if not resume:
        _remove_partial(partial, "no checkpoint of this recipe to resume", log)
    log(f"{'resuming' if resume else 'training'} {run_dir} ({cfg.net}) in {partial}")
    result = train(
        dataset_path,
        cfg,
        partial,
        rig=rig,
        resume=resume,
        cache_dir=cache_dir,
        progress=progress,
        on_epoch=on_epoch,
    )
    _finish(partial, run_dir)
    return dataclasses.replace(result, run_dir=run_dir)


def resumable_epochs(run_dir: str | os.PathLike, cfg: TrainConfig) -> list[dict]:
    """The finished epochs that :func:`ensure_run` would resume ``run_dir`` from.

    Their ``metrics.csv`` rows (:func:`read_metrics_rows`) in ``run_dir.partial``; empty when
    the training would start afresh (or ``run_dir`` is complete).
    """
    partial = partial_path(run_dir)
    if (Path(run_dir) / "best.pt").is_file() or not _resumable(partial, cfg, _quiet):
        return []
    return read_metrics_rows(partial)


def _resumable(partial: Path, cfg: TrainConfig, log: Log) -> bool:
    """Whether ``partial`` holds a checkpoint of a training with recipe ``cfg``."""
    from voke.config import load_config
    from voke.training.loop import check_resume_config

    if not (partial / "last.pt").is_file():
        return False
    try:
        check_resume_config(load_config(partial / "train.yaml", TrainConfig), cfg)
    except (ConfigError, ValueError, OSError) as error:
        log(f"not resuming {partial}: {error}")
        return False
    return True


def finished_run_result(run_dir: str | os.PathLike, cfg: TrainConfig) -> TrainResult:
    """What a complete run's training did, read from its ``metrics.csv``.

    The stop reason is told from the metrics and ``cfg`` as ``train`` decides it: all
    ``max_epochs`` done, else ``early_stopping`` when the last ``early_stopping_patience``
    epochs did not improve, else ``time_budget``.

    Raises:
        ValueError: the run has no finished epoch.
    """
    from voke.training.loop import TrainResult

    run_dir = Path(run_dir)
    history = read_metrics_rows(run_dir)
    if not history:
        raise ValueError(f"{run_dir / 'metrics.csv'}: no finished epoch")
    best = min(history, key=lambda row: row["val_loss"])
    epochs, best_epoch = int(history[-1]["epoch"]), int(best["epoch"])
    patience = cfg.early_stopping_patience
    if epochs >= cfg.max_epochs:
        stop_reason = "max_epochs"
    elif patience and epochs - best_epoch >= patience:
        stop_reason = "early_stopping"
    else:
        stop_reason = "time_budget"
    return TrainResult(
        run_dir,
        epochs,
        best_epoch,
        float(best["val_loss"]) if math.isfinite(best["val_loss"]) else math.nan,
        stop_reason,
        float(history[-1]["elapsed_s"]),
        history,
    )


def read_metrics_rows(run_dir: str | os.PathLike) -> list[dict]:
    """A run's ``metrics.csv`` as one dict of floats per finished epoch (empty when none)."""
    path = Path(run_dir) / "metrics.csv"
    if not path.is_file():
        return []
    with path.open(newline="") as fh:
        return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(fh)]
