"""Camera-offset sensitivity (``voke robustness --camera-offset``).

The network learns the camera placement implicitly, so a camera that moved after training
costs accuracy. This sweep measures how much: it re-renders test frames of a simulated dataset
with one camera moved by a small offset, along or about each of the camera's own axes (x right,
y down, z forward), and scores the run's tip error at each offset. The offset at which the mean
tip error has grown by :data:`GROWTH` (10 %) over the unmoved camera is the run's alignment
tolerance: ``voke-align check`` and ``serve`` with ``--run`` use it as their default.

Frames are re-rendered from the dataset's PCC ground truth, which is exact for the simulator's
default (PCC) robot; the unmoved baseline is re-rendered the same way.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from voke.config import BoardConfig
from voke.data.dataset import read_dataset
from voke.io import atomic_write_text
from voke.progress import progress_bar
from voke.shapes.pcc import pcc_to_kxy
from voke.shapes.points import keypoint_errors_m
from voke.training.targets import tip_index

#: Offsets of the sweep: millimetres along, and degrees about, each camera axis.
DEFAULT_TRANSLATIONS_MM = (0.25, 0.5, 1.0, 2.0, 5.0)
DEFAULT_ROTATIONS_DEG = (0.025, 0.05, 0.1, 0.2, 0.5)
#: The tolerance is the offset at which the mean tip error has grown by this fraction.
GROWTH = 0.10
AXES = ("x", "y", "z")
RESULT_NAME = "camera-offset.json"


@dataclass(frozen=True)
class OffsetRow:
    """The tip error with the camera moved by one offset.

    Attributes:
        kind: ``translation`` (mm) or ``rotation`` (degrees); ``none`` for the baseline.
        axis: the camera axis (``x`` right, ``y`` down, ``z`` forward), ``-`` for the baseline.
        magnitude: the offset, mm or degrees.
        tip_mean_mm: mean tip error over the frames, mm.
        tip_max_mm: maximum tip error, mm.
        growth_pct: the mean's growth over the baseline, percent.
    """

    kind: str
    axis: str
    magnitude: float
    tip_mean_mm: float
    tip_max_mm: float
    growth_pct: float


def camera_motion(kind: str, axis: str, magnitude: float) -> tuple[np.ndarray, np.ndarray]:
    """(translation (3,) m, rotation vector (3,) rad) in the camera's frame for one offset."""
    vec = np.zeros(3)
    vec[AXES.index(axis)] = 1.0
    if kind == "translation":
        return vec * magnitude / 1000.0, np.zeros(3)
    return np.zeros(3), vec * math.radians(magnitude)


def tolerance_from_curve(
    magnitudes: Sequence[float], growth: Sequence[float], limit: float = GROWTH
) -> float:
    """The smallest offset at which the growth reaches ``limit`` (linear between offsets).

    Args:
        magnitudes: (M,) increasing offsets (the baseline, 0, is implied with growth 0).
        growth: (M,) the mean tip error's relative growth at each offset (0.1 = 10 %).
        limit: the growth that ends the tolerance.

    Returns:
        The offset, in the magnitudes' unit; ``inf`` when the growth never reaches the limit.
    """
    prev_m, prev_g = 0.0, 0.0
    for m, g in zip(magnitudes, growth):
        if g >= limit:
            return prev_m + (limit - prev_g) / (g - prev_g) * (m - prev_m)
        prev_m, prev_g = m, g
    return math.inf


def tolerances(rows: Sequence[OffsetRow]) -> dict:
    """Per kind, the worst axis's tolerance: ``{"translation_mm", "rotation_deg", "axes"}``."""
    out: dict = {"axes": {}}
    for kind, key in (("translation", "translation_mm"), ("rotation", "rotation_deg")):
        per_axis = {}
        for axis in AXES:
            mine = sorted(
                (r for r in rows if r.kind == kind and r.axis == axis), key=lambda r: r.magnitude
            )
            if mine:
                per_axis[axis] = tolerance_from_curve(
                    [r.magnitude for r in mine], [r.growth_pct / 100 for r in mine]
                )
        out["axes"][kind] = per_axis
        out[key] = min(per_axis.values(), default=math.inf)
    return out


def camera_offset_sweep(
    run_dir: str | os.PathLike,
    board: BoardConfig,
    camera: str = "cam0",
    dataset_root: str | os.PathLike | None = None,
    frames: int = 50,
    translations_mm: Sequence[float] = DEFAULT_TRANSLATIONS_MM,
    rotations_deg: Sequence[float] = DEFAULT_ROTATIONS_DEG,
    out_dir: str | os.PathLike | None = None,
    progress: bool = True,
) -> tuple[list[OffsetRow], dict, Path]:
    """Score ``run_dir`` with ``camera`` moved by every offset; write the table and the plot.

    Args:
        run_dir: a trained run on a simulated dataset.
        board: the tag board the simulated rig renders.
        camera: the camera to move.
        dataset_root: the simulated dataset (default: the run's).
        frames: evenly spaced test frames to re-render.
        translations_mm: the translations along each camera axis, millimetres.
        rotations_deg: the rotations about each camera axis, degrees.
        out_dir: where to write (default ``RUN/robustness``).
        progress: a progress bar.

    Returns:
        (rows, tolerances as :func:`tolerances` gives them, the output folder). The folder
        holds ``camera-offset.json`` (rows, tolerances, camera), ``.md``, ``.csv`` and ``.png``.
    """
    from voke.evaluate import split_of
    from voke.robustness import evenly_spaced
    from voke.sim.rig import SimRig
    from voke.training.run import load_run

    run = load_run(run_dir)
    dataset = read_dataset(dataset_root or run.meta["dataset"])
    run.check_dataset(dataset)
    rig = dataset.meta.rig
    if rig is None or any(c.sim_pose is None for c in rig.cameras):
        raise ValueError(
            f"{dataset.root}: the camera-offset sweep re-renders frames, so it needs a "
            f"simulated dataset (a rig with sim_pose for every camera)"
        )
    if camera not in run.cameras:
        raise ValueError(f"unknown camera {camera!r}; the run has {list(run.cameras)}")
    if dataset.pcc is None:
        raise ValueError(f"{dataset.root}: no PCC ground truth to re-render the frames from")
    indices = evenly_spaced(split_of(run, dataset, "test"), frames)
    kxy = pcc_to_kxy(dataset.pcc[indices, :, 0], dataset.pcc[indices, :, 1])
    truth = dataset.keypoints[indices]
    tip = tip_index(run.robot)
    offsets = [("none", "-", 0.0)]
    offsets += [("translation", a, m) for a in AXES for m in translations_mm]
    offsets += [("rotation", a, m) for a in AXES for m in rotations_deg]
    results = []
    with SimRig(dataset.meta.robot, rig, board) as sim:
        bar = progress_bar(offsets, desc="camera offsets", unit="offset", disable=not progress)
        for kind, axis, magnitude in bar:
            sim.reset_cameras()
            if kind != "none":
                sim.nudge_camera(camera, *camera_motion(kind, axis, magnitude))
            masks = np.stack(
                [run.masks([sim.render(0.0, kxy=k).images[c] for c in run.cameras]) for k in kxy]
            )
            predicted = np.concatenate(
                [run.predict_keypoints(masks[s : s + 64]) for s in range(0, len(masks), 64)]
            )
            tip_mm = keypoint_errors_m(predicted[:, tip], truth[:, tip]) * 1000
            results.append((kind, axis, magnitude, float(tip_mm.mean()), float(tip_mm.max())))
    baseline = results[0][3]
    rows = [
        OffsetRow(kind, axis, m, mean, mx, 100 * (mean / baseline - 1))
        for kind, axis, m, mean, mx in results
    ]
    limits = tolerances(rows)
    out = Path(out_dir) if out_dir else run.path / "robustness"
    out.mkdir(parents=True, exist_ok=True)
    summary = {
        "run": str(run.path),
        "dataset": str(dataset.root),
        "camera": camera,
        "n_frames": int(len(indices)),
        "growth_limit_pct": 100 * GROWTH,
        "tolerance_mm": limits["translation_mm"],
        "tolerance_deg": limits["rotation_deg"],
        "tolerance_per_axis": limits["axes"],
        "rows": [asdict(r) for r in rows],
    }
    atomic_write_text(out / RESULT_NAME, json.dumps(summary, indent=2) + "\n")
    atomic_write_text(out / "camera-offset.csv", rows_csv(rows))
    atomic_write_text(out / "camera-offset.md", rows_markdown(rows, summary))
    plot_offsets(rows, limits, out / "camera-offset.png", camera)
    return rows, limits, out


def read_offset_tolerance(run_dir: str | os.PathLike) -> tuple[float, float, Path] | None:
    """(tolerance mm, tolerance degrees, the file) a run's camera-offset sweep found, or None.

    None when the sweep has not been run (or found no finite tolerance of either kind).
    """
    path = Path(run_dir) / "robustness" / RESULT_NAME
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text())
        mm, deg = float(data["tolerance_mm"]), float(data["tolerance_deg"])
    except (ValueError, KeyError, TypeError) as exc:
        raise ValueError(f"{path}: not a camera-offset result ({exc})") from None
    if not (math.isfinite(mm) and math.isfinite(deg)):
        return None
    return mm, deg, path


def rows_csv(rows: Sequence[OffsetRow]) -> str:
    """One CSV row per offset."""
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(OffsetRow.__dataclass_fields__))
    writer.writeheader()
    writer.writerows(asdict(r) for r in rows)
    return buf.getvalue()


def rows_markdown(rows: Sequence[OffsetRow], summary: dict) -> str:
    """The sweep as a Markdown table with the tolerances."""
    lines = [
        f"# Camera-offset sensitivity: {summary['camera']} moved, {summary['n_frames']} test "
        f"frames re-rendered",
        "",
        f"Tolerance (mean tip error +{summary['growth_limit_pct']:.0f} %, worst axis): "
        f"{summary['tolerance_mm']:.3g} mm, {summary['tolerance_deg']:.3g} degrees.",
        "",
        "| offset | axis | size | tip mean mm | tip max mm | growth % |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        unit = {"translation": "mm", "rotation": "deg", "none": ""}[r.kind]
        lines.append(
            f"| {r.kind} | {r.axis} | {r.magnitude:g} {unit} | {r.tip_mean_mm:.2f} | "
            f"{r.tip_max_mm:.2f} | {r.growth_pct:+.1f} |"
        )
    return "\n".join(lines) + "\n"


def plot_offsets(rows: Sequence[OffsetRow], limits: dict, path: Path, camera: str) -> None:
    """Mean tip error against the offset, per axis, translations and rotations side by side."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from voke.io import save_figure

    baseline = next(r for r in rows if r.kind == "none")
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    for ax, kind, unit, key in (
        (axes[0], "translation", "mm", "translation_mm"),
        (axes[1], "rotation", "degrees", "rotation_deg"),
    ):
        for axis in AXES:
            mine = sorted(
                (r for r in rows if r.kind == kind and r.axis == axis), key=lambda r: r.magnitude
            )
            ax.plot(
                [0.0] + [r.magnitude for r in mine],
                [baseline.tip_mean_mm] + [r.tip_mean_mm for r in mine],
                marker="o",
                label=f"along {axis}" if kind == "translation" else f"about {axis}",
            )
        ax.axhline(baseline.tip_mean_mm * (1 + GROWTH), color="grey", ls="--", lw=1, label="+10 %")
        if math.isfinite(limits[key]):
            ax.axvline(limits[key], color="grey", ls=":", lw=1)
        ax.set_xscale("symlog", linthresh=min(r.magnitude for r in rows if r.kind == kind))
        ax.set_xlabel(f"{camera} {kind}, {unit}")
        ax.set_ylabel("mean tip error (mm)")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=8)
    fig.suptitle(
        f"tolerance (+10 % tip error): {limits['translation_mm']:.3g} mm, "
        f"{limits['rotation_deg']:.3g} degrees"
    )
    fig.tight_layout()
    save_figure(fig, path)
