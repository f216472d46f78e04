"""Shape models of the refinement: what a parameter vector says about the backbone.

Every model describes each section as ``segments`` constant-curvature sub-segments of equal
length, whose bending components ``(kx, ky)`` (1/m) are a linear combination of ``q``
coefficient pairs per section: ``kxy_sub[i] = sum_b basis[i, b] c_b`` with Legendre polynomials
of the sub-segment's centre ``u`` in ``[-1, 1]`` along the section as the basis.

- ``pcc``: one sub-segment, one coefficient pair: piecewise constant curvature (the default).
- ``linear``: curvature linear in arc length along each section (``c_0 + c_1 u``), on
  ``segments`` sub-segments (midpoint values of the line).
- ``quadratic``: ``c_0 + c_1 u + c_2 (3 u^2 - 1) / 2``.

``c_0`` is the section's mean bending; the others, the variation along it, carry a prior
``variation_prior`` (px^2 per (1/m)^2, the cost of a unit coefficient, as one outline point a
pixel off costs 1/2), so the fit stays near PCC where the masks do not say otherwise. With
``stretch`` bounds each section's length is a parameter too (its relative change, within the
bounds), and the cross-sections and key points move with the material they sit on. With
``gravity_sag`` the arm's own sag under gravity (towards base -z, in proportion to the arm's
length beyond each sub-segment) adds to every sub-segment's bending, so the parameters, and
the lengthening they drive, are the actuated bending alone (:func:`voke.refine.tube.shape_segments`).

Parameter vector (``theta``): the coefficients ``(n, q, 2)`` row by row, then ``n`` relative
stretches when fitted; the solvers append the cameras' edge offsets.
"""

from __future__ import annotations

import math
from collections import namedtuple
from dataclasses import dataclass

import numba
import numpy as np

from voke.config import RobotConfig

#: Bending coefficients per section and axis of each model kind.
_COEFFICIENTS = {"pcc": 1, "linear": 2, "quadratic": 3}

#: The compiled kernels' view of a shape model (:meth:`ShapeModel.pack`): ``basis`` (m, q);
#: ``lengths`` (n,) the nominal section lengths, m; ``stretch`` whether the lengths change at
#: all; ``free`` whether they are parameters, within ``lower``..``upper`` relative change, else
#: they follow the bending: ``lengthening * min(1, |c_0| / kmax)`` with ``kmax`` (n,) 1/m;
#: ``prior`` (n_theta,) each parameter's prior weight; ``first`` (n_theta,) the first
#: cross-section each parameter moves; ``cap`` the rigid tip cap's length, m; ``sag`` the
#: gravity sag, 1/m per m of overhang (0: none).
Shape = namedtuple(
    "Shape", "basis lengths stretch free lower upper lengthening kmax prior first cap sag"
)


@dataclass(frozen=True)
class ShapeModel:
    """A shape model for the refinement (see the module docstring).

    Attributes:
        kind: ``pcc``, ``linear`` or ``quadratic``.
        segments: constant-curvature sub-segments per section (1 for ``pcc``).
        variation_prior: prior weight of the curvature-variation coefficients, px^2 m^2.
        stretch: (lower, upper) bounds of each section's length relative to the robot's
            (e.g. (0.97, 1.12)), or None: the lengths are the robot's.
        stretch_prior: prior weight of a section's relative stretch, px^2.
        tip_end_weight: how many outline points the tube's end point counts in each camera,
            searched along the projected tip tangent (0: no tip-end term).
        lengthening: without ``stretch`` bounds, how much longer a section is when bent to its
            ``motion.max_curvature``, in proportion to its mean curvature below it (0.1: 10 %
            longer at full bend; the law of an arm whose chambers lengthen as they bend, the
            simulator's ``--lengthening``); no parameter of its own.
        gravity_sag: the arm's sag under gravity, bending towards base -z of this many 1/m
            per metre of (unstretched) arm beyond each sub-segment's middle (the simulator's
            ``--gravity-sag`` law); no parameter of its own.
    """

    kind: str = "pcc"
    segments: int = 1
    variation_prior: float = 0.0
    stretch: tuple[float, float] | None = None
    stretch_prior: float = 0.0
    tip_end_weight: float = 0.0
    lengthening: float = 0.0
    gravity_sag: float = 0.0

    def __post_init__(self) -> None:
        if self.kind not in _COEFFICIENTS:
            raise ValueError(
                f"shape model kind must be one of {sorted(_COEFFICIENTS)}, got {self.kind!r}"
            )
        if self.segments < _COEFFICIENTS[self.kind] or (self.kind == "pcc" and self.segments != 1):
            raise ValueError(
                f"shape model {self.kind!r}: segments must be "
                f"{'1' if self.kind == 'pcc' else f'>= {_COEFFICIENTS[self.kind]}'}, got {self.segments}"
            )
        if self.stretch is not None and not 0 < self.stretch[0] <= 1 <= self.stretch[1]:
            raise ValueError(
                f"stretch bounds must satisfy 0 < lower <= 1 <= upper, got {self.stretch}"
            )
        if min(self.variation_prior, self.stretch_prior, self.tip_end_weight, self.gravity_sag) < 0:
            raise ValueError(
                "variation_prior, stretch_prior, tip_end_weight and gravity_sag must be >= 0"
            )
        if not 0 <= self.lengthening < 1 or (self.lengthening and self.stretch is not None):
            raise ValueError(
                f"lengthening must lie in [0, 1) and exclude stretch bounds, got "
                f"{self.lengthening} with stretch {self.stretch}"
            )

    @classmethod
    def of(cls, robot: RobotConfig) -> ShapeModel:
        """The model the robot's config names (``shape_model:``), PCC without one."""
        cfg = getattr(robot, "shape_model", None)
        if cfg is None:
            return cls()
        return cls(
            cfg.kind,
            cfg.segments if cfg.kind != "pcc" else 1,
            cfg.variation_prior,
            tuple(cfg.stretch) if cfg.stretch is not None else None,
            cfg.stretch_prior,
            cfg.tip_end_weight,
            cfg.lengthening,
            cfg.gravity_sag,
        )

    @property
    def coefficients(self) -> int:
        """Coefficient pairs per section, q."""
        return _COEFFICIENTS[self.kind]

    def n_params(self, n_sections: int) -> int:
        """Length of the parameter vector for ``n_sections`` sections."""
        return n_sections * (2 * self.coefficients + (self.stretch is not None))

    def basis(self) -> np.ndarray:
        """(segments, q): Legendre polynomials at the sub-segments' centres along a section."""
        u = 2 * (np.arange(self.segments) + 0.5) / self.segments - 1
        columns = [np.ones_like(u), u, (3 * u**2 - 1) / 2][: self.coefficients]
        return np.stack(columns, axis=1)

    def start(self, kxy: np.ndarray) -> np.ndarray:
        """The parameters (n_theta,) of the PCC shape ``kxy`` (n, 2): no variation, no stretch."""
        kxy = np.asarray(kxy, dtype=float).reshape(-1, 2)
        coeffs = np.zeros((len(kxy), self.coefficients, 2))
        coeffs[:, 0] = kxy
        stretch = np.zeros(len(kxy) if self.stretch is not None else 0)
        return np.concatenate([coeffs.ravel(), stretch])

    def mean_kxy(self, theta: np.ndarray) -> np.ndarray:
        """(n, 2) each section's mean bending components in ``theta``, 1/m (its ``c_0``)."""
        n = len(theta) // (2 * self.coefficients + (self.stretch is not None))
        return np.asarray(theta[: 2 * n * self.coefficients]).reshape(n, self.coefficients, 2)[:, 0]

    def section_lengths(self, theta: np.ndarray, robot: RobotConfig) -> np.ndarray:
        """(n,) the section lengths of ``theta``, metres (the robot's without stretch)."""
        lengths = np.asarray(robot.sections_m, dtype=float)
        if self.stretch is not None:
            stretch = np.clip(theta[-robot.n_sections :], self.stretch[0] - 1, self.stretch[1] - 1)
            return lengths * (1 + stretch)
        bend = np.linalg.norm(self.mean_kxy(theta), axis=1) / np.asarray(robot.motion.max_curvature)
        return lengths * (1 + self.lengthening * np.minimum(1.0, bend))

    def bend_ratio(self, theta: np.ndarray, robot: RobotConfig) -> float:
        """The largest sub-segment curvature of ``theta`` over its section's max curvature."""
        n, q = robot.n_sections, self.coefficients
        coeffs = np.asarray(theta[: 2 * n * q]).reshape(n, q, 2)
        sub_kxy = np.einsum("mb,nbx->nmx", self.basis(), coeffs)  # (n, segments, 2), 1/m
        kmax = np.maximum(np.asarray(robot.motion.max_curvature, dtype=float), 1e-9)
        return float(np.max(np.linalg.norm(sub_kxy, axis=-1) / kmax[:, None]))

    def pack(self, robot: RobotConfig, s: np.ndarray) -> Shape:
        """The kernels' view of the model for ``robot``, cross-sections at arc lengths ``s`` (N,)."""
        n, q = robot.n_sections, self.coefficients
        lengths = np.asarray(robot.sections_m, dtype=float)
        prior = np.zeros(self.n_params(n))
        coeff_prior = prior[: 2 * n * q].reshape(n, q, 2)
        coeff_prior[:, 1:] = self.variation_prior
        prior[2 * n * q :] = self.stretch_prior
        starts = np.concatenate([[0.0], np.cumsum(lengths)[:-1]])
        section_first = np.array([np.count_nonzero(np.asarray(s) <= start) for start in starts])
        first = np.concatenate(
            [np.repeat(section_first, 2 * q), section_first[: n if self.stretch else 0]]
        )
        lower, upper = self.stretch or (1.0, 1.0)
        return Shape(
            np.ascontiguousarray(self.basis()),
            lengths,
            self.stretch is not None or self.lengthening > 0,
            self.stretch is not None,
            lower - 1.0,
            upper - 1.0,
            float(self.lengthening),
            np.maximum(np.asarray(robot.motion.max_curvature, dtype=float), 1e-9),
            prior,
            first.astype(np.int64),
            float(robot.length_m - lengths.sum()),
            float(self.gravity_sag),
        )


@numba.njit(cache=True, nogil=True)
def segments(shape, theta):
    """The sub-segments' bending components (n m, 2), 1/m, and lengths (n m,), m, of ``theta``."""
    basis, lengths = shape.basis, shape.lengths
    m, q = basis.shape
    n = lengths.shape[0]
    if m == 1 and q == 1 and not shape.stretch:  # PCC: theta is kxy row by row
        return theta.reshape(n, 2), lengths
    kxy = np.empty((n * m, 2))
    sub_lengths = np.empty(n * m)
    for k in range(n):
        length = lengths[k] * (1.0 + stretch_of(shape, theta, k)) if shape.stretch else lengths[k]
        for i in range(m):
            for axis in range(2):
                value = 0.0
                for b in range(q):
                    value += basis[i, b] * theta[2 * (k * q + b) + axis]
                kxy[k * m + i, axis] = value
            sub_lengths[k * m + i] = length / m
    return kxy, sub_lengths


@numba.njit(cache=True, nogil=True)
def stretch_of(shape, theta, k):
    """Section ``k``'s relative stretch in ``theta`` (0 without).

    A free stretch within the model's bounds, or the bending-coupled lengthening.
    """
    if not shape.stretch:
        return 0.0
    q = shape.basis.shape[1]
    n = shape.lengths.shape[0]
    if shape.free:
        return min(max(theta[2 * n * q + k], shape.lower), shape.upper)
    bend = math.hypot(theta[2 * k * q], theta[2 * k * q + 1]) / shape.kmax[k]
    return shape.lengthening * min(1.0, bend)


@numba.njit(cache=True, nogil=True)
def clip_stretch(shape, theta):
    """Keep ``theta``'s stretches (in place) within the model's bounds."""
    if shape.free:
        n, q = shape.lengths.shape[0], shape.basis.shape[1]
        for k in range(n):
            theta[2 * n * q + k] = stretch_of(shape, theta, k)


@numba.njit(cache=True, nogil=True)
def stretched_arcs(shape, theta, s):
    """Arc lengths (N,) of the material points at nominal arc lengths ``s`` (N,) under ``theta``.

    A point within a section keeps its share of the section; one on the tip cap its distance
    from the sections' end. ``s`` itself without stretch.
    """
    if not shape.stretch:
        return s
    lengths = shape.lengths
    n = lengths.shape[0]
    factors = np.ones(n + 1)  # each section's length factor, then the tip cap's
    for k in range(n):
        factors[k] = 1.0 + stretch_of(shape, theta, k)
    out = np.empty(s.shape[0])
    for j in range(s.shape[0]):
        start, moved_start, k = 0.0, 0.0, 0
        while k < n and s[j] > start + lengths[k]:
            moved_start += lengths[k] * factors[k]
            start += lengths[k]
            k += 1
        out[j] = moved_start + (s[j] - start) * factors[k]
    return out


@numba.njit(cache=True, nogil=True)
def prior_cost(shape, theta):
    """The prior's cost of ``theta``: sum of prior weight * parameter^2 / 2."""
    cost = 0.0
    for p in range(shape.prior.shape[0]):
        cost += 0.5 * shape.prior[p] * theta[p] * theta[p]
    return cost


@numba.njit(cache=True, nogil=True)
def add_prior(shape, theta, A, g, factor):
    """Add the prior (times ``factor``) to Gauss-Newton's ``A`` (P, P) and ``g`` (P,) in place."""
    for p in range(shape.prior.shape[0]):
        A[p, p] += factor * shape.prior[p]
        g[p] += factor * shape.prior[p] * theta[p]
