"""Frame sources: synchronised camera pairs with capture time stamps, live or replayed.

Every source implements :class:`FrameSource`: ``read()`` blocks until the next synchronised pair
and returns a :class:`StereoFrame` (or ``None`` when a finite source is exhausted); sources are
context managers and iterables::

    with SimSource(robot, rig, board, rate_hz=30) as source:
        for frame in source:               # StereoFrame
            frame.images["cam0"]           # (H, W, 3) uint8 RGB
            frame.stamps_s["cam0"]         # capture time stamp used for pairing, seconds
            frame.t_capture_s              # host wall clock (time.time()) of the capture
            frame.truth.keypoints          # (K, 3) metres, base frame (sim and dataset replay)

The sources:

* :class:`SimSource`: the simulated rig (:class:`voke.sim.rig.SimRig`) rendered in real time at
  a chosen rate (or as fast as it renders), with exact ground truth in every frame.
* :class:`DatasetSource`: replay of a VOKE dataset (format v1) with its ground truth.
* :class:`SyncedSource`: any set of per-camera :class:`CameraReader` s, paired by time stamp with
  a maximum skew (:class:`PairMatcher`). Live readers run in one thread each; a camera that stops
  delivering raises :class:`CameraTimeoutError` after ``timeout_s``, or is closed and reopened
  when ``reconnect`` is set. Readers: :class:`OpenCVCameraReader` (USB/UVC cameras by index or
  device path), :class:`VideoFileReader`, :class:`ImageFolderReader`, :class:`RealSenseReader`
  (``pyrealsense2``, the optional ``realsense`` extra).
* :func:`open_source` builds any of them from a spec string: ``sim``, ``dataset:DIR``,
  ``video:A,B``, ``images:DIR_A,DIR_B``, ``uvc:0,1`` (indices or device paths),
  ``realsense:SERIAL,SERIAL``.

Clocks: ``t_capture_s`` and the host times are ``time.time()`` seconds, so that other processes
(UDP receivers) can compare them with their own clock. ``stamps_s`` are on the source's clock:
the host clock for live cameras and the simulator, the recorded time for files and datasets.

Images are always RGB, uint8, (H, W, 3).
"""

from __future__ import annotations

import contextlib
import math
import os
import threading
import time
from collections import deque
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol, runtime_checkable

import cv2
import numpy as np

from voke.config import BoardConfig, LiveConfig, RigConfig, RobotConfig
from voke.geometry import Intrinsics

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


class SourceError(RuntimeError):
    """A source cannot be opened or stopped working."""


class CameraTimeoutError(SourceError):
    """A camera delivered no frame within the timeout.

    Attributes:
        camera: the camera's name.
        silent_s: how long it has delivered nothing, seconds.
    """

    def __init__(self, message: str, camera: str, silent_s: float) -> None:
        super().__init__(message)
        self.camera = camera
        self.silent_s = silent_s


class PairingError(SourceError):
    """Every camera delivers, but no frames lie within the pairing skew of each other."""


# --------------------------------------------------------------------------------------------
# Frames
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class GroundTruth:
    """What the robot really looked like in a frame pair (base frame, metres, radians).

    Attributes:
        keypoints: (K, 3) key points; NaN where unknown.
        pcc: (n, 2) kappa (1/m), phi (rad) per section, or (n, 3) with the length; None if absent.
        T_base_cam: ``{camera: (4, 4)}`` camera poses (simulator only).
        tag_corners_px: ``{camera: {tag id: (4, 2)}}`` projected tag corners, OpenCV pixel
            convention (simulator only).
    """

    keypoints: np.ndarray
    pcc: np.ndarray | None = None
    T_base_cam: dict[str, np.ndarray] | None = None
    tag_corners_px: dict[str, dict[int, np.ndarray]] | None = None


@dataclass
class StereoFrame:
    """One synchronised set of images (two cameras in VOKE).

    Attributes:
        seq: sequence number given by the source, 0, 1, 2, ... (gaps never occur; frames the
            matcher discards never get one).
        images: ``{camera: (H, W, 3) uint8 RGB}``.
        stamps_s: ``{camera: capture time stamp, seconds}`` on the source's clock (host clock for
            live cameras and the simulator, recorded time for files and datasets).
        t_capture_s: host wall-clock time (``time.time()``) of the capture: the earliest host
            capture time of the cameras for live sources, the time the pair was read for replays.
            Capture-to-estimate latency is measured from here.
        truth: ground truth, when the source knows it (simulator, dataset replay).
        index: position in the recording (dataset row, video frame), None for live cameras.
        time_s: simulated or recorded time of the pair, seconds (None for live cameras).
    """

    seq: int
    images: dict[str, np.ndarray]
    stamps_s: dict[str, float]
    t_capture_s: float
    truth: GroundTruth | None = None
    index: int | None = None
    time_s: float | None = None

    @property
    def camera_names(self) -> tuple[str, ...]:
        return tuple(self.images)

    @property
    def skew_s(self) -> float:
        """Largest difference between the cameras' capture stamps, seconds."""
        stamps = list(self.stamps_s.values())
        return float(max(stamps) - min(stamps))


@runtime_checkable
class FrameSource(Protocol):
    """A producer of synchronised frame pairs.

    Attributes:
        camera_names: the cameras, in the order the network expects them.
        intrinsics: ``{camera: Intrinsics}`` when known (simulator, rig config, RealSense
            factory calibration), else None.
    """

    camera_names: tuple[str, ...]

    @property
    def intrinsics(self) -> dict[str, Intrinsics] | None: ...

    def read(self) -> StereoFrame | None:
        """Block until the next pair; None when a finite source is exhausted.

        Raises:
            CameraTimeoutError: a live camera delivered nothing for the source's timeout.
            SourceError: a camera failed.
        """
        ...

    def close(self) -> None:
        """Release cameras, files and threads (idempotent)."""
        ...

    def __enter__(self) -> FrameSource: ...

    def __exit__(self, *exc) -> None: ...

    def __iter__(self) -> Iterator[StereoFrame]: ...


class SourceBase:
    """Shared plumbing of the sources: context manager, iteration, sequence numbers."""

    camera_names: tuple[str, ...] = ()

    def __init__(self) -> None:
        self._seq = 0

    @property
    def intrinsics(self) -> dict[str, Intrinsics] | None:
        return None

    def _next_seq(self) -> int:
        seq = self._seq
        self._seq += 1
        return seq

    def read(self) -> StereoFrame | None:  # pragma: no cover - every source overrides it
        raise NotImplementedError

    def close(self) -> None:
        """Release resources (nothing to release here)."""

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __iter__(self) -> Iterator[StereoFrame]:
        while True:
            frame = self.read()
            if frame is None:
                return
            yield frame


class _Pacer:
    """Releases ticks at ``rate_hz`` on the host clock, never in a burst after a delay."""

    def __init__(self, rate_hz: float | None) -> None:
        if rate_hz is not None and rate_hz <= 0:
            raise ValueError(f"rate_hz must be > 0 or None, got {rate_hz}")
        self.period_s = None if rate_hz is None else 1.0 / rate_hz
        self._next = None

    def wait(self) -> None:
        if self.period_s is None:
            return
        now = time.perf_counter()
        if self._next is None:
            self._next = now
        if self._next > now:
            time.sleep(self._next - now)
        # A late tick moves the schedule instead of releasing a burst of catch-up ticks.
        self._next = max(self._next, now) + self.period_s


# --------------------------------------------------------------------------------------------
# The simulated rig
# --------------------------------------------------------------------------------------------


class SimSource(SourceBase):
    """The simulated rig as a live source, with exact ground truth in every frame.

    With ``realtime`` the robot moves in real time: frames are scheduled at ``rate_hz`` on the
    host clock and each shows the robot at the wall-clock time since the first frame (when
    rendering is slower than the rate, frames come as fast as they render and show the robot
    where it is by then). Without ``realtime`` frame ``i`` shows the robot at ``i / rate_hz``
    and comes as fast as it renders (deterministic, for tests and datasets). The capture stamp
    is the time the rendering finished (like a camera's arrival time): software rendering takes
    tens of milliseconds of this machine's CPU, which a real camera does not.

    MuJoCo's OpenGL context belongs to the thread that renders first: read (and close) the
    source from one thread (the pipeline's capture thread does both).

    Args:
        robot, rig, board: the simulated scene (ignored when ``sim`` is given).
        options: rendering options (``voke.sim.rig.SimOptions``), ignored when ``sim`` is given.
        rate_hz: frame rate, Hz.
        realtime: pace frames on the host clock (see above).
        frames: stop after this many frames (None: never).
        start_time_s: simulated time of the first frame.
        sim: an existing :class:`voke.sim.rig.SimRig` to render with (not closed by this
            source); its cameras may be moved between reads with ``source.sim.nudge_camera``.
    """

    def __init__(
        self,
        robot: RobotConfig | None = None,
        rig: RigConfig | None = None,
        board: BoardConfig | None = None,
        options=None,
        rate_hz: float = 30.0,
        realtime: bool = True,
        frames: int | None = None,
        start_time_s: float = 0.0,
        sim=None,
    ) -> None:
        super().__init__()
        if rate_hz <= 0:
            raise ValueError(f"rate_hz must be > 0, got {rate_hz}")
        if sim is None:
            if robot is None or rig is None or board is None:
                raise ValueError("SimSource needs robot, rig and board, or an existing sim")
            from voke.sim.rig import SimRig

            sim = SimRig(robot, rig, board, options)
            self._owns_sim = True
        else:
            self._owns_sim = False
        self.sim = sim
        self.camera_names = tuple(sim.camera_names)
        self.rate_hz = float(rate_hz)
        self.realtime = realtime
        self.frames = frames
        self.start_time_s = float(start_time_s)
        self._pacer = _Pacer(rate_hz if realtime else None)
        self._t0: float | None = None

    @property
    def intrinsics(self) -> dict[str, Intrinsics]:
        return dict(self.sim.intrinsics)

    def read(self) -> StereoFrame | None:
        if self.frames is not None and self._seq >= self.frames:
            return None
        self._pacer.wait()
        t_host = time.time()
        if self.realtime:
            if self._t0 is None:
                self._t0 = t_host
            t_sim = self.start_time_s + (t_host - self._t0)
        else:
            t_sim = self.start_time_s + self._seq / self.rate_hz
        rendered = self.sim.render(t_sim)
        t_ready = time.time()  # like a camera's arrival time: the image exists from now on
        truth = GroundTruth(
            keypoints=rendered.keypoints,
            pcc=np.column_stack([rendered.kappa, rendered.phi]),
            T_base_cam=rendered.T_base_cam,
            tag_corners_px=rendered.tag_corners_px,
        )
        return StereoFrame(
            seq=self._next_seq(),
            images=rendered.images,
            stamps_s=dict.fromkeys(self.camera_names, t_ready),
            t_capture_s=t_ready,
            truth=truth,
            time_s=t_sim,
        )

    def close(self) -> None:
        if self._owns_sim and self.sim is not None:
            self.sim.close()
        self._owns_sim = False


# --------------------------------------------------------------------------------------------
# Dataset replay
# --------------------------------------------------------------------------------------------


class DatasetSource(SourceBase):
    """Replay a VOKE dataset (format v1) with its ground truth.

    Args:
        root: the dataset folder.
        rate_hz: replay rate in Hz; ``None`` replays as fast as the consumer reads; ``"recorded"``
            keeps the recorded time stamps' spacing.
        split: only the rows of this split (``train``, ``val``, ``test``), or all rows.
        loop: start again after the last row (never exhausted).
        frames: stop after this many frames (None: at the end, or never with ``loop``).
    """

    def __init__(
        self,
        root: str | os.PathLike,
        rate_hz: float | str | None = None,
        split: str | None = None,
        loop: bool = False,
        frames: int | None = None,
    ) -> None:
        from voke.data.dataset import read_dataset

        super().__init__()
        self.dataset = read_dataset(root)
        rows = np.arange(len(self.dataset))
        if split is not None:
            if self.dataset.split is None:
                raise ValueError(f"{root}: has no split column, cannot replay split {split!r}")
            rows = rows[self.dataset.split == split]
        if len(rows) == 0:
            raise ValueError(f"{root}: no frames to replay (split {split!r})")
        self.rows = rows
        self.camera_names = tuple(self.dataset.meta.cameras)
        self.loop = loop
        self.frames = frames
        self._recorded = rate_hz == "recorded"
        if isinstance(rate_hz, str) and not self._recorded:
            raise ValueError(f"rate_hz must be a number, None or 'recorded', got {rate_hz!r}")
        self._pacer = _Pacer(None if self._recorded else rate_hz)
        self._pos = 0
        self._t0_host: float | None = None
        self._t0_rec = 0.0

    @property
    def intrinsics(self) -> dict[str, Intrinsics] | None:
        rig = self.dataset.meta.rig
        if rig is None:
            return None
        try:
            return {name: Intrinsics.from_config(rig.camera(name)) for name in self.camera_names}
        except (KeyError, OSError, ValueError):
            return None

    def _wait_recorded(self, t_rec: float) -> None:
        now = time.perf_counter()
        if self._t0_host is None:
            self._t0_host, self._t0_rec = now, t_rec
        due = self._t0_host + (t_rec - self._t0_rec)
        if due > now:
            time.sleep(due - now)

    def read(self) -> StereoFrame | None:
        if self.frames is not None and self._seq >= self.frames:
            return None
        if self._pos >= len(self.rows):
            if not self.loop:
                return None
            self._pos, self._t0_host = 0, None
        i = int(self.rows[self._pos])
        self._pos += 1
        ds = self.dataset
        t_rec = float(ds.time_s[i])
        if self._recorded:
            self._wait_recorded(t_rec)
        else:
            self._pacer.wait()
        images = {cam: ds.load_image(cam, i) for cam in self.camera_names}
        truth = GroundTruth(
            keypoints=ds.keypoints[i].copy(), pcc=None if ds.pcc is None else ds.pcc[i].copy()
        )
        return StereoFrame(
            seq=self._next_seq(),
            images=images,
            stamps_s=dict.fromkeys(self.camera_names, t_rec),
            t_capture_s=time.time(),
            truth=truth,
            index=int(ds.frame[i]),
            time_s=t_rec,
        )


# --------------------------------------------------------------------------------------------
# Per-camera readers and pairing by time stamp
# --------------------------------------------------------------------------------------------


@dataclass
class CameraFrame:
    """One image from one camera.

    Attributes:
        image: (H, W, 3) uint8 RGB.
        stamp_s: capture time stamp used for pairing, seconds (device or recorded clock); None
            or NaN when the camera gave none (such frames are discarded by the matcher).
        t_host_s: host wall-clock time (``time.time()``) when the frame arrived.
        index: position in a recording, or None.
    """

    image: np.ndarray
    stamp_s: float | None
    t_host_s: float
    index: int | None = None


class CameraReader(Protocol):
    """One camera (or one camera's recording).

    ``read()`` returns the next :class:`CameraFrame`, or None when no frame is available: the
    end of a recording, or a live camera that failed to deliver (the live loop then retries, and
    reopens the reader after the timeout when ``reconnect`` is set). ``open()`` may be called
    again after ``close()``.
    """

    name: str
    description: str

    @property
    def intrinsics(self) -> Intrinsics | None: ...

    def open(self) -> None: ...

    def read(self) -> CameraFrame | None: ...

    def close(self) -> None: ...


@dataclass
class MatchStats:
    """Counts kept by :class:`PairMatcher`.

    Attributes:
        pairs: pairs returned.
        unmatched: ``{camera: frames discarded because no frame of the other cameras lay within
            the skew}``.
        no_stamp: ``{camera: frames discarded because they had no time stamp}``.
        overflow: ``{camera: frames discarded because the camera's buffer was full}``.
        stale: ``{camera: frames of complete pairs skipped because a newer pair was ready}``
            (live sources hand out the newest pair).
    """

    pairs: int = 0
    unmatched: dict[str, int] = field(default_factory=dict)
    no_stamp: dict[str, int] = field(default_factory=dict)
    overflow: dict[str, int] = field(default_factory=dict)
    stale: dict[str, int] = field(default_factory=dict)

    @property
    def dropped(self) -> int:
        """Every frame discarded, all cameras together."""
        counts = (self.unmatched, self.no_stamp, self.overflow, self.stale)
        return sum(sum(c.values()) for c in counts)


class PairMatcher:
    """Pairs frames of several cameras whose time stamps lie within ``max_skew_s``.

    Frames are pushed per camera in arrival order (time stamps increasing per camera). When
    every camera has a frame waiting, the oldest waiting frames form a pair if their stamps
    spread by at most ``max_skew_s``; otherwise the oldest of them can never be paired (every
    other camera's waiting frame, and everything after it, is later by more than the skew) and is
    discarded. Frames without a time stamp are discarded when pushed. Each camera buffers at most
    ``buffer_size`` frames; a full buffer discards its oldest frame.

    Args:
        cameras: camera names.
        max_skew_s: largest accepted spread of the stamps in a pair, seconds.
        buffer_size: frames waiting per camera.
    """

    def __init__(self, cameras: Sequence[str], max_skew_s: float, buffer_size: int = 8) -> None:
        if len(cameras) < 1 or len(set(cameras)) != len(cameras):
            raise ValueError(f"expected distinct camera names, got {list(cameras)}")
        if max_skew_s < 0:
            raise ValueError(f"max_skew_s must be >= 0, got {max_skew_s}")
        if buffer_size < 1:
            raise ValueError(f"buffer_size must be >= 1, got {buffer_size}")
        self.cameras = tuple(cameras)
        self.max_skew_s = float(max_skew_s)
        self.buffer_size = buffer_size
        self._waiting: dict[str, deque[CameraFrame]] = {c: deque() for c in self.cameras}
        self.stats = MatchStats(
            unmatched=dict.fromkeys(self.cameras, 0),
            no_stamp=dict.fromkeys(self.cameras, 0),
            overflow=dict.fromkeys(self.cameras, 0),
            stale=dict.fromkeys(self.cameras, 0),
        )

    def waiting(self, camera: str) -> int:
        """Frames of ``camera`` waiting for a partner."""
        return len(self._waiting[camera])

    def push(self, camera: str, frame: CameraFrame) -> None:
        """Add a frame of ``camera``."""
        if camera not in self._waiting:
            raise KeyError(f"unknown camera {camera!r} (cameras: {self.cameras})")
        if frame.stamp_s is None or not math.isfinite(frame.stamp_s):
            self.stats.no_stamp[camera] += 1
            return
        queue = self._waiting[camera]
        if len(queue) >= self.buffer_size:
            queue.popleft()
            self.stats.overflow[camera] += 1
        queue.append(frame)

    def pop_pair(self) -> dict[str, CameraFrame] | None:
        """The next matched pair ``{camera: CameraFrame}``, or None until one is complete."""
        while all(self._waiting[c] for c in self.cameras):
            heads = {c: self._waiting[c][0] for c in self.cameras}
            stamps = {c: f.stamp_s for c, f in heads.items()}
            oldest = min(stamps, key=stamps.get)
            if max(stamps.values()) - stamps[oldest] <= self.max_skew_s:
                for c in self.cameras:
                    self._waiting[c].popleft()
                self.stats.pairs += 1
                return heads
            self._waiting[oldest].popleft()
            self.stats.unmatched[oldest] += 1
        return None


class SyncedSource(SourceBase):
    """Pairs of frames from per-camera readers, matched by time stamp.

    Live mode (``live=True``, cameras): each reader runs in its own thread and pushes frames into a
    :class:`PairMatcher`; ``read()`` waits for a pair and returns the newest complete one (older
    complete pairs are skipped and counted in ``matcher.stats.stale``). When every camera
    delivers but no pair forms within ``timeout_s`` (unsynchronised cameras further apart than
    the skew), ``read()`` raises :class:`PairingError`. A camera that delivers no frame
    for ``timeout_s`` makes ``read()`` raise :class:`CameraTimeoutError`, or, with
    ``reconnect``, is closed and reopened by its thread (repeatedly, until it delivers again).
    Recording mode (``live=False``, files): readers are read in turn as pairs need them, and the
    source ends when any recording ends; ``rate_hz`` paces the pairs (None: as fast as read).

    Args:
        readers: one reader per camera, in camera order.
        max_skew_s: largest accepted spread of capture stamps in a pair, seconds.
        timeout_s: live mode: seconds without a frame before a camera counts as stopped.
        reconnect: live mode: reopen a stopped camera instead of raising.
        live: threaded live mode (True) or recording mode (False).
        rate_hz: recording mode: pairs per second, or None.
        buffer_size: frames waiting per camera (live mode drops the oldest beyond it).
    """

    def __init__(
        self,
        readers: Sequence[CameraReader],
        max_skew_s: float = 0.010,
        timeout_s: float = 2.0,
        reconnect: bool = False,
        live: bool = True,
        rate_hz: float | None = None,
        buffer_size: int = 4,
    ) -> None:
        super().__init__()
        if timeout_s <= 0:
            raise ValueError(f"timeout_s must be > 0, got {timeout_s}")
        self.readers = list(readers)
        self.camera_names = tuple(r.name for r in self.readers)
        self.matcher = PairMatcher(self.camera_names, max_skew_s, buffer_size)
        self.timeout_s = float(timeout_s)
        self.reconnect = reconnect
        self.live = live
        self.reconnects = dict.fromkeys(self.camera_names, 0)
        self._pacer = _Pacer(rate_hz)
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._errors: dict[str, BaseException] = {}
        self._last_frame: dict[str, float] = {}
        self._last_stamp: dict[str, float | None] = {}
        self._last_pair = 0.0
        self._started = False
        self._closed = False

    @property
    def intrinsics(self) -> dict[str, Intrinsics] | None:
        intr = {r.name: r.intrinsics for r in self.readers}
        return None if any(v is None for v in intr.values()) else intr

    def open(self) -> None:
        """Open every reader (and start the live threads); ``read()`` calls it when needed."""
        if self._started:
            return
        opened = []
        try:
            for reader in self.readers:
                reader.open()
                opened.append(reader)
        except BaseException:
            for reader in opened:
                reader.close()
            raise
        self._started = True
        now = time.perf_counter()
        self._last_frame = dict.fromkeys(self.camera_names, now)
        self._last_pair = now
        if self.live:
            for reader in self.readers:
                thread = threading.Thread(
                    target=self._camera_loop,
                    args=(reader,),
                    name=f"voke-cam-{reader.name}",
                    daemon=True,
                )
                thread.start()
                self._threads.append(thread)

    def _camera_loop(self, reader: CameraReader) -> None:
        """Live mode: read one camera until stopped; reopen it on timeout with ``reconnect``."""
        try:
            while not self._stop.is_set():
                frame = reader.read()
                now = time.perf_counter()
                if frame is not None:
                    with self._cond:
                        self._last_frame[reader.name] = now
                        self._last_stamp[reader.name] = frame.stamp_s
                        self.matcher.push(reader.name, frame)
                        self._cond.notify_all()
                    continue
                silent_s = now - self._last_frame[reader.name]
                if self.reconnect and silent_s > self.timeout_s:
                    reader.close()
                    # Still gone: try again after the next timeout.
                    with contextlib.suppress(SourceError, OSError):
                        reader.open()
                    with self._cond:
                        self.reconnects[reader.name] += 1
                        self._last_frame[reader.name] = time.perf_counter()
                        # no pair can form until the reopened camera delivers again: restart
                        # the clock of the unsynchronised-cameras check
                        self._last_pair = max(self._last_pair, self._last_frame[reader.name])
                else:
                    self._stop.wait(min(0.005, self.timeout_s / 10))
        except BaseException as err:  # handed to read(), which raises it in the caller
            with self._cond:
                self._errors[reader.name] = err
                self._cond.notify_all()

    def _make_frame(self, pair: dict[str, CameraFrame]) -> StereoFrame:
        first = pair[self.camera_names[0]]
        stamps = {c: float(f.stamp_s) for c, f in pair.items()}
        return StereoFrame(
            seq=self._next_seq(),
            images={c: f.image for c, f in pair.items()},
            stamps_s=stamps,
            t_capture_s=min(f.t_host_s for f in pair.values()),
            index=first.index,
            time_s=None if self.live else stamps[self.camera_names[0]],
        )

    def _read_live(self) -> StereoFrame:
        with self._cond:
            while True:
                if self._errors:
                    name, err = next(iter(self._errors.items()))
                    raise SourceError(f"camera {name!r} failed: {err!r}") from err
                pair = self.matcher.pop_pair()
                if pair is not None:
                    # Hand out the newest complete pair: older ones would only add latency.
                    while (newer := self.matcher.pop_pair()) is not None:
                        for camera in self.camera_names:
                            self.matcher.stats.stale[camera] += 1
                        pair = newer
                    self._last_pair = time.perf_counter()
                    return self._make_frame(pair)
                now = time.perf_counter()
                silent = {n: now - t for n, t in self._last_frame.items()}
                if not self.reconnect:
                    for reader in self.readers:
                        if silent[reader.name] > self.timeout_s:
                            raise CameraTimeoutError(
                                f"camera {reader.name!r} ({reader.description}) delivered no "
                                f"frame for {silent[reader.name]:.1f} s (timeout "
                                f"{self.timeout_s:g} s); check its cable, or set reconnect to "
                                f"reopen it",
                                camera=reader.name,
                                silent_s=silent[reader.name],
                            )
                unpaired_s = now - self._last_pair
                if unpaired_s > self.timeout_s and max(silent.values()) < self.timeout_s:
                    stamps = ", ".join(f"{n} {t:.4f} s" for n, t in self._last_stamp.items())
                    raise PairingError(
                        f"every camera delivers, but no frames lay within "
                        f"{self.matcher.max_skew_s * 1e3:g} ms of each other for "
                        f"{unpaired_s:.1f} s (latest stamps: {stamps}; frames without a "
                        f"partner: {self.matcher.stats.unmatched}); synchronise the cameras or "
                        f"raise max_pair_skew_s (free-running cameras need at least half a "
                        f"frame period)"
                    )
                self._cond.wait(min(0.05, self.timeout_s / 4))

    def _read_recording(self) -> StereoFrame | None:
        while True:
            pair = self.matcher.pop_pair()
            if pair is not None:
                self._pacer.wait()
                frame = self._make_frame(pair)
                frame.t_capture_s = time.time()
                return frame
            for reader in self.readers:
                if self.matcher.waiting(reader.name) == 0:
                    camera_frame = reader.read()
                    if camera_frame is None:
                        return None
                    self.matcher.push(reader.name, camera_frame)

    def read(self) -> StereoFrame | None:
        if self._closed:
            raise SourceError("the source is closed")
        self.open()
        return self._read_live() if self.live else self._read_recording()

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        for thread in self._threads:
            thread.join(timeout=max(1.0, self.timeout_s))
        for reader in self.readers:
            reader.close()


# --------------------------------------------------------------------------------------------
# Readers
# --------------------------------------------------------------------------------------------


def _to_rgb(image: np.ndarray) -> np.ndarray:
    if image.ndim == 2:
        return cv2.cvtColor(image, cv2.COLOR_GRAY2RGB)
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


class OpenCVCameraReader:
    """A USB (UVC) camera through OpenCV, by index (``0``) or device path (``/dev/video2``).

    Time stamps are the host clock when a frame arrived (UVC drivers give no reliable device
    clock through OpenCV). Any target ``cv2.VideoCapture`` accepts works the same way (a stream
    URL, or a video file read as if it were a camera).

    Args:
        name: camera name (``cam0``).
        target: device index, device path or URL.
        image_size: (width, height) to request, or None for the camera's default.
        fps: frame rate to request, or None.
        intrinsics: the camera's calibration, when known.
    """

    def __init__(
        self,
        name: str,
        target: int | str,
        image_size: tuple[int, int] | None = None,
        fps: float | None = None,
        intrinsics: Intrinsics | None = None,
    ) -> None:
        self.name = name
        self.target = target
        self.description = f"uvc:{target}"
        self.image_size = image_size
        self.fps = fps
        self._intrinsics = intrinsics
        self._cap: cv2.VideoCapture | None = None

    @property
    def intrinsics(self) -> Intrinsics | None:
        return self._intrinsics

    def open(self) -> None:
        cap = cv2.VideoCapture(self.target)
        if not cap.isOpened():
            raise SourceError(f"camera {self.name!r}: cannot open {self.description}")
        if self.image_size is not None:
            cap.set(cv2.CAP_PROP_FRAME_WIDTH, self.image_size[0])
            cap.set(cv2.CAP_PROP_FRAME_HEIGHT, self.image_size[1])
        if self.fps is not None:
            cap.set(cv2.CAP_PROP_FPS, self.fps)
        self._cap = cap

    def read(self) -> CameraFrame | None:
        if self._cap is None:
            return None
        ok, image = self._cap.read()
        t_host = time.time()
        if not ok or image is None:
            return None
        return CameraFrame(_to_rgb(image), t_host, t_host)

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None


class VideoFileReader:
    """A recorded video file; time stamps are the file's presentation times.

    Args:
        name: camera name.
        path: the video file.
        intrinsics: the recording camera's calibration, when known.
    """

    def __init__(self, name: str, path: str | os.PathLike, intrinsics: Intrinsics | None = None):
        self.name = name
        self.path = Path(path)
        self.description = f"video:{self.path}"
        self._intrinsics = intrinsics
        self._cap: cv2.VideoCapture | None = None
        self._index = 0

    @property
    def intrinsics(self) -> Intrinsics | None:
        return self._intrinsics

    def open(self) -> None:
        if not self.path.is_file():
            raise FileNotFoundError(f"camera {self.name!r}: video {self.path} not found")
        cap = cv2.VideoCapture(str(self.path))
        if not cap.isOpened():
            raise SourceError(f"camera {self.name!r}: cannot decode video {self.path}")
        self._cap, self._index = cap, 0

    def read(self) -> CameraFrame | None:
        if self._cap is None:
            return None
        ok, image = self._cap.read()
        if not ok or image is None:
            return None
        stamp = self._cap.get(cv2.CAP_PROP_POS_MSEC) / 1000.0
        frame = CameraFrame(_to_rgb(image), stamp, time.time(), self._index)
        self._index += 1
        return frame

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None


class ImageFolderReader:
    """A folder of images of one camera, read in file-name order.

    Time stamps are ``index / rate_hz`` (image folders carry no clock).

    Args:
        name: camera name.
        folder: the folder (png, jpg, bmp, tif files).
        rate_hz: the rate the images were taken at.
        intrinsics: the recording camera's calibration, when known.
    """

    def __init__(
        self,
        name: str,
        folder: str | os.PathLike,
        rate_hz: float = 30.0,
        intrinsics: Intrinsics | None = None,
    ) -> None:
        if rate_hz <= 0:
            raise ValueError(f"rate_hz must be > 0, got {rate_hz}")
        self.name = name
        self.folder = Path(folder)
        self.description = f"images:{self.folder}"
        self.rate_hz = float(rate_hz)
        self._intrinsics = intrinsics
        self._files: list[Path] = []
        self._index = 0

    @property
    def intrinsics(self) -> Intrinsics | None:
        return self._intrinsics

    def open(self) -> None:
        if not self.folder.is_dir():
            raise FileNotFoundError(f"camera {self.name!r}: image folder {self.folder} not found")
        files = sorted(p for p in self.folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not files:
            raise SourceError(
                f"camera {self.name!r}: no images ({', '.join(IMAGE_SUFFIXES)}) in {self.folder}"
            )
        self._files, self._index = files, 0

    def read(self) -> CameraFrame | None:
        if self._index >= len(self._files):
            return None
        path = self._files[self._index]
        image = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if image is None:
            raise SourceError(f"camera {self.name!r}: cannot decode image {path}")
        frame = CameraFrame(_to_rgb(image), self._index / self.rate_hz, time.time(), self._index)
        self._index += 1
        return frame

    def close(self) -> None:
        self._files = []


def _import_pyrealsense():
    try:
        import pyrealsense2 as rs
    except ImportError as err:
        raise SourceError(
            "the RealSense source needs pyrealsense2, which is not installed; install the extra "
            "with: pip install 'voke[realsense]'"
        ) from err
    return rs


def intrinsics_from_realsense(rs_intrinsics) -> Intrinsics:
    """Convert ``pyrealsense2.intrinsics`` (factory calibration) to :class:`Intrinsics`.

    RealSense colour streams use the Brown-Conrady model with the same 5 coefficients as OpenCV
    (k1, k2, p1, p2, k3), and the same pixel convention (``ppx``, ``ppy`` with the top-left
    pixel centre at (0, 0)).
    """
    return Intrinsics(
        int(rs_intrinsics.width),
        int(rs_intrinsics.height),
        float(rs_intrinsics.fx),
        float(rs_intrinsics.fy),
        float(rs_intrinsics.ppx),
        float(rs_intrinsics.ppy),
        tuple(float(c) for c in rs_intrinsics.coeffs),
    )


class RealSenseReader:
    """The colour stream of an Intel RealSense camera, chosen by serial number.

    A thin adapter over ``pyrealsense2`` (optional extra ``realsense``). Time stamps are the
    frames' global-time-domain stamps (host clock, milliseconds, converted to seconds), so that
    two cameras' frames can be paired. After ``open()``, ``intrinsics`` holds the factory
    calibration of the colour stream at the chosen resolution.

    Args:
        name: camera name.
        serial: the camera's serial number.
        image_size: (width, height) of the colour stream.
        fps: frame rate of the colour stream.
        wait_timeout_s: longest wait for one frame inside ``read()``.
    """

    def __init__(
        self,
        name: str,
        serial: str,
        image_size: tuple[int, int] = (640, 480),
        fps: int = 30,
        wait_timeout_s: float = 0.5,
    ) -> None:
        self.name = name
        self.serial = serial
        self.description = f"realsense:{serial}"
        self.image_size = image_size
        self.fps = int(fps)
        self.wait_timeout_s = wait_timeout_s
        self._rs = None
        self._pipeline = None
        self._intrinsics: Intrinsics | None = None

    @property
    def intrinsics(self) -> Intrinsics | None:
        return self._intrinsics

    def open(self) -> None:
        rs = self._rs = _import_pyrealsense()
        config = rs.config()
        config.enable_device(self.serial)
        width, height = self.image_size
        config.enable_stream(rs.stream.color, width, height, rs.format.rgb8, self.fps)
        pipeline = rs.pipeline()
        try:
            profile = pipeline.start(config)
        except RuntimeError as err:
            raise SourceError(
                f"camera {self.name!r}: cannot start RealSense {self.serial} at {width}x{height} "
                f"{self.fps} Hz: {err}"
            ) from err
        stream = profile.get_stream(rs.stream.color).as_video_stream_profile()
        self._intrinsics = intrinsics_from_realsense(stream.get_intrinsics())
        self._pipeline = pipeline

    def read(self) -> CameraFrame | None:
        if self._pipeline is None:
            return None
        ok, frames = self._pipeline.try_wait_for_frames(int(self.wait_timeout_s * 1000))
        t_host = time.time()
        if not ok:
            return None
        color = frames.get_color_frame()
        if not color:
            return None
        image = np.asanyarray(color.get_data()).copy()
        domain = color.get_frame_timestamp_domain()
        stamp = (
            color.get_timestamp() / 1000.0
            if domain == self._rs.timestamp_domain.global_time
            else t_host
        )
        return CameraFrame(image, stamp, t_host)

    def close(self) -> None:
        if self._pipeline is not None:
            try:
                self._pipeline.stop()
            finally:
                self._pipeline = None


# --------------------------------------------------------------------------------------------
# Source specs
# --------------------------------------------------------------------------------------------

#: The spec prefixes :func:`open_source` understands.
SOURCE_KINDS = ("sim", "dataset", "video", "images", "uvc", "realsense")


def _split_targets(spec: str, kind: str, n_cameras: int) -> list[str]:
    targets = [t for t in spec.split(":", 1)[1].split(",") if t] if ":" in spec else []
    if len(targets) != n_cameras:
        raise ValueError(
            f"source {spec!r}: expected {n_cameras} comma-separated {kind} targets (one per "
            f"camera), got {len(targets)}"
        )
    return targets


def open_source(
    spec: str,
    *,
    camera_names: Sequence[str] = ("cam0", "cam1"),
    rig: RigConfig | None = None,
    rig_dir: str | os.PathLike = ".",
    robot: RobotConfig | None = None,
    board: BoardConfig | None = None,
    live: LiveConfig | None = None,
    rate_hz: float | None = None,
    frames: int | None = None,
    sim_options=None,
    realtime: bool = True,
) -> FrameSource:
    """Build a source from a spec string.

    Specs: ``sim``; ``dataset:DIR``; ``video:A,B``; ``images:DIR_A,DIR_B``; ``uvc:0,1`` (indices
    or device paths); ``realsense:SERIAL,SERIAL``. Targets are given in camera order.

    Args:
        spec: the source spec.
        camera_names: camera names for the file and camera sources (the rig's when given).
        rig: the rig (sim: required; cameras: image size and intrinsics when given).
        rig_dir: folder that relative calibration files of ``rig`` are resolved against.
        robot, board: the simulated scene (sim only).
        live: pairing skew, camera timeout and reconnect (defaults: ``LiveConfig()``).
        rate_hz: sim: frame rate (default 30); dataset, video, images: replay rate (default: as
            fast as read); cameras: the rate to request.
        frames: sim and dataset: stop after this many frames.
        sim_options: ``voke.sim.rig.SimOptions`` for the simulated rig.
        realtime: sim: pace frames on the host clock.

    Raises:
        ValueError: an unknown kind or the wrong number of targets.
    """
    live = live or LiveConfig()
    kind = spec.split(":", 1)[0]
    if kind not in SOURCE_KINDS:
        raise ValueError(f"unknown source {spec!r}: expected one of {', '.join(SOURCE_KINDS)}")
    if rig is not None:
        camera_names = rig.camera_names
    n = len(camera_names)
    if kind == "sim":
        if rig is None or robot is None or board is None:
            raise ValueError("source 'sim' needs a rig, a robot and a board")
        return SimSource(
            robot,
            rig,
            board,
            sim_options,
            rate_hz=rate_hz or 30.0,
            realtime=realtime,
            frames=frames,
        )
    if kind == "dataset":
        root = spec.split(":", 1)[1] if ":" in spec else ""
        if not root:
            raise ValueError(f"source {spec!r}: expected dataset:DIR")
        return DatasetSource(root, rate_hz=rate_hz, frames=frames)

    def intr(name: str) -> Intrinsics | None:
        return None if rig is None else Intrinsics.from_config(rig.camera(name), rig_dir)

    def size(name: str) -> tuple[int, int] | None:
        return None if rig is None else tuple(rig.camera(name).image_size)

    targets = _split_targets(spec, kind, n)
    readers: list[CameraReader]
    if kind == "video":
        readers = [VideoFileReader(c, t, intr(c)) for c, t in zip(camera_names, targets)]
        return SyncedSource(readers, live.max_pair_skew_s, live=False, rate_hz=rate_hz)
    if kind == "images":
        readers = [
            ImageFolderReader(c, t, intrinsics=intr(c)) for c, t in zip(camera_names, targets)
        ]
        return SyncedSource(readers, live.max_pair_skew_s, live=False, rate_hz=rate_hz)
    if kind == "uvc":
        readers = [
            OpenCVCameraReader(c, int(t) if t.isdigit() else t, size(c), rate_hz, intr(c))
            for c, t in zip(camera_names, targets)
        ]
    else:  # realsense
        readers = [
            RealSenseReader(c, t, size(c) or (640, 480), int(rate_hz or 30))
            for c, t in zip(camera_names, targets)
        ]
    return SyncedSource(
        readers, live.max_pair_skew_s, live.camera_timeout_s, live.reconnect, live=True
    )


__all__ = [
    "SOURCE_KINDS",
    "CameraFrame",
    "CameraReader",
    "CameraTimeoutError",
    "DatasetSource",
    "FrameSource",
    "GroundTruth",
    "ImageFolderReader",
    "MatchStats",
    "OpenCVCameraReader",
    "PairMatcher",
    "PairingError",
    "RealSenseReader",
    "SimSource",
    "SourceBase",
    "SourceError",
    "StereoFrame",
    "SyncedSource",
    "VideoFileReader",
    "intrinsics_from_realsense",
    "open_source",
]
