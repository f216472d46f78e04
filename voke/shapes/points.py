"""Key point representation: K points (K, 3) in the base frame, metres.

The flat order, used by network outputs and frames.csv, is ``p1_x, p1_y, p1_z, p2_x, ...`` in the
robot config's key point order.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from voke.config import RobotConfig
from voke.shapes.pcc import pcc_forward

AXES = ("x", "y", "z")


def keypoint_columns(names: Sequence[str]) -> list[str]:
    """frames.csv column names for key points: ``[p1_x, p1_y, p1_z, p2_x, ...]``."""
    return [f"{name}_{axis}" for name in names for axis in AXES]


def flatten_keypoints(keypoints: np.ndarray) -> np.ndarray:
    """(..., K, 3) -> (..., 3K) in the flat order."""
    keypoints = np.asarray(keypoints)
    return keypoints.reshape(keypoints.shape[:-2] + (-1,))


def unflatten_keypoints(flat: np.ndarray) -> np.ndarray:
    """(..., 3K) -> (..., K, 3)."""
    flat = np.asarray(flat)
    if flat.shape[-1] % 3:
        raise ValueError(f"flat key points need a multiple of 3 values, got {flat.shape[-1]}")
    return flat.reshape(flat.shape[:-1] + (-1, 3))


def keypoints_from_pcc(robot: RobotConfig, kappa: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """The robot's key points (K, 3) for PCC parameters kappa, phi (n,), base frame."""
    T = pcc_forward(kappa, phi, np.asarray(robot.sections_m), s=np.asarray(robot.keypoint_s_m))
    return T[:, :3, 3]


def keypoint_errors_m(predicted: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Euclidean error of each key point, (..., K, 3) x2 -> (..., K), metres."""
    return np.linalg.norm(np.asarray(predicted) - np.asarray(truth), axis=-1)
