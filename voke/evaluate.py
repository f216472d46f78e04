"""Scoring a trained run: key point errors per split, reports and plots.

The paper's Table 2 and Figure 4.

For every key point: the mean, standard deviation and maximum of the Euclidean error, in mm and
in percent of the robot's length, on the evaluated split and on the run's training split, and
the overfit ratio (evaluated split's mean tip error over the training split's). PCC runs are
scored on the key points their forward kinematics give.

With ``refine="silhouette"`` every estimate of the evaluated split is also refined
(:mod:`voke.refine`: the PCC fit to the predicted key points, moved until the robot's outline
lies on both masks' edges) and the refined key points are scored beside the raw ones. The
cameras' poses come from a reference file (``voke-align save``) or, for a simulated dataset,
from its rig; the crop boxes from the run.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import os
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from voke.coverage import lookup_predictions, nearest_poses
from voke.data.dataset import Dataset, read_dataset
from voke.io import atomic_write_text, save_figure
from voke.refine import (
    CameraGeometry,
    RefineConfig,
    reference_poses,
    refine_silhouette,
    rig_cameras,
    simulated_poses,
    start_from_keypoints,
)
from voke.shapes.points import keypoint_errors_m
from voke.training.masks import load_or_compute_masks, unpack_masks
from voke.training.novelty import load_novelty
from voke.training.run import LoadedRun, load_run
from voke.training.splits import recipe_split, split_indices
from voke.training.targets import tip_index

EVAL_SPLITS = ("test", "val", "train", "all")
REFINE_METHODS = ("none", "silhouette")


@dataclass(frozen=True)
class KeypointStats:
    """Error statistics of one key point over the frames where its ground truth exists.

    Attributes:
        name: key point name.
        n: number of frames scored.
        mean_mm, std_mm, max_mm: Euclidean error, millimetres (population std).
        mean_pct, std_pct, max_pct: the same in percent of the robot's length.
    """

    name: str
    n: int
    mean_mm: float
    std_mm: float
    max_mm: float
    mean_pct: float
    std_pct: float
    max_pct: float


def keypoint_stats(
    predicted: np.ndarray, truth: np.ndarray, names: Sequence[str], length_m: float
) -> list[KeypointStats]:
    """Per key point error statistics.

    Args:
        predicted: (N, K, 3) metres.
        truth: (N, K, 3) metres; NaN where the ground truth is missing (those frames are left
            out of that key point's statistics).
        names: the K key point names.
        length_m: the robot length for percentages, metres.
    """
    errors_mm = keypoint_errors_m(predicted, truth) * 1000.0
    stats = []
    for k, name in enumerate(names):
        e = errors_mm[:, k][np.isfinite(errors_mm[:, k])]
        if len(e) == 0:
            mean = std = top = float("nan")
        else:
            mean, std, top = float(e.mean()), float(e.std()), float(e.max())
        pct = 100.0 / (length_m * 1000.0)
        stats.append(KeypointStats(name, len(e), mean, std, top, mean * pct, std * pct, top * pct))
    return stats


@dataclass(frozen=True)
class EvalReport:
    """The outcome of :func:`evaluate_run`.

    Attributes:
        run: the run folder.
        dataset: the evaluated dataset folder.
        split: the evaluated split.
        frames: (M,) frame numbers evaluated.
        predicted, truth: (M, K, 3) metres.
        stats: per key point statistics on ``split``.
        train_stats: per key point statistics on the run's training split.
        tip: name of the tip key point.
        overfit_ratio: mean tip error on ``split`` over that on the training split.
        out_dir: where the report files were written (None when not written).
        refine: the refinement method (``none`` or ``silhouette``).
        refined: (M, K, 3) refined key points, metres, or None without refinement.
        refined_stats: per key point statistics of the refined key points on ``split``.
        refine_residual_px: (M, C) per frame and camera the refinement's residual, image
            pixels (:class:`voke.refine.Refinement`).
        split_mode: how the run cut its splits: ``blocks`` of time or ``shuffled`` frames
            (the paper's protocol).
        coverage_tip_mm, coverage_mean_mm: (M,) per frame the distance from the true pose to
            the nearest training pose (:mod:`voke.coverage`), at the tip and averaged over the
            key points, mm.
        lookup_stats: per key point statistics of the nearest-training-pose lookup (each
            frame answered by the training pose nearest its true pose), the baseline a
            network that only memorised its training frames could reach at best.
        novelty_mm: (M,) distance of each estimate from the nearest training pose, mean over
            the key points, mm (what the live engine reports).
        novel: (M,) the run's novelty flag of each estimate (:mod:`voke.training.novelty`:
            a refined one by its bend ratio, the network's by its masks), or None for a run
            without one.
        refine_bend_ratio: (M,) each refined fit's bend ratio
            (:attr:`voke.refine.Refinement.bend_ratio`), or None without refinement.
    """

    run: Path
    dataset: Path
    split: str
    frames: np.ndarray
    predicted: np.ndarray
    truth: np.ndarray
    stats: list[KeypointStats]
    train_stats: list[KeypointStats]
    tip: str
    overfit_ratio: float
    out_dir: Path | None = None
    refine: str = "none"
    refined: np.ndarray | None = None
    refined_stats: list[KeypointStats] | None = None
    refine_residual_px: np.ndarray | None = None
    split_mode: str = "blocks"
    coverage_tip_mm: np.ndarray | None = None
    coverage_mean_mm: np.ndarray | None = None
    lookup_stats: list[KeypointStats] | None = None
    novelty_mm: np.ndarray | None = None
    novel: np.ndarray | None = None
    refine_bend_ratio: np.ndarray | None = None

    def tip_stats(
        self, train: bool = False, refined: bool = False, lookup: bool = False
    ) -> KeypointStats:
        rows = self.train_stats if train else self.refined_stats if refined else self.stats
        rows = self.lookup_stats if lookup else rows
        return next(s for s in rows if s.name == self.tip)

    def to_dict(self) -> dict:
        return {
            "run": str(self.run),
            "dataset": str(self.dataset),
            "split": self.split,
            "split_mode": self.split_mode,
            "n_frames": int(len(self.frames)),
            "tip": self.tip,
            "keypoints": [asdict(s) for s in self.stats],
            "train_keypoints": [asdict(s) for s in self.train_stats],
            "overfit_ratio": self.overfit_ratio,
            "refine": self.refine,
            **(
                {
                    "refined_keypoints": [asdict(s) for s in self.refined_stats],
                    "refine_residual_px": {
                        "median": float(np.median(self.refine_residual_px)),
                        "p90": float(np.percentile(self.refine_residual_px, 90)),
                    },
                }
                if self.refined_stats is not None
                else {}
            ),
            **_coverage_dict(self),
        }


def _coverage_dict(report: EvalReport) -> dict:
    """report.json's coverage entries (none where the report has no coverage)."""
    if report.coverage_tip_mm is None:
        return {}
    return {
        "lookup_keypoints": [asdict(s) for s in report.lookup_stats],
        "coverage": {
            "tip_mean_mm": float(np.nanmean(report.coverage_tip_mm)),
            "tip_max_mm": float(np.nanmax(report.coverage_tip_mm)),
            "mean_mm": float(np.nanmean(report.coverage_mean_mm)),
        },
        "novelty": {
            "mean_mm": float(np.nanmean(report.novelty_mm)),
            "flagged": None if report.novel is None else int(report.novel.sum()),
        },
    }


def predict_frames(
    run: LoadedRun, packed: np.ndarray, indices: np.ndarray, batch_size: int = 128
) -> np.ndarray:
    """Key points (M, K, 3) predicted from the packed masks of the frames ``indices``."""
    size = run.preprocess.output_size
    out = [
        run.predict_keypoints(unpack_masks(packed[indices[i : i + batch_size]], size))
        for i in range(0, len(indices), batch_size)
    ]
    return np.concatenate(out) if out else np.zeros((0, len(run.robot.keypoints), 3))


def _frames_to_indices(dataset: Dataset, frames: Sequence[int]) -> np.ndarray:
    position = {int(f): i for i, f in enumerate(dataset.frame)}
    missing = [f for f in frames if int(f) not in position]
    if missing:
        raise ValueError(
            f"{dataset.root}: frames {missing[:5]} of the run's splits are not in the dataset"
        )
    return np.array([position[int(f)] for f in frames], dtype=int)


def split_of(run: LoadedRun, dataset: Dataset, split: str) -> np.ndarray:
    """Indices of ``split`` in ``dataset``.

    The run's own splits.json when ``dataset`` is the run's training dataset, else the dataset's
    split column or the run's block split.
    """
    if split not in EVAL_SPLITS:
        raise ValueError(f"split must be one of {EVAL_SPLITS}, got {split!r}")
    if split == "all":
        return np.arange(len(dataset))
    if Path(run.meta["dataset"]).resolve() == dataset.root.resolve():
        saved = json.loads((run.path / "splits.json").read_text())
        return _frames_to_indices(dataset, saved[split])
    cfg = run.train_cfg
    names = recipe_split(dataset.time_s, dataset.split, cfg)
    return split_indices(names)[split]


def refine_cameras(
    run: LoadedRun, dataset: Dataset, reference: str | os.PathLike | None = None
) -> list[CameraGeometry]:
    """The run's cameras for refinement.

    Intrinsics and crop boxes from the run's rig, poses from ``reference`` (a file saved by
    ``voke-align save``) or else from the dataset's simulated rig (where the cameras were when it
    was recorded), else the run's.

    Raises:
        ValueError: the run has no rig, or a camera has no pose.
    """
    if run.rig is None:
        raise ValueError(f"{run.path}: the run has no rig.yaml, so no camera to refine with")
    poses = reference_poses(reference) if reference else simulated_poses(dataset.meta.rig)
    return rig_cameras(run.rig, run.cameras, poses)


def refine_predictions(
    run: LoadedRun,
    packed: np.ndarray,
    indices: np.ndarray,
    predicted: np.ndarray,
    cameras: Sequence[CameraGeometry],
    cfg: RefineConfig | None = None,
    progress: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """Refine the predicted key points of the frames ``indices`` on their masks.

    Args:
        run: the run (robot, mask size).
        packed: the dataset's packed masks.
        indices: (M,) frames to refine.
        predicted: (M, K, 3) the network's key points, metres (the starts, through
            :func:`voke.refine.start_from_keypoints`).
        cameras: the run's cameras (:func:`refine_cameras`).
        cfg: the refinement's settings.
        progress: a progress bar.

    Returns:
        refined key points (M, K, 3), metres; residuals (M, C), image pixels; bend ratios (M,)
        (:attr:`voke.refine.Refinement.bend_ratio`).
    """
    from voke.progress import progress_bar

    size = run.preprocess.output_size
    refined = np.empty_like(predicted)
    residual = np.empty((len(indices), len(cameras)))
    bend = np.empty(len(indices))
    for i in progress_bar(range(len(indices)), desc="refine", unit="frame", disable=not progress):
        masks = unpack_masks(packed[indices[i] : indices[i] + 1], size)[0]
        start = start_from_keypoints(predicted[i], run.robot)
        result = refine_silhouette(masks, cameras, run.robot, start, cfg)
        refined[i], residual[i], bend[i] = result.keypoints, result.residual_px, result.bend_ratio
    return refined, residual, bend


def evaluate_run(
    run_dir: str | os.PathLike,
    dataset_root: str | os.PathLike | None = None,
    split: str = "test",
    out_dir: str | os.PathLike | None = None,
    cache_dir: str | os.PathLike | None = None,
    write: bool = True,
    progress: bool = True,
    refine: str = "none",
    reference: str | os.PathLike | None = None,
    refine_cfg: RefineConfig | None = None,
) -> EvalReport:
    """Score a run on a dataset split (and on its training split) and write the report.

    Args:
        run_dir: the run folder.
        dataset_root: the dataset (default: the run's training dataset).
        split: ``test``, ``val``, ``train`` or ``all``.
        out_dir: where to write (default ``RUN/eval-<split>`` for the run's dataset,
            ``RUN/eval-<dataset name>-<split>`` for another).
        cache_dir: mask cache folder (default: next to each dataset).
        write: write report.md, report.csv, report.json, predictions.csv and the plots.
        progress: progress bars.
        refine: ``silhouette`` also scores the refined estimates of ``split``
            (:mod:`voke.refine`); ``none`` does not.
        reference: camera poses for the refinement, a file saved by ``voke-align save``
            (default: the dataset's simulated rig).
        refine_cfg: the refinement's settings.
    """
    if refine not in REFINE_METHODS:
        raise ValueError(f"refine must be one of {REFINE_METHODS}, got {refine!r}")
    run = load_run(run_dir)
    dataset = read_dataset(dataset_root or run.meta["dataset"])
    run.check_dataset(dataset)
    packed = load_or_compute_masks(
        dataset, run.preprocess, run.crops, cache_dir, progress, backgrounds=run.backgrounds
    )
    indices = split_of(run, dataset, split)
    if len(indices) == 0:
        raise ValueError(f"{dataset.root}: the {split!r} split holds no frame")
    predicted = predict_frames(run, packed, indices)
    truth = dataset.keypoints[indices]
    names, length = run.robot.keypoint_names, run.robot.length_m
    stats = keypoint_stats(predicted, truth, names, length)

    own_root = Path(run.meta["dataset"])
    if own_root.resolve() == dataset.root.resolve():
        own, own_packed = dataset, packed
    else:
        own = read_dataset(own_root)
        own_packed = load_or_compute_masks(
            own, run.preprocess, run.crops, cache_dir, progress, backgrounds=run.backgrounds
        )
    train_idx = split_of(run, own, "train")
    train_stats = keypoint_stats(
        predict_frames(run, own_packed, train_idx), own.keypoints[train_idx], names, length
    )
    tip_k = tip_index(run.robot)
    train_poses = own.keypoints[train_idx]
    nearest = nearest_poses(train_poses, truth, tip_k)
    lookup_stats = keypoint_stats(
        lookup_predictions(train_poses, truth, tip_k), truth, names, length
    )
    novelty_model = load_novelty(run.path, tip_k)
    refined = refined_stats = residual = bend = None
    if refine == "silhouette":
        cameras = refine_cameras(run, dataset, reference)
        refined, residual, bend = refine_predictions(
            run, packed, indices, predicted, cameras, refine_cfg, progress
        )
        refined_stats = keypoint_stats(refined, truth, names, length)
    estimates = predicted if refined is None else refined  # what the live engine reports
    tip = names[tip_index(run.robot)]
    test_tip = next(s for s in stats if s.name == tip).mean_mm
    train_tip = next(s for s in train_stats if s.name == tip).mean_mm
    report = EvalReport(
        run=run.path,
        dataset=dataset.root,
        split=split,
        frames=dataset.frame[indices],
        predicted=predicted,
        truth=truth,
        stats=stats,
        train_stats=train_stats,
        tip=tip,
        overfit_ratio=test_tip / train_tip if train_tip > 0 else float("nan"),
        refine=refine,
        refined=refined,
        refined_stats=refined_stats,
        refine_residual_px=residual,
        split_mode=run.train_cfg.split,
        coverage_tip_mm=nearest.tip_mm,
        coverage_mean_mm=nearest.mean_mm,
        lookup_stats=lookup_stats,
        novelty_mm=nearest_poses(train_poses, estimates, tip_k).mean_mm,
        novel=None if novelty_model is None else _novel(novelty_model, run, packed, indices, bend),
        refine_bend_ratio=bend,
    )
    if not write:
        return report
    if out_dir is None:
        name = f"eval-{split}" if own is dataset else f"eval-{dataset.meta.name}-{split}"
        out_dir = run.path / name
    out_dir = Path(out_dir)
    write_report(report, out_dir)
    return dataclasses.replace(report, out_dir=out_dir)


def _novel(model, run: LoadedRun, packed: np.ndarray, indices: np.ndarray, bend) -> np.ndarray:
    """The run's novelty flags (M,) of the estimates: refined ones by their bend ratios (M,)."""
    if bend is not None:
        return model.flags(bend_ratio=bend)
    size = run.preprocess.output_size
    chunks = [indices[i : i + 256] for i in range(0, len(indices), 256)]
    return np.concatenate([model.flags(masks=unpack_masks(packed[c], size)) for c in chunks])


# --------------------------------------------------------------------------------------------
# Report files
# --------------------------------------------------------------------------------------------

STAT_COLUMNS = ("n", "mean_mm", "std_mm", "max_mm", "mean_pct", "std_pct", "max_pct")


def report_csv(report: EvalReport) -> str:
    """One row per split and key point (refined estimates as split ``<split>-refined``)."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(["split", "keypoint", *STAT_COLUMNS])
    tables = [(report.split, report.stats), ("train", report.train_stats)]
    if report.refined_stats is not None:
        tables.insert(1, (f"{report.split}-refined", report.refined_stats))
    if report.lookup_stats is not None:
        tables.insert(1, (f"{report.split}-lookup", report.lookup_stats))
    for split, rows in tables:
        for s in rows:
            writer.writerow([split, s.name, *(getattr(s, c) for c in STAT_COLUMNS)])
    return buf.getvalue()


def _md_table(rows: list[KeypointStats]) -> list[str]:
    lines = [
        "| key point | frames | mean mm | std mm | max mm | mean % | std % | max % |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for s in rows:
        lines.append(
            f"| {s.name} | {s.n} | {s.mean_mm:.2f} | {s.std_mm:.2f} | {s.max_mm:.2f} | "
            f"{s.mean_pct:.3f} | {s.std_pct:.3f} | {s.max_pct:.3f} |"
        )
    return lines


def _refined_summary(report: EvalReport) -> list[str]:
    """The report's summary line of the refined estimates (none without refinement)."""
    if report.refined_stats is None:
        return []
    tip = report.tip_stats(refined=True)
    residual = report.refine_residual_px
    return [
        f"- refined ({report.refine}): tip mean {tip.mean_mm:.2f} mm ({tip.mean_pct:.3f} %), "
        f"max {tip.max_mm:.2f} mm ({tip.max_pct:.3f} %); fit residual median "
        f"{np.median(residual):.2f} px, p90 {np.percentile(residual, 90):.2f} px"
    ]


def _refined_section(report: EvalReport) -> list[str]:
    """The refined estimates' table (none without refinement)."""
    if report.refined_stats is None:
        return []
    return [
        f"## Split `{report.split}`, refined ({report.refine})",
        "",
        *_md_table(report.refined_stats),
        "",
    ]


SPLIT_MODE_NOTES = {
    "blocks": "splits: contiguous blocks of time (test frames are unlike any training frame's "
    "time)",
    "shuffled": "splits: shuffled frames, the paper's protocol (every test frame has "
    "near-duplicate neighbours in the training split, so the error is lower than on a block "
    "split)",
}


def report_markdown(report: EvalReport) -> str:
    """The human-readable report."""
    tip, tip_train = report.tip_stats(), report.tip_stats(train=True)
    lines = [
        f"# Evaluation of {report.run}",
        "",
        f"- dataset: `{report.dataset}`, split `{report.split}` ({len(report.frames)} frames)",
        f"- {SPLIT_MODE_NOTES[report.split_mode]}",
        f"- tip ({report.tip}): mean {tip.mean_mm:.2f} mm ({tip.mean_pct:.3f} % of the robot "
        f"length), max {tip.max_mm:.2f} mm ({tip.max_pct:.3f} %)",
        f"- training split: mean tip error {tip_train.mean_mm:.2f} mm; overfit ratio "
        f"(split / train) {report.overfit_ratio:.2f}",
        *_refined_summary(report),
        *_coverage_summary(report),
        "",
        f"## Split `{report.split}`",
        "",
        *_md_table(report.stats),
        "",
        *_refined_section(report),
        *_lookup_section(report),
        "## Training split",
        "",
        *_md_table(report.train_stats),
        "",
        "![predicted and true key points](keypoints_3d.png)",
        "",
        "![error distribution](errors.png)",
        "",
        *(
            ["![error against the distance to the training poses](error_vs_coverage.png)", ""]
            if report.coverage_tip_mm is not None
            else []
        ),
    ]
    return "\n".join(lines)


def _coverage_summary(report: EvalReport) -> list[str]:
    """The report's summary lines on coverage and the lookup baseline (none without them)."""
    if report.coverage_tip_mm is None:
        return []
    lookup = report.tip_stats(lookup=True)
    net = report.tip_stats()
    flagged = ""
    if report.novel is not None:
        flagged = f"; {int(report.novel.sum())} of {len(report.novel)} estimates flagged novel"
    return [
        f"- coverage: the true tip lies {np.nanmean(report.coverage_tip_mm):.2f} mm from the "
        f"nearest training pose's on average (max {np.nanmax(report.coverage_tip_mm):.2f} mm), "
        f"{np.nanmean(report.coverage_mean_mm):.2f} mm averaged over the key points",
        f"- nearest-training-pose lookup (baseline): tip mean {lookup.mean_mm:.2f} mm "
        f"({lookup.mean_pct:.3f} %); the network {net.mean_mm:.2f} mm is "
        f"{net.mean_mm / lookup.mean_mm if lookup.mean_mm else float('nan'):.2f} times it",
        f"- novelty of the estimates: mean {np.nanmean(report.novelty_mm):.2f} mm{flagged}",
    ]


def _lookup_section(report: EvalReport) -> list[str]:
    """The lookup baseline's table (none without it)."""
    if report.lookup_stats is None:
        return []
    return [
        f"## Split `{report.split}`, nearest-training-pose lookup (baseline)",
        "",
        *_md_table(report.lookup_stats),
        "",
    ]


def predictions_csv(report: EvalReport, names: Sequence[str]) -> str:
    """The predictions as CSV.

    Columns: frame, then predicted and true coordinates of every key point (metres), and the refined
    ones (``_refined``) and each camera's fit residual in pixels when refined.
    """
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    header = ["frame"]
    for n in names:
        header += [f"{n}_{a}_pred" for a in "xyz"] + [f"{n}_{a}_true" for a in "xyz"]
    refined = report.refined is not None
    if refined:
        header += [f"{n}_{a}_refined" for n in names for a in "xyz"]
        header += [f"residual_px_{c}" for c in range(report.refine_residual_px.shape[1])]
    coverage = report.coverage_tip_mm is not None
    if coverage:
        header += ["coverage_tip_mm", "coverage_mean_mm", "novelty_mm"]
    writer.writerow(header)
    for i, (f, p, t) in enumerate(zip(report.frames, report.predicted, report.truth)):
        row: list = [int(f)]
        for k in range(len(names)):
            row += [repr(float(v)) for v in p[k]] + [repr(float(v)) for v in t[k]]
        if refined:
            row += [repr(float(v)) for v in report.refined[i].ravel()]
            row += [repr(float(v)) for v in report.refine_residual_px[i]]
        if coverage:
            row += [
                repr(float(report.coverage_tip_mm[i])),
                repr(float(report.coverage_mean_mm[i])),
                repr(float(report.novelty_mm[i])),
            ]
        writer.writerow(row)
    return buf.getvalue()


def write_report(report: EvalReport, out_dir: Path) -> None:
    """report.md, report.csv, report.json, predictions.csv, keypoints_3d.png, errors.png."""
    out_dir.mkdir(parents=True, exist_ok=True)
    names = [s.name for s in report.stats]
    atomic_write_text(out_dir / "report.md", report_markdown(report))
    atomic_write_text(out_dir / "report.csv", report_csv(report))
    atomic_write_text(out_dir / "report.json", json.dumps(report.to_dict(), indent=2) + "\n")
    atomic_write_text(out_dir / "predictions.csv", predictions_csv(report, names))
    plot_keypoints_3d(report, names, out_dir / "keypoints_3d.png")
    plot_errors(report, names, out_dir / "errors.png")
    if report.coverage_tip_mm is not None:
        plot_error_vs_coverage(report, out_dir / "error_vs_coverage.png")


def plot_keypoints_3d(report: EvalReport, names: Sequence[str], path: Path) -> None:
    """Predicted against true key points in 3D, one colour per key point (paper Figure 4)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d")
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for k, name in enumerate(names):
        c = colors[k % len(colors)]
        t, p = report.truth[:, k] * 1000, report.predicted[:, k] * 1000
        ax.scatter(*t.T, s=6, color=c, alpha=0.35, marker="o", label=f"{name} true")
        ax.scatter(*p.T, s=6, color=c, alpha=0.9, marker="x", label=f"{name} predicted")
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_zlabel("z (mm)")
    ax.set_title(f"key points, split {report.split} ({len(report.frames)} frames)")
    ax.legend(fontsize=7, loc="upper left", ncol=2)
    save_figure(fig, path)


def plot_errors(report: EvalReport, names: Sequence[str], path: Path) -> None:
    """Error distribution per key point (histograms, mm)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    errors = keypoint_errors_m(report.predicted, report.truth) * 1000
    fig, axes = plt.subplots(1, len(names), figsize=(4 * len(names), 3.2), squeeze=False)
    for k, (ax, name) in enumerate(zip(axes[0], names)):
        e = errors[:, k][np.isfinite(errors[:, k])]
        ax.hist(e, bins=40, color="tab:blue")
        ax.axvline(e.mean() if len(e) else 0, color="tab:red", label="mean")
        ax.set_title(name)
        ax.set_xlabel("error (mm)")
        ax.legend(fontsize=7)
    axes[0][0].set_ylabel("frames")
    fig.suptitle(f"key point error, split {report.split}")
    save_figure(fig, path)


def plot_error_vs_coverage(report: EvalReport, path: Path) -> None:
    """Tip error per frame against its true pose's distance to the nearest training pose."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tip = report.stats.index(report.tip_stats())
    distance = report.coverage_tip_mm
    fig, ax = plt.subplots(figsize=(6, 4.2))
    error = keypoint_errors_m(report.predicted, report.truth)[:, tip] * 1000
    ax.scatter(distance, error, s=6, label="network", color="tab:blue")
    if report.refined is not None:
        refined = keypoint_errors_m(report.refined, report.truth)[:, tip] * 1000
        ax.scatter(distance, refined, s=6, label="refined", color="tab:green")
    top = float(np.nanmax(distance)) if len(distance) else 1.0
    ax.plot([0, top], [0, top], color="tab:red", lw=1, label="the lookup (error = distance)")
    ax.set_xlabel("true tip's distance to the nearest training pose (mm)")
    ax.set_ylabel("tip error (mm)")
    ax.set_title(f"split {report.split}: error against coverage")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    save_figure(fig, path)


def read_metrics(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """A run's metrics.csv as ``{column: (E,) float}``."""
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    if not rows:
        raise ValueError(f"{path}: no epoch recorded")
    return {k: np.array([float(r[k]) for r in rows]) for k in rows[0]}


def plot_learning_curve(metrics_csv: str | os.PathLike, path: Path) -> None:
    """Training and validation loss, and validation tip error, against the epoch."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    m = read_metrics(metrics_csv)
    fig, (ax_loss, ax_tip) = plt.subplots(1, 2, figsize=(10, 3.6))
    ax_loss.semilogy(m["epoch"], m["train_loss"], label="train loss")
    ax_loss.semilogy(m["epoch"], m["val_loss"], label="validation loss")
    ax_loss.set_xlabel("epoch")
    ax_loss.set_ylabel("loss (the recipe's: standardised units, or mm)")
    ax_loss.legend()
    ax_loss.grid(alpha=0.3, which="both")
    ax_tip.semilogy(m["epoch"], m["val_tip_error_mm"], label="mean")
    ax_tip.semilogy(m["epoch"], m["val_tip_error_max_mm"], label="max", alpha=0.6)
    ax_tip.set_xlabel("epoch")
    ax_tip.set_ylabel("validation tip error (mm)")
    ax_tip.legend()
    ax_tip.grid(alpha=0.3, which="both")
    minutes = m["elapsed_s"][-1] / 60
    fig.suptitle(f"learning curve: {len(m['epoch'])} epochs, {minutes:.1f} min of training")
    fig.tight_layout()
    save_figure(fig, path)
