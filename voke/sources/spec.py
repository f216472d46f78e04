"""Source specs: the strings that name a source, and building a source from one.

Specs are strings such as ``sim``, ``uvc:0,1``, ...
"""

from __future__ import annotations

from collections.abc import Sequence

from voke.config import BoardConfig, LiveConfig, RigConfig, RobotConfig
from voke.geometry import Intrinsics
from voke.sources.cameras import OpenCVCameraReader, RealSenseReader
from voke.sources.frames import CameraReader, FrameSource
from voke.sources.pairing import SyncedSource
from voke.sources.replay import DatasetSource, ImageFolderReader, VideoFileReader
from voke.sources.sim import SimSource

#: The spec prefixes :func:`open_source` understands.
SOURCE_KINDS = ("sim", "dataset", "video", "images", "uvc", "realsense")


def source_spec(rig: RigConfig) -> str:
    """The spec that opens every camera of ``rig`` from the sources its config names.

    Each camera's ``source`` is ``KIND`` or ``KIND:TARGET`` (``sim``, ``uvc:0``,
    ``realsense:SERIAL``); the rig's spec joins the targets in camera order: two cameras
    ``uvc:0`` and ``uvc:2`` give ``uvc:0,2``, simulated cameras give ``sim``.

    Args:
        rig: the rig.

    Returns:
        A spec for :func:`open_source`.

    Raises:
        ValueError: the cameras use different kinds of source (one spec cannot open them).
    """
    kinds = {cam.source.split(":", 1)[0] for cam in rig.cameras}
    if len(kinds) != 1:
        sources = ", ".join(cam.source for cam in rig.cameras)
        raise ValueError(
            f"rig {rig.name!r} mixes camera sources ({sources}); one source spec cannot open them"
        )
    kind = kinds.pop()
    if kind == "sim":
        return "sim"
    targets = [cam.source.split(":", 1)[1] if ":" in cam.source else "" for cam in rig.cameras]
    return f"{kind}:{','.join(targets)}"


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
        rig: the rig (sim: required; cameras: image size and intrinsics when given), as
            :func:`voke.config.load_rig` loads it (calibration files by absolute path).
        robot: the simulated robot (sim only).
        board: the simulated scene's tag board (sim only).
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
        return None if rig is None else Intrinsics.from_config(rig.camera(name))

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
