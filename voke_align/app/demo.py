"""What ``voke-align serve --demo`` (``make demo``) prepares on first start, cached for later.

In the cache folder (default ``.cache/demo``):

- ``sim-dataset/``: a simulated WaxCast-with-stripes dataset (``DEMO_FRAMES`` frame pairs
  rendered at ``DEMO_DATASET_RATE_HZ`` over several minutes of the robot's motion);
- ``rig-autocrop.yaml``: the simulated rig with crop boxes around the robot proposed from the
  dataset (as the accuracy benchmark does);
- ``run/``: VGG-s-bn (the paper's network) trained on it with the CPU recipe of the accuracy
  benchmark (``configs/train/vgg-s-bn-cpu.yaml``) for at most ``DEMO_TRAIN_MINUTES`` minutes
  (a progress bar per epoch);
- ``reference.yaml`` and ``reference.snapshots/``: the simulated cameras' poses measured from the
  tag board at their rig poses, saved like ``voke-align save`` does.

Each step is skipped when its result exists; unfinished work (an interrupted first start) is in
``*.partial`` folders, which the next start removes and redoes.
"""

from __future__ import annotations

import dataclasses
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

DEMO_ROBOT = Path("configs/robots/waxcast-stripes.yaml")
DEMO_TRAIN_CONFIG = Path("configs/train/vgg-s-bn-cpu.yaml")
#: Margin around the robot's silhouettes of the proposed crop boxes (fraction of the box).
DEMO_CROP_MARGIN = 0.1
#: Frame pairs of the demo dataset (``voke-align serve --demo-frames``).
DEMO_FRAMES = 1200
#: The dataset samples the motion at this rate, so that it spans DEMO_FRAMES / rate seconds.
DEMO_DATASET_RATE_HZ = 6.0
#: Training stops before an epoch that would end after this many minutes (``--demo-minutes``).
DEMO_TRAIN_MINUTES = 6.0
#: Frames whose median pose the demo reference holds.
DEMO_REFERENCE_FRAMES = 5


@dataclass(frozen=True)
class DemoSetup:
    """The files the demo serves with."""

    rig_path: Path
    board_path: Path
    robot_path: Path
    reference_path: Path
    run_dir: Path


def _fresh(partial: Path) -> Path:
    if partial.exists():
        print(f"removing {partial} (left over from an interrupted first start)", flush=True)
        shutil.rmtree(partial)
    return partial


def ensure_dataset(folder: Path, robot, rig, board, frames: int, progress: bool = True) -> Path:
    """The demo dataset in ``folder``, rendered when it is missing."""
    from voke.sim.dataset import write_sim_dataset

    if (folder / "dataset.yaml").is_file():
        return folder
    partial = _fresh(folder.with_name(folder.name + ".partial"))
    print(f"rendering the demo dataset: {frames} simulated frame pairs", flush=True)
    start = time.perf_counter()
    write_sim_dataset(
        partial, robot, rig, board, frames, rate_hz=DEMO_DATASET_RATE_HZ, progress=progress
    )
    partial.rename(folder)
    print(f"rendered {folder} in {time.perf_counter() - start:.0f} s", flush=True)
    return folder


def ensure_run(run_dir: Path, dataset: Path, train_minutes: float, progress: bool = True) -> Path:
    """The demo model in ``run_dir``, trained when it is missing."""
    from voke.config import TrainConfig, load_config, load_rig
    from voke.training.bench import ensure_autocrop_rig
    from voke.training.loop import train

    if (run_dir / "best.pt").is_file():
        return run_dir
    rig_path = ensure_autocrop_rig(dataset, run_dir.parent / "rig-autocrop.yaml", DEMO_CROP_MARGIN)
    cfg = dataclasses.replace(
        load_config(DEMO_TRAIN_CONFIG, TrainConfig), time_budget_min=train_minutes
    )
    partial = _fresh(run_dir.with_name(run_dir.name + ".partial"))
    print(
        f"training the demo model ({cfg.net}, {DEMO_TRAIN_CONFIG}) for at most "
        f"{train_minutes:g} minutes; this happens once, the model is cached in {run_dir}",
        flush=True,
    )
    start = time.perf_counter()
    result = train(
        dataset,
        cfg,
        partial,
        rig=load_rig(rig_path),
        cache_dir=dataset.parent / "mask-cache",
        progress=progress,
    )
    partial.rename(run_dir)
    best = result.history[result.best_epoch - 1] if result.best_epoch else {}
    tip = best.get("val_tip_error_mm")
    tip_text = f", validation tip error {tip:.1f} mm" if tip is not None else ""
    print(
        f"trained {result.epochs} epochs in {time.perf_counter() - start:.0f} s "
        f"(stopped by {result.stop_reason}{tip_text})",
        flush=True,
    )
    return run_dir


def ensure_reference(path: Path, robot, rig, board, n_frames: int = DEMO_REFERENCE_FRAMES) -> Path:
    """The simulated cameras' reference poses in ``path``, measured when it is missing."""
    from voke.geometry import Intrinsics
    from voke.sim.rig import SimRig
    from voke_align.app.app import reference_from_samples
    from voke_align.app.monitor import Sample
    from voke_align.pose import PoseOptions, detect_board_tags
    from voke_align.reference import save_reference

    if path.is_file():
        return path
    path.parent.mkdir(parents=True, exist_ok=True)
    intrinsics = {cam.name: Intrinsics.from_config(cam) for cam in rig.cameras}
    samples = {name: [] for name in intrinsics}
    with SimRig(robot, rig, board) as sim:
        for i in range(n_frames):
            frame = sim.render(i / 30.0)
            for name, image in frame.images.items():
                detections = detect_board_tags(image, board, intrinsics[name], name)
                samples[name].append(Sample(image, tuple(detections)))
    reference = reference_from_samples(path, rig, board, intrinsics, samples, PoseOptions())
    save_reference(path, reference)
    print(f"saved the simulated cameras' poses as the reference {path}", flush=True)
    return path


def prepare_demo(
    cache: Path,
    rig_path: Path,
    board_path: Path,
    robot_path: Path | None = None,
    frames: int = DEMO_FRAMES,
    train_minutes: float = DEMO_TRAIN_MINUTES,
    progress: bool = True,
) -> DemoSetup:
    """Everything the demo needs, made on first start and reused afterwards."""
    from voke.config import load_board, load_rig, load_robot

    robot_path = robot_path or DEMO_ROBOT
    robot, rig, board = load_robot(robot_path), load_rig(rig_path), load_board(board_path)
    if any(cam.source != "sim" for cam in rig.cameras):
        raise ValueError(f"--demo needs a simulated rig (source: sim), {rig_path} is not one")
    cache.mkdir(parents=True, exist_ok=True)
    run_dir = cache / "run"
    if not (run_dir / "best.pt").is_file():
        start = time.perf_counter()
        dataset = ensure_dataset(cache / "sim-dataset", robot, rig, board, frames, progress)
        ensure_run(run_dir, dataset, train_minutes, progress)
        print(f"demo set-up took {(time.perf_counter() - start) / 60:.1f} minutes", flush=True)
    reference = ensure_reference(cache / "reference.yaml", robot, rig, board)
    return DemoSetup(rig_path, board_path, Path(robot_path), reference, run_dir)
