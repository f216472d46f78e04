"""Simulated robot motions and backbones (pure functions of time and seed).

Motions return per-section bending components ``kxy`` (n, 2) = (kappa cos phi, kappa sin phi),
in 1/m. The backbone can deviate from PCC (:class:`BackboneOptions`): curvature varying along
each section, sag under gravity, and sections that lengthen as they bend, so that PCC is not
trivially exact for the simulated robot. Lengthening moves the material: arc lengths of the
robot config (key points, stripes, section ends) are the unstretched arm's, and
:func:`stretch_arc_lengths` maps them onto the bent arm's backbone.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from scipy.spatial.transform import Rotation

from voke.config import RobotConfig
from voke.shapes.pcc import arc_transforms, pcc_to_kxy

#: the largest ``curvature_variation``: the curvature falls to zero at one end of the section
MAX_CURVATURE_VARIATION = 2.0
#: the shapes of the curvature along a section (:func:`curvature_scale`)
CURVATURE_PROFILES = ("linear", "arch")


def curvature_scale(local: np.ndarray, variation: np.ndarray, profile: str) -> np.ndarray:
    """The curvature along a section as a multiple of its nominal curvature.

    ``linear``: ``1 + v (u - 1/2)``, from ``1 - v/2`` at the start to ``1 + v/2`` at the end.
    ``arch``: ``1 - v/2 + v sin(pi u)``, ``1 - v/2`` at both ends and ``1 + v/2`` in the
    middle. Either way the largest curvature is ``(1 + v/2) / (1 - v/2)`` times the smallest.

    Args:
        local: position along the section, 0 (start) to 1 (end); any shape.
        variation: ``curvature_variation`` of each entry (broadcasts against ``local``).
        profile: one of :data:`CURVATURE_PROFILES`.
    """
    if profile == "arch":
        return 1.0 - 0.5 * variation + variation * np.sin(np.pi * local)
    return 1.0 + variation * (local - 0.5)


def curvature_variation_for_ratio(ratio: float) -> float:
    """The ``curvature_variation`` whose largest curvature is ``ratio`` times its smallest.

    Both profiles run between ``1 - v/2`` and ``1 + v/2`` times the nominal curvature, so
    ``v = 2 (ratio - 1) / (ratio + 1)``: a ratio of 4 is 1.2, of 5 is 4/3; for the linear
    profile, a ratio below 1 gives a curvature that falls along the section.
    """
    if not ratio > 0:
        raise ValueError(f"a curvature ratio must be > 0, got {ratio}")
    return 2.0 * (ratio - 1.0) / (ratio + 1.0)


@dataclass(frozen=True)
class BackboneOptions:
    """Deviations from PCC (all zero: the exact PCC arm).

    Attributes:
        curvature_variation: relative change of curvature from a section's start to its end,
            one value for every section or one per section: the curvature runs linearly from
            ``1 - v/2`` to ``1 + v/2`` times the nominal (0: constant; 0.3: 0.85 to 1.15; 1.2:
            0.4 to 1.6, a factor of 4, :func:`curvature_variation_for_ratio`; negative: falling).
            At most 2 in size (the curvature reaches zero at one end).
        gravity_sag: bending towards base -z per metre of overhanging length, 1/m per m.
        step_m: integration step along the backbone, metres.
        lengthening: how much longer a section is when bent to the motion's ``max_curvature``
            (0.1: 10 % longer), in proportion to its curvature (:func:`stretched_lengths`).
        curvature_profile: the shape of the curvature along each section
            (:func:`curvature_scale`): ``linear`` (rising from start to end, falling for a
            negative variation) or ``arch`` (lowest at both ends, highest in the middle, as in
            a chamber whose rigid end caps hold its ends straighter).
    """

    curvature_variation: float | tuple[float, ...] = 0.0
    gravity_sag: float = 0.0
    step_m: float = 0.001
    lengthening: float = 0.0
    curvature_profile: Literal["linear", "arch"] = "linear"

    def __post_init__(self) -> None:
        variation = self.curvature_variation
        if not isinstance(variation, (int, float)):
            object.__setattr__(self, "curvature_variation", tuple(float(v) for v in variation))
        values = np.atleast_1d(np.asarray(self.curvature_variation, dtype=float))
        if values.size == 0 or not np.all(np.abs(values) <= MAX_CURVATURE_VARIATION):
            raise ValueError(
                f"curvature_variation must lie in [-{MAX_CURVATURE_VARIATION:g}, "
                f"{MAX_CURVATURE_VARIATION:g}] (one value, or one per section), got {variation}"
            )
        if not (math.isfinite(self.gravity_sag) and self.gravity_sag >= 0):
            raise ValueError(f"gravity_sag must be >= 0, got {self.gravity_sag}")
        if not 0 <= self.lengthening < 1:
            raise ValueError(f"lengthening must lie in [0, 1), got {self.lengthening}")
        if not self.step_m > 0:
            raise ValueError(f"step_m must be > 0, got {self.step_m}")
        if self.curvature_profile not in CURVATURE_PROFILES:
            raise ValueError(
                f"curvature_profile must be one of {CURVATURE_PROFILES}, got "
                f"{self.curvature_profile!r}"
            )

    @property
    def is_pcc(self) -> bool:
        """No deviation from PCC at all."""
        return (
            not np.any(np.asarray(self.curvature_variation, dtype=float))
            and self.gravity_sag == 0.0
            and self.lengthening == 0.0
        )

    def section_variations(self, n_sections: int) -> np.ndarray:
        """``curvature_variation`` per section, (n_sections,).

        Raises:
            ValueError: a per-section tuple of another length.
        """
        values = np.asarray(self.curvature_variation, dtype=float)
        if values.ndim == 0:
            return np.full(n_sections, float(values))
        if len(values) != n_sections:
            raise ValueError(
                f"curvature_variation has {len(values)} values for {n_sections} sections"
            )
        return values


def robot_backbone(robot: RobotConfig) -> BackboneOptions:
    """The deviations from PCC that a robot config describes: its ``shape_model``'s.

    The lengthening with bending and the gravity sag of the refinement's shape model (none
    without one: the PCC arm). A varying curvature along the sections is something the model
    may fit, not an amount the config states, so it stays 0.
    """
    model = getattr(robot, "shape_model", None)
    if model is None:
        return BackboneOptions()
    return BackboneOptions(gravity_sag=model.gravity_sag, lengthening=model.lengthening)


def stretched_lengths(
    kxy: np.ndarray, lengths: np.ndarray, max_curvature: np.ndarray, lengthening: float
) -> np.ndarray:
    """Section lengths (n,) of the arm bent to ``kxy``, metres.

    Section i is ``1 + lengthening * min(1, kappa_i / max_curvature_i)`` times its length
    (``lengths``, the straight arm's): an arm without an inextensible backbone lengthens as its
    chambers are pressurised to bend it. ``lengthening`` 0 returns ``lengths`` unchanged.

    Args:
        kxy: bending components per section (n, 2), 1/m.
        lengths: the straight arm's section lengths (n,), metres.
        max_curvature: the curvature of full lengthening per section (n,), 1/m.
        lengthening: the relative lengthening at ``max_curvature``.
    """
    lengths = np.asarray(lengths, dtype=float)
    if not lengthening:
        return lengths
    bend = np.linalg.norm(np.asarray(kxy, dtype=float), axis=1) / np.asarray(max_curvature)
    return lengths * (1.0 + lengthening * np.minimum(bend, 1.0))


def stretch_arc_lengths(s: np.ndarray, lengths: np.ndarray, stretched: np.ndarray) -> np.ndarray:
    """Arc lengths on the straight arm -> the same material points' on the stretched arm.

    Each section stretches evenly: a point a fraction f along section i of ``lengths`` is the
    same fraction along section i of ``stretched``. Points beyond the last section (the tip
    cap) keep their distance from its end.

    Args:
        s: arc lengths (M,) on the straight arm, metres.
        lengths: the straight arm's section lengths (n,), metres.
        stretched: the stretched arm's section lengths (n,), metres.

    Returns:
        (M,) arc lengths on the stretched arm, metres.
    """
    s = np.asarray(s, dtype=float)
    knots = np.concatenate([[0.0], np.cumsum(lengths)])
    moved = np.concatenate([[0.0], np.cumsum(stretched)])
    inside = np.interp(s, knots, moved)
    return np.where(s > knots[-1], s - knots[-1] + moved[-1], inside)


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
    variation = options.section_variations(len(lengths))
    scale = curvature_scale(local, variation[section], options.curvature_profile)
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
    sc = curvature_scale(loc, variation[sec], options.curvature_profile)
    return frames[idx] @ arc_transforms(kxy[sec, 0] * sc, kxy[sec, 1] * sc, rest)
