"""The robot's tube and its outline in each camera's mask (compiled with numba).

The robot is a tube of radius ``diameter_m / 2`` around its PCC backbone
(:mod:`voke.shapes.pcc`), cross-sections at arc lengths ``s`` (a rigid tip cap beyond the
sections continues straight along the tip's tangent). For a camera centred at ``C``, the tube's
outline in the image is the projection of two points per cross-section: on the cross-section's
circle (centre ``c``, tangent ``t``, radius ``r``) the points whose surface normal is
perpendicular to the viewing ray, ``c + r (cos a e1 +- sin a e2)`` with ``e1`` the unit part of
``c - C`` normal to ``t``, ``e2 = t x e1`` and ``cos a = -r / |(c - C) normal to t|``, each
projected by :func:`voke.refine.cameras.project_to_mask`. :func:`normal_jacobian` gives the
outline's motion along its normals per unit change of each parameter, what the solvers need.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from voke.config import RobotConfig
from voke.refine.cameras import project_to_mask


@numba.njit(cache=True, nogil=True)
def _sinc(x: float) -> float:
    """sin(x) / x, exact near 0."""
    if abs(x) < 1e-4:
        return 1.0 - x * x / 6.0
    return math.sin(x) / x


@numba.njit(cache=True, nogil=True)
def arc(kx, ky, ell, R, p):
    """Rotation (3, 3) into ``R`` and position (3,) into ``p`` of an arc's end.

    Relative to the arc's start (arc length ``ell`` m, bending components kx, ky 1/m); as
    :func:`voke.shapes.pcc.arc_transforms`.
    """
    theta = math.hypot(kx, ky) * ell
    a = _sinc(theta)  # sin(theta) / theta
    half = _sinc(0.5 * theta)
    b = 0.5 * half * half  # (1 - cos theta) / theta^2
    wx, wy = -ky * ell, kx * ell  # rotation vector (wx, wy, 0)
    # R = I + a [w]x + b ([w][w]^T - theta^2 I)
    R[0, 0] = 1.0 + b * (wx * wx - theta * theta)
    R[0, 1] = b * wx * wy
    R[0, 2] = a * wy
    R[1, 0] = b * wx * wy
    R[1, 1] = 1.0 + b * (wy * wy - theta * theta)
    R[1, 2] = -a * wx
    R[2, 0] = -a * wy
    R[2, 1] = a * wx
    R[2, 2] = 1.0 - b * theta * theta
    radial = ell * ell * b
    p[0] = kx * radial
    p[1] = ky * radial
    p[2] = ell * a


@numba.njit(cache=True, nogil=True)
def backbone(kxy, lengths, s, centres, tangents, first=0):
    """Backbone positions (N, 3) and unit tangents (N, 3), base frame, at arc lengths ``s``.

    ``s`` is (N,), for bending components ``kxy`` (n, 2) and section lengths (n,); beyond the last
    section the backbone continues straight (a rigid tip cap). Rows before ``first`` are left
    as they are.
    """
    n = lengths.shape[0]
    R_starts = np.empty((n + 1, 3, 3))
    p_starts = np.zeros((n + 1, 3))
    s_starts = np.zeros(n + 1)
    R_starts[0] = np.eye(3)
    R_loc = np.empty((3, 3))
    p_loc = np.empty(3)
    for k in range(n):
        arc(kxy[k, 0], kxy[k, 1], lengths[k], R_loc, p_loc)
        R_starts[k + 1] = R_starts[k] @ R_loc
        p_starts[k + 1] = p_starts[k] + R_starts[k] @ p_loc
        s_starts[k + 1] = s_starts[k] + lengths[k]
    for j in range(first, s.shape[0]):
        k = 0
        while k < n - 1 and s[j] > s_starts[k + 1]:
            k += 1
        sigma = max(s[j] - s_starts[k], 0.0)
        beyond = max(sigma - lengths[k], 0.0)
        arc(kxy[k, 0], kxy[k, 1], sigma - beyond, R_loc, p_loc)
        for i in range(3):
            t = R_starts[k, i, 0] * R_loc[0, 2] + R_starts[k, i, 1] * R_loc[1, 2]
            t += R_starts[k, i, 2] * R_loc[2, 2]
            pos = R_starts[k, i, 0] * p_loc[0] + R_starts[k, i, 1] * p_loc[1]
            pos += R_starts[k, i, 2] * p_loc[2]
            centres[j, i] = p_starts[k, i] + pos + beyond * t
            tangents[j, i] = t


@numba.njit(cache=True, nogil=True)
def project_outline(kxy, lengths, s, radius, cams, outline, axis, first=0, with_axis=True):
    """The tube's outline in every camera's mask, in pixels, for bending components ``kxy``.

    ``kxy`` is (n, 2); ``outline`` (C, N, 2, 2) (camera, cross-section at arc length ``s[j]``,
    side, u/v) the two silhouette points of each cross-section, ``axis`` (C, N, 2) its
    projected centre.
    Cross-sections before ``first`` are left as they are (a change of a section's bending
    moves only the cross-sections beyond its start), and ``axis`` too without ``with_axis``.

    For a cross-section (centre c, unit tangent t) seen from the camera centre C: e is the unit
    part of c - C normal to t, f = t x e, and the silhouette points are c + r (cos a e +- sin a
    f) with cos a = -r / |(c - C) normal to t|.
    """
    N = s.shape[0]
    centres = np.empty((N, 3))
    tangents = np.empty((N, 3))
    backbone(kxy, lengths, s, centres, tangents, first)
    point = np.empty(3)
    for c in range(cams.shape[0]):
        cam = cams[c]
        for j in range(first, N):
            t0, t1, t2 = tangents[j, 0], tangents[j, 1], tangents[j, 2]
            w0, w1, w2 = centres[j, 0] - cam[12], centres[j, 1] - cam[13], centres[j, 2] - cam[14]
            along = w0 * t0 + w1 * t1 + w2 * t2
            e0, e1, e2 = w0 - along * t0, w1 - along * t1, w2 - along * t2
            dist = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
            e0, e1, e2 = e0 / dist, e1 / dist, e2 / dist
            f0, f1, f2 = t1 * e2 - t2 * e1, t2 * e0 - t0 * e2, t0 * e1 - t1 * e0
            cos_a = -radius / dist
            sin_a = math.sqrt(max(0.0, 1.0 - cos_a * cos_a))
            if with_axis:
                project_to_mask(centres[j], cam, axis[c, j])
            for side in range(2):
                sin_side = sin_a if side == 0 else -sin_a
                point[0] = centres[j, 0] + radius * (cos_a * e0 + sin_side * f0)
                point[1] = centres[j, 1] + radius * (cos_a * e1 + sin_side * f1)
                point[2] = centres[j, 2] + radius * (cos_a * e2 + sin_side * f2)
                project_to_mask(point, cam, outline[c, j, side])


@numba.njit(cache=True, nogil=True)
def outline_normals(outline, axis, normals):
    """Unit outward normals (C, N, 2, 2) of the outline points.

    From the projected backbone ``axis`` (C, N, 2) to the point; 0 where undefined (behind
    the camera).
    """
    for c in range(outline.shape[0]):
        for j in range(outline.shape[1]):
            for side in range(2):
                nx = outline[c, j, side, 0] - axis[c, j, 0]
                ny = outline[c, j, side, 1] - axis[c, j, 1]
                norm = math.hypot(nx, ny)
                if not norm > 1e-9:
                    nx, ny, norm = 0.0, 0.0, 1.0
                normals[c, j, side, 0] = nx / norm
                normals[c, j, side, 1] = ny / norm


@numba.njit(cache=True, nogil=True)
def first_moved(lengths, s):
    """(2 n,) per bending component the first cross-section (of arc lengths ``s`` (N,)) it moves.

    It moves those beyond its section's start.
    """
    n = lengths.shape[0]
    first = np.empty(2 * n, dtype=np.int64)
    start = 0.0
    for k in range(n):
        j = 0
        while j < s.shape[0] and s[j] <= start:
            j += 1
        first[2 * k] = j
        first[2 * k + 1] = j
        start += lengths[k]
    return first


@numba.njit(cache=True, nogil=True)
def normal_jacobian(kxy, lengths, s, radius, cams, outline, normals, first, fit_bias, J):
    """Fill ``J`` (C, N, 2, P), the outline's Jacobian along its normals.

    The outline points' motion along their (fixed) normals per unit change of each bending
    component (forward differences; only the cross-sections a
    component moves are projected again), then 1 for each camera's edge offset when it is
    fitted.
    """
    n = kxy.shape[0]
    C, N = outline.shape[0], outline.shape[1]
    h = 1e-6
    moved = np.empty((C, N, 2, 2))
    moved_axis = np.empty((C, N, 2))
    J[:] = 0.0
    for k in range(2 * n):
        kxy_h = kxy.copy()
        kxy_h[k // 2, k % 2] += h
        project_outline(kxy_h, lengths, s, radius, cams, moved, moved_axis, first[k], False)
        for c in range(C):
            for j in range(first[k], N):
                for side in range(2):
                    du = moved[c, j, side, 0] - outline[c, j, side, 0]
                    dv = moved[c, j, side, 1] - outline[c, j, side, 1]
                    d = (normals[c, j, side, 0] * du + normals[c, j, side, 1] * dv) / h
                    J[c, j, side, k] = d if np.isfinite(d) else 0.0
    if fit_bias:
        for c in range(C):
            J[c, :, :, 2 * n + c] = 1.0


def outline_samples(robot: RobotConfig, n_samples: int) -> np.ndarray:
    """Arc lengths (n_samples,) of the tube's cross-sections, metres.

    Evenly spaced over the robot's whole length (tip cap included), centred in their intervals.
    """
    return robot.length_m * (np.arange(n_samples) + 0.5) / n_samples
