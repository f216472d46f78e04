"""Source specs: the strings that name a source, and a table from their kinds to factories.

A spec is ``KIND`` or ``KIND:TARGETS`` (``sim``, ``dataset:DIR``, ``uvc:0,1``). :data:`SOURCES`
holds one :class:`SourceKind` per kind: its usage and help text, how many targets it takes, and
its factory, named by module and function so that this module (and ``source_help()``, which
the command line's help texts call) imports none of the sources, OpenCV or MuJoCo. Each factory
lives beside its source and is called as ``factory(spec, targets, options)`` with a
:class:`SourceOptions`.

Adding a source: its module in ``voke/sources/`` with the source class and a factory, and one
line in :data:`SOURCES`.
"""

from __future__ import annotations

import importlib
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal

from voke.config import BoardConfig, LiveConfig, RigConfig, RobotConfig

if TYPE_CHECKING:
    from voke.geometry import Intrinsics
    from voke.sources.frames import FrameSource


@dataclass(frozen=True)
class SourceOptions:
    """What :func:`open_source` tells every source factory (see its arguments).

    A new source that needs more adds a field here with a default.

    Attributes:
        camera_names: the cameras, in the order of the spec's targets (the rig's when given).
        rig: the rig, as :func:`voke.config.load_rig` loads it, or None.
        robot: the simulated robot, or None.
        board: the simulated scene's tag board, or None.
        live: pairing skew, camera timeout and reconnect.
        rate_hz: the frame rate to produce, replay at or request (None: the source's default).
        frames: stop after this many frames (None: never).
        sim_options: ``voke.sim.rig.SimOptions`` for the simulated rig, or None.
        realtime: sim: pace frames on the host clock.
    """

    camera_names: tuple[str, ...] = ("cam0", "cam1")
    rig: RigConfig | None = None
    robot: RobotConfig | None = None
    board: BoardConfig | None = None
    live: LiveConfig = LiveConfig()
    rate_hz: float | None = None
    frames: int | None = None
    sim_options: Any = None
    realtime: bool = True

    def intrinsics(self, camera: str) -> Intrinsics | None:
        """The rig's intrinsics of ``camera`` (None without a rig)."""
        from voke.geometry import Intrinsics

        return None if self.rig is None else Intrinsics.from_config(self.rig.camera(camera))

    def image_size(self, camera: str) -> tuple[int, int] | None:
        """The rig's (width, height) of ``camera`` in pixels (None without a rig)."""
        return None if self.rig is None else tuple(self.rig.camera(camera).image_size)


@dataclass(frozen=True)
class SourceKind:
    """One line of the table.

    Attributes:
        usage: the spec's form, as help texts show it (``uvc:0,1``).
        help: what the source is, a few words.
        factory: ``"MODULE:FUNCTION"`` of ``(spec, targets, options) -> FrameSource``, imported
            when a source of this kind is opened.
        targets: ``none`` (``sim``), ``one`` (everything after the colon: a folder) or
            ``per_camera`` (comma-separated, one per camera, in camera order).
    """

    usage: str
    help: str
    factory: str
    targets: Literal["none", "one", "per_camera"] = "per_camera"


#: Every source kind by the kind of its spec, in the order help texts list them. A new source is
#: one module with a factory and one line here.
SOURCES: dict[str, SourceKind] = {
    "sim": SourceKind("sim", "the simulated rig in real time, with ground truth",
                      "voke.sources.sim:open_sim", "none"),
    "dataset": SourceKind("dataset:DIR", "replay of a VOKE dataset, with ground truth",
                          "voke.sources.replay:open_dataset", "one"),
    "video": SourceKind("video:A,B", "one video file per camera",
                        "voke.sources.replay:open_video"),
    "images": SourceKind("images:DIR_A,DIR_B", "one image folder per camera",
                         "voke.sources.replay:open_images"),
    "uvc": SourceKind("uvc:0,1", "USB cameras by index or device path",
                      "voke.sources.cameras:open_uvc"),
    "realsense": SourceKind("realsense:SERIAL,SERIAL", "Intel RealSense cameras by serial",
                            "voke.sources.cameras:open_realsense"),
}  # fmt: skip

#: The kinds of spec :func:`open_source` understands.
SOURCE_KINDS = tuple(SOURCES)


def source_help() -> str:
    """The kinds of source in one sentence, for ``--source``'s help text (from :data:`SOURCES`)."""
    return "; ".join(f"{kind.usage} ({kind.help})" for kind in SOURCES.values())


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


def spec_targets(spec: str, n_cameras: int) -> tuple[SourceKind, list[str]]:
    """A spec's table line and its targets, checked against the kind's count.

    Args:
        spec: the source spec.
        n_cameras: the number of cameras (for ``per_camera`` kinds).

    Returns:
        (the kind's :class:`SourceKind`, the targets: none, one, or one per camera).

    Raises:
        ValueError: an unknown kind or the wrong number of targets.
    """
    kind_name, _, text = spec.partition(":")
    kind = SOURCES.get(kind_name)
    if kind is None:
        raise ValueError(f"unknown source {spec!r}: expected one of {', '.join(SOURCE_KINDS)}")
    if kind.targets == "none":
        if text:
            raise ValueError(f"source {spec!r}: expected {kind.usage}, without a target")
        return kind, []
    if kind.targets == "one":
        if not text:
            raise ValueError(f"source {spec!r}: expected {kind.usage}")
        return kind, [text]
    targets = [t for t in text.split(",") if t]
    if len(targets) != n_cameras:
        raise ValueError(
            f"source {spec!r}: expected {n_cameras} comma-separated {kind_name} targets (one per "
            f"camera), got {len(targets)}"
        )
    return kind, targets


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
    """Build a source from a spec string, through :data:`SOURCES`.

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

    Returns:
        The source (not yet read).

    Raises:
        ValueError: an unknown kind, the wrong number of targets, or what the kind needs is
            missing (sim: a rig, a robot and a board).
    """
    if rig is not None:
        camera_names = rig.camera_names
    kind, targets = spec_targets(spec, len(camera_names))
    options = SourceOptions(
        tuple(camera_names), rig, robot, board, live or LiveConfig(), rate_hz, frames,
        sim_options, realtime,
    )  # fmt: skip
    module, _, function = kind.factory.partition(":")
    factory = getattr(importlib.import_module(module), function)
    return factory(spec, targets, options)
