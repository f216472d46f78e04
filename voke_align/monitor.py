"""Realignment measurement off the UI thread: frames -> tags -> board pose -> comparison.

:class:`AlignmentMonitor` reads frame pairs from a :class:`~voke.sources.FrameSource` in a
background thread, detects each camera's tags (one worker thread per camera: pupil-apriltags
releases the GIL while it detects) and runs :func:`voke_align.realign.watch_rig`'s per-camera
step on every frame: a :class:`voke_align.realign.CameraWatch` per saved camera compares the
camera's pose with the reference on the tags both share and keeps its aligned state with
hysteresis, so the app and ``voke-align check --watch`` decide alike. A camera the reference
does not hold is only measured (:func:`voke_align.pose.measure_camera_pose`). The web app
(:mod:`voke_align.app`) reads :meth:`statuses`, which returns the latest :class:`CameraStatus`
of every camera, and :attr:`version`, which grows with each processed frame; the monitor has no
user interface of its own.

A camera that delivers nothing (the source times out or fails) shows as ``dropped`` and
recovers with its next frame; a camera that sees no board tag shows as ``no tags``.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Mapping
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np

from voke.board import board_corners_base
from voke.config import BoardConfig
from voke.geometry import Intrinsics, project_world_points
from voke.reference import Reference
from voke.sources import FrameSource, SourceError, StereoFrame
from voke_align.compare import PoseDelta, Tolerances
from voke_align.pose import (
    CameraPoseMeasurement,
    PoseError,
    PoseOptions,
    detect_board_tags,
    measure_camera_pose,
)
from voke_align.realign import CameraWatch, RigFrames
from voke_align.tags import DetectorSettings, TagDetection

#: What a camera's status panel shows.
CameraState = Literal["waiting", "dropped", "no tags", "measured", "aligned", "not aligned"]


@dataclass(frozen=True)
class CameraStatus:
    """The latest measurement of one camera.

    Attributes:
        name: the camera.
        state: ``waiting`` (no frame yet), ``dropped`` (no frames from the camera), ``no tags``
            (no board pose in the last frame), ``measured`` (a pose, no reference to compare
            with), ``aligned`` or ``not aligned``.
        message: why a camera is dropped or has no pose (empty otherwise).
        seq: sequence number of the frame measured, or None.
        t_capture_s: host capture time of that frame (``time.time()``), or None.
        image: (H, W, 3) uint8 RGB image of that frame, or None.
        detected_px: detected board-tag corners ``{id: (4, 2)}``, OpenCV pixel convention.
        saved_px: the board's corners projected through the reference pose ``{id: (4, 2)}``, or
            None without a reference.
        measurement: the camera pose measured from that frame (on the tags shared with the
            reference when there is one), or None.
        delta: the difference to the reference pose, or None.
        guidance: sentences for the operator, most important first.
        notes: sentences about the measurement (warnings, tags left out of the comparison).
        aligned: the hysteresis-filtered aligned state (False without a reference).
    """

    name: str
    state: CameraState
    message: str = ""
    seq: int | None = None
    t_capture_s: float | None = None
    image: np.ndarray | None = None
    detected_px: dict[int, np.ndarray] = field(default_factory=dict)
    saved_px: dict[int, np.ndarray] | None = None
    measurement: CameraPoseMeasurement | None = None
    delta: PoseDelta | None = None
    guidance: tuple[str, ...] = ()
    notes: tuple[str, ...] = ()
    aligned: bool = False

    @property
    def T_base_cam(self) -> np.ndarray | None:
        """(4, 4) measured camera pose in the base frame, or None."""
        return None if self.measurement is None else self.measurement.T_base_cam


def saved_corners_px(
    board: BoardConfig, T_base_camref: np.ndarray, intr: Intrinsics
) -> dict[int, np.ndarray]:
    """Where the reference pose puts each board tag's corners in the image.

    ``{id: (4, 2)}`` OpenCV pixels (NaN for corners behind the camera).
    """
    return {
        tag_id: project_world_points(corners, T_base_camref, intr)
        for tag_id, corners in board_corners_base(board).items()
    }


class AlignmentMonitor:
    """Measures every camera's pose continuously and compares it with the reference.

    Args:
        source: the frame source (read only by this monitor while it runs).
        board: the tag board.
        intrinsics: ``{camera: Intrinsics}`` (with distortion).
        reference: the saved poses, or None.
        tolerances: when a camera counts as aligned.
        detector: AprilTag detector settings.
        pose_options: board pose thresholds.
    """

    def __init__(
        self,
        source: FrameSource,
        board: BoardConfig,
        intrinsics: Mapping[str, Intrinsics],
        *,
        reference: Reference | None = None,
        tolerances: Tolerances | None = None,
        detector: DetectorSettings | None = None,
        pose_options: PoseOptions | None = None,
    ) -> None:
        self.source = source
        self.board = board
        self.intrinsics = dict(intrinsics)
        self.camera_names = tuple(source.camera_names)
        missing = [c for c in self.camera_names if c not in self.intrinsics]
        if missing:
            raise ValueError(f"no intrinsics for camera(s) {missing}; got {sorted(intrinsics)}")
        self.tolerances = tolerances or Tolerances()
        self.detector = detector or DetectorSettings()
        self.pose_options = pose_options or PoseOptions()
        self._lock = threading.Lock()
        self._changed = threading.Condition(self._lock)
        self._statuses = {c: CameraStatus(c, "waiting") for c in self.camera_names}
        self._version = 0
        #: While :meth:`collect` waits: per camera, the (image, detections) of each frame.
        self._collect: dict[str, list[tuple[np.ndarray, list[TagDetection]]]] | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._pool = ThreadPoolExecutor(len(self.camera_names), thread_name_prefix="voke-tags")
        self.set_reference(reference)

    # -- reference ------------------------------------------------------------------------

    def set_reference(self, reference: Reference | None) -> None:
        """Compare with this reference from the next frame on (None: no reference).

        Resets each camera's aligned state. Cameras the reference does not hold are only measured.
        """
        saved = {} if reference is None else {c.name: c for c in reference.cameras}
        with self._lock:
            self._reference = {c: saved[c] for c in self.camera_names if c in saved}
            self._saved_px = {
                c: saved_corners_px(self.board, ref.pose, self.intrinsics[c])
                for c, ref in self._reference.items()
            }
            self._watches = {
                c: CameraWatch(
                    ref,
                    self.board,
                    self.intrinsics[c],
                    tolerances=self.tolerances,
                    options=self.pose_options,
                )
                for c, ref in self._reference.items()
            }

    @property
    def reference_poses(self) -> dict[str, np.ndarray]:
        """The saved poses compared with, ``{camera: (4, 4)}``."""
        with self._lock:
            return {c: ref.pose for c, ref in self._reference.items()}

    # -- results --------------------------------------------------------------------------

    @property
    def version(self) -> int:
        """Grows by one with every update of the statuses."""
        with self._lock:
            return self._version

    def statuses(self) -> dict[str, CameraStatus]:
        """The latest status of every camera, in camera order."""
        with self._lock:
            return dict(self._statuses)

    def wait_for_update(self, after_version: int, timeout_s: float) -> int:
        """Block until :attr:`version` exceeds ``after_version`` (or the timeout); returns it."""
        deadline = time.monotonic() + timeout_s
        with self._changed:
            while self._version <= after_version and not self._stop.is_set():
                left = deadline - time.monotonic()
                if left <= 0:
                    break
                self._changed.wait(left)
            return self._version

    def collect(self, n_frames: int, timeout_s: float) -> RigFrames:
        """Collect the next ``n_frames`` frames of every camera.

        For saving a reference (:func:`voke_align.realign.measure_rig`); a camera's errors are
        labelled with its name. A frame whose image has the wrong size is not collected (its status
        says why).

        Raises:
            TimeoutError: fewer frames came within ``timeout_s``; the message says how many.
        """
        if n_frames < 1:
            raise ValueError(f"n_frames must be >= 1, got {n_frames}")
        deadline = time.monotonic() + timeout_s
        with self._changed:
            self._collect = {c: [] for c in self.camera_names}
            try:
                while min(len(v) for v in self._collect.values()) < n_frames:
                    left = deadline - time.monotonic()
                    if left <= 0 or self._stop.is_set():
                        counts = {c: len(v) for c, v in self._collect.items()}
                        raise TimeoutError(
                            f"expected {n_frames} frame(s) per camera within {timeout_s:g} s, "
                            f"got {counts}"
                        )
                    self._changed.wait(left)
                kept = {c: v[:n_frames] for c, v in self._collect.items()}
                return RigFrames(
                    images={c: [image for image, _ in v] for c, v in kept.items()},
                    detections={c: [list(dets) for _, dets in v] for c, v in kept.items()},
                    labels={c: c for c in kept},
                )
            finally:
                self._collect = None

    # -- the measuring thread -------------------------------------------------------------

    def start(self) -> None:
        """Start measuring in a background thread (idempotent)."""
        if self._thread is not None and self._thread.is_alive():
            return
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="voke-align-monitor", daemon=True)
        self._thread.start()

    def stop(self, timeout_s: float = 5.0) -> None:
        """Stop the thread after its current frame; the source stays open."""
        self._stop.set()
        with self._changed:
            self._changed.notify_all()
        if self._thread is not None:
            self._thread.join(timeout_s)
            self._thread = None

    def close(self) -> None:
        """Stop and release the detector threads."""
        self.stop()
        self._pool.shutdown(wait=True)

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                frame = self.source.read()
            except SourceError as err:
                self._mark_dropped(str(err))
                self._stop.wait(0.2)
                continue
            if frame is None:
                self._mark_dropped("the source has no more frames")
                return
            self.process(frame)

    def _mark_dropped(self, message: str) -> None:
        with self._changed:
            for name, status in self._statuses.items():
                self._statuses[name] = replace(
                    CameraStatus(name, "dropped", message=message),
                    image=status.image,
                    saved_px=status.saved_px,
                )
            self._version += 1
            self._changed.notify_all()

    def process(self, frame: StereoFrame) -> dict[str, CameraStatus]:
        """Measure one frame pair and publish the cameras' statuses.

        Called by the thread; public so that tests can drive a monitor frame by frame.
        """
        names = [c for c in self.camera_names if c in frame.images]
        detections = dict(zip(names, self._pool.map(lambda c: self._detect(c, frame), names)))
        with self._changed:
            for name in self.camera_names:
                if name not in frame.images:
                    self._statuses[name] = CameraStatus(
                        name, "dropped", message=f"no image from {name} in frame {frame.seq}"
                    )
                    continue
                self._statuses[name] = self._measure(name, frame, detections[name])
                if self._collect is not None and not isinstance(detections[name], ValueError):
                    self._collect[name].append((frame.images[name], detections[name]))
            self._version += 1
            self._changed.notify_all()
            return dict(self._statuses)

    def _detect(self, name: str, frame: StereoFrame) -> list[TagDetection] | ValueError:
        """The board's tags in camera ``name``'s image, or the error of an image of the wrong size.

        The error is shown in the camera's status.
        """
        try:
            return detect_board_tags(
                frame.images[name], self.board, self.intrinsics[name], name, settings=self.detector
            )
        except ValueError as err:
            return err

    def _measure(
        self, name: str, frame: StereoFrame, detections: list[TagDetection] | ValueError
    ) -> CameraStatus:
        """The status of camera ``name`` from its detections (the caller holds the lock)."""
        base = CameraStatus(
            name,
            "no tags",
            seq=frame.seq,
            t_capture_s=frame.t_capture_s,
            image=frame.images[name],
            saved_px=self._saved_px.get(name),
        )
        if isinstance(detections, ValueError):
            return replace(base, message=str(detections))
        board_ids = set(self.board.tag_ids)
        base = replace(
            base,
            detected_px={
                d.tag_id: d.corners_opencv_px for d in detections if d.tag_id in board_ids
            },
        )
        watch = self._watches.get(name)
        if watch is None:
            try:
                m = measure_camera_pose(
                    [detections], self.board, self.intrinsics[name], options=self.pose_options
                )
            except PoseError as err:
                return replace(base, message=str(err))
            return replace(base, state="measured", measurement=m, notes=m.warnings)
        check = watch.update([detections])
        if isinstance(check, PoseError):
            return replace(base, message=str(check))
        aligned = watch.aligned
        return replace(
            base,
            state="aligned" if aligned else "not aligned",
            measurement=check.measurement,
            delta=check.delta,
            guidance=check.guidance,
            notes=check.notes,
            aligned=aligned,
        )
