"""``voke dataset info | split | merge``: look at, split and combine datasets (format v1)."""

from __future__ import annotations

import csv
import io
import os
import shutil
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

import numpy as np
import yaml

from voke.config import config_to_dict
from voke.data.dataset import (
    SPLITS,
    Dataset,
    DatasetError,
    expected_columns,
    pcc_columns,
    read_dataset,
)
from voke.io import atomic_write_text

# --------------------------------------------------------------------------------------------
# info
# --------------------------------------------------------------------------------------------


def dataset_info(root: str | os.PathLike) -> dict:
    """A summary of a dataset, for :func:`format_info` to print in mm.

    Frames, duration and rate, missing ground truth, key point and PCC ranges, splits (lengths in
    metres).
    """
    ds = read_dataset(root)
    n = len(ds)
    info: dict = {
        "dataset": str(ds.root),
        "name": ds.meta.name,
        "robot": ds.meta.robot.name,
        "cameras": list(ds.meta.cameras),
        "image_size": list(ds.meta.image_size),
        "frames": n,
        "rate_hz_declared": ds.meta.rate_hz,
        "source": ds.meta.source,
    }
    if n > 1:
        dt = np.diff(ds.time_s)
        info["duration_s"] = float(ds.time_s[-1] - ds.time_s[0])
        info["rate_hz_measured"] = float(1.0 / np.median(dt))
        info["largest_gap_s"] = float(dt.max())
    missing = ~np.isfinite(ds.keypoints).all(axis=2)  # (N, K)
    info["frames_missing_ground_truth"] = int(missing.any(axis=1).sum())
    info["missing_per_keypoint"] = {
        name: int(missing[:, k].sum()) for k, name in enumerate(ds.meta.keypoints)
    }
    ranges = {}
    for k, name in enumerate(ds.meta.keypoints):
        kp = ds.keypoints[:, k]
        seen = np.isfinite(kp).all(axis=1)
        if seen.any():
            ranges[name] = {"min_m": kp[seen].min(0).tolist(), "max_m": kp[seen].max(0).tolist()}
    info["keypoint_ranges"] = ranges
    if ds.pcc is not None:
        pcc = {}
        for i in range(ds.pcc.shape[1]):
            kappa = ds.pcc[:, i, 0]
            sec = {"kappa_max_per_m": float(np.nanmax(kappa)) if np.isfinite(kappa).any() else None}
            if ds.pcc.shape[2] == 3 and np.isfinite(ds.pcc[:, i, 2]).any():
                sec["length_range_m"] = [
                    float(np.nanmin(ds.pcc[:, i, 2])),
                    float(np.nanmax(ds.pcc[:, i, 2])),
                ]
            pcc[f"s{i + 1}"] = sec
        info["pcc"] = pcc
    if ds.split is not None:
        info["splits"] = {s: int((ds.split == s).sum()) for s in (*SPLITS, "")}
    return info


def format_info(info: dict) -> str:
    """Human-readable text of :func:`dataset_info` (millimetres)."""
    lines = [
        f"dataset     {info['dataset']} ({info['name']}), robot {info['robot']}",
        f"cameras     {', '.join(info['cameras'])} at {info['image_size'][0]}x"
        f"{info['image_size'][1]}",
        f"frames      {info['frames']}",
    ]
    if "duration_s" in info:
        lines.append(
            f"time        {info['duration_s']:.2f} s, {info['rate_hz_measured']:.2f} Hz measured "
            f"({info['rate_hz_declared']:g} Hz declared), largest gap "
            f"{info['largest_gap_s'] * 1e3:.1f} ms"
        )
    per_kp = ", ".join(f"{k} {v}" for k, v in info["missing_per_keypoint"].items())
    lines.append(
        f"missing     {info['frames_missing_ground_truth']} frame(s) lack some ground truth "
        f"({per_kp})"
    )
    lines.append("key points  range in mm (x, y, z)")
    for name, r in info["keypoint_ranges"].items():
        lo = ", ".join(f"{1e3 * v:8.1f}" for v in r["min_m"])
        hi = ", ".join(f"{1e3 * v:8.1f}" for v in r["max_m"])
        lines.append(f"  {name:10s} min ({lo})  max ({hi})")
    for sec, v in info.get("pcc", {}).items():
        kappa = v["kappa_max_per_m"]
        text = f"pcc         {sec}: kappa max " + ("-" if kappa is None else f"{kappa:.2f} 1/m")
        if "length_range_m" in v:
            lo, hi = v["length_range_m"]
            text += f", length {1e3 * lo:.1f}..{1e3 * hi:.1f} mm"
        lines.append(text)
    if "splits" in info:
        lines.append(
            "splits      " + ", ".join(f"{k or 'none'} {v}" for k, v in info["splits"].items())
        )
    lines.append(f"source      {info['source']}")
    return "\n".join(lines)


# --------------------------------------------------------------------------------------------
# frames.csv rewriting
# --------------------------------------------------------------------------------------------


def _read_rows(root: Path) -> tuple[list[str], list[list[str]]]:
    with (root / "frames.csv").open(newline="") as fh:
        rows = list(csv.reader(fh))
    return rows[0], rows[1:]


def _csv_text(header: Sequence[str], rows: Sequence[Sequence[object]]) -> str:
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(header)
    writer.writerows(rows)
    return buf.getvalue()


# --------------------------------------------------------------------------------------------
# split
# --------------------------------------------------------------------------------------------


def split_labels(
    time_s: np.ndarray, fractions: Sequence[float], block_s: float, seed: int = 0
) -> np.ndarray:
    """Assign frames to train/val/test in contiguous time blocks.

    Consecutive frames are nearly identical, so a random split per frame would leak the test
    set into training; instead the recording is cut into blocks of ``block_s`` seconds and whole
    blocks are assigned, in random order, until each split holds its fraction of the frames.

    Args:
        time_s: (N,) frame times, seconds.
        fractions: (train, val, test), summing to 1.
        block_s: block length, seconds (0: one block per frame).
        seed: seed of the block order.

    Returns:
        (N,) labels ``train``, ``val`` or ``test``.
    """
    fractions = np.asarray(fractions, dtype=float)
    if fractions.shape != (3,) or not (np.all(fractions >= 0) and abs(fractions.sum() - 1) <= 1e-6):
        raise ValueError(f"fractions must be 3 values >= 0 summing to 1, got {list(fractions)}")
    t = np.asarray(time_s, dtype=float)
    block = np.arange(len(t)) if block_s <= 0 else np.floor((t - t[0]) / block_s).astype(int)
    ids, counts = np.unique(block, return_counts=True)
    order = np.random.default_rng(seed).permutation(len(ids))
    targets = np.cumsum(fractions) * len(t)
    labels_of_block = {}
    filled = 0
    split = 0
    for j in order:
        while split < 2 and filled >= targets[split] - 1e-9:
            split += 1
        labels_of_block[ids[j]] = SPLITS[split]
        filled += counts[j]
    return np.array([labels_of_block[b] for b in block])


def split_dataset(
    root: str | os.PathLike,
    fractions: Sequence[float] = (0.8, 0.1, 0.1),
    block_s: float = 2.0,
    seed: int = 0,
    force: bool = False,
) -> dict[str, int]:
    """Write a ``split`` column into a dataset's frames.csv (atomically).

    Raises:
        DatasetError: the dataset already has a non-empty split column and ``force`` is False.
    """
    root = Path(root)
    ds = read_dataset(root)
    if ds.split is not None and np.any(ds.split != "") and not force:
        raise DatasetError(
            f"{root / 'frames.csv'}: already has a split column; pass --force to replace it"
        )
    labels = split_labels(ds.time_s, fractions, block_s, seed)
    header, rows = _read_rows(root)
    if "split" in header:
        col = header.index("split")
        for row, label in zip(rows, labels):
            row[col] = label
    else:
        # The split column goes after the key point and PCC columns, before extra columns.
        col = len(expected_columns(ds.meta))
        if ds.pcc is not None:
            col += len(pcc_columns(ds.pcc.shape[1], ds.pcc.shape[2] == 3))
        header = header[:col] + ["split"] + header[col:]
        rows = [row[:col] + [label] + row[col:] for row, label in zip(rows, labels)]
    atomic_write_text(root / "frames.csv", _csv_text(header, rows))
    return {s: int((labels == s).sum()) for s in SPLITS}


# --------------------------------------------------------------------------------------------
# merge
# --------------------------------------------------------------------------------------------


def _check_compatible(datasets: Sequence[Dataset]) -> None:
    first = datasets[0]
    for ds in datasets[1:]:
        for what, a, b in (
            ("robot", first.meta.robot, ds.meta.robot),
            ("cameras", first.meta.cameras, ds.meta.cameras),
            ("image_size", first.meta.image_size, ds.meta.image_size),
            ("keypoints", first.meta.keypoints, ds.meta.keypoints),
        ):
            if a != b:
                raise DatasetError(
                    f"cannot merge {ds.root} into {first.root}: {what} differs ({b} vs {a})"
                )
        shape_a = None if first.pcc is None else first.pcc.shape[1:]
        shape_b = None if ds.pcc is None else ds.pcc.shape[1:]
        if shape_a != shape_b:
            raise DatasetError(
                f"cannot merge {ds.root} into {first.root}: PCC columns differ "
                f"({shape_b} vs {shape_a})"
            )


def _link_or_copy(src: Path, dst: Path) -> None:
    try:
        os.link(src, dst)
    except OSError:
        shutil.copy2(src, dst)


def merge_datasets(
    inputs: Sequence[str | os.PathLike], out: str | os.PathLike, progress: bool = True
) -> int:
    """Merge datasets of the same robot, cameras, image size and key points into a new one.

    Frames are renumbered; each dataset's times are shifted to start one frame period after the
    previous dataset's last frame (so time never goes back), and every row keeps where it came
    from in the extra columns ``source_dataset``, ``source_frame`` and ``source_time_s``. Images
    are hard-linked when possible, else copied. Extra columns are kept (empty where a dataset
    lacks one); a split column is kept when any input has one.

    Returns:
        The number of frames written.
    """
    from voke.progress import progress_bar

    if len(inputs) < 2:
        raise ValueError(f"merge needs at least 2 datasets, got {len(inputs)}")
    datasets = [read_dataset(p) for p in inputs]
    _check_compatible(datasets)
    out = Path(out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise DatasetError(f"{out}: already exists and is not empty; choose a new folder")
    first = datasets[0]
    cams = first.meta.cameras
    extra_names: list[str] = []
    for ds in datasets:
        extra_names += [c for c in ds.extra if c not in extra_names and not c.startswith("source_")]
    with_split = any(ds.split is not None for ds in datasets)
    header = expected_columns(first.meta)
    if first.pcc is not None:
        header += pcc_columns(first.pcc.shape[1], first.pcc.shape[2] == 3)
    value_columns = header[2 + len(cams) :]  # key points, then PCC
    header += (["split"] if with_split else []) + extra_names
    header += ["source_dataset", "source_frame", "source_time_s"]
    for cam in cams:
        (out / "images" / cam).mkdir(parents=True, exist_ok=True)
    rows = []
    t_next = 0.0
    for ds in datasets:
        period = 1.0 / ds.meta.rate_hz if ds.meta.rate_hz > 0 else 0.0
        shift = t_next - float(ds.time_s[0])
        src_header, src_rows = _read_rows(ds.root)
        col = {c: i for i, c in enumerate(src_header)}
        for i in progress_bar(range(len(ds)), desc=f"merge {ds.root.name}", disable=not progress):
            frame = len(rows)
            row = [frame, repr(float(ds.time_s[i] + shift))]
            for cam in cams:
                src = ds.image_path(cam, i)
                rel = f"images/{cam}/{frame:06d}{src.suffix}"
                _link_or_copy(src, out / rel)
                row.append(rel)
            row += [src_rows[i][col[c]] for c in value_columns]
            if with_split:
                row.append(src_rows[i][col["split"]] if "split" in col else "")
            row += [src_rows[i][col[c]] if c in col else "" for c in extra_names]
            row += [str(ds.root), int(ds.frame[i]), repr(float(ds.time_s[i]))]
            rows.append(row)
        t_next = float(ds.time_s[-1] + shift + period)
    rates = {ds.meta.rate_hz for ds in datasets}
    meta = replace(
        first.meta,
        name=out.name,
        rate_hz=first.meta.rate_hz if len(rates) == 1 else 0.0,
        source="voke dataset merge: " + ", ".join(str(ds.root) for ds in datasets),
    )
    atomic_write_text(out / "dataset.yaml", yaml.safe_dump(config_to_dict(meta), sort_keys=False))
    atomic_write_text(out / "frames.csv", _csv_text(header, rows))
    return len(rows)
