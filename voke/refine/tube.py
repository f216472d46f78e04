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
from voke.refine.models import segments, stretched_arcs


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
def silhouette_arms(centre, tangent, cam, radius, arms):
    """Fill ``arms`` (2, 3), the offsets (metres) from a cross-section's centre to its silhouette.

    The two silhouette points are seen from the camera centre ``cam[12:15]``. For the
    cross-section (centre c, unit tangent t) seen from the camera centre C: e is the
    unit part of c - C normal to t, f = t x e, and the offsets are r (cos a e +- sin a f) with
    cos a = -r / |(c - C) normal to t|; ``arms[0]`` takes +, ``arms[1]`` -.
    """
    t0, t1, t2 = tangent[0], tangent[1], tangent[2]
    w0, w1, w2 = centre[0] - cam[12], centre[1] - cam[13], centre[2] - cam[14]
    along = w0 * t0 + w1 * t1 + w2 * t2
    e0, e1, e2 = w0 - along * t0, w1 - along * t1, w2 - along * t2
    dist = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
    e0, e1, e2 = e0 / dist, e1 / dist, e2 / dist
    f0, f1, f2 = t1 * e2 - t2 * e1, t2 * e0 - t0 * e2, t0 * e1 - t1 * e0
    cos_a = -radius / dist
    sin_a = math.sqrt(max(0.0, 1.0 - cos_a * cos_a))
    for side in range(2):
        sin_side = sin_a if side == 0 else -sin_a
        arms[side, 0] = radius * (cos_a * e0 + sin_side * f0)
        arms[side, 1] = radius * (cos_a * e1 + sin_side * f1)
        arms[side, 2] = radius * (cos_a * e2 + sin_side * f2)


@numba.njit(cache=True, nogil=True)
def project_outline(kxy, lengths, s, radius, cams, outline, axis, first=0, with_axis=True):
    """The tube's outline in every camera's mask, in pixels, for bending components ``kxy``.

    ``kxy`` is (n, 2); ``outline`` (C, N, 2, 2) (camera, cross-section at arc length ``s[j]``,
    side, u/v) the two silhouette points of each cross-section, ``axis`` (C, N, 2) its
    projected centre.
    Cross-sections before ``first`` are left as they are (a change of a section's bending
    moves only the cross-sections beyond its start), and ``axis`` too without ``with_axis``.
    The silhouette points are the centres plus :func:`silhouette_arms`.
    """
    N = s.shape[0]
    centres = np.empty((N, 3))
    tangents = np.empty((N, 3))
    backbone(kxy, lengths, s, centres, tangents, first)
    point, arms = np.empty(3), np.empty((2, 3))
    for c in range(cams.shape[0]):
        cam = cams[c]
        for j in range(first, N):
            silhouette_arms(centres[j], tangents[j], cam, radius, arms)
            if with_axis:
                project_to_mask(centres[j], cam, axis[c, j])
            for side in range(2):
                for q in range(3):
                    point[q] = centres[j, q] + arms[side, q]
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
def project_end(kxy, lengths, s_end, radius, cams, ends, end_normals):
    """The tube's end point in every camera's mask, ``ends`` (C, 2), and its normal (C, 2).

    The normal is the projected tip tangent (unit, mask pixels); the end point is the point of
    the end face's rim (centre at arc length ``s_end``, radius ``radius``) that projects
    farthest along it: the rim direction ``w`` normal to the tangent that maximises the
    projection's motion along the normal, to first order (the projection's Jacobian at the
    centre). Normal 0 where the tangent points along the viewing ray.
    """
    s = np.array([s_end])
    centre = np.empty((1, 3))
    tangent = np.empty((1, 3))
    backbone(kxy, lengths, s, centre, tangent)
    c0, t = centre[0], tangent[0]
    eps = 1e-4
    uv0, uv1, point = np.empty(2), np.empty(2), np.empty(3)
    for c in range(cams.shape[0]):
        project_to_mask(c0, cams[c], uv0)
        point[:] = c0 + eps * t
        project_to_mask(point, cams[c], uv1)
        du, dv = uv1[0] - uv0[0], uv1[1] - uv0[1]
        norm = math.hypot(du, dv)
        if not norm > 1e-6 * eps:  # along the viewing ray, or behind the camera
            ends[c, 0], ends[c, 1] = uv0[0], uv0[1]
            end_normals[c, 0], end_normals[c, 1] = 0.0, 0.0
            continue
        du, dv = du / norm, dv / norm
        w = np.zeros(3)
        for i in range(3):  # w = J^T d, J the projection's Jacobian at the centre
            point[:] = c0
            point[i] += eps
            project_to_mask(point, cams[c], uv1)
            w[i] = (du * (uv1[0] - uv0[0]) + dv * (uv1[1] - uv0[1])) / eps
        w -= (w[0] * t[0] + w[1] * t[1] + w[2] * t[2]) * t
        w_norm = math.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2])
        if w_norm > 0.0:
            w /= w_norm
        point[:] = c0 + radius * w
        project_to_mask(point, cams[c], uv1)
        ends[c, 0], ends[c, 1] = uv1[0], uv1[1]
        end_normals[c, 0], end_normals[c, 1] = du, dv


@numba.njit(cache=True, nogil=True)
def shape_segments(shape, theta):
    """The sub-segments' bending components (n m, 2), 1/m, and lengths (n m,), m, of ``theta``.

    :func:`voke.refine.models.segments` plus the gravity sag (``shape.sag``, 1/m per m): each
    sub-segment bends towards base -z by ``sag`` times the unstretched arm's length beyond its
    middle, times the part of -z across its tangent there, as the simulator's
    ``--gravity-sag`` (first order: the sub-segment's own bending gives the middle's tangent).
    The sag depends on the sub-segments before it only, so a parameter still moves only the
    cross-sections from its section on.
    """
    kxy, lengths = segments(shape, theta)
    if shape.sag == 0.0:
        return kxy, lengths
    kxy = kxy.copy()  # for PCC, ``segments`` returns a view of ``theta``
    m = shape.basis.shape[0]
    rest = shape.lengths
    beyond = np.sum(rest)  # unstretched arm beyond the current sub-segment's start
    z = np.array([0.0, 0.0, 1.0])  # base z in the current sub-segment's start frame (R's row 2)
    R_loc, p_loc = np.empty((3, 3)), np.empty(3)
    for i in range(kxy.shape[0]):
        sub_rest = rest[i // m] / m
        arc(kxy[i, 0], kxy[i, 1], 0.5 * lengths[i], R_loc, p_loc)
        # base z in the middle's frame; -z's part across the tangent bends the arm
        z_x = z[0] * R_loc[0, 0] + z[1] * R_loc[1, 0] + z[2] * R_loc[2, 0]
        z_y = z[0] * R_loc[0, 1] + z[1] * R_loc[1, 1] + z[2] * R_loc[2, 1]
        overhang = beyond - 0.5 * sub_rest
        kxy[i, 0] -= shape.sag * overhang * z_x
        kxy[i, 1] -= shape.sag * overhang * z_y
        arc(kxy[i, 0], kxy[i, 1], lengths[i], R_loc, p_loc)
        z0 = z[0] * R_loc[0, 0] + z[1] * R_loc[1, 0] + z[2] * R_loc[2, 0]
        z1 = z[0] * R_loc[0, 1] + z[1] * R_loc[1, 1] + z[2] * R_loc[2, 1]
        z[2] = z[0] * R_loc[0, 2] + z[1] * R_loc[1, 2] + z[2] * R_loc[2, 2]
        z[0], z[1] = z0, z1
        beyond -= sub_rest
    return kxy, lengths


@numba.njit(cache=True, nogil=True)
def project_shape(shape, theta, s, radius, cams, outline, axis, first=0, with_axis=True):
    """:func:`project_outline` of the shape model's parameters ``theta`` (``shape``: its kernels' view).

    Cross-sections at the nominal arc lengths ``s`` (N,), moved with the material when the
    model stretches; returns the sub-segments' bending components and lengths.
    """
    kxy, lengths = shape_segments(shape, theta)
    arcs = stretched_arcs(shape, theta, s)
    project_outline(kxy, lengths, arcs, radius, cams, outline, axis, first, with_axis)
    return kxy, lengths


@numba.njit(cache=True, nogil=True)
def project_shape_end(shape, theta, radius, cams, ends, end_normals):
    """:func:`project_end` of the shape model's parameters ``theta``: the tube's far end."""
    kxy, lengths = shape_segments(shape, theta)
    project_end(kxy, lengths, np.sum(lengths) + shape.cap, radius, cams, ends, end_normals)


@numba.njit(cache=True, nogil=True)
def normal_jacobian(
    shape, theta, s, radius, cams, outline, normals, fit_bias, J, ends, end_normals, J_end,
    with_end,
):  # fmt: skip
    """Fill ``J`` (C, N, 2, P), the outline's Jacobian along its normals, and ``J_end`` (C, P).

    The outline points' motion along their (fixed) normals per unit change of each shape
    parameter (forward differences, backward at a stretch's upper bound; only the
    cross-sections a parameter moves, from ``shape.first``, are projected again; the models
    with sub-segments or stretch by the chain rule through the backbone instead,
    :func:`chain_jacobian`, about 0.6 times the time for the soft robot's), then 1 for each
    camera's edge offset when it is fitted. With ``with_end`` the same for the tube's end
    points ``ends`` (C, 2) along ``end_normals`` (C, 2), else ``J_end`` stays 0.
    """
    n_theta = theta.shape[0]
    C, N = outline.shape[0], outline.shape[1]
    h = 1e-6
    if shape.basis.shape[0] > 1 or shape.stretch:  # sub-segments: through the backbone
        chain_jacobian(shape, theta, s, radius, cams, normals, J)
        if with_end:
            end_jacobian(shape, theta, radius, cams, ends, end_normals, J_end)
        if fit_bias:
            for c in range(C):
                J[c, :, :, n_theta + c] = 1.0
                J_end[c, n_theta + c] = 1.0
        return
    moved = np.empty((C, N, 2, 2))
    moved_axis = np.empty((C, N, 2))
    moved_ends = np.empty((C, 2))
    moved_end_normals = np.empty((C, 2))
    J[:] = 0.0
    J_end[:] = 0.0
    n_coeffs = 2 * shape.lengths.shape[0] * shape.basis.shape[1]
    for k in range(n_theta):
        theta_h = theta.copy()
        step = -h if k >= n_coeffs and theta[k] + h > shape.upper else h
        theta_h[k] += step
        project_shape(shape, theta_h, s, radius, cams, moved, moved_axis, shape.first[k], False)
        for c in range(C):
            for j in range(shape.first[k], N):
                for side in range(2):
                    du = moved[c, j, side, 0] - outline[c, j, side, 0]
                    dv = moved[c, j, side, 1] - outline[c, j, side, 1]
                    d = (normals[c, j, side, 0] * du + normals[c, j, side, 1] * dv) / step
                    J[c, j, side, k] = d if np.isfinite(d) else 0.0
        if with_end:
            project_shape_end(shape, theta_h, radius, cams, moved_ends, moved_end_normals)
            for c in range(C):
                du, dv = moved_ends[c, 0] - ends[c, 0], moved_ends[c, 1] - ends[c, 1]
                d = (end_normals[c, 0] * du + end_normals[c, 1] * dv) / step
                J_end[c, k] = d if np.isfinite(d) else 0.0
    if fit_bias:
        for c in range(C):
            J[c, :, :, n_theta + c] = 1.0
            J_end[c, n_theta + c] = 1.0


@numba.njit(cache=True, nogil=True)
def end_jacobian(shape, theta, radius, cams, ends, end_normals, J_end):
    """Fill ``J_end`` (C, P): the end points' motion along ``end_normals`` per shape parameter.

    Forward differences (backward at a stretch's upper bound), as :func:`normal_jacobian`.
    """
    C = ends.shape[0]
    h = 1e-6
    moved_ends = np.empty((C, 2))
    moved_end_normals = np.empty((C, 2))
    J_end[:] = 0.0
    n_coeffs = 2 * shape.lengths.shape[0] * shape.basis.shape[1]
    for k in range(theta.shape[0]):
        theta_h = theta.copy()
        step = -h if k >= n_coeffs and theta[k] + h > shape.upper else h
        theta_h[k] += step
        project_shape_end(shape, theta_h, radius, cams, moved_ends, moved_end_normals)
        for c in range(C):
            du, dv = moved_ends[c, 0] - ends[c, 0], moved_ends[c, 1] - ends[c, 1]
            d = (end_normals[c, 0] * du + end_normals[c, 1] * dv) / step
            J_end[c, k] = d if np.isfinite(d) else 0.0


@numba.njit(cache=True, nogil=True)
def outline_gradients(shape, theta, s, radius, cams, normals, centres, tangents, grads, arms):
    """Per outline point, how its distance along its normal changes as its 3D point moves.

    For the shape's cross-sections (``centres``, ``tangents`` (N, 3) filled here): ``grads``
    (C, N, 2, 3) the gradient of the point's mask position along ``normals`` (C, N, 2, 2) with
    respect to its base-frame position (the projection's Jacobian transposed times the normal,
    pixels per metre, central differences), ``arms`` (C, N, 2, 3) the point's offset from its
    cross-section's centre, metres. 0 where the normal is undefined.
    """
    shape_backbone(shape, theta, s, centres, tangents)
    h = 1e-6
    point, uv_plus, uv_minus = np.empty(3), np.empty(2), np.empty(2)
    for c in range(cams.shape[0]):
        cam = cams[c]
        for j in range(s.shape[0]):
            silhouette_arms(centres[j], tangents[j], cam, radius, arms[c, j])
            for side in range(2):
                nx, ny = normals[c, j, side, 0], normals[c, j, side, 1]
                for i in range(3):
                    for q in range(3):
                        point[q] = centres[j, q] + arms[c, j, side, q]
                    point[i] += h
                    project_to_mask(point, cam, uv_plus)
                    point[i] -= 2.0 * h
                    project_to_mask(point, cam, uv_minus)
                    du, dv = uv_plus[0] - uv_minus[0], uv_plus[1] - uv_minus[1]
                    d = (nx * du + ny * dv) / (2.0 * h)
                    grads[c, j, side, i] = d if np.isfinite(d) else 0.0


@numba.njit(cache=True, nogil=True)
def chain_jacobian(shape, theta, s, radius, cams, normals, J):
    """Fill ``J`` (C, N, 2, n_theta...): the outline's Jacobian along its normals by the chain rule.

    Each parameter moves the backbone's cross-sections (centre ``dc``, tangent ``dt``; forward
    differences of the backbone alone, from ``shape.first``); an outline point moves with its
    cross-section as a rigid body, ``dc + (t x dt) x arm``: its sliding round the circle, and
    the turn about the tangent, keep it in the tube's tangent plane, which contains the
    viewing ray, so they do not move it across the outline (to first order). Then the
    projection's gradient along the normal (:func:`outline_gradients`) gives the pixels. One
    projection gradient per point instead of a re-projection per parameter.
    """
    C, N = normals.shape[0], normals.shape[1]
    centres, tangents = np.empty((N, 3)), np.empty((N, 3))
    moved_centres, moved_tangents = np.empty((N, 3)), np.empty((N, 3))
    grads, arms = np.empty((C, N, 2, 3)), np.empty((C, N, 2, 3))
    outline_gradients(shape, theta, s, radius, cams, normals, centres, tangents, grads, arms)
    J[:] = 0.0
    h = 1e-6
    n_coeffs = 2 * shape.lengths.shape[0] * shape.basis.shape[1]
    dX = np.empty(3)
    for k in range(theta.shape[0]):
        theta_h = theta.copy()
        step = -h if k >= n_coeffs and theta[k] + h > shape.upper else h
        theta_h[k] += step
        shape_backbone(shape, theta_h, s, moved_centres, moved_tangents, shape.first[k])
        for j in range(shape.first[k], N):
            dc0 = (moved_centres[j, 0] - centres[j, 0]) / step
            dc1 = (moved_centres[j, 1] - centres[j, 1]) / step
            dc2 = (moved_centres[j, 2] - centres[j, 2]) / step
            dt0 = (moved_tangents[j, 0] - tangents[j, 0]) / step
            dt1 = (moved_tangents[j, 1] - tangents[j, 1]) / step
            dt2 = (moved_tangents[j, 2] - tangents[j, 2]) / step
            t0, t1, t2 = tangents[j, 0], tangents[j, 1], tangents[j, 2]
            w0, w1, w2 = t1 * dt2 - t2 * dt1, t2 * dt0 - t0 * dt2, t0 * dt1 - t1 * dt0
            for c in range(C):
                for side in range(2):
                    a0, a1, a2 = arms[c, j, side, 0], arms[c, j, side, 1], arms[c, j, side, 2]
                    dX[0] = dc0 + w1 * a2 - w2 * a1
                    dX[1] = dc1 + w2 * a0 - w0 * a2
                    dX[2] = dc2 + w0 * a1 - w1 * a0
                    g = grads[c, j, side]
                    J[c, j, side, k] = g[0] * dX[0] + g[1] * dX[1] + g[2] * dX[2]


def outline_samples(robot: RobotConfig, n_samples: int) -> np.ndarray:
    """Arc lengths (n_samples,) of the tube's cross-sections, metres.

    Evenly spaced over the robot's whole length (tip cap included), centred in their intervals.
    """
    return robot.length_m * (np.arange(n_samples) + 0.5) / n_samples


@numba.njit(cache=True, nogil=True)
def shape_backbone(shape, theta, s, centres, tangents, first=0):
    """Backbone positions and tangents (N, 3) of the model's ``theta`` at nominal arc lengths ``s``.

    The material points at ``s`` (N,), moved with their section's stretch; rows before
    ``first`` are left as they are.
    """
    kxy, lengths = shape_segments(shape, theta)
    backbone(kxy, lengths, stretched_arcs(shape, theta, s), centres, tangents, first)
