"""The accuracy benchmark (``voke bench-accuracy``, ``make bench-accuracy``).

Simulated WaxCast-with-stripes, ``frames`` frame pairs (default 6000), VGG-s-bn trained on this
machine within a time budget (default 60 minutes), scored on the test split. Everything lives
under one work folder (default ``.cache/bench-accuracy``):

- ``waxcast-stripes-<frames>/``: the dataset, rendered when missing (about 8 minutes);
- ``rig-autocrop.yaml``: the simulated rig with crop boxes from ``voke preprocess auto-crop``;
- ``run/``: the training run (an interrupted benchmark resumes it; the time budget counts
  every session), its ``eval-test/`` report and ``learning_curve.png``;
- ``summary.md``, ``summary.json``: the figures and whether the goals were met (mean tip error
  at most 0.5 % of the robot length, maximum below 3 %).
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import platform
import time
from dataclasses import dataclass
from pathlib import Path

import torch

from voke.config import (
    TrainConfig,
    atomic_write_text,
    dump_config,
    load_board,
    load_config,
    load_rig,
    load_robot,
)
from voke.data.dataset import read_dataset

GOAL_MEAN_PCT = 0.5
GOAL_MAX_PCT = 3.0


@dataclass(frozen=True)
class BenchResult:
    """Figures of one benchmark.

    Attributes:
        summary: what summary.json holds.
        passed: both goals met.
        workdir: the work folder.
    """

    summary: dict
    passed: bool
    workdir: Path


def preload_triton() -> None:
    """Load triton (if installed) before MuJoCo's Mesa EGL context exists.

    torch imports triton lazily (optimizers, torch._dynamo, torchvision); loaded after Mesa's
    llvmpipe in the same process, the two LLVM copies crash the process. Loading triton first
    avoids it.
    """
    with contextlib.suppress(ImportError):
        import triton  # noqa: F401


def ensure_dataset(
    path: Path, frames: int, robot_path: str, rig_path: str, board_path: str, progress: bool = True
) -> Path:
    """The benchmark dataset at ``path``, rendered when missing."""
    if (path / "dataset.yaml").is_file():
        n = len(read_dataset(path))
        if n != frames:
            raise ValueError(
                f"{path}: holds {n} frames, the benchmark needs {frames} (an interrupted "
                f"rendering?); delete the folder to render it again"
            )
        return path
    from voke.sim.dataset import write_sim_dataset

    robot, rig, board = load_robot(robot_path), load_rig(rig_path), load_board(board_path)
    write_sim_dataset(path, robot, rig, board, frames, progress=progress)
    return path


def ensure_autocrop_rig(dataset_path: Path, out: Path, margin_frac: float) -> Path:
    """A copy of the dataset's rig with auto-crop boxes, written once to ``out``."""
    if out.is_file():
        return out
    from voke.training.autocrop import propose_crops, rig_with_crops, silhouette_unions

    dataset = read_dataset(dataset_path)
    if dataset.meta.rig is None:
        raise ValueError(f"{dataset_path}: dataset.yaml holds no rig to add crop boxes to")
    crops = propose_crops(silhouette_unions(dataset), margin_frac)
    dump_config(rig_with_crops(dataset.meta.rig, crops), out)
    return out


def bench_accuracy(
    workdir: str | os.PathLike = ".cache/bench-accuracy",
    frames: int = 6000,
    budget_min: float = 60.0,
    config: str | os.PathLike = "configs/train/vgg-s-bn-cpu.yaml",
    robot: str = "configs/robots/waxcast-stripes.yaml",
    rig: str = "configs/rigs/sim.yaml",
    board: str = "configs/boards/base.yaml",
    margin_frac: float = 0.1,
    progress: bool = True,
) -> BenchResult:
    """Build (if needed), train within ``budget_min`` minutes, evaluate and summarise."""
    preload_triton()
    from voke.evaluate import evaluate_run, plot_learning_curve
    from voke.training.loop import train

    workdir = Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    robot_cfg = load_robot(robot)
    dataset_path = ensure_dataset(
        workdir / f"{robot_cfg.name}-{frames}", frames, robot, rig, board, progress
    )
    rig_path = ensure_autocrop_rig(dataset_path, workdir / "rig-autocrop.yaml", margin_frac)
    cfg = dataclasses.replace(load_config(config, TrainConfig), time_budget_min=budget_min)
    run_dir = workdir / "run"
    resume = (run_dir / "last.pt").is_file()
    start, cpu_start, load_start = time.perf_counter(), time.process_time(), os.getloadavg()[0]
    result = train(
        dataset_path, cfg, run_dir, rig=load_rig(rig_path), resume=resume, progress=progress
    )
    session_s = time.perf_counter() - start
    session_cpu_s = time.process_time() - cpu_start
    load_end = os.getloadavg()[0]
    plot_learning_curve(run_dir / "metrics.csv", run_dir / "learning_curve.png")
    report = evaluate_run(run_dir, split="test", progress=progress)
    tip = report.tip_stats()
    passed = tip.mean_pct <= GOAL_MEAN_PCT and tip.max_pct < GOAL_MAX_PCT
    summary = {
        "dataset": str(dataset_path),
        "frames": frames,
        "config": str(config),
        "net": cfg.net,
        "epochs": result.epochs,
        "best_epoch": result.best_epoch,
        "stop_reason": result.stop_reason,
        "training_min": result.elapsed_s / 60,
        "this_session_min": session_s / 60,
        "this_session_cpu_min": session_cpu_s / 60,
        "load_average_start_end": [load_start, load_end],
        "budget_min": budget_min,
        "test_frames": int(len(report.frames)),
        "test_tip_mean_mm": tip.mean_mm,
        "test_tip_mean_pct": tip.mean_pct,
        "test_tip_max_mm": tip.max_mm,
        "test_tip_max_pct": tip.max_pct,
        "overfit_ratio": report.overfit_ratio,
        "goal_mean_pct": GOAL_MEAN_PCT,
        "goal_max_pct": GOAL_MAX_PCT,
        "passed": passed,
        "machine": f"{platform.machine()}, {os.cpu_count()} CPUs, torch {torch.__version__} "
        f"({torch.get_num_threads()} threads)",
        "learning_curve": str(run_dir / "learning_curve.png"),
        "report": str(report.out_dir / "report.md"),
    }
    atomic_write_text(workdir / "summary.json", json.dumps(summary, indent=2) + "\n")
    atomic_write_text(workdir / "summary.md", summary_markdown(summary))
    return BenchResult(summary, passed, workdir)


def summary_markdown(s: dict) -> str:
    verdict = "met" if s["passed"] else "NOT met"
    return (
        "# Accuracy benchmark\n\n"
        f"- dataset: `{s['dataset']}` ({s['frames']} simulated frame pairs)\n"
        f"- training: {s['net']} with `{s['config']}`, {s['epochs']} epochs in "
        f"{s['training_min']:.1f} min (budget {s['budget_min']:g} min, stopped by "
        f"{s['stop_reason']}; best epoch {s['best_epoch']}) on {s['machine']}\n"
        f"- this session: {s['this_session_min']:.1f} min wall, {s['this_session_cpu_min']:.1f} "
        f"min of CPU time; 1-minute load average {s['load_average_start_end'][0]:.1f} at the "
        f"start and {s['load_average_start_end'][1]:.1f} at the end (other work on the machine "
        f"slows training)\n"
        f"- test split ({s['test_frames']} frames): mean tip error {s['test_tip_mean_mm']:.2f} mm "
        f"= {s['test_tip_mean_pct']:.3f} % of the robot length, max {s['test_tip_max_mm']:.2f} mm "
        f"= {s['test_tip_max_pct']:.3f} %; overfit ratio {s['overfit_ratio']:.2f}\n"
        f"- goals (mean <= {s['goal_mean_pct']} %, max < {s['goal_max_pct']} %): {verdict}\n"
        f"- learning curve: `{s['learning_curve']}`; report: `{s['report']}`\n"
    )
