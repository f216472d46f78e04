"""What a recording knows of the rig around the estimates: the cameras, where they are, the run.

The MCAP and rosbag2 recorders write it next to the key points, so that a viewer (Foxglove, RViz)
places each camera in the base frame, draws its frustum and projects the key points onto its
image. A session builds one :class:`RecordingScene` (:func:`recording_scene`) and hands it to the
sink factories through :class:`voke.live.sinks.base.SinkOptions`.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from voke.config import RigConfig
from voke.geometry import Intrinsics, project_world_points, rig_intrinsics

if TYPE_CHECKING:
    from voke.training.run import LoadedRun


@dataclass(frozen=True)
class CameraView:
    """One camera of a recording.

    Attributes:
        name: the camera's name, also its frame (``cam0``; OpenCV axes: x right, y down, z
            forward).
        intrinsics: its image size, focal lengths, principal point and distortion.
        T_base_cam: (4, 4) its pose in the base frame, metres; None when not measured.
    """

    name: str
    intrinsics: Intrinsics
    T_base_cam: np.ndarray | None = None

    def distortion(self) -> tuple[str, list[float]]:
        """The distortion as ROS's CameraInfo and Foxglove's CameraCalibration name it.

        OpenCV's distortion with at most 5 coefficients is ``plumb_bob`` (5 coefficients, zeros
        appended), with more ``rational_polynomial`` (the first 8).

        Returns:
            (model name, its coefficients).
        """
        dist = list(self.intrinsics.dist)
        model = "plumb_bob" if len(dist) <= 5 else "rational_polynomial"
        size = 5 if model == "plumb_bob" else 8
        return model, (dist + [0.0] * size)[:size]

    def project(self, points_base: np.ndarray) -> np.ndarray | None:
        """(N, 3) points in the base frame, metres -> (N, 2) pixels, or None without a pose.

        Points behind the camera are NaN (:func:`voke.geometry.project_points`).
        """
        if self.T_base_cam is None:
            return None
        return project_world_points(
            np.asarray(points_base, float), self.T_base_cam, self.intrinsics
        )


@dataclass(frozen=True)
class RecordingScene:
    """The rig of a recording and what the recording is of.

    Attributes:
        cameras: one view per camera, in the network's camera order.
        metadata: ``{key: text}`` (``run``, ``rig``, ``robot``, ``cameras``, ``poses``), written as
            the recording's metadata record.
    """

    cameras: tuple[CameraView, ...]
    metadata: Mapping[str, str] = field(default_factory=dict)

    @property
    def posed(self) -> tuple[CameraView, ...]:
        """The cameras with a pose (those a viewer can place and project into)."""
        return tuple(view for view in self.cameras if view.T_base_cam is not None)


def recording_scene(
    rig: RigConfig,
    cameras: Sequence[str],
    poses: Mapping[str, np.ndarray] | None = None,
    *,
    poses_from: str = "",
    **metadata: str,
) -> RecordingScene:
    """The scene of a recording with ``rig``'s cameras.

    Args:
        rig: the cameras (intrinsics and image sizes; a loaded rig names its calibration files
            by absolute path).
        cameras: the names of the recorded cameras, in order.
        poses: ``{camera: T_base_cam (4, 4)}`` in metres (a ``voke-align save`` reference, or the
            simulated rig's); cameras without one have no pose.
        poses_from: where the poses come from, for the metadata (``reference FILE``).
        **metadata: more metadata (``run=...``, ``robot=...``).

    Raises:
        KeyError: a camera that is not in ``rig``.
        ConfigError: a calibration file is missing or does not fit its image size.
    """
    intrinsics = rig_intrinsics(rig)
    poses = poses or {}
    views = []
    for name in cameras:
        rig.camera(name)  # a KeyError naming the rig's cameras
        pose = poses.get(name)
        views.append(
            CameraView(name, intrinsics[name], None if pose is None else np.asarray(pose, float))
        )
    info = {"rig": rig.name, "cameras": ",".join(cameras), **metadata}
    info["poses"] = poses_from if any(v.T_base_cam is not None for v in views) else "none"
    return RecordingScene(tuple(views), {k: str(v) for k, v in info.items()})


def rig_scene(
    rig: RigConfig,
    cameras: Sequence[str],
    reference: str | os.PathLike | None = None,
    **metadata: str,
) -> RecordingScene:
    """The scene of a recording of ``rig``'s cameras, posed by a reference or the simulation.

    Args:
        rig: the cameras.
        cameras: the recorded cameras' names, in order.
        reference: a ``voke-align save`` reference with the measured camera poses; without
            one, the rig's simulated poses (cameras with neither have no pose).
        **metadata: more metadata (``run=...``, ``robot=...``).

    Raises:
        ConfigError: the reference or a calibration file cannot be read.
    """
    from voke.refine import reference_poses, simulated_poses

    poses = reference_poses(reference) if reference else simulated_poses(rig)
    poses_from = f"reference {reference}" if reference else "simulated rig"
    return recording_scene(rig, cameras, poses, poses_from=poses_from, **metadata)


def session_scene(
    run: LoadedRun, rig: RigConfig | None, reference: str | os.PathLike | None = None
) -> RecordingScene | None:
    """The scene of a live session's recordings: the source's cameras with their poses.

    Args:
        run: the loaded run (its cameras, path and robot).
        rig: the source's cameras (default: the run's rig).
        reference: the measured camera poses (see :func:`rig_scene`).

    Returns:
        The scene, or None when neither a rig nor the run knows the cameras.
    """
    rig = rig or run.rig
    if rig is None:
        return None
    return rig_scene(rig, run.cameras, reference, run=str(run.path), robot=run.robot.name)


__all__ = ["CameraView", "RecordingScene", "recording_scene", "rig_scene", "session_scene"]
