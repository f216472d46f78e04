"""Pairing frames of several cameras by capture time stamp.

Live (one thread per camera) or from recordings.
"""

from __future__ import annotations

import contextlib
import math
import threading
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field

from voke.geometry import Intrinsics
from voke.sources.frames import (
    CameraFrame,
    CameraReader,
    CameraTimeoutError,
    Pacer,
    PairingError,
    SourceBase,
    SourceError,
    StereoFrame,
)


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
        self._pacer = Pacer(rate_hz)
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
