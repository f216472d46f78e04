"""The mocap side of ``voke record``: the stream protocol, its CSV writer and two streams.

A :class:`MocapStream` is polled once per frame pair; :class:`MocapCsvWriter` appends its samples
to the session's mocap.csv (flushed as they arrive) beside its column map. The simulated rig
stands in for the mocap system (:class:`SimMocapStream`: its exact backbone carries virtual
marker rings, :func:`sim_marker_config`); the Qualisys stream (optional extra ``qualisys``,
package ``qtm-rt``) is a thin adapter (:class:`QtmStream`) whose packets
:func:`sample_from_qtm_packet` converts, so everything behind it is the code that the simulated
stand-in and the tests drive.
"""

from __future__ import annotations

import csv
import math
import os
import queue
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, Protocol

import numpy as np
import yaml

from voke.config import ConfigError, RobotConfig, config_to_dict
from voke.data.mocap import BodyColumns, CsvColumnMap, MarkerColumns
from voke.data.rings import MarkerConfig, RingConfig
from voke.io import atomic_write_text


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
