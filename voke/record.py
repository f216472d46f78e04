"""``voke record``: record frame pairs (and the mocap stream) into a session folder.

A session folder, read by ``voke dataset import --session``::

    SESSION/
      session.yaml        format voke-session/1, source, cameras, image size, rate, clock, robot,
                          rig, the mocap files; rewritten (atomically) at the end with the counts
      frames.csv          frame, time_s, host_time_s, <cam>_stamp_s..., <cam>... (image paths)
      images/cam0/000000.png ...
      mocap.csv           frame, time_s (mocap clock), host_time_s (recorder clock), markers (m)
      mocap-columns.yaml  the column map of mocap.csv (voke.data.mocap.CsvColumnMap)
      markers.yaml        simulated source only: the simulated marker rings (with layouts)

Crash safety: each frame's images are written through a temporary file and a rename, then its
row is appended to frames.csv and flushed, so a killed recorder leaves every frame listed in
frames.csv readable (a partly written last line is skipped by the reader with a note). Mocap rows
are flushed as they arrive.

Clocks: ``time_s`` of frames.csv and ``host_time_s`` of mocap.csv are on the same clock, the
recorder's: the host wall clock (``time.time()``) for live cameras, the simulated time for the
simulated rig. The mocap's own ``time_s`` is on its clock (QTM's, or the simulated time plus
``--sim-mocap-offset`` for the simulated stand-in).

Sources come from :mod:`voke.sources` (``open_source`` specs). The simulated rig also
stands in for the mocap system: its exact backbone carries virtual marker rings
(:func:`sim_marker_config`). The Qualisys stream (optional extra ``qualisys``, package
``qtm-rt``) is a thin adapter (:class:`QtmStream`); everything behind it is the same code that
the simulated stand-in and the tests drive.
"""

from __future__ import annotations

import csv
import datetime
import math
import os
import queue
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Literal, Protocol

import numpy as np
import yaml

from voke.config import ConfigError, RigConfig, RobotConfig, config_from_dict, config_to_dict
from voke.data.mocap import BodyColumns, CsvColumnMap, MarkerColumns
from voke.data.rings import MarkerConfig, RingConfig
from voke.io import atomic_write_text

if TYPE_CHECKING:
    from voke.live.sinks.scene import RecordingScene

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


# --------------------------------------------------------------------------------------------
# Session frames
# --------------------------------------------------------------------------------------------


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


# --------------------------------------------------------------------------------------------
# Mocap stream
# --------------------------------------------------------------------------------------------


@dataclass
class MocapSample:
    """One sample of the mocap stream.

    Attributes:
        frame: the mocap's frame number.
        time_s: the mocap's own time of the sample, seconds.
        host_time_s: the recorder's clock when the sample arrived, seconds.
        markers_m: (M, 3) marker positions, metres, NaN where missing.
        bodies_T: (B, 4, 4) ``T_mocap_body``, NaN where not tracked.
    """

    frame: int
    time_s: float
    host_time_s: float
    markers_m: np.ndarray
    bodies_T: np.ndarray


class MocapStream(Protocol):
    """A live mocap stream: ``poll`` returns the samples that arrived since the last call."""

    marker_names: tuple[str, ...]
    body_names: tuple[str, ...]

    def poll(self, until_s: float) -> list[MocapSample]:
        """Samples that arrived since the last call.

        ``until_s``: the recorder's time of the latest camera frame; the simulated stream produces
        samples up to it.
        """
        ...

    def close(self) -> None: ...


def mocap_column_map(marker_names: Sequence[str], body_names: Sequence[str] = ()) -> CsvColumnMap:
    """The column map of a session's mocap.csv."""
    return CsvColumnMap(
        units="m",
        time_column="time_s",
        frame_column="frame",
        host_time_column="host_time_s",
        markers=tuple(MarkerColumns(n, (f"{n} x", f"{n} y", f"{n} z")) for n in marker_names),
        bodies=tuple(
            BodyColumns(n, (f"{n} x", f"{n} y", f"{n} z"), tuple(f"{n} q{a}" for a in "xyzw"))
            for n in body_names
        ),
    )


class MocapCsvWriter:
    """Appends mocap samples to a session's mocap.csv (flushed per batch).

    Also writes its column map beside it.
    """

    def __init__(
        self, path: str | os.PathLike, marker_names: Sequence[str], body_names: Sequence[str] = ()
    ) -> None:
        from scipy.spatial.transform import Rotation

        self._rotation = Rotation
        self.path = Path(path)
        self.columns = mocap_column_map(marker_names, body_names)
        self.columns_path = self.path.with_name(self.path.stem + "-columns.yaml")
        atomic_write_text(
            self.columns_path, yaml.safe_dump(config_to_dict(self.columns), sort_keys=False)
        )
        header = ["frame", "time_s", "host_time_s"]
        header += [c for m in self.columns.markers for c in m.columns]
        header += [c for b in self.columns.bodies for c in (*b.position, *b.quaternion_xyzw)]
        self._fh = self.path.open("w", newline="")
        self._csv = csv.writer(self._fh)
        self._csv.writerow(header)
        self._fh.flush()
        self.count = 0

    def add(self, samples: Sequence[MocapSample]) -> None:
        for s in samples:
            row = [s.frame, repr(float(s.time_s)), repr(float(s.host_time_s))]
            row += ["" if not np.isfinite(v) else repr(float(v)) for v in s.markers_m.ravel()]
            for T in s.bodies_T:
                if np.isfinite(T).all():
                    q = self._rotation.from_matrix(T[:3, :3]).as_quat()
                    row += [repr(float(v)) for v in (*T[:3, 3], *q)]
                else:
                    row += [""] * 7
            self._csv.writerow(row)
            self.count += 1
        if samples:
            self._fh.flush()

    def close(self) -> None:
        if not self._fh.closed:
            self._fh.flush()
            os.fsync(self._fh.fileno())
            self._fh.close()


def sim_marker_config(robot: RobotConfig) -> MarkerConfig:
    """Virtual marker rings of a simulated robot, with their exact layouts.

    Four markers on the board around the base (an irregular quadrilateral, radius about twice
    the body's), four around each section end in the end frame's x-y plane, 6 mm off the body
    surface, at uneven angles so that no ring is symmetric.
    """
    r_base = robot.diameter_m
    base_layout = tuple(
        (round(r * math.cos(a), 6), round(r * math.sin(a), 6), 0.002)
        for r, a in zip(
            (1.3 * r_base, 1.1 * r_base, 1.4 * r_base, 1.2 * r_base),
            np.radians([10.0, 100.0, 200.0, 290.0]),
        )
    )
    r_end = robot.diameter_m / 2 + 0.006
    end_angles = np.radians([0.0, 80.0, 180.0, 250.0])
    ends = []
    for i in range(robot.n_sections):
        names = tuple(f"s{i + 1} - {k + 1}" for k in range(4))
        layout = tuple(
            (round(r_end * math.cos(a), 6), round(r_end * math.sin(a), 6), 0.0) for a in end_angles
        )
        ends.append(RingConfig(markers=names, layout_m=layout))
    base = RingConfig(markers=tuple(f"base - {k + 1}" for k in range(4)), layout_m=base_layout)
    return MarkerConfig(name=f"{robot.name}-sim", ends=tuple(ends), base=base)


#: Where the simulated mocap system's world frame puts the robot's base (a lab-like pose).
SIM_T_MOCAP_BASE_XYZ_RPY = ((0.62, -0.35, 0.81), (0.05, -0.08, 2.1))


class SimMocapStream:
    """The simulated rig's exact backbone seen by a virtual mocap system.

    Samples come at ``rate_hz`` on the simulated time; the mocap clock runs ``clock_offset_s``
    ahead of the simulated (recorder) time, and samples arrive without delay.

    Args:
        sim: the :class:`voke.sim.rig.SimRig` (its robot, motion and backbone options).
        markers: the virtual rings (:func:`sim_marker_config`).
        rate_hz: mocap rate, Hz.
        clock_offset_s: mocap clock minus the recorder's clock, seconds.
        start_s: simulated time of the first sample.
    """

    def __init__(
        self,
        sim,
        markers: MarkerConfig,
        rate_hz: float = 100.0,
        clock_offset_s: float = 0.0,
        start_s: float = 0.0,
    ) -> None:
        from voke.geometry import T_from_xyz_rpy

        if rate_hz <= 0:
            raise ValueError(f"rate_hz must be > 0, got {rate_hz}")
        self.sim = sim
        self.markers = markers
        self.rate_hz = float(rate_hz)
        self.clock_offset_s = float(clock_offset_s)
        self.marker_names = markers.marker_names
        self.body_names: tuple[str, ...] = ()
        self.T_mocap_base = T_from_xyz_rpy(*SIM_T_MOCAP_BASE_XYZ_RPY)
        self._next = 0
        self._start = float(start_s)

    def markers_at(self, t_s: float) -> np.ndarray:
        """Marker positions (M, 3) in the mocap frame at simulated time ``t_s``."""
        from voke.geometry import transform_points
        from voke.sim.motion import backbone_frames

        robot = self.sim.robot
        lengths = np.asarray(robot.sections_m)
        T_ends = backbone_frames(
            self.sim.state_at(t_s), lengths, np.cumsum(lengths), self.sim.options.backbone
        )
        pts = [np.asarray(self.markers.base.layout_m)]
        for ring, T in zip(self.markers.ends, T_ends):
            pts.append(transform_points(T, np.asarray(ring.layout_m)))
        return transform_points(self.T_mocap_base, np.concatenate(pts))

    def poll(self, until_s: float) -> list[MocapSample]:
        out = []
        while self._start + self._next / self.rate_hz <= until_s + 1e-9:
            t = self._start + self._next / self.rate_hz
            out.append(
                MocapSample(
                    frame=self._next + 1,
                    time_s=t + self.clock_offset_s,
                    host_time_s=t,
                    markers_m=self.markers_at(t),
                    bodies_T=np.zeros((0, 4, 4)),
                )
            )
            self._next += 1
        return out

    def close(self) -> None:
        """Nothing to release."""


def sample_from_qtm_packet(
    packet, host_time_s: float, component: str, n_markers: int, n_bodies: int
) -> MocapSample:
    """Convert a ``qtm_rt`` data packet to a :class:`MocapSample`.

    QTM streams positions in millimetres with NaN for occluded markers and untracked bodies,
    ``packet.timestamp`` in microseconds and the 6DOF rotation as 9 floats, read here column by
    column (the order of QTM's ``Rot[0..8]``).
    """
    markers = np.full((n_markers, 3), np.nan)
    bodies = np.full((n_bodies, 4, 4), np.nan)
    if component == "3d":
        _, points = packet.get_3d_markers()
        for i, p in enumerate(points[:n_markers]):
            markers[i] = (p.x * 1e-3, p.y * 1e-3, p.z * 1e-3)
    else:
        _, rigid = packet.get_6d()
        for b, (pos, rot) in enumerate(rigid[:n_bodies]):
            if np.isfinite([pos.x, pos.y, pos.z]).all():
                bodies[b] = np.eye(4)
                bodies[b, :3, :3] = np.asarray(rot.matrix, dtype=float).reshape(3, 3).T
                bodies[b, :3, 3] = (pos.x * 1e-3, pos.y * 1e-3, pos.z * 1e-3)
    return MocapSample(
        int(packet.framenumber), packet.timestamp * 1e-6, host_time_s, markers, bodies
    )


class QtmStream:
    """The Qualisys QTM real-time stream (``qtm-rt``, optional extra ``qualisys``).

    A background thread runs qtm-rt's asyncio client, asks QTM for the labels of the 3D markers
    (or the 6DOF body names) and streams frames; each packet is stamped with ``time.time()`` on
    arrival and converted by :func:`sample_from_qtm_packet`.

    Args:
        host: QTM's address.
        component: ``3d`` (labelled markers) or ``6d`` (rigid bodies).
        timeout_s: how long to wait for the connection and the labels.
    """

    def __init__(self, host: str, component: Literal["3d", "6d"] = "3d", timeout_s: float = 10.0):
        try:
            import qtm_rt
        except ImportError as err:
            raise ConfigError(
                "--qtm needs the qtm-rt package: pip install 'voke[qualisys]'"
            ) from err
        if component not in ("3d", "6d"):
            raise ValueError(f"component must be '3d' or '6d', got {component!r}")
        self._qtm = qtm_rt
        self.host, self.component = host, component
        self.marker_names: tuple[str, ...] = ()
        self.body_names: tuple[str, ...] = ()
        self._queue: queue.Queue[MocapSample] = queue.Queue()
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._loop = None
        self._thread = threading.Thread(target=self._run, name="voke-qtm", daemon=True)
        self._thread.start()
        if not self._ready.wait(timeout_s):
            raise ConfigError(f"QTM at {host}: no connection within {timeout_s} s")
        if self._error is not None:
            raise ConfigError(f"QTM at {host}: {self._error}")

    def _run(self) -> None:
        import asyncio
        import xml.etree.ElementTree as ET

        async def main() -> None:
            conn = await self._qtm.connect(self.host)
            if conn is None:
                raise ConnectionError("cannot connect")
            xml = await conn.get_parameters(parameters=[self.component])
            root = ET.fromstring(xml)
            if self.component == "3d":
                self.marker_names = tuple(lab.findtext("Name") for lab in root.iter("Label"))
            else:
                self.body_names = tuple(e.findtext("Name") for e in root.iter("Body"))
            self._ready.set()

            def on_packet(packet) -> None:
                self._queue.put(
                    sample_from_qtm_packet(
                        packet, time.time(), self.component, len(self.marker_names),
                        len(self.body_names),
                    )
                )  # fmt: skip

            await conn.stream_frames(components=[self.component], on_packet=on_packet)

        self._loop = asyncio.new_event_loop()
        try:
            self._loop.run_until_complete(main())
            self._loop.run_forever()
        except BaseException as err:  # reported to the recorder thread
            self._error = err
            self._ready.set()

    def poll(self, until_s: float) -> list[MocapSample]:
        if self._error is not None:
            raise ConfigError(f"QTM at {self.host}: stream stopped: {self._error}")
        out = []
        while True:
            try:
                out.append(self._queue.get_nowait())
            except queue.Empty:
                return out

    def close(self) -> None:
        if self._loop is not None and self._loop.is_running():
            self._loop.call_soon_threadsafe(self._loop.stop)


# --------------------------------------------------------------------------------------------
# Recording
# --------------------------------------------------------------------------------------------


@dataclass
class RecordReport:
    """What a recording wrote."""

    root: Path
    frames: int
    dropped: int
    discarded_by_source: int
    mocap_samples: int
    duration_s: float

    def describe(self) -> str:
        return (
            f"{self.root}: {self.frames} frame pairs over {self.duration_s:.2f} s, {self.dropped} "
            f"dropped (gaps in the capture times), {self.discarded_by_source} discarded by the "
            f"source, {self.mocap_samples} mocap samples"
        )


def count_dropped(time_s: Sequence[float], rate_hz: float) -> int:
    """Frames missing between consecutive capture times at ``rate_hz``.

    A gap of g periods (rounded) misses g - 1 frames.
    """
    t = np.asarray(time_s, dtype=float)
    if len(t) < 2 or not rate_hz > 0:
        return 0
    gaps = np.round(np.diff(t) * rate_hz).astype(int)
    return int(np.clip(gaps - 1, 0, None).sum())


def record(
    source,
    out: str | os.PathLike,
    meta: SessionMeta,
    mocap: MocapStream | None = None,
    frames: int | None = None,
    duration_s: float | None = None,
    markers: MarkerConfig | None = None,
    progress: bool = True,
) -> RecordReport:
    """Record frame pairs from ``source`` and the ``mocap`` stream into a new session folder.

    ``source`` is a :class:`voke.sources.FrameSource`.

    Stops after ``frames`` pairs, after ``duration_s`` on the recorder's clock, when the source
    ends, or on Ctrl-C (the session is closed cleanly in every case).
    """
    from voke.progress import progress_bar

    root = Path(out)
    if mocap is not None:
        meta = replace(meta, mocap="mocap.csv", mocap_columns="mocap-columns.yaml")
    if markers is not None:
        meta = replace(meta, markers="markers.yaml")
    writer = SessionWriter(root, meta)
    if markers is not None:
        atomic_write_text(
            root / "markers.yaml", yaml.safe_dump(config_to_dict(markers), sort_keys=False)
        )
    mocap_writer = (
        MocapCsvWriter(root / "mocap.csv", mocap.marker_names, mocap.body_names) if mocap else None
    )
    times: list[float] = []
    bar = progress_bar(total=frames, desc="record", unit="frame", disable=not progress)
    try:
        while frames is None or writer.count < frames:
            frame = source.read()
            if frame is None:
                break
            t = frame.time_s if frame.time_s is not None else frame.t_capture_s
            if duration_s is not None and times and t - times[0] > duration_s:
                break
            writer.add(frame.images, t, frame.t_capture_s, frame.stamps_s)
            times.append(t)
            if mocap is not None:
                mocap_writer.add(mocap.poll(t))
            bar.update(1)
    except KeyboardInterrupt:
        pass
    finally:
        bar.close()
        matcher = getattr(source, "matcher", None)
        discarded = int(matcher.stats.dropped) if matcher is not None else 0
        n_mocap = 0
        if mocap_writer is not None:
            mocap_writer.close()
            n_mocap = mocap_writer.count
        dropped = count_dropped(times, meta.rate_hz)
        writer.close(dropped=dropped, discarded_by_source=discarded, mocap_samples=n_mocap)
    return RecordReport(
        root, writer.count, dropped, discarded, n_mocap, (times[-1] - times[0]) if times else 0.0
    )


def record_mcap(
    source,
    out: str | os.PathLike,
    rate_hz: float,
    keypoint_names: Sequence[str] | None = None,
    frames: int | None = None,
    duration_s: float | None = None,
    progress: bool = True,
    scene: RecordingScene | None = None,
) -> RecordReport:
    """Record frame pairs from ``source`` into one MCAP file (``voke record --format mcap``).

    Every camera's image as JPEG (``/<camera>/image``) and, when the source knows the ground truth
    (the simulator, a dataset replay), the true key points on their own topics, ``/voke/truth``
    and ``/voke/truth/keypoints`` (never ``/voke/estimate``: a recording and a live file overlay
    and are told apart by topic); with ``scene`` the cameras' calibrations, transforms, the
    truth drawn on the images and the metadata (see :mod:`voke.live.sinks.mcap`). Stamps are
    the capture times.

    Stops like :func:`record` (Ctrl-C, SIGTERM and SIGHUP included); the file is written as
    a hidden ``.NAME.partial`` and renamed into place when the recording ends.

    Raises:
        OSError: ``out`` exists (FileExistsError), is a folder or its folder does not exist;
            the message names ``--out``. Checked before the first frame is read.
    """
    from voke.live.sinks.base import check_recording_path
    from voke.live.sinks.mcap import MCAP_MAGIC, McapSink

    check_recording_path(out, False, MCAP_MAGIC, label=f"--out {out}")
    sink = McapSink(out, keypoint_names, images=True, scene=scene)
    return _record_frames(sink, source, out, rate_hz, frames, duration_s, progress)


def record_rosbag2(
    source,
    out: str | os.PathLike,
    rate_hz: float,
    keypoint_names: Sequence[str] | None = None,
    frames: int | None = None,
    duration_s: float | None = None,
    progress: bool = True,
    scene: RecordingScene | None = None,
) -> RecordReport:
    """Record frame pairs from ``source`` into a ROS 2 bag (``voke record --format rosbag2``).

    Every camera's image as ``sensor_msgs/msg/CompressedImage`` (JPEG) with its
    ``sensor_msgs/msg/CameraInfo`` when ``scene`` knows the camera, the transforms ``base`` ->
    camera on ``/tf``, and the true key points on ``/voke/truth/keypoints`` when the source knows
    them (see :mod:`voke.live.sinks.rosbag2`). Stamps are the capture times.

    Stops like :func:`record`; the bag is built in a hidden ``.NAME.partial`` folder and moved
    into place when the recording ends.

    Raises:
        OSError: ``out`` exists (FileExistsError) or its folder does not exist; the message
            names ``--out``. Checked before the first frame is read.
        ConfigError: the ``rosbags`` package is missing (``pip install 'voke[ros2]'``).
    """
    from voke.live.sinks.rosbag2 import Rosbag2Sink, check_bag_path

    check_bag_path(out, False, label=f"--out {out}")
    sink = Rosbag2Sink(out, keypoint_names, images=True, scene=scene)
    return _record_frames(sink, source, out, rate_hz, frames, duration_s, progress)


def _record_frames(
    sink, source, out: str | os.PathLike, rate_hz: float, frames, duration_s, progress: bool
) -> RecordReport:
    """Feed ``source``'s frame pairs to a recorder until a stop (see :func:`record`).

    Each pair goes to the recorder's ``write_scene``, ``write_truth`` (with ground truth) and
    ``write_images``; the recorder is closed at the end.
    """
    from voke.live.pipeline import Estimate
    from voke.progress import progress_bar

    times: list[float] = []
    bar = progress_bar(total=frames, desc="record", unit="frame", disable=not progress)
    try:
        while frames is None or len(times) < frames:
            frame = source.read()
            if frame is None:
                break
            t = frame.time_s if frame.time_s is not None else frame.t_capture_s
            if duration_s is not None and times and t - times[0] > duration_s:
                break
            # no estimate: the frame as one, with the capture time as its time and no key points
            as_estimate = Estimate(
                seq=frame.seq, t_capture_s=frame.t_capture_s, t_estimate_s=frame.t_capture_s,
                keypoints=None, truth=frame.truth, index=frame.index, time_s=frame.time_s,
                images=frame.images,
            )  # fmt: skip
            sink.write_scene(as_estimate)
            if frame.truth is not None:
                sink.write_truth(as_estimate)
            sink.write_images(as_estimate)
            times.append(t)
            bar.update(1)
    except KeyboardInterrupt:
        pass
    finally:
        bar.close()
        sink.close()
    matcher = getattr(source, "matcher", None)
    discarded = int(matcher.stats.dropped) if matcher is not None else 0
    return RecordReport(
        Path(out), len(times), count_dropped(times, rate_hz), discarded, 0,
        (times[-1] - times[0]) if times else 0.0,
    )  # fmt: skip


def now_iso() -> str:
    """The current local time, ISO 8601 with seconds."""
    return datetime.datetime.now().astimezone().isoformat(timespec="seconds")
