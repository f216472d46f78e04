"""Rigid transforms, camera intrinsics and projection.

Conventions (ARCHITECTURE.md, section 4): ``T_a_b`` is a 4x4 homogeneous matrix mapping points
from frame b into frame a (``p_a = T_a_b @ p_b``). Camera frames follow OpenCV: x right, y down,
z forward. Rotations are built with :class:`scipy.spatial.transform.Rotation`; projection with
distortion uses OpenCV.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import yaml
from scipy.spatial.transform import Rotation

from voke.config import CameraConfig, ConfigError, IntrinsicsConfig, RigConfig

# --------------------------------------------------------------------------------------------
# Rigid transforms
# --------------------------------------------------------------------------------------------


def make_T(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """A 4x4 transform from a rotation (3, 3) and a translation (3,) in metres."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.asarray(t, dtype=float).reshape(3)
    return T


def invert_T(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid transform (..., 4, 4), without a general matrix inverse."""
    T = np.asarray(T, dtype=float)
    R = T[..., :3, :3]
    t = T[..., :3, 3]
    out = np.zeros_like(T)
    Rt = np.swapaxes(R, -1, -2)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, t)
    out[..., 3, 3] = 1.0
    return out


def transform_points(T_a_b: np.ndarray, p_b: np.ndarray) -> np.ndarray:
    """Map points (N, 3) from frame b to frame a with ``T_a_b`` (4, 4); returns (N, 3)."""
    p_b = np.asarray(p_b, dtype=float)
    return p_b @ T_a_b[:3, :3].T + T_a_b[:3, 3]


def T_from_rvec_tvec(rvec: np.ndarray, tvec: np.ndarray) -> np.ndarray:
    """A transform from an OpenCV rotation vector (3,) (radians) and translation (3,)."""
    return make_T(Rotation.from_rotvec(np.ravel(rvec)).as_matrix(), np.ravel(tvec))


def rvec_tvec_from_T(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """OpenCV (rvec (3,), tvec (3,)) of a transform."""
    return Rotation.from_matrix(T[:3, :3]).as_rotvec(), T[:3, 3].copy()


def T_from_xyz_rpy(xyz: np.ndarray, rpy_rad: np.ndarray) -> np.ndarray:
    """A transform from a translation (3,) and extrinsic x-y-z Euler angles (3,) in radians."""
    return make_T(Rotation.from_euler("xyz", rpy_rad).as_matrix(), xyz)


def look_at(position: np.ndarray, target: np.ndarray, up: np.ndarray = (0, 0, 1)) -> np.ndarray:
    """``T_world_cam`` of an OpenCV camera at ``position`` looking at ``target`` (both (3,)).

    The image's up direction is as close to ``up`` as possible (camera y points away from it).
    """
    position = np.asarray(position, dtype=float)
    z = np.asarray(target, dtype=float) - position
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, dtype=float))
    if np.linalg.norm(x) < 1e-9:
        raise ValueError("look_at: the view direction is parallel to 'up'")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return make_T(np.column_stack([x, y, z]), position)


def mean_transform(T_list: np.ndarray) -> np.ndarray:
    """Average of rigid transforms (N, 4, 4): mean translation, chordal-L2 mean rotation."""
    T_list = np.asarray(T_list, dtype=float)
    R_mean = Rotation.from_matrix(T_list[:, :3, :3]).mean().as_matrix()
    return make_T(R_mean, T_list[:, :3, 3].mean(axis=0))


# --------------------------------------------------------------------------------------------
# Intrinsics and projection
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole camera with OpenCV distortion.

    Attributes:
        width, height: image size in pixels.
        fx, fy, cx, cy: focal lengths and principal point in pixels (OpenCV convention: the centre
            of the top-left pixel is (0, 0)).
        dist: OpenCV distortion coefficients (k1, k2, p1, p2[, k3[, k4, k5, k6]]).
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    dist: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)

    @property
    def K(self) -> np.ndarray:
        """The 3x3 camera matrix."""
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1.0]])

    @property
    def dist_array(self) -> np.ndarray:
        return np.asarray(self.dist, dtype=float)

    @property
    def hfov_rad(self) -> float:
        """Horizontal field of view, radians (ignoring distortion)."""
        return 2 * float(np.arctan2(self.width / 2, self.fx))

    @property
    def vfov_rad(self) -> float:
        """Vertical field of view, radians (ignoring distortion)."""
        return 2 * float(np.arctan2(self.height / 2, self.fy))

    @classmethod
    def from_fov(cls, width: int, height: int, hfov_rad: float) -> Intrinsics:
        """Square pixels, centred principal point, no distortion."""
        f = (width / 2) / np.tan(hfov_rad / 2)
        return cls(width, height, f, f, (width - 1) / 2, (height - 1) / 2)

    @classmethod
    def from_config(cls, cam: CameraConfig, base_dir: str | os.PathLike = ".") -> Intrinsics:
        """Intrinsics of a rig camera: inline, or from its OpenCV calibration file.

        Args:
            cam: the camera config.
            base_dir: folder that a relative ``calibration_file`` is resolved against; a rig
                loaded with :func:`voke.config.load_rig` holds absolute paths already.

        Raises:
            ConfigError: the calibration file is missing or does not match the image size.
        """
        width, height = cam.image_size
        if cam.intrinsics is not None:
            i: IntrinsicsConfig = cam.intrinsics
            return cls(width, height, i.fx, i.fy, i.cx, i.cy, tuple(i.dist))
        path = Path(base_dir) / cam.calibration_file
        return read_opencv_calibration(path, expected_size=(width, height))


def rig_intrinsics(rig: RigConfig) -> dict[str, Intrinsics]:
    """``{camera: Intrinsics}`` of every camera of ``rig``, in the rig's camera order.

    A rig loaded with :func:`voke.config.load_rig` names its calibration files by absolute
    path, so every caller gets the same intrinsics, whatever its working folder.

    Raises:
        ConfigError: a calibration file is missing or does not match its camera's image size.
    """
    return {cam.name: Intrinsics.from_config(cam) for cam in rig.cameras}


def read_opencv_calibration(
    path: str | os.PathLike, expected_size: tuple[int, int] | None = None
) -> Intrinsics:
    """Read OpenCV's calibration YAML, as written by OpenCV's calibration sample, or ROS's.

    Fields: ``camera_matrix``, ``distortion_coefficients``, ``image_width``, ``image_height``
    (a ROS ``camera_info`` file holds each matrix as ``{rows, cols, data}``). The numbers must
    be finite, the focal lengths positive.

    Raises:
        ConfigError: the file is missing, unreadable, lacks a key, holds a number out of
            range, or its image size differs from ``expected_size`` (width, height).
    """
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: calibration file not found")
    K, dist, width, height = _read_ros_camera_info(path) or _read_opencv_storage(path)
    if K is None or K.shape != (3, 3):
        raise ConfigError(f"{path}: camera_matrix: missing or not 3x3")
    if dist is None:
        raise ConfigError(f"{path}: distortion_coefficients: missing")
    if not width or not height:
        raise ConfigError(f"{path}: image_width/image_height: missing")
    values = {"camera_matrix": K, "distortion_coefficients": dist}
    for key, value in values.items():
        if not np.isfinite(value).all():
            raise ConfigError(f"{path}: {key}: expected finite numbers, got {np.ravel(value)}")
    if not (0 < K[0, 0] <= 1e6 and 0 < K[1, 1] <= 1e6):
        raise ConfigError(
            f"{path}: camera_matrix: expected fx, fy in (0, 1e6], got {K[0, 0]}, {K[1, 1]}"
        )
    if not (8 <= width <= 16384 and 8 <= height <= 16384):
        raise ConfigError(
            f"{path}: image_width/image_height: expected 8..16384, got {width}x{height}"
        )
    size = (int(width), int(height))
    if expected_size is not None and tuple(expected_size) != size:
        raise ConfigError(
            f"{path}: calibrated for {size[0]}x{size[1]} images, the rig says "
            f"{expected_size[0]}x{expected_size[1]}"
        )
    return Intrinsics(
        size[0], size[1], K[0, 0], K[1, 1], K[0, 2], K[1, 2], tuple(np.ravel(dist).tolist())
    )


def _read_opencv_storage(path: Path) -> tuple:
    """``(K, dist, width, height)`` of an OpenCV FileStorage calibration (None where missing).

    Raises:
        ConfigError: OpenCV cannot parse the file.
    """
    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
        try:
            K = fs.getNode("camera_matrix").mat()
            dist = fs.getNode("distortion_coefficients").mat()
            width = fs.getNode("image_width").real()
            height = fs.getNode("image_height").real()
        finally:
            fs.release()
    except (cv2.error, SystemError):  # a file OpenCV cannot parse raises either
        raise ConfigError(
            f"{path}: neither an OpenCV calibration file (camera_matrix, "
            "distortion_coefficients, image_width, image_height) nor a ROS camera_info file"
        ) from None
    return K, dist, width, height


def _read_ros_camera_info(path: Path) -> tuple | None:
    """``(K, dist, width, height)`` of a ROS ``camera_info`` YAML file, or None for another file.

    Such a file holds ``image_width``, ``image_height`` and the matrices as ``{rows, cols,
    data}`` mappings (``camera_matrix``, ``distortion_coefficients``).

    Raises:
        ConfigError: a matrix's data does not fit its rows and cols.
    """
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (yaml.YAMLError, UnicodeDecodeError, OSError):
        return None  # OpenCV's own files start with "%YAML:1.0", which is no YAML 1.1
    if not isinstance(data, dict) or not isinstance(data.get("camera_matrix"), dict):
        return None

    def matrix(key: str) -> np.ndarray | None:
        node = data.get(key)
        if not isinstance(node, dict):
            return None
        try:
            values = np.asarray(node["data"], dtype=float)
            return values.reshape(int(node["rows"]), int(node["cols"]))
        except (KeyError, TypeError, ValueError):
            raise ConfigError(
                f"{path}: {key}: expected rows, cols and data (rows x cols numbers)"
            ) from None

    def number(key: str) -> float:
        value = data.get(key)
        return (
            float(value) if isinstance(value, int | float) and not isinstance(value, bool) else 0.0
        )

    return (
        matrix("camera_matrix"),
        matrix("distortion_coefficients"),
        number("image_width"),
        number("image_height"),
    )


def project_points(p_cam: np.ndarray, intr: Intrinsics) -> np.ndarray:
    """Project points (N, 3) in the camera frame to pixels (N, 2), with distortion.

    Points behind the camera (z <= 0) give NaN.
    """
    p_cam = np.asarray(p_cam, dtype=float).reshape(-1, 3)
    if len(p_cam) == 0:
        return np.zeros((0, 2))
    uv, _ = cv2.projectPoints(p_cam, np.zeros(3), np.zeros(3), intr.K, intr.dist_array)
    uv = uv.reshape(-1, 2)
    uv[p_cam[:, 2] <= 0] = np.nan
    return uv


def project_world_points(
    p_base: np.ndarray, T_base_cam: np.ndarray, intr: Intrinsics
) -> np.ndarray:
    """Project points (N, 3) in the base frame through a camera at ``T_base_cam``; (N, 2) px."""
    return project_points(transform_points(invert_T(T_base_cam), p_base), intr)


def undistort_pixels(uv: np.ndarray, intr: Intrinsics) -> np.ndarray:
    """Remove lens distortion from pixel coordinates (N, 2); returns ideal pixels (N, 2)."""
    uv = np.asarray(uv, dtype=float).reshape(-1, 1, 2)
    out = cv2.undistortPoints(uv, intr.K, intr.dist_array, P=intr.K)
    return out.reshape(-1, 2)
