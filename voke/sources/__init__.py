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

The modules:

* :mod:`~voke.sources.frames`: :class:`StereoFrame`, :class:`GroundTruth`, one camera's
  :class:`CameraFrame`, the :class:`FrameSource` and :class:`CameraReader` protocols, the errors.
* :mod:`~voke.sources.pairing`: :class:`SyncedSource`, any set of per-camera readers paired by
  time stamp with a maximum skew (:class:`PairMatcher`). Live readers run in one thread each; a
  camera that stops delivering raises :class:`CameraTimeoutError` after ``timeout_s``, or is
  closed and reopened when ``reconnect`` is set.
* :mod:`~voke.sources.cameras`: :class:`OpenCVCameraReader` (USB/UVC cameras by index or device
  path) and :class:`RealSenseReader` (``pyrealsense2``, the optional ``realsense`` extra).
* :mod:`~voke.sources.sim`: :class:`SimSource`, the simulated rig (:class:`voke.sim.rig.SimRig`)
  rendered in real time at a chosen rate (or as fast as it renders), with exact ground truth.
* :mod:`~voke.sources.replay`: :class:`DatasetSource`, replay of a VOKE dataset (format v1) with
  its ground truth; :class:`VideoFileReader` and :class:`ImageFolderReader`, one camera's
  recording.
* :mod:`~voke.sources.spec`: :func:`open_source` builds any of them from a spec string: ``sim``,
  ``dataset:DIR``, ``video:A,B``, ``images:DIR_A,DIR_B``, ``uvc:0,1`` (indices or device paths),
  ``realsense:SERIAL,SERIAL``; :func:`source_spec` is the spec of a rig's own camera sources.

Clocks: ``t_capture_s`` and the host times are ``time.time()`` seconds, so that other processes
(UDP receivers) can compare them with their own clock. ``stamps_s`` are on the source's clock:
the host clock for live cameras and the simulator, the recorded time for files and datasets.

Images are always RGB, uint8, (H, W, 3).
"""

from voke.sources.cameras import OpenCVCameraReader, RealSenseReader, intrinsics_from_realsense
from voke.sources.frames import (
    CameraFrame,
    CameraReader,
    CameraTimeoutError,
    FrameSource,
    GroundTruth,
    PairingError,
    SourceBase,
    SourceError,
    StereoFrame,
)
from voke.sources.pairing import MatchStats, PairMatcher, SyncedSource
from voke.sources.replay import DatasetSource, ImageFolderReader, VideoFileReader
from voke.sources.sim import SimSource
from voke.sources.spec import SOURCE_KINDS, open_source, source_spec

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
    "source_spec",
]
