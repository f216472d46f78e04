"""The rig's config: its cameras, each with intrinsics, crop, simulated pose and files.

``configs/rigs/*.yaml`` maps onto :class:`RigConfig`; :func:`load_rig` loads one and resolves
each camera's relative files against the rig file's folder.
"""

from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

from voke.builtin import config_path
from voke.config.loading import load_config
from voke.config.ranges import IMAGE_EDGE_PX, POSITION_M, within
from voke.errors import ConfigError


@dataclass(frozen=True)
class IntrinsicsConfig:
    """Pinhole intrinsics in pixels with OpenCV's distortion vector (k1, k2, p1, p2[, k3...])."""

    fx: float = field(metadata=within(0, 1e6, low_open=True))
    fy: float = field(metadata=within(0, 1e6, low_open=True))
    cx: float = field(metadata=within(-1e5, 1e5))
    cy: float = field(metadata=within(-1e5, 1e5))
    dist: tuple[float, ...] = field(default=(0.0, 0.0, 0.0, 0.0, 0.0), metadata=within(-1e6, 1e6))


@dataclass(frozen=True)
class CropConfig:
    """Square crop box in pixels of the raw image: top-left corner and edge length."""

    x: int = field(metadata=within(0, 16384))
    y: int = field(metadata=within(0, 16384))
    size: int = field(metadata=IMAGE_EDGE_PX)


@dataclass(frozen=True)
class SimPoseConfig:
    """Where a simulated camera sits: its centre and the point it looks at, base frame, metres.

    ``up`` is the base-frame direction that appears upward in the image.
    """

    position_m: tuple[float, float, float] = field(metadata=POSITION_M)
    look_at_m: tuple[float, float, float] = field(metadata=POSITION_M)
    up: tuple[float, float, float] = field(default=(0.0, 0.0, 1.0), metadata=within(-1, 1))

    def __post_init__(self) -> None:
        view = [a - b for a, b in zip(self.look_at_m, self.position_m)]
        if not math.hypot(*view) > 1e-6:
            raise ConfigError("sim_pose: look_at_m must differ from position_m")
        vx, vy, vz = view
        ux, uy, uz = self.up
        across = math.hypot(vy * uz - vz * uy, vz * ux - vx * uz, vx * uy - vy * ux)
        if not across > 1e-9 * math.hypot(*view):
            raise ConfigError("sim_pose: up must not be zero or along the line of sight")


@dataclass(frozen=True)
class CameraConfig:
    """One camera of a rig.

    Attributes:
        name: ``cam0``, ``cam1``, ...
        source: where frames come from: ``sim``, ``uvc:0``, ``realsense:SERIAL``, ``video:PATH``,
            ``images:DIR``.
        image_size: (width, height) in pixels.
        intrinsics: inline intrinsics, or None when ``calibration_file`` is given.
        calibration_file: OpenCV YAML calibration, or None: relative to the rig file's folder
            in the file, absolute once :func:`load_rig` has loaded it.
        crop: square crop for preprocessing, or None for a centred square.
        sim_pose: pose of the camera in the simulated rig; None for real cameras.
        background_file: an image of the empty scene as this camera sees it from its place
            (the whole ``image_size`` image; ``voke preprocess background`` makes one), for
            the ``background`` mask method, or None: relative to the rig file's folder in the
            file, absolute once :func:`load_rig` has loaded it.
    """

    name: str
    source: str
    image_size: tuple[int, int] = field(metadata=IMAGE_EDGE_PX)
    intrinsics: IntrinsicsConfig | None = None
    calibration_file: str | None = None
    crop: CropConfig | None = None
    sim_pose: SimPoseConfig | None = None
    background_file: str | None = None

    def __post_init__(self) -> None:
        if (self.intrinsics is None) == (self.calibration_file is None):
            raise ConfigError(
                f"camera {self.name!r}: give exactly one of 'intrinsics' and 'calibration_file'"
            )


@dataclass(frozen=True)
class RigConfig:
    """A set of cameras (VOKE uses two)."""

    name: str
    cameras: tuple[CameraConfig, ...]

    def __post_init__(self) -> None:
        if not self.cameras:
            raise ConfigError(f"rig {self.name!r}: cameras: needs at least one camera")
        names = [c.name for c in self.cameras]
        if len(set(names)) != len(names):
            raise ConfigError(f"rig {self.name!r}: camera names must be unique, got {names}")

    @property
    def camera_names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.cameras)

    def camera(self, name: str) -> CameraConfig:
        """The camera called ``name``; a KeyError naming the rig's cameras otherwise."""
        for cam in self.cameras:
            if cam.name == name:
                return cam
        raise KeyError(
            f"camera {name!r} is not in rig {self.name!r} (cameras: {self.camera_names})"
        )

    def with_files_in(self, folder: str | os.PathLike) -> RigConfig:
        """This rig with each camera's relative file paths made absolute against ``folder``.

        The paths are ``calibration_file`` and ``background_file``; ``folder`` is the rig
        file's folder; absolute paths and absent files stay as they are.
        """
        folder = Path(folder).absolute()

        def resolved(path: str | None) -> str | None:
            return path if path is None or Path(path).is_absolute() else str(folder / path)

        cameras = tuple(
            dataclasses.replace(
                cam,
                calibration_file=resolved(cam.calibration_file),
                background_file=resolved(cam.background_file),
            )
            for cam in self.cameras
        )
        return dataclasses.replace(self, cameras=cameras)


def load_rig(path: str | os.PathLike) -> RigConfig:
    """Load ``configs/rigs/*.yaml``, or a built-in rig by name.

    Each camera's relative ``calibration_file`` and ``background_file`` are resolved against
    the rig file's folder (see :meth:`RigConfig.with_files_in`), so the loaded rig gives the
    same intrinsics and backgrounds from any working folder, and so does a copy of it written
    into a dataset (a run copies the background images into itself, :mod:`voke.training.run`).
    """
    path = config_path("rig", path)
    return load_config(path, RigConfig).with_files_in(path.parent)
