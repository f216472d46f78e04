"""The session folder of ``voke record``: ``session.yaml``, the frame writer and the reader.

The folder's layout is in :mod:`voke.record`. Crash safety: each frame's images are written
through a temporary file and a rename, then its row is appended to frames.csv and flushed, so a
killed recorder leaves every frame listed in frames.csv readable (a partly written last line is
skipped by the reader with a note).
"""

from __future__ import annotations

import csv
import datetime
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Literal

import numpy as np
import yaml

from voke.config import ConfigError, RigConfig, RobotConfig, config_from_dict, config_to_dict
from voke.io import atomic_write_text

SESSION_FORMAT = "voke-session/1"


class SessionError(ValueError):
    """A session folder is missing, malformed or already exists."""


@dataclass(frozen=True)
class SessionMeta:
    """``session.yaml``.

    Attributes:
        source: the frame source spec (``sim``, ``uvc:0,1`` ...).
        cameras: camera names, in order.
        image_size: (width, height), pixels.
        rate_hz: the requested frame rate, Hz.
        clock: what ``time_s`` in frames.csv means.
        started: ISO 8601 start time.
        robot: the robot, when known.
        rig: the rig, when known.
        mocap: the mocap file (``mocap.csv``) or empty.
        mocap_columns: its column map file, or empty.
        markers: the marker config file (simulated source) or empty.
        frames: frames written (filled in at the end).
        dropped: frames missing between the capture times (filled in at the end).
        discarded_by_source: frames the source discarded (pairing, buffers).
        mocap_samples: mocap rows written.
        complete: True when the recorder closed the session cleanly.
        format: ``voke-session/1``.
    """

    source: str
    cameras: tuple[str, ...]
    image_size: tuple[int, int]
    rate_hz: float
    clock: str
    started: str
    robot: RobotConfig | None = None
    rig: RigConfig | None = None
    mocap: str = ""
    mocap_columns: str = ""
    markers: str = ""
    frames: int = 0
    dropped: int = 0
    discarded_by_source: int = 0
    mocap_samples: int = 0
    complete: bool = False
    format: Literal["voke-session/1"] = SESSION_FORMAT


def new_session_meta(
    source: str,
    cameras: Sequence[str],
    rate_hz: float,
    robot: RobotConfig | None,
    rig: RigConfig | None,
) -> SessionMeta:
    """The ``session.yaml`` of a recording that starts now.

    Args:
        source: the frame source spec (``sim`` records simulated time, any other source the
            host's wall clock).
        cameras: the source's camera names, in order.
        rate_hz: the requested frame rate, Hz.
        robot: the robot, when known.
        rig: the rig; its first camera gives the image size.

    Raises:
        SessionError: no rig (the image size is unknown).
    """
    if rig is None:
        raise SessionError("--rig is required to know the image size")
    return SessionMeta(
        source=source,
        cameras=tuple(cameras),
        image_size=tuple(rig.cameras[0].image_size),
        rate_hz=float(rate_hz),
        clock="simulated time, s" if source == "sim" else "host wall clock time.time(), s",
        started=now_iso(),
        robot=robot,
        rig=rig,
    )


def _write_meta(root: Path, meta: SessionMeta) -> None:
    atomic_write_text(root / "session.yaml", yaml.safe_dump(config_to_dict(meta), sort_keys=False))


def read_session_meta(root: str | os.PathLike) -> SessionMeta:
    """Read ``session.yaml``; SessionError naming the file and key otherwise."""
    path = Path(root) / "session.yaml"
    if not path.is_file():
        raise SessionError(f"{path}: not found (is {Path(root)} a voke record session?)")
    try:
        return config_from_dict(yaml.safe_load(path.read_text()), SessionMeta, str(path))
    except (ConfigError, yaml.YAMLError) as err:
        raise SessionError(str(err)) from None


class SessionWriter:
    """Writes frame pairs into a new session folder, one flushed row per frame.

    Args:
        root: the session folder (must not exist, or be empty).
        meta: the session's description (counts are filled in by :meth:`close`).
    """

    def __init__(self, root: str | os.PathLike, meta: SessionMeta) -> None:
        self.root = Path(root)
        if self.root.exists() and (not self.root.is_dir() or any(self.root.iterdir())):
            raise SessionError(f"{self.root}: already exists and is not empty; choose a new folder")
        self.meta = meta
        for cam in meta.cameras:
            (self.root / "images" / cam).mkdir(parents=True, exist_ok=True)
        _write_meta(self.root, meta)
        self.header = ["frame", "time_s", "host_time_s"]
        self.header += [f"{c}_stamp_s" for c in meta.cameras] + list(meta.cameras)
        self._fh = (self.root / "frames.csv").open("w", newline="")
        self._csv = csv.writer(self._fh)
        self._csv.writerow(self.header)
        self._fh.flush()
        self.count = 0
        self.last_time_s = math.nan

    def add(
        self,
        images: dict[str, np.ndarray],
        time_s: float,
        host_time_s: float,
        stamps_s: dict[str, float],
    ) -> int:
        """Write one frame pair; returns its frame number.

        Args:
            images: ``{camera: (H, W, 3) uint8 RGB}``.
            time_s: capture time on the recorder's clock, seconds.
            host_time_s: host wall-clock time of the capture, seconds.
            stamps_s: ``{camera: the camera's own capture stamp}``, seconds.
        """
        from voke.data.dataset import DatasetError, write_frame_images

        frame = self.count
        try:
            rel = write_frame_images(
                self.root, self.meta.cameras, self.meta.image_size, frame, images
            )
        except DatasetError as err:
            raise SessionError(str(err)) from None
        row = [frame, repr(float(time_s)), repr(float(host_time_s))]
        row += [repr(float(stamps_s.get(c, math.nan))) for c in self.meta.cameras]
        row += [rel[c] for c in self.meta.cameras]
        self._csv.writerow(row)
        self._fh.flush()
        self.count += 1
        self.last_time_s = float(time_s)
        return frame

    def close(self, **counts) -> None:
        """Close frames.csv and rewrite session.yaml with ``counts`` and ``complete: true``."""
        if not self._fh.closed:
            self._fh.flush()
            os.fsync(self._fh.fileno())
            self._fh.close()
            self.meta = replace(self.meta, frames=self.count, complete=True, **counts)
            _write_meta(self.root, self.meta)


@dataclass
class Session:
    """A recorded session in memory (images stay on disk).

    Attributes:
        root: the session folder.
        meta: session.yaml.
        frame: (N,) frame numbers.
        time_s: (N,) capture times on the recorder's clock.
        host_time_s: (N,) host wall-clock capture times.
        images: ``{camera: [relative path, ...]}``.
        notes: what the reader skipped (a partly written last line of a killed recorder).
    """

    root: Path
    meta: SessionMeta
    frame: np.ndarray
    time_s: np.ndarray
    host_time_s: np.ndarray
    images: dict[str, list[str]]
    notes: list[str] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.frame)


def read_session(root: str | os.PathLike) -> Session:
    """Read a session folder, also one left by a killed recorder.

    A last row with missing fields or unreadable numbers, or whose images are missing, is the
    recorder's unfinished frame: it is skipped with a note. Such a problem on an earlier row is
    an error naming the file and line.
    """
    root = Path(root)
    meta = read_session_meta(root)
    path = root / "frames.csv"
    if not path.is_file():
        raise SessionError(f"{path}: not found")
    with path.open(newline="") as fh:
        rows = list(csv.reader(fh))
    if not rows:
        raise SessionError(f"{path}: empty file (no header)")
    header = rows[0]
    expected = ["frame", "time_s", "host_time_s"]
    expected += [f"{c}_stamp_s" for c in meta.cameras] + list(meta.cameras)
    if header != expected:
        raise SessionError(f"{path}: line 1: expected the columns {expected}, got {header}")
    notes: list[str] = []
    good = []
    for line_no, row in enumerate(rows[1:], start=2):
        last = line_no == len(rows)
        problem = None
        if len(row) != len(header):
            problem = f"expected {len(header)} fields, got {len(row)}"
        else:
            try:
                values = [int(row[0]), float(row[1]), float(row[2])]
            except ValueError as err:
                problem = str(err)
            else:
                missing = [r for r in row[-len(meta.cameras) :] if not (root / r).is_file()]
                if missing:
                    problem = f"image(s) {missing} not found"
        if problem is None:
            good.append((values, row[-len(meta.cameras) :]))
        elif last:
            notes.append(f"{path}: line {line_no}: skipped the unfinished last frame ({problem})")
        else:
            raise SessionError(f"{path}: line {line_no}: {problem}")
    frame = np.array([v[0] for v, _ in good], dtype=int)
    time_s = np.array([v[1] for v, _ in good], dtype=float)
    host = np.array([v[2] for v, _ in good], dtype=float)
    images = {c: [paths[i] for _, paths in good] for i, c in enumerate(meta.cameras)}
    return Session(root, meta, frame, time_s, host, images, notes)


def now_iso() -> str:
    """The current local time, ISO 8601 with seconds."""
    return datetime.datetime.now().astimezone().isoformat(timespec="seconds")
