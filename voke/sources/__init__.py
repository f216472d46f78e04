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
  ``realsense:SERIAL,SERIAL``, through :data:`SOURCES`, the table from a spec's kind to its
  factory and help text (:func:`source_help`); :func:`source_spec` is the spec of a rig's own
  camera sources. A new source is its module here with a factory and one line in that table.

Clocks: ``t_capture_s`` and the host times are ``time.time()`` seconds, so that other processes
(UDP receivers) can compare them with their own clock. ``stamps_s`` are on the source's clock:
the host clock for live cameras and the simulator, the recorded time for files and datasets.

Images are always RGB, uint8, (H, W, 3).

Each name is imported on first use (:mod:`voke.lazy`), so ``import voke.sources`` and
:func:`source_help` load neither OpenCV nor MuJoCo.
"""

from voke.lazy import lazy_exports

#: The names this package exports, and the module each comes from.
_EXPORTS = {
    "CameraFrame": "voke.sources.frames",
    "CameraReader": "voke.sources.frames",
    "CameraTimeoutError": "voke.sources.frames",
    "FrameSource": "voke.sources.frames",
    "GroundTruth": "voke.sources.frames",
    "PairingError": "voke.sources.frames",
    "SourceBase": "voke.sources.frames",
    "SourceError": "voke.sources.frames",
    "StereoFrame": "voke.sources.frames",
    "OpenCVCameraReader": "voke.sources.cameras",
    "RealSenseReader": "voke.sources.cameras",
    "intrinsics_from_realsense": "voke.sources.cameras",
    "MatchStats": "voke.sources.pairing",
    "PairMatcher": "voke.sources.pairing",
    "SyncedSource": "voke.sources.pairing",
    "DatasetSource": "voke.sources.replay",
    "ImageFolderReader": "voke.sources.replay",
    "VideoFileReader": "voke.sources.replay",
    "SimSource": "voke.sources.sim",
    "SOURCES": "voke.sources.spec",
    "SOURCE_KINDS": "voke.sources.spec",
    "SourceKind": "voke.sources.spec",
    "SourceOptions": "voke.sources.spec",
    "open_source": "voke.sources.spec",
    "source_help": "voke.sources.spec",
    "source_spec": "voke.sources.spec",
}

__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, globals())

__all__ = list(_EXPORTS)
