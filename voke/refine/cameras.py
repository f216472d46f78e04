"""The cameras as the refinement sees them: geometry, poses, and the compiled projection.

A camera is its intrinsics, its pose ``T_base_cam`` and the crop box its mask was resized from.
The compiled kernels read it packed into 30 numbers (:func:`pack_cameras`); a base-frame point
is projected with OpenCV's pinhole and distortion model and mapped into mask pixels through the
crop box: ``u_mask = (u - crop.x + 0.5) * S / crop.size - 0.5`` (INTER_AREA's pixel-centre
mapping; OpenCV's convention, pixel centres at integers).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass

import numba
import numpy as np

from voke.config import CropConfig, RigConfig
from voke.geometry import Intrinsics, invert_T, look_at
from voke.preprocess import resolve_crop


@dataclass(frozen=True)
class CameraGeometry:
    """What the refinement needs to know about one camera.

    Attributes:
        intrinsics: the camera's intrinsics (image size, pinhole, OpenCV distortion with at
            most 8 coefficients).
        T_base_cam: (4, 4) the camera's pose in the base frame (OpenCV camera axes), metres.
        crop: the square box of the camera image that the mask was resized from (None: the
            centred square, as :func:`voke.preprocess.resolve_crop` takes it).
    """

    intrinsics: Intrinsics
    T_base_cam: np.ndarray
    crop: CropConfig | None = None

    def resolved_crop(self) -> CropConfig:
        """The crop box, the centred square when none is set."""
        return resolve_crop(self.crop, self.intrinsics.width, self.intrinsics.height)


@numba.njit(cache=True, nogil=True)
def project_to_mask(p, cam, uv):
    """Project a base-frame point (3,) into mask pixels (2,) of the camera packed in ``cam``.

    See :func:`_pack_camera`; NaN behind the camera.
    """
    x = cam[0] * p[0] + cam[1] * p[1] + cam[2] * p[2] + cam[9]
    y = cam[3] * p[0] + cam[4] * p[1] + cam[5] * p[2] + cam[10]
    z = cam[6] * p[0] + cam[7] * p[1] + cam[8] * p[2] + cam[11]
    if z <= 1e-9:
        uv[0] = np.nan
        uv[1] = np.nan
        return
    x /= z
    y /= z
    k1, k2, p1, p2, k3, k4, k5, k6 = (
        cam[19],
        cam[20],
        cam[21],
        cam[22],
        cam[23],
        cam[24],
        cam[25],
        cam[26],
    )
    r2 = x * x + y * y
    radial = (1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))) / (1.0 + r2 * (k4 + r2 * (k5 + r2 * k6)))
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    u = cam[15] * xd + cam[17]
    v = cam[16] * yd + cam[18]
    # image pixel -> mask pixel: cam[27], cam[28] crop corner, cam[29] mask size / crop size
    uv[0] = (u - cam[27] + 0.5) * cam[29] - 0.5
    uv[1] = (v - cam[28] + 0.5) * cam[29] - 0.5


#: Distortion coefficients the compiled projection knows (k1, k2, p1, p2, k3, k4, k5, k6).
_N_DIST = 8


def _pack_camera(camera: CameraGeometry, mask_size: int) -> np.ndarray:
    """A camera as the compiled kernels read it, (30,).

    R_cam_base row-major (9),
    t_cam_base (3), camera centre in the base frame (3), fx, fy, cx, cy, 8 distortion
    coefficients, crop x, crop y, mask size / crop size.
    """
    intr = camera.intrinsics
    dist = np.zeros(_N_DIST)
    if len(intr.dist) > _N_DIST or any(intr.dist[_N_DIST:]):
        raise ValueError(
            f"refinement projects with at most {_N_DIST} distortion coefficients "
            f"(k1, k2, p1, p2, k3, k4, k5, k6), got {len(intr.dist)}"
        )
    dist[: len(intr.dist)] = intr.dist
    T_base_cam = np.asarray(camera.T_base_cam, dtype=float)
    T_cam_base = invert_T(T_base_cam)
    crop = camera.resolved_crop()
    return np.concatenate(
        [
            T_cam_base[:3, :3].ravel(),
            T_cam_base[:3, 3],
            T_base_cam[:3, 3],
            [intr.fx, intr.fy, intr.cx, intr.cy],
            dist,
            [crop.x, crop.y, mask_size / crop.size],
        ]
    )


def simulated_poses(rig: RigConfig | None) -> dict[str, np.ndarray]:
    """``{camera: T_base_cam (4, 4)}`` of the cameras of ``rig`` that have a simulated pose."""
    if rig is None:
        return {}
    return {
        cam.name: look_at(cam.sim_pose.position_m, cam.sim_pose.look_at_m, cam.sim_pose.up)
        for cam in rig.cameras
        if cam.sim_pose is not None
    }


def rig_cameras(
    rig: RigConfig,
    cameras: Sequence[str],
    poses: dict[str, np.ndarray] | None = None,
    base_dir: str | os.PathLike = ".",
) -> list[CameraGeometry]:
    """The geometry of the named cameras of ``rig``.

    Intrinsics and crop box from the rig, ``T_base_cam`` from ``poses`` (e.g. a reference
    saved by ``voke-align save``) or, for the cameras not in it, from the rig's simulated
    poses.

    Args:
        rig: the cameras' configs.
        cameras: the camera names, in mask order.
        poses: ``{camera: T_base_cam (4, 4)}``, metres.
        base_dir: folder a camera's relative ``calibration_file`` is resolved against.

    Raises:
        ValueError: a camera has neither a pose in ``poses`` nor a simulated pose.
    """
    known = {**simulated_poses(rig), **(poses or {})}
    out = []
    for name in cameras:
        cam = rig.camera(name)
        if name not in known:
            raise ValueError(
                f"camera {name!r}: no pose to refine with (give a reference saved by "
                f"'voke-align save', or a rig with simulated poses)"
            )
        T_base_cam = np.asarray(known[name], dtype=float)
        out.append(CameraGeometry(Intrinsics.from_config(cam, base_dir), T_base_cam, cam.crop))
    return out


def reference_poses(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """``{camera: T_base_cam (4, 4)}`` from a reference file saved by ``voke-align save``."""
    from voke.reference import load_reference

    return {cam.name: cam.pose for cam in load_reference(path).cameras}


def pack_cameras(cameras: Sequence[CameraGeometry], mask_size: int) -> np.ndarray:
    """(C, 30) packed cameras for the compiled kernels (:func:`_pack_camera`)."""
    return np.stack([_pack_camera(cam, mask_size) for cam in cameras])
