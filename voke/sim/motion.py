"""Simulated robot motions and backbones (pure functions of time and seed).

Motions return per-section bending components ``kxy`` (n, 2) = (kappa cos phi, kappa sin phi),
in 1/m. The backbone can deviate from PCC (curvature varying along each section and gravity sag),
so that PCC is not trivially exact for the simulated robot.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from voke.config import RobotConfig
from voke.shapes.pcc import arc_transforms, pcc_to_kxy


@dataclass(frozen=True)
class BackboneOptions:
    """Deviations from PCC.

    Attributes:
        curvature_variation: relative change of curvature from a section's start to its end
            (0: constant; 0.3: from 0.85 to 1.15 times the nominal curvature).
        gravity_sag: bending towards base -z per metre of overhanging length, 1/m per m.
        step_m: integration step along the backbone, metres.
    """

    curvature_variation: float = 0.0
    gravity_sag: float = 0.0
    step_m: float = 0.001

    @property
    def is_pcc(self) -> bool:
        return self.curvature_variation == 0.0 and self.gravity_sag == 0.0


def motion_kxy(robot: RobotConfig, t_s: float, seed: int = 0) -> np.ndarray:
    """Bending components (n, 2) of the robot's simulated motion at time ``t_s`` (seconds).

    - ``circles`` (WaxCast): section i's bending plane turns once per ``periods_s[i]``; its
      curvature swings between 10 % and 100 % of ``max_curvature[i]`` on a slower period.
    - ``random`` (SoPrA): a sum of sinusoids with random frequencies below 1/period and random
      phases (smooth, repeatable for a seed), limited to ``max_curvature``.
    - ``strokes`` (fish tail): planar strokes (ky = 0), the distal chamber lagging the proximal
      one, with a slowly varying amplitude.
    """
    rng = np.random.default_rng(seed)
    n = robot.n_sections
    periods = np.asarray(robot.motion.periods_s)
    kmax = np.asarray(robot.motion.max_curvature)
    kind = robot.motion.kind
    if kind == "circles":
        phase = rng.uniform(0, 2 * np.pi, size=(2, n))
        phi = 2 * np.pi * t_s / periods + phase[0]
        swing_period = 0.37 * periods + 11.3
        kappa = kmax * (0.55 + 0.45 * np.sin(2 * np.pi * t_s / swing_period + phase[1]))
        return pcc_to_kxy(kappa, phi)
    if kind == "random":
        n_waves = 4
        freq = rng.uniform(0.15, 1.0, size=(n, 2, n_waves)) / periods[:, None, None]
        phase = rng.uniform(0, 2 * np.pi, size=(n, 2, n_waves))
        amp = rng.uniform(0.5, 1.0, size=(n, 2, n_waves))
        waves = (amp * np.sin(2 * np.pi * freq * t_s + phase)).sum(axis=-1) / amp.sum(axis=-1)
        kxy = waves * kmax[:, None] * 1.4
        norm = np.linalg.norm(kxy, axis=1, keepdims=True)
        return kxy * np.minimum(1.0, kmax[:, None] / np.maximum(norm, 1e-12))
    if kind == "strokes":
        phase = rng.uniform(0, 2 * np.pi)
        amplitude = 0.65 + 0.35 * np.sin(2 * np.pi * t_s / 9.1 + phase)
        lag = 0.8 * np.arange(n)
        kx = kmax * amplitude * np.sin(2 * np.pi * t_s / periods - lag + phase)
        return np.column_stack([kx, np.zeros(n)])
    raise ValueError(f"unknown motion kind {kind!r}")


def backbone_frames(
    kxy: np.ndarray, lengths: np.ndarray, s: np.ndarray, options: BackboneOptions
) -> np.ndarray:
    """Backbone frames (M, 4, 4) at arc lengths ``s`` (M,), base frame.

    Integrates the backbone in steps of ``options.step_m`` with the curvature profile and gravity
    sag of ``options``; with both zero this equals :func:`voke.shapes.pcc.pcc_forward`.

    Args:
        kxy: nominal bending components per section (n, 2), 1/m.
        lengths: section lengths (n,), metres.
        s: requested arc lengths in [0, sum(lengths)], metres.
        options: the deviations from PCC.
    """
    lengths = np.asarray(lengths, dtype=float)
    total = float(lengths.sum())
    n_steps = max(1, int(np.ceil(total / options.step_m)))
    grid = np.linspace(0.0, total, n_steps + 1)
    ds = np.diff(grid)
    mid = 0.5 * (grid[:-1] + grid[1:])
    starts = np.concatenate([[0.0], np.cumsum(lengths)[:-1]])
    section = np.minimum(np.searchsorted(np.cumsum(lengths), mid, side="left"), len(lengths) - 1)
    local = (mid - starts[section]) / lengths[section]  # 0..1 along the section
    scale = 1.0 + options.curvature_variation * (local - 0.5)
    steps = arc_transforms(kxy[section, 0] * scale, kxy[section, 1] * scale, ds)
    frames = np.empty((n_steps + 1, 4, 4))
    frames[0] = np.eye(4)
    down = np.array([0.0, 0.0, -1.0])
    for j in range(n_steps):
        T = frames[j] @ steps[j]
        if options.gravity_sag:
            tangent = T[:3, 2]
            axis = np.cross(tangent, down)
            sin_a = np.linalg.norm(axis)
            if sin_a > 1e-12:
                angle = options.gravity_sag * (total - grid[j + 1]) * ds[j] * sin_a
                R = Rotation.from_rotvec(axis / sin_a * angle).as_matrix()
                T[:3, :3] = R @ T[:3, :3]
        frames[j + 1] = T
    # Interpolate requested positions: step from the nearest grid frame below.
    s = np.clip(np.atleast_1d(np.asarray(s, dtype=float)), 0.0, total)
    idx = np.minimum(np.searchsorted(grid, s, side="right") - 1, n_steps - 1)
    rest = s - grid[idx]
    sec = np.minimum(np.searchsorted(np.cumsum(lengths), s, side="left"), len(lengths) - 1)
    loc = (np.maximum(s - 0.5 * rest, 0) - starts[sec]) / lengths[sec]
    sc = 1.0 + options.curvature_variation * (loc - 0.5)
    return frames[idx] @ arc_transforms(kxy[sec, 0] * sc, kxy[sec, 1] * sc, rest)
