"""Robustness sweeps (the paper's Figure 5): tip error under image perturbations.

Each perturbation changes the raw camera images before the mask pipeline:

- ``brightness``: add a constant to every pixel (-100..+100 grey levels), clipped to 0..255;
- ``noise``: add Gaussian noise of standard deviation sigma (0..50 grey levels);
- ``occlusion``: paint a black horizontal strip of growing height (0..40 px) across the whole
  image, centred on a chosen key point's projection in each camera (the robot stands upright in
  the images, so the strip cuts it at that key point).

The occlusion needs each camera's pose in the base frame: the rig's ``sim_pose`` (simulated
rigs) gives it.
"""

from __future__ import annotations

import csv
import io
import json
import os
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from voke.config import RigConfig
from voke.data.dataset import Dataset, read_dataset
from voke.evaluate import split_of
from voke.geometry import Intrinsics, look_at, project_world_points
from voke.io import atomic_write_text, save_figure
from voke.progress import progress_bar
from voke.shapes.points import keypoint_errors_m
from voke.training.run import LoadedRun, load_run
from voke.training.targets import tip_index

DEFAULT_LEVELS = {
    "brightness": tuple(range(-100, 101, 25)),
    "noise": tuple(range(0, 51, 10)),
    "occlusion": tuple(range(0, 41, 5)),
}
UNITS = {"brightness": "grey levels", "noise": "sigma, grey levels", "occlusion": "strip px"}


def shift_brightness(image: np.ndarray, shift: float) -> np.ndarray:
    """(H, W, 3) uint8 plus ``shift`` grey levels, clipped."""
    return np.clip(image.astype(np.int16) + int(round(shift)), 0, 255).astype(np.uint8)


def add_noise(image: np.ndarray, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """(H, W, 3) uint8 plus Gaussian noise of ``sigma`` grey levels, rounded and clipped."""
    if sigma <= 0:
        return image.copy()
    noisy = image + rng.normal(0.0, sigma, image.shape)
    return np.clip(np.round(noisy), 0, 255).astype(np.uint8)


def occlude_rows(image: np.ndarray, center_v: float, height: int) -> np.ndarray:
    """Black out ``height`` rows centred on row ``center_v`` (a strip across the image)."""
    out = image.copy()
    if height <= 0 or not np.isfinite(center_v):
        return out
    top = int(round(center_v - height / 2))
    out[max(top, 0) : max(top + height, 0)] = 0
    return out


def keypoint_rows(rig: RigConfig, cameras: Sequence[str], keypoints: np.ndarray) -> np.ndarray:
    """Image row (v, pixels) of key points in every camera: (N, 3) base frame -> (C, N).

    Raises:
        ValueError: a camera has no ``sim_pose`` (its pose in the base frame is unknown).
    """
    rows = []
    for name in cameras:
        cam = rig.camera(name)
        if cam.sim_pose is None:
            raise ValueError(
                f"occlusion needs the pose of camera {name!r} in the base frame; rig "
                f"{rig.name!r} gives none (sim_pose)"
            )
        p = cam.sim_pose
        T_base_cam = look_at(p.position_m, p.look_at_m, p.up)
        uv = project_world_points(keypoints, T_base_cam, Intrinsics.from_config(cam))
        rows.append(uv[:, 1])
    return np.stack(rows)


@dataclass(frozen=True)
class SweepRow:
    """Errors at one level of one perturbation.

    Attributes:
        perturbation: ``brightness``, ``noise`` or ``occlusion``.
        level: the perturbation's size (grey levels, sigma, or strip height in px).
        n: frames.
        tip_mean_mm, tip_max_mm: tip error, millimetres.
        tip_mean_pct: mean tip error in percent of the robot length.
        all_mean_mm: mean error over all key points, millimetres.
    """

    perturbation: str
    level: float
    n: int
    tip_mean_mm: float
    tip_max_mm: float
    tip_mean_pct: float
    all_mean_mm: float


def _perturb(
    images: list[np.ndarray],
    perturbation: str,
    level: float,
    rows_v: np.ndarray | None,
    rng: np.random.Generator,
) -> list[np.ndarray]:
    if perturbation == "brightness":
        return [shift_brightness(img, level) for img in images]
    if perturbation == "noise":
        return [add_noise(img, level, rng) for img in images]
    if perturbation == "occlusion":
        return [occlude_rows(img, v, int(level)) for img, v in zip(images, rows_v)]
    raise ValueError(f"unknown perturbation {perturbation!r}; known: {list(DEFAULT_LEVELS)}")


def sweep(
    run: LoadedRun,
    dataset: Dataset,
    indices: np.ndarray,
    perturbation: str,
    levels: Sequence[float],
    keypoint: str | None = None,
    seed: int = 0,
    progress: bool = True,
) -> list[SweepRow]:
    """Tip error of ``run`` on frames ``indices`` of ``dataset`` at each perturbation level.

    Args:
        run: the trained run.
        dataset: a dataset with the run's cameras and key points.
        indices: frames to use.
        perturbation: ``brightness``, ``noise`` or ``occlusion``.
        levels: the sizes to try.
        keypoint: the key point the occlusion strip covers (default: the middle one).
        seed: noise seed.
        progress: progress bar.
    """
    robot = run.robot
    names = robot.keypoint_names
    k_occ = names.index(keypoint) if keypoint else len(names) // 2
    tip = tip_index(robot)
    rig = run.rig or dataset.meta.rig
    rows_v = None
    if perturbation == "occlusion":
        if rig is None:
            raise ValueError(
                "occlusion needs a rig with camera poses; the run and dataset have none"
            )
        rows_v = keypoint_rows(rig, run.cameras, dataset.keypoints[indices, k_occ])
    truth = dataset.keypoints[indices]
    out = []
    bar = progress_bar(levels, desc=perturbation, unit="level", disable=not progress)
    for step, level in enumerate(bar):
        rng = np.random.default_rng([seed, step])
        masks = []
        for j, i in enumerate(indices):
            images = [dataset.load_image(c, i) for c in run.cameras]
            v = None if rows_v is None else rows_v[:, j]
            masks.append(run.masks(_perturb(images, perturbation, level, v, rng)))
        pred = np.concatenate(
            [run.predict_keypoints(np.stack(masks[s : s + 64])) for s in range(0, len(masks), 64)]
        )
        err_mm = keypoint_errors_m(pred, truth) * 1000
        tip_err = err_mm[:, tip]
        out.append(
            SweepRow(
                perturbation,
                float(level),
                int(np.isfinite(tip_err).sum()),
                float(np.nanmean(tip_err)),
                float(np.nanmax(tip_err)),
                float(np.nanmean(tip_err) / (robot.length_m * 10)),
                float(np.nanmean(err_mm)),
            )
        )
        bar.set_postfix(tip_mm=f"{out[-1].tip_mean_mm:.2f}")
    return out


def evenly_spaced(indices: np.ndarray, count: int) -> np.ndarray:
    """At most ``count`` of ``indices``, evenly spread over them."""
    if count >= len(indices):
        return np.asarray(indices)
    return np.asarray(indices)[np.linspace(0, len(indices) - 1, count).round().astype(int)]


def run_robustness(
    run_dir: str | os.PathLike,
    dataset_root: str | os.PathLike | None = None,
    split: str = "test",
    frames: int = 100,
    keypoint: str | None = None,
    perturbations: Sequence[str] = tuple(DEFAULT_LEVELS),
    levels: dict[str, Sequence[float]] | None = None,
    out_dir: str | os.PathLike | None = None,
    progress: bool = True,
) -> tuple[list[SweepRow], Path]:
    """All sweeps on up to ``frames`` evenly spaced frames of ``split``.

    Writes robustness.csv, robustness.md, robustness.json and one plot per perturbation.

    Returns:
        The rows and the output folder (default ``RUN/robustness``).
    """
    run = load_run(run_dir)
    dataset = read_dataset(dataset_root or run.meta["dataset"])
    run.check_dataset(dataset)
    if keypoint is not None and keypoint not in run.robot.keypoint_names:
        raise ValueError(
            f"unknown key point {keypoint!r}; the robot has {list(run.robot.keypoint_names)}"
        )
    indices = evenly_spaced(split_of(run, dataset, split), frames)
    if len(indices) == 0:
        raise ValueError(f"{dataset.root}: the {split!r} split holds no frame")
    levels = {**DEFAULT_LEVELS, **(levels or {})}
    rows: list[SweepRow] = []
    for name in perturbations:
        rows += sweep(run, dataset, indices, name, levels[name], keypoint, progress=progress)
    out = Path(out_dir) if out_dir else run.path / "robustness"
    out.mkdir(parents=True, exist_ok=True)
    occluded = keypoint or run.robot.keypoint_names[len(run.robot.keypoint_names) // 2]
    atomic_write_text(out / "robustness.csv", rows_csv(rows))
    atomic_write_text(out / "robustness.md", rows_markdown(rows, len(indices), split, occluded))
    atomic_write_text(
        out / "robustness.json",
        json.dumps(
            {
                "run": str(run.path),
                "dataset": str(dataset.root),
                "split": split,
                "n_frames": int(len(indices)),
                "occluded_keypoint": occluded,
                "rows": [asdict(r) for r in rows],
            },
            indent=2,
        )
        + "\n",
    )
    for name in perturbations:
        plot_sweep([r for r in rows if r.perturbation == name], out / f"{name}.png")
    return rows, out


def rows_csv(rows: Sequence[SweepRow]) -> str:
    """The rows as CSV text: a header of :class:`SweepRow`'s fields, then one line per row."""
    buf = io.StringIO()
    fields = list(asdict(rows[0])) if rows else list(SweepRow.__dataclass_fields__)
    writer = csv.DictWriter(buf, fieldnames=fields, lineterminator="\n")
    writer.writeheader()
    for r in rows:
        writer.writerow(asdict(r))
    return buf.getvalue()


def rows_markdown(rows: Sequence[SweepRow], n_frames: int, split: str, occluded: str) -> str:
    """The rows as a Markdown report: a table per perturbation and a link to its plot.

    Args:
        rows: the sweep's rows, in the order the tables list them.
        n_frames: how many frames each level was scored on.
        split: the dataset split the frames come from.
        occluded: the key point the occlusion strips are centred on.
    """
    lines = [
        "# Robustness",
        "",
        f"{n_frames} frames of split `{split}`; occlusion strips centred on key point "
        f"`{occluded}`.",
    ]
    for name in dict.fromkeys(r.perturbation for r in rows):
        lines += [
            "",
            f"## {name} ({UNITS[name]})",
            "",
            "| level | tip mean mm | tip max mm | tip mean % | all key points mean mm |",
            "| ---: | ---: | ---: | ---: | ---: |",
        ]
        for r in rows:
            if r.perturbation == name:
                lines.append(
                    f"| {r.level:g} | {r.tip_mean_mm:.2f} | {r.tip_max_mm:.2f} | "
                    f"{r.tip_mean_pct:.3f} | {r.all_mean_mm:.2f} |"
                )
        lines += ["", f"![{name}]({name}.png)"]
    return "\n".join(lines) + "\n"


def plot_sweep(rows: Sequence[SweepRow], path: Path) -> None:
    """Tip error (mean and max) against the perturbation level."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    levels = [r.level for r in rows]
    fig, ax = plt.subplots(figsize=(5, 3.4))
    ax.plot(levels, [r.tip_mean_mm for r in rows], "o-", label="mean tip error")
    ax.plot(levels, [r.tip_max_mm for r in rows], "s--", label="max tip error", alpha=0.7)
    ax.set_xlabel(f"{rows[0].perturbation} ({UNITS[rows[0].perturbation]})")
    ax.set_ylabel("tip error (mm)")
    ax.grid(alpha=0.3)
    ax.legend()
    save_figure(fig, path)
