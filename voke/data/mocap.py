"""Motion-capture readers: C3D (ezc3d), Qualisys QTM TSV exports and plain CSV.

QTM TSV exports hold 3D markers or 6DOF bodies; plain CSV is read with a column map.

Every reader returns a :class:`MocapRecording`: marker positions (F, M, 3) in metres and rigid
body poses (F, B, 4, 4) ``T_mocap_body``, with NaN wherever the file says the data is missing.
Units come from the file where it says them (C3D ``POINT:UNITS``; QTM TSV is millimetres and
degrees by definition; a CSV column map names its units). Occluded markers stay missing and are
never read as 0: QTM writes occluded 3D markers as empty cells or as ``0 0 0`` (a real marker at
the calibration origin to the micrometre does not happen), and C3D marks them with a negative
residual, which ezc3d turns into NaN.

Problems name the file and the line (text formats) or frame (C3D): a truncated file, a row with
the wrong number of fields, a marker the caller asks for that the file lacks. Frames where every
marker is missing are not an error by themselves; :meth:`MocapRecording.empty_frames` lists
them and :meth:`MocapRecording.where` names their lines.
"""

from __future__ import annotations

import csv
import math
import os
import struct
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
from scipy.spatial.transform import Rotation

from voke.config import ConfigError, load_config, within

UNIT_SCALE_M = {"m": 1.0, "mm": 1e-3, "cm": 1e-2}


class MocapError(ValueError):
    """A motion-capture file is unreadable, truncated, or lacks what was asked for.

    The message starts with the file name, then the line (text formats) or frame (C3D).
    """


@dataclass(frozen=True)
class MocapEvent:
    """A marked event in a recording (QTM ``EVENT`` lines, C3D ``EVENT`` parameters)."""

    name: str
    frame: int
    time_s: float


@dataclass
class MocapRecording:
    """A motion-capture recording in memory.

    Attributes:
        source: the file it was read from.
        rate_hz: the capture rate, Hz.
        frame: (F,) frame numbers as the file numbers them.
        time_s: (F,) sample times on the mocap clock, seconds.
        marker_names: the M marker labels.
        markers_m: (F, M, 3) marker positions in the mocap frame, metres; NaN where missing.
        body_names: the B rigid-body (6DOF) names.
        bodies_T: (F, B, 4, 4) ``T_mocap_body``; NaN where the body was not tracked.
        events: marked events.
        units: the length unit the file used.
        axes: what the file says about its axes (C3D ``X_SCREEN``/``Y_SCREEN``), for reports.
        lines: (F,) line number of each frame in a text file, or None (binary files).
        host_time_s: (F,) the recorder's clock when each sample arrived (sessions written by
            ``voke record``), or None.
    """

    source: str
    rate_hz: float
    frame: np.ndarray
    time_s: np.ndarray
    marker_names: tuple[str, ...]
    markers_m: np.ndarray
    body_names: tuple[str, ...] = ()
    bodies_T: np.ndarray | None = None
    events: tuple[MocapEvent, ...] = ()
    units: str = "m"
    axes: str = ""
    lines: np.ndarray | None = None
    host_time_s: np.ndarray | None = None

    def __post_init__(self) -> None:
        n = len(self.time_s)
        if self.markers_m.shape != (n, len(self.marker_names), 3):
            raise MocapError(
                f"{self.source}: expected marker data of shape ({n}, {len(self.marker_names)}, 3)"
                f", got {self.markers_m.shape}"
            )
        if self.bodies_T is None:
            self.bodies_T = np.zeros((n, len(self.body_names), 4, 4))
        if self.bodies_T.shape != (n, len(self.body_names), 4, 4):
            raise MocapError(
                f"{self.source}: expected body poses of shape ({n}, {len(self.body_names)}, 4, 4)"
                f", got {self.bodies_T.shape}"
            )

    def __len__(self) -> int:
        return len(self.time_s)

    def where(self, index: int) -> str:
        """Where sample ``index`` lies, for messages.

        ``"<file>: line L (frame F)"`` (text files) or ``"<file>: frame F"``.
        """
        if self.lines is not None:
            return f"{self.source}: line {int(self.lines[index])} (frame {int(self.frame[index])})"
        return f"{self.source}: frame {int(self.frame[index])}"

    def marker_indices(self, names: Sequence[str], wanted_by: str = "the caller") -> list[int]:
        """Column indices of the markers ``names``.

        Raises:
            MocapError: naming the file, every missing marker, who asked for it and the markers
                the file has.
        """
        index = {name: i for i, name in enumerate(self.marker_names)}
        missing = [n for n in names if n not in index]
        if missing:
            raise MocapError(
                f"{self.source}: marker(s) {missing} named in {wanted_by} are not in the file "
                f"(markers in the file: {list(self.marker_names)})"
            )
        return [index[n] for n in names]

    def body_index(self, name: str, wanted_by: str = "the caller") -> int:
        """Index of rigid body ``name``; MocapError naming the file and its bodies otherwise."""
        if name not in self.body_names:
            raise MocapError(
                f"{self.source}: rigid body {name!r} named in {wanted_by} is not in the file "
                f"(bodies in the file: {list(self.body_names)})"
            )
        return self.body_names.index(name)

    def empty_frames(self) -> np.ndarray:
        """Indices of the samples where every marker and every body is missing."""
        no_markers = np.all(np.isnan(self.markers_m).any(axis=2), axis=1)
        no_bodies = np.all(np.isnan(self.bodies_T[:, :, 0, 3]), axis=1)
        return np.flatnonzero(no_markers & no_bodies)

    def event(self, name: str) -> MocapEvent:
        """The first event called ``name``; MocapError listing the events otherwise."""
        for ev in self.events:
            if ev.name == name:
                return ev
        raise MocapError(
            f"{self.source}: no event {name!r} (events: {[e.name for e in self.events]})"
        )

    def resample(self, times_s: np.ndarray) -> MocapRecording:
        """The recording at other times (M, same clock).

        Markers are interpolated linearly, bodies by linear position and spherical-linear rotation.
        A sample is missing (NaN) where either neighbour is missing or the time lies outside the
        recording.

        Args:
            times_s: (N,) query times on the mocap clock, seconds.
        """
        times_s = np.asarray(times_s, dtype=float)
        t = self.time_s
        if len(t) < 2 or np.any(np.diff(t) <= 0):
            raise MocapError(f"{self.source}: needs at least 2 samples with increasing time")
        right = np.clip(np.searchsorted(t, times_s, side="right"), 1, len(t) - 1)
        left = right - 1
        w = (times_s - t[left]) / (t[right] - t[left])
        inside = (times_s >= t[0]) & (times_s <= t[-1])
        w = np.where(inside, np.clip(w, 0.0, 1.0), np.nan)
        # A query on a sample takes that sample alone (its missing neighbour does not matter).
        left = np.where(w == 1.0, right, left)
        right = np.where(w == 0.0, left, right)
        markers = (1 - w)[:, None, None] * self.markers_m[left] + w[:, None, None] * (
            self.markers_m[right]
        )
        bodies = np.full((len(times_s), len(self.body_names), 4, 4), np.nan)
        for b in range(len(self.body_names)):
            TL, TR = self.bodies_T[left, b], self.bodies_T[right, b]
            ok = inside & np.isfinite(TL).all(axis=(1, 2)) & np.isfinite(TR).all(axis=(1, 2))
            if not ok.any():
                continue
            rl = Rotation.from_matrix(TL[ok, :3, :3])
            rr = Rotation.from_matrix(TR[ok, :3, :3])
            delta = (rl.inv() * rr).as_rotvec()
            wk = w[ok][:, None]
            R = (rl * Rotation.from_rotvec(delta * wk)).as_matrix()
            bodies[ok, b] = np.eye(4)
            bodies[ok, b, :3, :3] = R
            bodies[ok, b, :3, 3] = (1 - wk) * TL[ok, :3, 3] + wk * TR[ok, :3, 3]
        return MocapRecording(
            source=self.source,
            rate_hz=self.rate_hz,
            frame=np.full(len(times_s), -1, dtype=int),
            time_s=times_s,
            marker_names=self.marker_names,
            markers_m=markers,
            body_names=self.body_names,
            bodies_T=bodies,
            events=self.events,
            units=self.units,
            axes=self.axes,
        )


# --------------------------------------------------------------------------------------------
# C3D
# --------------------------------------------------------------------------------------------


def _c3d_header_frames(path: Path) -> int | None:
    """Frame count from the C3D header words 4 and 5 (first and last frame).

    The words are read in the file's byte order. None when the header is too short to say.
    """
    with path.open("rb") as fh:
        head = fh.read(512)
        if len(head) < 10:
            return None
        param_block = head[0]
        fh.seek(max(param_block - 1, 0) * 512)
        param = fh.read(4)
    big_endian = len(param) == 4 and param[3] == 86  # 84 Intel, 85 DEC, 86 MIPS
    first, last = struct.unpack(">HH" if big_endian else "<HH", head[6:10])
    return last - first + 1 if last >= first else None


def read_c3d(path: str | os.PathLike) -> MocapRecording:
    """Read the 3D points of a C3D file with ezc3d.

    Units follow ``POINT:UNITS`` (m, mm or cm); points with a negative residual (C3D's "not
    visible") are NaN. Times start at 0 with the file's first frame. ``EVENT`` parameters, when
    present, become events.

    Raises:
        MocapError: unreadable file, unknown units, or fewer frames in the file than its header
            (``POINT:LONG_FRAMES`` or the header's first/last frame) promises.
    """
    import ezc3d

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: mocap file not found")
    try:
        c3d = ezc3d.c3d(str(path))
    except (RuntimeError, OSError, ValueError) as err:
        raise MocapError(f"{path}: cannot read C3D ({err})") from None
    params = c3d["parameters"]["POINT"]
    points = np.asarray(c3d["data"]["points"], dtype=float)  # (4, M, F)
    n_read = points.shape[2]
    expected = None
    if "LONG_FRAMES" in params:
        expected = int(round(float(np.ravel(params["LONG_FRAMES"]["value"])[0])))
    else:
        expected = _c3d_header_frames(path)
    if expected is not None and n_read < expected:
        raise MocapError(
            f"{path}: frame {n_read + 1}: the file ends after {n_read} of the {expected} frames "
            f"its header announces (truncated file?)"
        )
    units = (params.get("UNITS", {}).get("value") or ["mm"])[0].strip().lower()
    if units not in UNIT_SCALE_M:
        raise MocapError(
            f"{path}: POINT:UNITS: expected one of {list(UNIT_SCALE_M)}, got {units!r}"
        )
    rate = float(c3d["header"]["points"]["frame_rate"])
    if not rate > 0:
        raise MocapError(f"{path}: POINT:RATE: expected a positive rate, got {rate}")
    labels = tuple(str(s).strip() for s in params["LABELS"]["value"])[: points.shape[1]]
    markers = points[:3].transpose(2, 1, 0) * UNIT_SCALE_M[units]
    first = int(c3d["header"]["points"]["first_frame"])  # ezc3d counts from 0, C3D from 1
    frame = first + 1 + np.arange(n_read)
    axes = ", ".join(
        f"{key} {params[key]['value'][0]}" for key in ("X_SCREEN", "Y_SCREEN") if key in params
    )
    events = []
    ev = c3d["parameters"].get("EVENT", {})
    if "LABELS" in ev and "TIMES" in ev:
        times = np.asarray(ev["TIMES"]["value"], dtype=float).reshape(2, -1)
        for name, minutes, seconds in zip(ev["LABELS"]["value"], times[0], times[1]):
            t = 60.0 * minutes + seconds - first / rate
            events.append(MocapEvent(str(name).strip(), first + 1 + int(round(t * rate)), t))
    return MocapRecording(
        source=str(path),
        rate_hz=rate,
        frame=frame,
        time_s=np.arange(n_read) / rate,
        marker_names=labels,
        markers_m=markers,
        events=tuple(events),
        units=units,
        axes=axes,
    )


# --------------------------------------------------------------------------------------------
# Qualisys QTM TSV
# --------------------------------------------------------------------------------------------

#: Values per rigid body in a QTM 6DOF TSV export, in column order.
QTM_6D_FIELDS = ("X", "Y", "Z", "Roll", "Pitch", "Yaw", "Residual") + tuple(
    f"Rot[{i}]" for i in range(9)
)


def _is_header_key(field_: str) -> bool:
    return bool(field_) and field_.replace("_", "").isalnum() and field_.upper() == field_


def _tsv_float(cell: str) -> float:
    cell = cell.strip()
    return math.nan if cell == "" or cell.lower() in ("nan", "null", "-") else float(cell)


def _qtm_rotation(rot9: np.ndarray, rpy_deg: np.ndarray, where: str) -> tuple[np.ndarray, str]:
    """The body rotation from QTM's ``Rot[0..8]``.

    Uses the element order (column- or row-wise) that agrees with the Roll/Pitch/Yaw columns (QTM:
    rotations about x, then the new y, then the new z, right-handed).
    """
    R_euler = Rotation.from_euler("XYZ", rpy_deg, degrees=True).as_matrix()
    for order, R in (("columns", rot9.reshape(3, 3).T), ("rows", rot9.reshape(3, 3))):
        if np.abs(R - R_euler).max() < 1e-2:
            return R, order
    raise MocapError(
        f"{where}: Rot[0..8] agree with Roll/Pitch/Yaw neither read by columns nor by rows"
    )


def read_qtm_tsv(path: str | os.PathLike) -> MocapRecording:
    """Read a QTM TSV export: 3D markers or 6DOF bodies.

    3D markers: ``DATA_INCLUDED 3D``, ``MARKER_NAMES``; 6DOF bodies: ``DATA_INCLUDED 6D``,
    ``BODY_NAMES``.

    The header block holds one ``KEY<TAB>value...`` line per variable (``NO_OF_FRAMES``,
    ``FREQUENCY``, ``TIME_STAMP``, ``EVENT`` lines, ``MARKER_NAMES`` ...). An optional column-name
    row (``Frame, Time, <marker> X, <marker> Y, <marker> Z ...``) follows, then one row per frame.
    Without ``Frame``/``Time`` columns frames are numbered from 1 and timed by ``FREQUENCY``.
    Positions are millimetres; a 3D marker with an empty cell or exactly ``0 0 0`` is missing.
    6DOF rows hold, per body, ``X Y Z Roll Pitch Yaw Residual Rot[0] ... Rot[8]`` (mm,
    degrees); a body with an empty or NaN position is missing.

    Raises:
        MocapError: naming the file and line: a missing header variable, a row with the wrong
            number of fields or a non-number, fewer rows than ``NO_OF_FRAMES`` (truncated file).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: mocap file not found")
    with path.open(newline="", encoding="utf-8-sig") as fh:
        rows = [line.rstrip("\r\n").split("\t") for line in fh]
    header: dict[str, list[str]] = {}
    events: list[MocapEvent] = []
    line_no = 0
    while line_no < len(rows) and _is_header_key(rows[line_no][0]):
        key, values = rows[line_no][0], rows[line_no][1:]
        if key == "EVENT":
            try:
                events.append(MocapEvent(values[0], int(values[1]), float(values[2])))
            except (IndexError, ValueError):
                raise MocapError(
                    f"{path}: line {line_no + 1}: EVENT: expected name, frame and time, got "
                    f"{values}"
                ) from None
        else:
            header[key] = values
        line_no += 1
    for key in ("NO_OF_FRAMES", "FREQUENCY"):
        if key not in header:
            raise MocapError(
                f"{path}: header: missing {key} (is this a QTM TSV export with 'Include TSV "
                f"header' on?)"
            )
    kind = (header.get("DATA_INCLUDED") or [""])[0].strip().upper()
    if kind not in ("3D", "6D"):
        kind = "6D" if "BODY_NAMES" in header else "3D"
    names_key = "BODY_NAMES" if kind == "6D" else "MARKER_NAMES"
    if names_key not in header:
        raise MocapError(f"{path}: header: missing {names_key} (DATA_INCLUDED {kind})")
    names = tuple(n.strip() for n in header[names_key] if n.strip())
    try:
        n_frames = int(header["NO_OF_FRAMES"][0])
    except (IndexError, ValueError):
        raise MocapError(
            f"{path}: NO_OF_FRAMES: expected an integer, got {header['NO_OF_FRAMES']}"
        ) from None
    freq = header["FREQUENCY"][0].strip() if header["FREQUENCY"] else ""
    rate = float(freq) if freq.replace(".", "", 1).isdigit() else math.nan

    per = len(QTM_6D_FIELDS) if kind == "6D" else 3
    columns: list[str] | None = None
    if line_no < len(rows) and rows[line_no][0].strip().lower() == "frame":
        columns = [c.strip() for c in rows[line_no]]
        line_no += 1
    lead = 0
    if columns is not None:
        lead = next(
            (i for i, c in enumerate(columns) if c.lower() not in ("frame", "time", "smpte")),
            len(columns),
        )
        if kind == "3D":
            wanted = [f"{n} {a}" for n in names for a in "XYZ"]
            have = {c: i for i, c in enumerate(columns)}
            missing = [w for w in wanted if w not in have]
            if missing:
                raise MocapError(
                    f"{path}: line {line_no}: column(s) {missing[:3]} for MARKER_NAMES not found"
                )
            data_cols = [have[w] for w in wanted]
        else:
            data_cols = list(range(lead, lead + per * len(names)))
        time_col = next((i for i, c in enumerate(columns) if c.lower() == "time"), None)
        frame_col = next((i for i, c in enumerate(columns) if c.lower() == "frame"), None)
        n_fields = len(columns)
    else:
        n_fields = None
        data_cols = None
        time_col = frame_col = None

    body = [(i + 1, r) for i, r in enumerate(rows[line_no:], start=line_no) if any(r)]
    values = np.full((len(body), len(names) * per), np.nan)
    frame = np.zeros(len(body), dtype=int)
    time_s = np.zeros(len(body))
    lines = np.zeros(len(body), dtype=int)
    for k, (ln, row) in enumerate(body):
        if n_fields is None:  # no column-name row: [Frame, Time,] values
            n_fields = len(row)
            lead = n_fields - per * len(names)
            if lead not in (0, 2):
                raise MocapError(
                    f"{path}: line {ln}: expected {per * len(names)} values ({len(names)} "
                    f"{'bodies' if kind == '6D' else 'markers'} x {per}), optionally after Frame "
                    f"and Time, got {len(row)} fields"
                )
            data_cols = list(range(lead, n_fields))
            frame_col, time_col = (0, 1) if lead == 2 else (None, None)
        if len(row) < n_fields:
            raise MocapError(
                f"{path}: line {ln}: expected {n_fields} fields, got {len(row)} (truncated file?)"
            )
        try:
            values[k] = [_tsv_float(row[c]) for c in data_cols]
            frame[k] = int(row[frame_col]) if frame_col is not None else k + 1
            time_s[k] = float(row[time_col]) if time_col is not None else math.nan
        except ValueError as err:
            raise MocapError(f"{path}: line {ln}: expected numbers, {err}") from None
        lines[k] = ln
    if len(body) < n_frames:
        where = f"line {body[-1][0] + 1}" if body else f"line {line_no + 1}"
        raise MocapError(
            f"{path}: {where}: the file ends after {len(body)} of the {n_frames} frames "
            f"NO_OF_FRAMES announces (truncated file?)"
        )
    if np.isnan(time_s).any():
        if not rate > 0:
            raise MocapError(f"{path}: FREQUENCY {freq!r} and no Time column: cannot time frames")
        time_s = (frame - frame[0]) / rate
    if not rate > 0:
        rate = float(1.0 / np.median(np.diff(time_s))) if len(time_s) > 1 else math.nan

    if kind == "3D":
        markers = values.reshape(len(body), len(names), 3) * 1e-3
        markers[np.all(markers == 0.0, axis=2)] = np.nan
        return MocapRecording(
            source=str(path), rate_hz=rate, frame=frame, time_s=time_s, marker_names=names,
            markers_m=markers, events=tuple(events), units="mm", lines=lines,
        )  # fmt: skip
    v = values.reshape(len(body), len(names), per)
    bodies = np.full((len(body), len(names), 4, 4), np.nan)
    order = None
    for k in range(len(body)):
        for b in range(len(names)):
            pos, rpy, rot = v[k, b, :3], v[k, b, 3:6], v[k, b, 7:]
            if not (np.isfinite(pos).all() and np.isfinite(rot).all()) or not rot.any():
                continue
            if order is None:
                _, order = _qtm_rotation(rot, rpy, f"{path}: line {lines[k]}")
            R = rot.reshape(3, 3).T if order == "columns" else rot.reshape(3, 3)
            bodies[k, b] = np.eye(4)
            bodies[k, b, :3, :3] = R
            bodies[k, b, :3, 3] = pos * 1e-3
    return MocapRecording(
        source=str(path), rate_hz=rate, frame=frame, time_s=time_s, marker_names=(),
        markers_m=np.zeros((len(body), 0, 3)), body_names=names, bodies_T=bodies,
        events=tuple(events), units="mm", lines=lines,
    )  # fmt: skip


# --------------------------------------------------------------------------------------------
# Plain CSV with a column map
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class MarkerColumns:
    """The three columns (x, y, z) of one marker in a CSV file."""

    name: str
    columns: tuple[str, str, str]


@dataclass(frozen=True)
class BodyColumns:
    """The columns of one rigid body: position (x, y, z) and a unit quaternion (x, y, z, w)."""

    name: str
    position: tuple[str, str, str]
    quaternion_xyzw: tuple[str, str, str, str]


@dataclass(frozen=True)
class CsvColumnMap:
    """How to read a plain CSV mocap export (``--columns map.yaml``).

    Attributes:
        units: length unit of the position columns.
        time_column: column with the sample time (``time_units``); empty: use ``frame_column``
            and ``rate_hz``.
        time_units: unit of ``time_column``.
        frame_column: column with frame numbers (empty: rows count from 0).
        rate_hz: capture rate; needed when there is no time column.
        host_time_column: column with the recorder's clock at arrival (``voke record``), or empty.
        delimiter: field separator.
        header_line: 1-based line of the column names (lines above it are skipped).
        markers: the marker columns.
        bodies: the rigid-body columns.
    """

    units: Literal["m", "mm", "cm"] = "m"
    time_column: str = "time_s"
    time_units: Literal["s", "ms", "us"] = "s"
    frame_column: str = ""
    rate_hz: float = field(default=0.0, metadata=within(0, 1e6))
    host_time_column: str = ""
    delimiter: str = ","
    header_line: int = field(default=1, metadata=within(1, 10**6))
    markers: tuple[MarkerColumns, ...] = ()
    bodies: tuple[BodyColumns, ...] = ()

    def __post_init__(self) -> None:
        if not self.markers and not self.bodies:
            raise ConfigError("a column map needs at least one marker or body")
        if not self.time_column and not self.rate_hz > 0:
            raise ConfigError("give time_column, or rate_hz > 0 to time the rows")
        if self.header_line < 1:
            raise ConfigError(f"header_line is 1-based, got {self.header_line}")


_TIME_SCALE = {"s": 1.0, "ms": 1e-3, "us": 1e-6}


def load_column_map(path: str | os.PathLike) -> CsvColumnMap:
    """Load a CSV column map (strict YAML, see :class:`CsvColumnMap`)."""
    return load_config(path, CsvColumnMap)


def read_mocap_csv(
    path: str | os.PathLike, columns: CsvColumnMap, skip_partial_last_line: bool = False
) -> MocapRecording:
    """Read a plain CSV mocap file through a column map.

    Empty cells and ``NaN`` are missing (never 0).

    Args:
        path: the CSV file.
        columns: its column map.
        skip_partial_last_line: drop a last line with too few fields or a broken number (the
            unfinished row of a killed recorder) instead of raising.

    Raises:
        MocapError: naming the file and line: a mapped column missing from the header, a row
            with fewer fields than the header (a truncated last line), a cell that is not a
            number.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: mocap file not found")
    with path.open(newline="", encoding="utf-8-sig") as fh:
        rows = list(csv.reader(fh, delimiter=columns.delimiter))
    h = columns.header_line - 1
    if len(rows) <= h:
        raise MocapError(
            f"{path}: line {columns.header_line}: expected the column names, file ends"
        )
    header = [c.strip() for c in rows[h]]
    index = {c: i for i, c in enumerate(header)}
    wanted = [c for m in columns.markers for c in m.columns]
    wanted += [c for b in columns.bodies for c in (*b.position, *b.quaternion_xyzw)]
    for extra in (columns.time_column, columns.frame_column, columns.host_time_column):
        if extra:
            wanted.append(extra)
    missing = [c for c in wanted if c not in index]
    if missing:
        raise MocapError(
            f"{path}: line {columns.header_line}: column(s) {missing} of the column map are not "
            f"in the header (columns: {header})"
        )
    body = [(ln, r) for ln, r in enumerate(rows[h + 1 :], start=h + 2) if any(c.strip() for c in r)]
    if skip_partial_last_line and body:
        try:
            if len(body[-1][1]) < len(header):
                raise ValueError
            [_tsv_float(c) for c in body[-1][1]]
        except ValueError:
            body = body[:-1]
    n = len(body)
    scale = UNIT_SCALE_M[columns.units]
    pos_idx = [index[c] for c in wanted[: 3 * len(columns.markers)]]
    markers = np.full((n, len(columns.markers) * 3), np.nan)
    n_body_cols = 7 * len(columns.bodies)
    body_idx = [
        index[c] for c in wanted[3 * len(columns.markers) : 3 * len(columns.markers) + n_body_cols]
    ]
    body_vals = np.full((n, n_body_cols), np.nan)
    time_s = np.full(n, np.nan)
    host = np.full(n, np.nan) if columns.host_time_column else None
    frame = np.arange(n)
    lines = np.zeros(n, dtype=int)
    for k, (ln, row) in enumerate(body):
        if len(row) < len(header):
            raise MocapError(
                f"{path}: line {ln}: expected {len(header)} fields, got {len(row)} (truncated "
                f"file?)"
            )
        try:
            markers[k] = [_tsv_float(row[i]) for i in pos_idx]
            body_vals[k] = [_tsv_float(row[i]) for i in body_idx]
            if columns.time_column:
                time_s[k] = float(row[index[columns.time_column]]) * _TIME_SCALE[columns.time_units]
            if columns.frame_column:
                frame[k] = int(float(row[index[columns.frame_column]]))
            if host is not None:
                host[k] = float(row[index[columns.host_time_column]])
        except ValueError as err:
            raise MocapError(f"{path}: line {ln}: expected numbers, {err}") from None
        lines[k] = ln
    if not columns.time_column:
        time_s = (frame - frame[0]) / columns.rate_hz
    rate = columns.rate_hz
    if not rate > 0:
        rate = float(1.0 / np.median(np.diff(time_s))) if n > 1 else math.nan
    bodies = np.full((n, len(columns.bodies), 4, 4), np.nan)
    bv = body_vals.reshape(n, len(columns.bodies), 7)
    for b in range(len(columns.bodies)):
        ok = np.isfinite(bv[:, b]).all(axis=1) & (np.linalg.norm(bv[:, b, 3:], axis=1) > 0.5)
        if ok.any():
            bodies[ok, b] = np.eye(4)
            bodies[ok, b, :3, :3] = Rotation.from_quat(bv[ok, b, 3:]).as_matrix()
            bodies[ok, b, :3, 3] = bv[ok, b, :3] * scale
    return MocapRecording(
        source=str(path),
        rate_hz=rate,
        frame=frame,
        time_s=time_s,
        marker_names=tuple(m.name for m in columns.markers),
        markers_m=markers.reshape(n, len(columns.markers), 3) * scale,
        body_names=tuple(b.name for b in columns.bodies),
        bodies_T=bodies,
        units=columns.units,
        lines=lines,
        host_time_s=host,
    )


def read_mocap(
    path: str | os.PathLike, columns: CsvColumnMap | None = None, skip_partial_last_line=False
) -> MocapRecording:
    """Read any supported mocap file by its extension: ``.c3d``, ``.tsv`` (QTM), ``.csv``.

    ``.csv`` needs a column map; ``skip_partial_last_line`` as in :func:`read_mocap_csv`.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".c3d":
        return read_c3d(path)
    if suffix == ".tsv":
        return read_qtm_tsv(path)
    if suffix == ".csv":
        if columns is None:
            raise MocapError(f"{path}: a CSV mocap file needs a column map (--columns MAP.yaml)")
        return read_mocap_csv(path, columns, skip_partial_last_line)
    raise MocapError(f"{path}: unknown mocap format {suffix!r}: expected .c3d, .tsv or .csv")
