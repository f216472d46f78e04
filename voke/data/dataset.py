"""Dataset format v1 (ARCHITECTURE.md, section 5): reader, writer and validation.

::

    my-dataset/
      dataset.yaml     format: voke-dataset/1, name, robot, cameras, image_size, keypoints, units,
                       frame, rate_hz (+ optional rig, source)
      frames.csv       frame, time_s, cam0, cam1, <kp>_x, <kp>_y, <kp>_z ..., [s<i>_kappa, s<i>_phi
                       [, s<i>_length] ...], [split], [extra columns]
      images/cam0/000000.png ...

Missing ground truth is an empty cell (NaN in memory), never 0. The writer appends one flushed
row per frame after that frame's images were written (each through a temporary file and a
rename), so a killed writer leaves every finished frame readable.
"""

from __future__ import annotations

import csv
import math
import os
import re
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from typing import Literal

import cv2
import numpy as np
import yaml

from voke.config import (
    IMAGE_EDGE_PX,
    ConfigError,
    RigConfig,
    RobotConfig,
    config_from_dict,
    config_to_dict,
    read_text,
    within,
)
from voke.io import atomic_write_bytes, atomic_write_text
from voke.shapes.points import keypoint_columns

FORMAT = "voke-dataset/1"
#: The problem of a frames.csv whose last row has no line end.
CUT_ROW = (
    "the last row has no line end: the file was cut short (an interrupted write or copy), so "
    "its last value may be cut too; delete that row or restore the file"
)
SPLITS = ("train", "val", "test")
#: The largest magnitude a ground-truth value of frames.csv may have (metres, 1/m, radians):
#: larger is a unit mistake or garbage, and would overflow the training's statistics.
GROUND_TRUTH_LIMIT = 1e4
_PCC_RE = re.compile(r"^s(\d+)_(kappa|phi|length)$")


class DatasetError(ValueError):
    """A dataset is missing, malformed or does not match what was asked for."""


@dataclass(frozen=True)
class DatasetMeta:
    """The contents of ``dataset.yaml``."""

    name: str
    robot: RobotConfig
    cameras: tuple[str, ...]
    image_size: tuple[int, int] = field(metadata=IMAGE_EDGE_PX)
    keypoints: tuple[str, ...]
    rate_hz: float = field(metadata=within(0, 1e6, low_open=True))
    units: Literal["m"] = "m"
    frame: Literal["base"] = "base"
    format: Literal["voke-dataset/1"] = FORMAT
    source: str = ""
    rig: RigConfig | None = None

    def __post_init__(self) -> None:
        if self.name in ("", ".", "..") or any(c in self.name for c in "/\\\0"):
            raise ConfigError(
                f"name: expected a plain name (it names folders), not a path: {self.name!r}"
            )
        if not self.cameras or len(set(self.cameras)) != len(self.cameras):
            raise ConfigError(
                f"cameras: expected one or more distinct camera names, got {list(self.cameras)}"
            )
        if self.keypoints != self.robot.keypoint_names:
            raise ConfigError(
                f"keypoints: lists {len(self.keypoints)} key points {list(self.keypoints)}, but "
                f"robot {self.robot.name!r} has {len(self.robot.keypoint_names)}: "
                f"{list(self.robot.keypoint_names)}"
            )


def image_path_problem(rel: str) -> str | None:
    """Why an image path of frames.csv is not allowed, or None when it is.

    Image paths are relative to the dataset folder and stay inside it: not empty, not absolute
    and without ``..``, so that no reader (training, evaluation, merge's hard links) ever
    touches a file outside the dataset.
    """
    if not rel:
        return "empty image path"
    path = PurePosixPath(rel)
    if path.is_absolute():
        return f"image path {rel!r} is absolute; it must be relative to the dataset folder"
    if ".." in path.parts:
        return f"image path {rel!r} leaves the dataset folder ('..')"
    return None


def _cut_last_row(csv_path: Path) -> bool:
    """Whether ``csv_path`` ends without a line end: its last row was cut short.

    That is an interrupted write or copy; every writer ends each row with one.
    """
    with csv_path.open("rb") as fh:
        if fh.seek(0, os.SEEK_END) == 0:
            return False
        fh.seek(-1, os.SEEK_END)
        return fh.read(1) not in (b"\n", b"\r")


def read_meta(root: str | os.PathLike) -> DatasetMeta:
    """Read and check ``dataset.yaml``; raises DatasetError naming the file and key."""
    path = Path(root) / "dataset.yaml"
    if not path.is_file():
        raise DatasetError(f"{path}: not found (is {Path(root)} a VOKE dataset?)")
    try:
        data = yaml.safe_load(read_text(path, "dataset description"))
        return config_from_dict(data, DatasetMeta, str(path))
    except ConfigError as err:
        raise DatasetError(str(err)) from None
    except yaml.YAMLError as err:
        raise DatasetError(f"{path}: invalid YAML: {err}") from None


def pcc_columns(n_sections: int, with_length: bool = False) -> list[str]:
    """The PCC column names: ``s1_kappa, s1_phi[, s1_length], s2_kappa, ...``."""
    names = ("kappa", "phi", "length") if with_length else ("kappa", "phi")
    return [f"s{i}_{n}" for i in range(1, n_sections + 1) for n in names]


def expected_columns(meta: DatasetMeta) -> list[str]:
    """The required leading columns of frames.csv for ``meta``."""
    return ["frame", "time_s", *meta.cameras, *keypoint_columns(meta.keypoints)]


@dataclass
class Dataset:
    """A dataset loaded in memory (images stay on disk).

    Attributes:
        root: the dataset folder.
        meta: dataset.yaml.
        frame: (N,) frame numbers.
        time_s: (N,) time stamps, seconds.
        images: ``{camera: [relative path, ...]}`` (N each).
        keypoints: (N, K, 3) metres, base frame; NaN where missing.
        pcc: (N, n, 2) kappa, phi per section, or (N, n, 3) with lengths; None when absent.
        split: (N,) ``train``/``val``/``test``/``""``, or None when the column is absent.
        extra: other columns, ``{name: [str, ...]}``.
    """

    root: Path
    meta: DatasetMeta
    frame: np.ndarray
    time_s: np.ndarray
    images: dict[str, list[str]]
    keypoints: np.ndarray
    pcc: np.ndarray | None = None
    split: np.ndarray | None = None
    extra: dict[str, list[str]] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.frame)

    def image_path(self, camera: str, index: int) -> Path:
        return self.root / self.images[camera][index]

    def load_image(self, camera: str, index: int) -> np.ndarray:
        """Image ``index`` of ``camera`` as (H, W, 3) uint8 RGB."""
        path = self.image_path(camera, index)
        img = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if img is None:
            raise DatasetError(f"{path}: cannot read image (frame {self.frame[index]})")
        return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def _parse_float(cell: str) -> float:
    return math.nan if cell.strip() == "" else float(cell)


def _is_finite_number(cell: str) -> bool:
    try:
        return math.isfinite(float(cell))
    except ValueError:
        return False


def _beyond_limit(cell: str) -> bool:
    """Whether a ground-truth cell is a finite number beyond :data:`GROUND_TRUTH_LIMIT`.

    Empty and non-finite cells count as missing; text that is no number is reported when the
    values are parsed.
    """
    try:
        value = _parse_float(cell)
    except ValueError:
        return False
    return math.isfinite(value) and abs(value) > GROUND_TRUTH_LIMIT


def ground_truth_problem(cell: str) -> str | None:
    """Why a ground-truth cell of frames.csv is bad, or None when it is a number or empty.

    Not finite (``nan``, ``inf``) counts as missing for training, but is reported; a finite
    value beyond :data:`GROUND_TRUTH_LIMIT` is bad input.
    """
    if cell.strip() == "":
        return None
    try:
        value = float(cell)
    except ValueError:
        return f"expected a finite number or an empty cell, got {cell!r}"
    if not math.isfinite(value):
        return f"expected a finite number or an empty cell, got {cell!r}"
    if abs(value) > GROUND_TRUTH_LIMIT:
        return f"expected a magnitude of at most {GROUND_TRUTH_LIMIT:g} (m, 1/m, rad), got {cell}"
    return None


def read_dataset(root: str | os.PathLike) -> Dataset:
    """Load a dataset; raises DatasetError on the first structural problem.

    Use :func:`validate_dataset` for a full report.
    """
    root = Path(root)
    meta = read_meta(root)
    csv_path = root / "frames.csv"
    if not csv_path.is_file():
        raise DatasetError(f"{csv_path}: not found")
    with csv_path.open(newline="") as fh:
        reader = csv.reader(fh)
        header = next(reader, None)
        if header is None:
            raise DatasetError(f"{csv_path}: empty file (no header)")
        layout = _column_layout(header, meta, csv_path)
        value_names = keypoint_columns(meta.keypoints) + layout["pcc_names"]
        value_columns = [(name, header.index(name)) for name in value_names]
        rows = []
        for line_no, row in enumerate(reader, start=2):
            where = f"{csv_path}: line {line_no}"
            if len(row) != len(header):
                raise DatasetError(f"{where}: expected {len(header)} fields, got {len(row)}")
            for cam in meta.cameras:
                problem = image_path_problem(row[header.index(cam)])
                if problem:
                    raise DatasetError(f"{where}: {cam}: {problem}")
            for name, i in value_columns:
                if _beyond_limit(row[i]):
                    raise DatasetError(f"{where}: {name}: {ground_truth_problem(row[i])}")
            if not _is_finite_number(row[1]):
                raise DatasetError(f"{where}: time_s: expected a finite number, got {row[1]!r}")
            rows.append(row)
    if rows and _cut_last_row(csv_path):
        raise DatasetError(f"{csv_path}: line {len(rows) + 1}: {CUT_ROW}")
    n, K = len(rows), len(meta.keypoints)
    col = {name: i for i, name in enumerate(header)}
    try:
        frame = np.array([int(r[0]) for r in rows], dtype=int)
        time_s = np.array([float(r[1]) for r in rows], dtype=float)
        kp_idx = [col[c] for c in keypoint_columns(meta.keypoints)]
        keypoints = np.array([[_parse_float(r[i]) for i in kp_idx] for r in rows]).reshape(n, K, 3)
        pcc = None
        if layout["pcc_sections"]:
            names = pcc_columns(layout["pcc_sections"], layout["pcc_length"])
            per = 3 if layout["pcc_length"] else 2
            pcc = np.array([[_parse_float(r[col[c]]) for c in names] for r in rows]).reshape(
                n, layout["pcc_sections"], per
            )
    except ValueError as err:
        raise DatasetError(
            f"{csv_path}: {err} (run 'voke dataset validate' for every problem)"
        ) from None
    split = np.array([r[col["split"]] for r in rows]) if "split" in col else None
    known = set(expected_columns(meta)) | set(layout["pcc_names"]) | {"split"}
    extra = {c: [r[i] for r in rows] for c, i in col.items() if c not in known}
    images = {cam: [r[col[cam]] for r in rows] for cam in meta.cameras}
    return Dataset(root, meta, frame, time_s, images, keypoints, pcc, split, extra)


def _column_layout(header: Sequence[str], meta: DatasetMeta, csv_path: Path) -> dict:
    """Check the header against the format; returns the PCC layout found."""
    problems = _header_problems(header, meta, csv_path)
    if problems:
        raise DatasetError(problems[0])
    pcc_names = [h for h in header if _PCC_RE.match(h)]
    sections = sorted({int(_PCC_RE.match(h).group(1)) for h in pcc_names})
    with_length = any(h.endswith("_length") for h in pcc_names)
    return {"pcc_sections": len(sections), "pcc_length": with_length, "pcc_names": pcc_names}


def _header_problems(header: Sequence[str], meta: DatasetMeta, csv_path: Path) -> list[str]:
    problems = []
    expected = expected_columns(meta)
    if list(header[: len(expected)]) != expected:
        problems.append(
            f"{csv_path}: line 1: expected the columns to start with {expected}, got "
            f"{list(header[: len(expected)])}"
        )
    if len(set(header)) != len(header):
        dupes = sorted({h for h in header if list(header).count(h) > 1})
        problems.append(f"{csv_path}: line 1: duplicate columns {dupes}")
    pcc_names = [h for h in header if _PCC_RE.match(h)]
    if pcc_names:
        sections = sorted({int(_PCC_RE.match(h).group(1)) for h in pcc_names})
        with_length = any(h.endswith("_length") for h in pcc_names)
        want = pcc_columns(len(sections), with_length)
        start = header.index(pcc_names[0])
        if list(header[start : start + len(want)]) != want:
            problems.append(f"{csv_path}: line 1: PCC columns must be {want}, got {pcc_names}")
    return problems


class DatasetWriter:
    """Write a dataset frame by frame.

    Args:
        root: the new dataset folder; it must not exist or be empty (nothing is overwritten).
        meta: the dataset description.
        pcc_sections: number of PCC sections to write (0 for none).
        pcc_length: also write each section's length.
        extra_columns: names of extra columns, written after the format's columns.
        with_split: write a ``split`` column.
        resume: continue an unfinished dataset in ``root`` written with the same ``meta`` and
            columns (a killed writer's): its complete rows are kept, a row cut short is
            dropped, and :attr:`count` starts after the last complete row. A folder without a
            ``dataset.yaml`` is started afresh as without ``resume``.

    Use as a context manager, or call :meth:`close`.

    Raises:
        DatasetError: ``root`` is not empty (and not resumable), or, with ``resume``, it holds
            a dataset of another description or columns.
    """

    def __init__(
        self,
        root: str | os.PathLike,
        meta: DatasetMeta,
        pcc_sections: int = 0,
        pcc_length: bool = False,
        extra_columns: Sequence[str] = (),
        with_split: bool = False,
        *,
        resume: bool = False,
    ) -> None:
        self.root = Path(root)
        self.meta = meta
        self.pcc_sections, self.pcc_length = pcc_sections, pcc_length
        self.extra_columns = tuple(extra_columns)
        self.with_split = with_split
        self.header = expected_columns(meta) + pcc_columns(pcc_sections, pcc_length)
        self.header += (["split"] if with_split else []) + list(self.extra_columns)
        if resume and (self.root / "dataset.yaml").is_file():
            self.count = self._complete_rows()
            self._fh = (self.root / "frames.csv").open("a", newline="")
            self._csv = csv.writer(self._fh)
            return
        if self.root.exists() and (not self.root.is_dir() or any(self.root.iterdir())):
            raise DatasetError(f"{self.root}: already exists and is not empty; choose a new folder")
        for cam in meta.cameras:
            (self.root / "images" / cam).mkdir(parents=True, exist_ok=True)
        atomic_write_text(
            self.root / "dataset.yaml", yaml.safe_dump(config_to_dict(meta), sort_keys=False)
        )
        self._fh = (self.root / "frames.csv").open("w", newline="")
        self._csv = csv.writer(self._fh)
        self._csv.writerow(self.header)
        self._fh.flush()
        self.count = 0

    def _complete_rows(self) -> int:
        """Check that the unfinished dataset in :attr:`root` is this writer's.

        Cuts a last row that has no line end and returns the number of complete rows.
        """
        stored = yaml.safe_load((self.root / "dataset.yaml").read_text(encoding="utf-8"))
        if stored != config_to_dict(self.meta):
            raise DatasetError(
                f"{self.root}: holds an unfinished dataset of another description "
                "(dataset.yaml differs); cannot continue it"
            )
        csv_path = self.root / "frames.csv"
        data = csv_path.read_bytes() if csv_path.is_file() else b""
        complete = data[: data.rfind(b"\n") + 1]
        lines = complete.decode("utf-8").splitlines()
        if not lines or next(csv.reader(lines[:1])) != self.header:
            raise DatasetError(
                f"{csv_path}: its columns differ from this writer's; cannot continue"
            )
        frames = [int(row[0]) for row in csv.reader(lines[1:])]
        if frames != list(range(len(frames))):
            raise DatasetError(f"{csv_path}: frame numbers are not 0, 1, 2, ...; cannot continue")
        if len(complete) < len(data):
            with csv_path.open("r+b") as fh:
                fh.truncate(len(complete))
        return len(frames)

    def add(
        self,
        images: Mapping[str, np.ndarray],
        time_s: float,
        keypoints: np.ndarray | None = None,
        pcc: np.ndarray | None = None,
        split: str = "",
        extra: Mapping[str, object] | None = None,
    ) -> int:
        """Append one frame pair; returns its frame number.

        Args:
            images: ``{camera: (H, W, 3) uint8 RGB}`` for every camera of the dataset.
            time_s: capture time, seconds.
            keypoints: (K, 3) metres, base frame; NaN entries (or None) are written empty.
            pcc: (n, 2) kappa, phi (or (n, 3) with length) per section, when the dataset has PCC.
            split: ``train``, ``val``, ``test`` or empty (only with ``with_split``).
            extra: values of the extra columns.
        """
        frame = self.count
        rel = write_frame_images(self.root, self.meta.cameras, self.meta.image_size, frame, images)
        K = len(self.meta.keypoints)
        kp = np.full((K, 3), np.nan) if keypoints is None else np.asarray(keypoints, dtype=float)
        if kp.shape != (K, 3):
            raise DatasetError(f"expected key points of shape ({K}, 3), got {kp.shape}")
        row = [frame, repr(float(time_s)), *(rel[c] for c in self.meta.cameras)]
        row += [_cell(v) for v in kp.ravel()]
        if self.pcc_sections:
            per = 3 if self.pcc_length else 2
            p = (
                np.full((self.pcc_sections, per), np.nan)
                if pcc is None
                else np.asarray(pcc, dtype=float)
            )
            if p.shape != (self.pcc_sections, per):
                raise DatasetError(
                    f"expected PCC parameters of shape ({self.pcc_sections}, {per}), got {p.shape}"
                )
            row += [_cell(v) for v in p.ravel()]
        if self.with_split:
            if split not in ("", *SPLITS):
                raise DatasetError(f"split must be one of {SPLITS} or empty, got {split!r}")
            row.append(split)
        extra = extra or {}
        row += [extra.get(c, "") for c in self.extra_columns]
        self._csv.writerow(row)
        self._fh.flush()
        self.count += 1
        return frame

    def close(self) -> None:
        if not self._fh.closed:
            self._fh.flush()
            os.fsync(self._fh.fileno())
            self._fh.close()

    def __enter__(self) -> DatasetWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _cell(value: float) -> str:
    return "" if not np.isfinite(value) else repr(float(value))


def write_frame_images(
    root: Path,
    cameras: Sequence[str],
    image_size: tuple[int, int],
    frame: int,
    images: Mapping[str, np.ndarray],
) -> dict[str, str]:
    """Check and write one frame pair's images as ``images/<camera>/<frame:06d>.png``.

    Args:
        root: the dataset (or recording session) folder.
        cameras: the camera names; ``images`` must hold exactly these.
        image_size: (width, height) every image must have, pixels.
        frame: the frame number.
        images: ``{camera: (H, W, 3) uint8 RGB}``.

    Returns:
        ``{camera: path relative to root}``.

    Raises:
        DatasetError: a camera missing or extra, or an image of the wrong size.
    """
    if set(images) != set(cameras):
        raise DatasetError(f"expected images for {list(cameras)}, got {sorted(images)}")
    W, H = image_size
    rel = {}
    for cam in cameras:
        img = images[cam]
        if img.shape[:2] != (H, W):
            raise DatasetError(
                f"{cam}: expected a {W}x{H} image, got {img.shape[1]}x{img.shape[0]}"
            )
        rel[cam] = f"images/{cam}/{frame:06d}.png"
        atomic_imwrite(root / rel[cam], img)
    return rel


def atomic_imwrite(path: Path, rgb: np.ndarray) -> None:
    """Write an image (H, W, 3) RGB (or (H, W) grey) uint8 to ``path`` atomically.

    Uses :func:`voke.io.atomic_write_bytes`, without an fsync per image (a dataset has thousands);
    the format follows the suffix of ``path``.
    """
    bgr = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR) if rgb.ndim == 3 else rgb
    encoded, data = cv2.imencode(path.suffix, bgr)
    if not encoded:
        raise DatasetError(f"{path}: could not write image")
    atomic_write_bytes(path, data.tobytes(), sync=False)


# --------------------------------------------------------------------------------------------
# Validation
# --------------------------------------------------------------------------------------------


def validate_dataset(
    root: str | os.PathLike, check_images: bool = True, progress: bool = False
) -> list[str]:
    """Check a dataset and return every problem found (an empty list means valid).

    Checks dataset.yaml (strictly), the frames.csv header, every row (field count, frame number,
    time, finite key points and PCC values where present, split names), and, with
    ``check_images``, that every image exists, decodes, and has the dataset's image size.
    """
    root = Path(root)
    try:
        meta = read_meta(root)
    except DatasetError as err:
        return [str(err)]
    csv_path = root / "frames.csv"
    if not csv_path.is_file():
        return [f"{csv_path}: not found"]
    problems: list[str] = []
    with csv_path.open(newline="") as fh:
        rows = list(csv.reader(fh))
    if len(rows) > 1 and _cut_last_row(csv_path):
        problems.append(f"{csv_path}: line {len(rows)}: {CUT_ROW}")
    if not rows:
        return [f"{csv_path}: empty file (no header)"]
    header, body = rows[0], rows[1:]
    problems += _header_problems(header, meta, csv_path)
    if problems:
        return problems
    if not body:
        problems.append(f"{csv_path}: no frames")
    col = {name: i for i, name in enumerate(header)}
    value_cols = keypoint_columns(meta.keypoints) + [h for h in header if _PCC_RE.match(h)]
    W, H = meta.image_size
    seen_frames: set[int] = set()
    last_time = -math.inf
    rows_iter: Iterator = enumerate(body, start=2)
    if progress:
        from voke.progress import progress_bar

        rows_iter = progress_bar(rows_iter, total=len(body), desc="validate", unit="frame")
    for line_no, row in rows_iter:
        where = f"{csv_path}: line {line_no}"
        if len(row) != len(header):
            problems.append(f"{where}: expected {len(header)} fields, got {len(row)}")
            continue
        try:
            frame = int(row[0])
            where += f" (frame {frame})"
            if frame in seen_frames:
                problems.append(f"{where}: duplicate frame number")
            seen_frames.add(frame)
        except ValueError:
            problems.append(f"{where}: frame: expected an integer, got {row[0]!r}")
        try:
            t = float(row[1])
            if not math.isfinite(t):
                raise ValueError
            if t < last_time:
                problems.append(f"{where}: time_s {t} goes back in time (previous {last_time})")
            last_time = t
        except ValueError:
            problems.append(f"{where}: time_s: expected a finite number, got {row[1]!r}")
        for name in value_cols:
            problem = ground_truth_problem(row[col[name]])
            if problem:
                problems.append(f"{where}: {name}: {problem}")
        if "split" in col and row[col["split"]] not in ("", *SPLITS):
            problems.append(
                f"{where}: split: expected one of {SPLITS} or empty, got {row[col['split']]!r}"
            )
        for cam in meta.cameras:
            rel = row[col[cam]]
            path = root / rel
            problem = image_path_problem(rel)
            if problem:
                problems.append(f"{where}: {cam}: {problem}")
            elif not path.is_file():
                problems.append(f"{where}: {cam}: image {rel!r} not found")
            elif check_images:
                img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
                if img is None:
                    problems.append(f"{where}: {cam}: image {rel!r} cannot be decoded")
                elif img.shape[:2] != (H, W):
                    problems.append(
                        f"{where}: {cam}: image {rel!r} is {img.shape[1]}x{img.shape[0]}, "
                        f"dataset.yaml says {W}x{H}"
                    )
    return problems
