"""Regression targets: key points or PCC parameters, standardised with training statistics.

- ``keypoints``: 3 values per key point, the flat order ``p1_x, p1_y, p1_z, p2_x, ...`` (metres).
- ``pcc``: 2 values per section, the wrap-free ``(kappa cos phi, kappa sin phi)`` (1/m)
  (:func:`voke.shapes.pcc.pcc_to_kxy`); predictions become key points through the robot's
  forward kinematics.

The network sees ``(y - mean) / std`` with mean and std over the training split.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from voke.config import RobotConfig
from voke.shapes.pcc import pcc_from_kxy, pcc_to_kxy
from voke.shapes.points import flatten_keypoints, keypoints_from_pcc, unflatten_keypoints

TargetKind = Literal["keypoints", "pcc"]
MIN_STD = 1e-6


def raw_targets(kind: TargetKind, keypoints: np.ndarray, pcc: np.ndarray | None) -> np.ndarray:
    """Unstandardised targets (N, D) of every frame (NaN where ground truth is missing).

    Args:
        kind: ``keypoints`` or ``pcc``.
        keypoints: (N, K, 3) metres.
        pcc: (N, n, 2 or 3) kappa, phi[, length] per section, or None.

    Raises:
        ValueError: ``pcc`` targets asked for a dataset without PCC columns.
    """
    if kind == "keypoints":
        return flatten_keypoints(keypoints).astype(np.float64)
    if kind == "pcc":
        if pcc is None:
            raise ValueError(
                "target 'pcc' needs PCC columns (s<i>_kappa, s<i>_phi) in frames.csv; the "
                "dataset has none"
            )
        kxy = pcc_to_kxy(pcc[..., 0], pcc[..., 1])
        return kxy.reshape(len(kxy), -1)
    raise ValueError(f"unknown target kind {kind!r} (expected 'keypoints' or 'pcc')")


@dataclass(frozen=True)
class TargetCodec:
    """Standardisation and decoding of one run's targets.

    Attributes:
        kind: ``keypoints`` or ``pcc``.
        mean: (D,) training mean.
        std: (D,) training standard deviation (at least :data:`MIN_STD`).
    """

    kind: TargetKind
    mean: np.ndarray
    std: np.ndarray

    @classmethod
    def fit(cls, kind: TargetKind, train_targets: np.ndarray) -> TargetCodec:
        """Statistics of the training targets (N, D) (no NaN)."""
        if len(train_targets) == 0:
            raise ValueError("no training frame with complete ground truth")
        return cls(
            kind,
            train_targets.mean(axis=0),
            np.maximum(train_targets.std(axis=0), MIN_STD),
        )

    @property
    def size(self) -> int:
        return len(self.mean)

    def encode(self, targets: np.ndarray) -> np.ndarray:
        """(N, D) raw -> (N, D) float32 standardised."""
        return ((targets - self.mean) / self.std).astype(np.float32)

    def decode(self, outputs: np.ndarray) -> np.ndarray:
        """(N, D) network outputs -> (N, D) raw targets (metres or 1/m)."""
        return np.asarray(outputs, dtype=np.float64) * self.std + self.mean

    def keypoints(self, outputs: np.ndarray, robot: RobotConfig) -> np.ndarray:
        """(N, D) network outputs -> (N, K, 3) key points in metres, base frame."""
        raw = self.decode(outputs)
        if self.kind == "keypoints":
            return unflatten_keypoints(raw)
        kappa, phi = pcc_from_kxy(raw.reshape(len(raw), -1, 2))
        return np.stack([keypoints_from_pcc(robot, k, p) for k, p in zip(kappa, phi)])

    def to_dict(self) -> dict:
        return {"kind": self.kind, "mean": self.mean.tolist(), "std": self.std.tolist()}

    @classmethod
    def from_dict(cls, data: dict) -> TargetCodec:
        return cls(data["kind"], np.asarray(data["mean"], float), np.asarray(data["std"], float))


def target_names(kind: TargetKind, robot: RobotConfig) -> list[str]:
    """Names of the D outputs (``p1_x``, ... or ``s1_kx``, ...)."""
    if kind == "keypoints":
        return [f"{n}_{a}" for n in robot.keypoint_names for a in "xyz"]
    return [f"s{i}_{c}" for i in range(1, robot.n_sections + 1) for c in ("kx", "ky")]


def tip_index(robot: RobotConfig) -> int:
    """Index of the key point farthest along the backbone (the tip)."""
    return int(np.argmax(robot.keypoint_s_m))
