"""What every source hands out: frame pairs, one camera's frames, the protocols and errors.

A :class:`FrameSource` produces :class:`StereoFrame` s (one synchronised image per camera, with
capture stamps and, for the simulator and dataset replay, :class:`GroundTruth`). A
:class:`CameraReader` produces one camera's :class:`CameraFrame` s; :mod:`voke.sources.pairing`
pairs them. :class:`SourceBase` is the plumbing the sources share (context manager, iteration,
sequence numbers) and :class:`Pacer` releases frames at a rate on the host clock.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import cv2
import numpy as np

from voke.geometry import Intrinsics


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


class Pacer:
    """Releases ticks at ``rate_hz`` on the host clock, never in a burst after a delay.

    Args:
        rate_hz: ticks per second, or None for no pacing (``wait()`` returns at once).
    """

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


def to_rgb(image: np.ndarray) -> np.ndarray:
    """An OpenCV image as RGB: (H, W) grey or (H, W, 3) BGR uint8 -> (H, W, 3) uint8 RGB."""
    if image.ndim == 2:
        return cv2.cvtColor(image, cv2.COLOR_GRAY2RGB)
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
