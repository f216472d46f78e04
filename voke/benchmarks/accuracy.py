"""The accuracy benchmark (``voke bench-accuracy``, ``make bench-accuracy``).

Simulated WaxCast-with-stripes, ``frames`` frame pairs (default 6000), VGG-s-bn trained on this
machine for the recipe's fixed number of epochs (chosen to fit 60 minutes on the quiet
reference machine; the wall time is reported beside the result, so the figure does not depend
on what else the machine runs), scored on the test split. Everything lives under one work
folder (default ``.cache/bench-accuracy``):

- ``waxcast-stripes-<frames>/``: the dataset, rendered when missing (about 8 minutes);
- ``rig-autocrop.yaml``: the simulated rig with crop boxes from ``voke preprocess auto-crop``;
- ``run/``: the training run, its ``eval-test/`` report and ``learning_curve.png``;
  ``run-shuffled/`` the same with the paper's shuffled frame split. A complete run is not
  trained again (delete it to retrain);
- unfinished work in ``NAME.partial/`` (:mod:`voke.prepare`): an interrupted benchmark continues
  its rendering and resumes its training there;
- ``summary.md``, ``summary.json`` (``summary-shuffled.*``): the figures and whether the goals
  were met (mean tip error at most 0.5 % of the robot length, maximum below 3 %);
- ``search-<file>-<N>ep/``: a recipe search (:mod:`voke.benchmarks.search`) on this dataset,
  when asked for;
- with ``scene="cluttered"``: ``waxcast-stripes-<frames>-cluttered/``, ``run-cluttered/`` and
  ``summary-cluttered.*``, the same motion in front of a textured, cluttered background with an
  orange robot, masked by its colour (:data:`SCENES`); the summary gives the ratio to the plain
  scene's mean tip error when the plain benchmark ran with the same recipe.
"""

from __future__ import annotations

import dataclasses
import json
import os
import platform
import time
from dataclasses import dataclass
from pathlib import Path

import torch

from voke.config import TrainConfig, load_board, load_config, load_rig, load_robot
from voke.io import atomic_write_text
from voke.training.run import read_run_meta

GOAL_MEAN_PCT = 0.5
GOAL_MAX_PCT = 3.0
#: the cluttered scene's mean tip error may be at most this many times the plain scene's
GOAL_CLUTTER_RATIO = 1.5
#: issue 16's goals for the refined estimates (percent of the robot length)
REFINED_GOAL_MEAN_PCT = 0.3
REFINED_GOAL_MAX_PCT = 1.5


@dataclass(frozen=True)
class BenchScene:
    """A scene the benchmark renders, and the masks it trains on.

    Attributes:
        sim_options: :class:`voke.sim.rig.SimOptions` fields of the rendering.
        masks: :class:`voke.config.PreprocessConfig` fields replacing the recipe's.
    """

    sim_options: dict
    masks: dict


_ORANGE_RGB = (0.95, 0.45, 0.1)

#: ``plain``: the default simulated scene, the paper's masks. ``cluttered``: a textured floor and
#: walls, 12 objects behind the robot, an orange robot keyed on its colour (README, "Harder
#: scenes").
SCENES = {
    "plain": BenchScene({}, {}),
    "cluttered": BenchScene(
        {"background": "textured", "clutter_objects": 12, "robot_color_rgb": _ORANGE_RGB},
        {"threshold_method": "color_key", "key_color_rgb": _ORANGE_RGB, "largest_component": True},
    ),
}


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


def prepare_benchmark_data(
    workdir: Path,
    frames: int,
    robot: str,
    rig: str,
    board: str,
    margin_frac: float,
    progress: bool = True,
    scene: str = "plain",
) -> tuple[Path, Path]:
    """(dataset, rig with crop boxes) of the benchmark in ``workdir``, made when missing.

    Made by :mod:`voke.prepare`: an interrupted rendering continues from its first missing
    frame.
    """
    from voke.prepare import ensure_crop_rig, ensure_sim_dataset
    from voke.sim.rig import SimOptions

    workdir.mkdir(parents=True, exist_ok=True)
    robot_cfg = load_robot(robot)
    suffix = "" if scene == "plain" else f"-{scene}"
    dataset_path = ensure_sim_dataset(
        workdir / f"{robot_cfg.name}-{frames}{suffix}",
        robot_cfg,
        load_rig(rig),
        load_board(board),
        frames,
        options=SimOptions(**SCENES[scene].sim_options),
        progress=progress,
    )
    rig_path = ensure_crop_rig(dataset_path, workdir / f"rig-autocrop{suffix}.yaml", margin_frac)
    return dataset_path, rig_path


def run_suffix(split: str, scene: str) -> str:
    """The suffix of a benchmark's run folder and summary.

    ``""``, ``-shuffled``, ``-cluttered`` or ``-cluttered-shuffled``.
    """
    return "".join(f"-{part}" for part in (scene, split) if part not in ("plain", "blocks"))


def scene_recipe(cfg: TrainConfig, scene: str) -> TrainConfig:
    """The recipe with the scene's mask settings (:data:`SCENES`)."""
    masks = SCENES[scene].masks
    if not masks:
        return cfg
    return dataclasses.replace(cfg, preprocess=dataclasses.replace(cfg.preprocess, **masks))


def clutter_ratio(workdir: Path, summary: dict, cfg: TrainConfig) -> dict:
    """Figures that compare a cluttered run with the plain scene's run of the same split.

    Returns ``{}`` when the plain benchmark has no summary, or trained another recipe (its
    ``train.yaml`` differs in more than the masks) on another number of frames, since only the
    same recipe compares.
    """
    suffix = run_suffix(summary["split"], "plain")
    plain_path, plain_run = workdir / f"summary{suffix}.json", workdir / f"run{suffix}"
    if not (plain_path.is_file() and (plain_run / "train.yaml").is_file()):
        return {}
    plain = json.loads(plain_path.read_text())
    plain_cfg = load_config(plain_run / "train.yaml", TrainConfig)
    if plain["frames"] != summary["frames"] or recipe_fingerprint(plain_cfg) != recipe_fingerprint(
        cfg
    ):
        return {}
    ratio = summary["test_tip_mean_mm"] / plain["test_tip_mean_mm"]
    return {
        "plain_tip_mean_mm": plain["test_tip_mean_mm"],
        "clutter_ratio": ratio,
        "goal_clutter_ratio": GOAL_CLUTTER_RATIO,
        "clutter_passed": ratio <= GOAL_CLUTTER_RATIO,
    }


def bench_accuracy(
    workdir: str | os.PathLike = ".cache/bench-accuracy",
    frames: int = 6000,
    budget_min: float | None = None,
    config: str | os.PathLike = "vgg-s-bn-cpu",
    robot: str = "waxcast-stripes",
    rig: str = "sim",
    board: str = "base",
    margin_frac: float = 0.1,
    progress: bool = True,
    epochs: int | None = None,
    split: str = "blocks",
    scene: str = "plain",
) -> BenchResult:
    """Build (if needed), train, evaluate and summarise.

    Args:
        workdir: the work folder.
        frames: frame pairs of the simulated dataset.
        budget_min: an optional time limit of the training, minutes (None: the recipe's
            fixed number of epochs decides, which makes the result independent of the load).
        config: the training recipe.
        robot: the robot the simulated rig renders (a config file or built-in name).
        rig: the simulated rig's cameras (a config file or built-in name).
        board: the tag board the simulated rig renders (a config file or built-in name).
        margin_frac: the crop boxes' margin around the robot's silhouettes.
        progress: progress bars.
        epochs: train this many epochs instead of the recipe's ``max_epochs``.
        split: ``blocks`` (the honest split, run ``run/``) or ``shuffled`` (the paper's,
            run ``run-shuffled/``).
        scene: ``plain`` or ``cluttered`` (:data:`SCENES`; runs ``run-cluttered*/``).
    """
    from voke.evaluate import evaluate_run, plot_learning_curve
    from voke.prepare import ensure_run

    workdir = Path(workdir)
    if scene not in SCENES:
        raise ValueError(f"unknown scene {scene!r}; expected one of {sorted(SCENES)}")
    dataset_path, rig_path = prepare_benchmark_data(
        workdir, frames, robot, rig, board, margin_frac, progress, scene
    )
    changes = {"time_budget_min": budget_min, "split": split}
    if epochs is not None:
        changes["max_epochs"] = epochs
    cfg = scene_recipe(dataclasses.replace(load_config(config, TrainConfig), **changes), scene)
    suffix = run_suffix(split, scene)
    run_dir = workdir / f"run{suffix}"
    start, cpu_start, load_start = time.perf_counter(), time.process_time(), os.getloadavg()[0]
    result = ensure_run(dataset_path, cfg, run_dir, rig=load_rig(rig_path), progress=progress)
    session_s = time.perf_counter() - start
    session_cpu_s = time.process_time() - cpu_start
    load_end = os.getloadavg()[0]
    plot_learning_curve(run_dir / "metrics.csv", run_dir / "learning_curve.png")
    report = evaluate_run(run_dir, split="test", progress=progress, refine="silhouette")
    tip = report.tip_stats()
    passed = tip.mean_pct <= GOAL_MEAN_PCT and tip.max_pct < GOAL_MAX_PCT
    refined_tip = report.tip_stats(refined=True)
    summary = {
        "dataset": str(dataset_path),
        "frames": frames,
        "config": str(config),
        "net": cfg.net,
        "split": split,
        "scene": scene,
        "precision": read_run_meta(run_dir).get("precision", "fp32"),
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
        # the same estimates refined on the masks (voke.refine), and issue 16's goals for them
        "refined_tip_mean_mm": refined_tip.mean_mm,
        "refined_tip_mean_pct": refined_tip.mean_pct,
        "refined_tip_max_mm": refined_tip.max_mm,
        "refined_tip_max_pct": refined_tip.max_pct,
        "refined_goal_mean_pct": REFINED_GOAL_MEAN_PCT,
        "refined_goal_max_pct": REFINED_GOAL_MAX_PCT,
        "refined_passed": refined_tip.mean_pct <= REFINED_GOAL_MEAN_PCT
        and refined_tip.max_pct < REFINED_GOAL_MAX_PCT,
        "machine": f"{platform.machine()}, {os.cpu_count()} CPUs, torch {torch.__version__} "
        f"({torch.get_num_threads()} threads)",
        "learning_curve": str(run_dir / "learning_curve.png"),
        "report": str(report.out_dir / "report.md"),
    }
    if scene != "plain":
        summary.update(clutter_ratio(workdir, summary, cfg))
    atomic_write_text(workdir / f"summary{suffix}.json", json.dumps(summary, indent=2) + "\n")
    atomic_write_text(workdir / f"summary{suffix}.md", summary_markdown(summary))
    return BenchResult(summary, passed, workdir)


def recipe_fingerprint(cfg: TrainConfig) -> dict:
    """The recipe's fields that decide the training.

    Without the scene's masks, the split and the time budget: what may differ between two
    benchmark runs that compare.
    """
    fields = dataclasses.asdict(cfg)
    for name in ("preprocess", "split", "time_budget_min"):
        fields.pop(name)
    return fields


def summary_markdown(s: dict) -> str:
    """summary.md's text from summary.json's dict."""
    verdict = "met" if s["passed"] else "NOT met"
    budget = f"budget {s['budget_min']:g} min, " if s.get("budget_min") else ""
    split = {
        "blocks": "blocks of time (the test split is the last 10 % of the recording)",
        "shuffled": "shuffled frames (the paper's protocol: test frames have near-duplicate "
        "neighbours in the training split, so this scores lower than the honest block split)",
    }[s.get("split", "blocks")]
    scene = ""
    if s.get("scene", "plain") != "plain":
        bench_scene = SCENES[s["scene"]]
        scene = f"- scene: {s['scene']} ({bench_scene.sim_options}), masks {bench_scene.masks}\n"
        if "clutter_ratio" in s:
            scene += (
                f"- against the plain scene (same recipe and split): {s['clutter_ratio']:.2f} "
                f"times its {s['plain_tip_mean_mm']:.2f} mm; goal at most "
                f"{s['goal_clutter_ratio']} times: {'met' if s['clutter_passed'] else 'NOT met'}\n"
            )
        else:
            scene += "- against the plain scene: no plain run with the same recipe to compare\n"
    return (
        "# Accuracy benchmark\n\n"
        f"- dataset: `{s['dataset']}` ({s['frames']} simulated frame pairs)\n"
        f"{scene}"
        f"- training: {s['net']} with `{s['config']}` ({s['precision']}), {s['epochs']} epochs "
        f"in {s['training_min']:.1f} min ({budget}stopped by {s['stop_reason']}; best epoch "
        f"{s['best_epoch']}) on {s['machine']}\n"
        f"- split: {split}\n"
        f"- this session: {s['this_session_min']:.1f} min wall, {s['this_session_cpu_min']:.1f} "
        f"min of CPU time; 1-minute load average {s['load_average_start_end'][0]:.1f} at the "
        f"start and {s['load_average_start_end'][1]:.1f} at the end (other work on the machine "
        f"slows training)\n"
        f"- test split ({s['test_frames']} frames): mean tip error {s['test_tip_mean_mm']:.2f} mm "
        f"= {s['test_tip_mean_pct']:.3f} % of the robot length, max {s['test_tip_max_mm']:.2f} mm "
        f"= {s['test_tip_max_pct']:.3f} %; overfit ratio {s['overfit_ratio']:.2f}\n"
        f"- goals (mean <= {s['goal_mean_pct']} %, max < {s['goal_max_pct']} %): {verdict}\n"
        f"- refined on the masks (`voke evaluate --refine silhouette`): mean tip error "
        f"{s['refined_tip_mean_mm']:.2f} mm = {s['refined_tip_mean_pct']:.3f} %, max "
        f"{s['refined_tip_max_mm']:.2f} mm = {s['refined_tip_max_pct']:.3f} %; goals (mean <= "
        f"{s['refined_goal_mean_pct']} %, max < {s['refined_goal_max_pct']} %): "
        f"{'met' if s['refined_passed'] else 'NOT met'}\n"
        f"- learning curve: `{s['learning_curve']}`; report: `{s['report']}`\n"
    )


def bench_search(
    variants_path: str | os.PathLike,
    epochs: int,
    workdir: str | os.PathLike = ".cache/bench-accuracy",
    frames: int = 6000,
    config: str | os.PathLike = "vgg-s-bn-cpu",
    robot: str = "waxcast-stripes",
    rig: str = "sim",
    board: str = "base",
    margin_frac: float = 0.1,
    progress: bool = True,
) -> Path:
    """A recipe search (:mod:`voke.benchmarks.search`) on the benchmark's dataset.

    The variants file's ``base`` wins over ``config``. Writes ``WORKDIR/search-<name>/``
    (``results.md``, ``results.csv``, ``curves.png``, ``runs/``) and returns that folder.
    """
    from voke.benchmarks.search import read_variants, recipe_search

    workdir = Path(workdir)
    base_path, variants = read_variants(variants_path)
    base = load_config(base_path or config, TrainConfig)
    dataset_path, rig_path = prepare_benchmark_data(
        workdir, frames, robot, rig, board, margin_frac, progress
    )
    out = workdir / f"search-{Path(variants_path).stem}-{epochs}ep"
    recipe_search(dataset_path, rig_path, base, variants, epochs, out, progress=progress)
    return out
