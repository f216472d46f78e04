"""The solvers: one damped trial-step loop and the fits built on it (compiled with numba).

Every fit here is Levenberg-Marquardt over a flat parameter vector: :func:`damped_step` solves
the damped normal equations, evaluates the trial's cost through :func:`trial_cost` of the fit's
:data:`Problem` and, when the cost does not rise, accepts it (and lowers the damping), else
raises the damping and tries again. The fits differ only in their cost:

- :func:`fit_silhouette`, the edge fit: the shape model's parameters (:mod:`voke.refine.models`;
  for PCC the bending components ``(kappa cos phi, kappa sin phi)`` of every section), plus per
  camera an edge offset (the mask pipeline's outline lies a few pixels outside the robot's: the
  adaptive threshold's dark rim), minimising a Cauchy loss of the signed distances from the
  outline points to their edges, plus the model's prior, plus optionally the same loss for the
  tube's end point in each camera, searched along the projected tip tangent (the tip cap is
  seen by both cameras, so the fit must end neither short of the silhouette's end nor beyond
  it). The edges are searched again at every iteration (iterated closest points along the
  normals), and the loss's scale shrinks from ``search_px / 2`` to ``loss_scale_px``, so that a
  start several pixels off is pulled in before far points (blobs, clutter, another part of the
  tube) lose their weight. Each iteration searches the edges once: the accepted step's edges
  serve the next. It ends with :func:`fit_labels` on the binary masks' pixel labels
  (:mod:`voke.refine.labels`) where the mask is a sampled tube.
- :func:`fit_keypoints`: the PCC backbone through given key points (least squares), a start.
- :func:`tip_spread`: how well a converged edge fit pins the tip (Gauss-Newton's covariance).

Parameter vectors: the shape model's ``theta`` (``kxy`` (n, 2) row by row for PCC), then the C
edge offsets when they are fitted.
"""

from __future__ import annotations

import math
from collections import namedtuple

import numba
import numpy as np

from voke.refine.edges import (
    edge_reach,
    edge_residuals,
    end_residuals,
    find_edges,
    find_end_edges,
    forget_beyond,
)
from voke.refine.labels import label_loss, label_pixels, share_on_wrong_side
from voke.refine.models import add_prior, clip_stretch, prior_cost
from voke.refine.tube import (
    arc,
    backbone,
    normal_jacobian,
    outline_normals,
    project_shape,
    project_shape_end,
    shape_backbone,
)

#: What a :data:`Problem`'s trial cost measures.
EDGES, LABELS, KEYPOINTS = 0, 1, 2

#: One fit's data and buffers, what :func:`trial_cost` reads: ``kind`` (:data:`EDGES`,
#: :data:`LABELS` or :data:`KEYPOINTS`); the shape model (``shape``, a
#: :data:`voke.refine.models.Shape`; cross-sections at nominal arc lengths ``s`` (N,),
#: ``radius``) and cameras (``cams`` (C, 30), ``fit_bias``); ``prior_factor`` scales the model's
#: prior. The edge fit: the blurred ``masks`` (C, S, S), the search's ``reach``, the loss's
#: ``scale`` and the end term's ``end`` (3,): weight, offset factor, search distance; the label fit: the ``pixels`` and
#: ``orientation`` of :func:`voke.refine.labels.label_pixels` (``scale`` then the label loss's)
#: and ``J``, ``H``, ``grad``; the key point fit: the ``points`` (K, 3). A trial's results land
#: in ``moved``, ``moved_axis``, ``normals``, ``offsets``, ``r``, ``w``, ``ends``,
#: ``end_normals``, ``end_offsets``, ``end_r``, ``end_w`` (outline fits) or ``moved_points``,
#: ``tangents`` (key point fit), so after an accepted step they hold its.
Problem = namedtuple(
    "Problem",
    "kind shape s radius cams fit_bias prior_factor masks reach scale end pixels "
    "orientation J H grad points moved moved_axis normals offsets r w ends end_normals "
    "end_offsets end_r end_w moved_points tangents",
)


@numba.njit(cache=True, nogil=True)
def trial_cost(problem, trial):
    """The cost of the parameters ``trial`` (P,) in ``problem`` (a :data:`Problem`).

    Edges: the robust cost of the trial outline's edges (searched anew), and of its end points;
    labels: the pixel-label loss of the trial outline; both plus the model's prior. Key points:
    the squared distances of the trial's PCC backbone to the points, m^2.
    """
    shape = problem.shape
    if problem.kind == KEYPOINTS:
        kxy = trial.reshape(shape.lengths.shape[0], 2)
        backbone(kxy, shape.lengths, problem.s, problem.moved_points, problem.tangents)
        return np.sum((problem.moved_points - problem.points) ** 2)
    theta, bias = split_params(trial, shape.prior.shape[0], problem.cams.shape[0], problem.fit_bias)
    clip_stretch(shape, theta)
    moved, moved_axis = problem.moved, problem.moved_axis
    project_shape(shape, theta, problem.s, problem.radius, problem.cams, moved, moved_axis)
    prior = problem.prior_factor * prior_cost(shape, theta)
    if problem.kind == LABELS:
        return prior + label_loss(
            problem.pixels, problem.orientation, moved, bias, problem.scale, problem.J,
            problem.H, problem.grad, False,
        )  # fmt: skip
    find_edges(problem.masks, moved, moved_axis, bias, problem.reach, problem.normals,
               problem.offsets)  # fmt: skip
    cost = edge_residuals(problem.offsets, bias, problem.scale, problem.r, problem.w)
    weight, factor, end_search_px = problem.end[0], problem.end[1], problem.end[2]
    if weight > 0.0:
        expected = factor * bias
        project_shape_end(shape, theta, problem.radius, problem.cams, problem.ends,
                          problem.end_normals)  # fmt: skip
        find_end_edges(problem.masks, problem.ends, problem.end_normals, expected, end_search_px,
                       problem.end_offsets)  # fmt: skip
        cost += end_residuals(problem.end_offsets, expected, 0.5 * end_search_px, weight,
                              problem.end_r, problem.end_w)  # fmt: skip
    return cost + prior


@numba.njit(cache=True, nogil=True)
def damped_step(A, g, params, cost, damping, problem, tries, floor, min_damping):
    """One Levenberg-Marquardt step: damped trial steps until one does not raise the cost.

    Args:
        A: (P, P) Gauss-Newton matrix at ``params``.
        g: (P,) gradient at ``params``.
        params: (P,) the parameters now.
        cost: their cost.
        damping: the damping now: ``A + damping diag(A + floor)`` is solved.
        problem: the fit (a :data:`Problem`) whose :func:`trial_cost` judges a trial; its
            buffers hold the accepted trial's results.
        tries: trial steps at most.
        floor: added to the diagonal before damping (keeps a zero column solvable).
        min_damping: the damping never drops below this.

    Returns:
        (params, cost, damping, accepted, delta): the accepted trial and its cost (the start's
        when none was accepted), the next damping, whether a trial was accepted, and the last
        step tried (P,).
    """
    P = g.shape[0]
    delta = np.zeros(P)
    for _ in range(tries):
        M = A.copy()
        for k in range(P):
            M[k, k] += damping * (A[k, k] + floor)
        delta = -np.linalg.solve(M, g)
        trial = params + delta
        trial_value = trial_cost(problem, trial)
        if trial_value <= cost:
            return trial, trial_value, max(damping / 3.0, min_damping), True, delta
        damping *= 4.0
    return params, cost, damping, False, delta


@numba.njit(cache=True, nogil=True)
def split_params(params, n_theta, C, fit_bias):
    """The shape parameters (n_theta,) and edge offsets (C,) in a parameter vector (P,)."""
    theta = params[:n_theta].copy()
    bias = params[n_theta:].copy() if fit_bias else np.zeros(C)
    return theta, bias


@numba.njit(cache=True, nogil=True)
def join_params(theta, bias, fit_bias):
    """The parameter vector (P,) of shape parameters (n_theta,) and edge offsets (C,)."""
    if fit_bias:
        return np.concatenate((theta, bias))
    return theta.copy()


@numba.njit(cache=True, nogil=True)
def normal_equations(J, r, w):
    """Gauss-Newton's ``A = J^T W J`` (P, P) and ``g = J^T W r`` (P,).

    For the Jacobian ``J`` (C, N, 2, P), residuals ``r`` and weights ``w`` (C, N, 2).
    """
    P = J.shape[3]
    A = np.zeros((P, P))
    g = np.zeros(P)
    for c in range(J.shape[0]):
        for j in range(J.shape[1]):
            for side in range(2):
                wi = w[c, j, side]
                if wi == 0.0:
                    continue
                for a in range(P):
                    wJa = wi * J[c, j, side, a]
                    g[a] += wJa * r[c, j, side]
                    for b in range(a, P):
                        A[a, b] += wJa * J[c, j, side, b]
    for a in range(P):
        for b in range(a):
            A[a, b] = A[b, a]
    return A, g


@numba.njit(cache=True, nogil=True)
def add_end_rows(J_end, end_r, end_w, A, g):
    """Add the end points' rows (Jacobian ``J_end`` (C, P), residuals and weights (C,)) to A, g."""
    P = J_end.shape[1]
    for c in range(J_end.shape[0]):
        if end_w[c] == 0.0:
            continue
        for a in range(P):
            wJa = end_w[c] * J_end[c, a]
            g[a] += wJa * end_r[c]
            for b in range(P):
                A[a, b] += wJa * J_end[c, b]


@numba.njit(cache=True, nogil=True)
def fit_silhouette(
    masks,
    labels,
    theta0,
    shape,
    s,
    radius,
    cams,
    search_px,
    loss_scale_px,
    max_iterations,
    fit_bias,
    step_tol,
    label_iterations,
    label_scale_px,
    label_max_wrong,
    end_weight,
    end_offset_factor,
    tip_s,
):
    """Levenberg-Marquardt with iteratively re-searched edges and a shrinking Cauchy scale.

    From the shape model's parameters ``theta0`` (n_theta,) (``shape``: the model's kernels'
    view). The tube's end points count ``end_weight`` outline points each (0: not at all); the
    mask's end is expected ``end_offset_factor`` times the edge offset beyond the tube's end,
    searched within ``search_px`` at every iteration under a Cauchy loss of the fixed scale
    ``search_px / 2``: one point, so it keeps its pull when the sides' scale has shrunk.
    Then ``label_iterations`` on the pixel labels of the binary masks ``labels`` (C, S, S).
    The edge fit's last Jacobian and weights give the tip's spread (:func:`tip_spread`, at
    nominal arc length ``tip_s``), metres.

    Returns (theta (n_theta,), bias (C,), residual r (C, N, 2), weights (C, N, 2), offsets (C,
    N, 2), end offsets (C,), iterations, converged, tip spread).
    """
    n_theta = theta0.shape[0]
    C = cams.shape[0]
    N = s.shape[0]
    P = n_theta + (C if fit_bias else 0)
    theta = theta0.copy()
    bias = np.zeros(C)
    outline = np.empty((C, N, 2, 2))
    axis = np.empty((C, N, 2))
    moved = np.empty((C, N, 2, 2))
    moved_axis = np.empty((C, N, 2))
    normals = np.empty((C, N, 2, 2))
    offsets = np.empty((C, N, 2))
    r = np.empty((C, N, 2))
    w = np.empty((C, N, 2))
    J = np.zeros((C, N, 2, P))
    trial_normals = np.empty((C, N, 2, 2))
    trial_offsets = np.empty((C, N, 2))
    trial_r = np.empty((C, N, 2))
    trial_w = np.empty((C, N, 2))
    ends, end_normals, end_offsets = np.zeros((C, 2)), np.zeros((C, 2)), np.full(C, np.nan)
    trial_ends, trial_end_normals, trial_end_offsets = (
        np.empty((C, 2)),
        np.empty((C, 2)),
        np.empty(C),
    )
    end_r, end_w, J_end = np.zeros(C), np.zeros(C), np.zeros((C, P))
    with_end = end_weight > 0.0
    end = np.array([end_weight, end_offset_factor, search_px])
    end_scale = 0.5 * search_px
    no_pixels, no_orientation = np.empty((0, 6), dtype=np.int64), np.empty((0, 0, 0))
    no_H, no_grad, no_points = np.empty((0, 0)), np.empty(0), np.empty((0, 3))
    damping = 1e-3
    converged = False
    iterations = 0
    scale = max(0.5 * search_px, loss_scale_px)
    project_shape(shape, theta, s, radius, cams, outline, axis)
    # edges farther than a few loss scales have no weight: no need to look beyond
    reach = edge_reach(search_px, scale)
    find_edges(masks, outline, axis, bias, reach, normals, offsets)
    if with_end:
        project_shape_end(shape, theta, radius, cams, ends, end_normals)
        find_end_edges(masks, ends, end_normals, end_offset_factor * bias, search_px, end_offsets)
    params = join_params(theta, bias, fit_bias)
    for it in range(max_iterations):
        iterations = it + 1
        cost = edge_residuals(offsets, bias, scale, r, w) + prior_cost(shape, theta)
        expected = end_offset_factor * bias
        cost += end_residuals(end_offsets, expected, end_scale, end_weight, end_r, end_w)
        normal_jacobian(shape, theta, s, radius, cams, outline, normals, fit_bias, J, ends,
                        end_normals, J_end, with_end)  # fmt: skip
        A, g = normal_equations(J, r, w)
        add_prior(shape, theta, A, g, 1.0)
        if with_end:
            add_end_rows(J_end, end_r, end_w, A, g)
        problem = Problem(
            EDGES, shape, s, radius, cams, fit_bias, 1.0, masks, reach, scale, end,
            no_pixels, no_orientation, J, no_H, no_grad, no_points, moved, moved_axis,
            trial_normals, trial_offsets, trial_r, trial_w, trial_ends, trial_end_normals,
            trial_end_offsets, end_r, end_w, no_points, no_points,
        )  # fmt: skip
        params, _, damping, accepted, delta = damped_step(
            A, g, params, cost, damping, problem, 4, 1e-9, 1e-7
        )
        if accepted:
            clip_stretch(shape, params)
            theta, bias = split_params(params, n_theta, C, fit_bias)
            outline[:] = moved
            axis[:] = moved_axis
            normals[:] = trial_normals  # the accepted step's edges are the next ones
            offsets[:] = trial_offsets
            if with_end:
                ends[:] = trial_ends
                end_normals[:] = trial_end_normals
                end_offsets[:] = trial_end_offsets
        step = np.max(np.abs(delta[:n_theta])) if accepted else 0.0
        at_final_scale = scale <= loss_scale_px
        scale = max(0.5 * scale, loss_scale_px)
        reach = edge_reach(search_px, scale)
        forget_beyond(offsets, bias, reach)
        if at_final_scale and (not accepted or step < step_tol):
            converged = True  # no step lowers the cost, or the last one was negligible
            break
    spread = tip_spread(shape, theta, J, w, tip_s)
    if label_iterations > 0:
        edge_residuals(offsets, bias, scale, r, w)
        matched = np.isfinite(offsets) & (np.abs(r) < 3.0 * loss_scale_px)
        theta, bias, moved_on = fit_labels(
            labels, theta, bias, shape, s, radius, cams, matched, J, label_iterations,
            label_scale_px, label_max_wrong, fit_bias,
        )  # fmt: skip
        if moved_on:
            project_shape(shape, theta, s, radius, cams, outline, axis)
            find_edges(masks, outline, axis, bias, reach, normals, offsets)
            if with_end:
                project_shape_end(shape, theta, radius, cams, ends, end_normals)
                find_end_edges(masks, ends, end_normals, end_offset_factor * bias, search_px,
                               end_offsets)  # fmt: skip
    edge_residuals(offsets, bias, scale, r, w)
    return theta, bias, r, w, offsets, end_offsets, iterations, converged, spread


@numba.njit(cache=True, nogil=True)
def tip_spread(shape, theta, J, w, s_tip):
    """How far the masks let the tip move: metres along its least pinned direction.

    Gauss-Newton's covariance of an edge fit at ``theta`` (the outline's Jacobian ``J`` (C, N,
    2, P) along its normals, the shape parameters' columns first; the outline points' weights
    ``w`` (C, N, 2) of the fit's last scale, 0 where no edge was found; the model's prior) for
    one mask pixel of noise on every outline point, carried to the backbone point at nominal
    arc length ``s_tip``: the square root of the largest eigenvalue of the tip's (3, 3)
    covariance. Large where the outline that matched leaves the tip free, e.g. a tip pointing
    out of one camera's crop and along the other's viewing ray.
    """
    n_theta, P = theta.shape[0], J.shape[3]
    A, g = normal_equations(J, np.zeros(w.shape), w)
    add_prior(shape, theta, A, g, 1.0)
    for k in range(P):  # a direction no outline point sees gets a huge spread, not none
        A[k, k] += 1e-6
    at = np.array([s_tip])
    tip, tangent, moved = np.empty((1, 3)), np.empty((1, 3)), np.empty((1, 3))
    shape_backbone(shape, theta, at, tip, tangent)
    J_tip = np.zeros((3, P))
    h = 1e-6
    for k in range(n_theta):
        theta_h = theta.copy()
        theta_h[k] += h
        shape_backbone(shape, theta_h, at, moved, tangent)
        for i in range(3):
            J_tip[i, k] = (moved[0, i] - tip[0, i]) / h
    covariance = J_tip @ np.linalg.solve(A, J_tip.T)
    return math.sqrt(max(np.max(np.linalg.eigvalsh(covariance)), 0.0))


@numba.njit(cache=True, nogil=True)
def hold_lengths(shape, H, grad):
    """Keep the stretches out of a step: their rows and columns of ``H`` and ``grad`` zeroed.

    The pixel labels beside the tube's sides say little about where a section ends, and the
    label fit has no end term: left free, the lengths wander (measured).
    """
    if shape.free:
        n, q = shape.lengths.shape[0], shape.basis.shape[1]
        for p in range(2 * n * q, 2 * n * q + n):
            H[p, :] = 0.0
            H[:, p] = 0.0
            grad[p] = 0.0


@numba.njit(cache=True, nogil=True)
def fit_labels(
    labels, theta, bias, shape, s, radius, cams, matched, J, iterations, scale_px, max_wrong,
    fit_bias,
):  # fmt: skip
    """Levenberg-Marquardt on the pixel-label loss (:func:`voke.refine.labels.label_loss`).

    On the binary masks ``labels`` (C, S, S), from the shape parameters ``theta`` (n_theta,)
    and ``bias`` (C,), for at most ``iterations`` iterations, with the pixels beside the
    outline points ``matched`` (C, N, 2). ``J`` (C, N, 2, P) is the outline's Jacobian along
    its normals at the start or one small step before it (the edge fit's last); the later
    iterations compute their own into it. The section lengths stay (:func:`hold_lengths`); the
    model's prior counts as in the edge fit, scaled
    to the label loss's curvature (``1 / (4 scale_px^2)`` per pixel near the edge against 1 per
    outline point). When more than ``max_wrong`` of the pixels lie on the wrong side of the
    start's edge, the mask is no sampled tube (a rough rim) and the start is returned. Returns
    the new theta and bias, and whether they moved.
    """
    n_theta = theta.shape[0]
    C, N = cams.shape[0], s.shape[0]
    P = n_theta + (C if fit_bias else 0)
    outline = np.empty((C, N, 2, 2))
    axis = np.empty((C, N, 2))
    normals = np.empty((C, N, 2, 2))
    moved = np.empty((C, N, 2, 2))
    moved_axis = np.empty((C, N, 2))
    H = np.zeros((P, P))
    grad = np.zeros(P)
    theta, bias = theta.copy(), bias.copy()
    params = join_params(theta, bias, fit_bias)
    moved_on = False
    damping = 1e-3
    prior_factor = 0.25 / (scale_px * scale_px)
    no_end = np.zeros(3)
    no_masks, no_4d = np.empty((0, 0, 0), dtype=np.float32), np.empty((0, 0, 0, 0))
    no_3d, no_2d, no_1d = np.empty((0, 0, 0)), np.empty((0, 2)), np.empty(0)
    no_points, no_J_end = np.empty((0, 3)), np.empty((0, 0))
    project_shape(shape, theta, s, radius, cams, outline, axis)
    outline_normals(outline, axis, normals)
    for it in range(iterations):
        if it > 0:
            normal_jacobian(shape, theta, s, radius, cams, outline, normals, fit_bias, J, no_2d,
                            no_2d, no_J_end, False)  # fmt: skip
        pixels, orientation = label_pixels(labels, outline, normals, bias, matched)
        if it == 0 and share_on_wrong_side(pixels, orientation, outline, bias) > max_wrong:
            break
        cost = label_loss(pixels, orientation, outline, bias, scale_px, J, H, grad, True)
        hold_lengths(shape, H, grad)
        cost += prior_factor * prior_cost(shape, theta)
        add_prior(shape, theta, H, grad, prior_factor)
        problem = Problem(
            LABELS, shape, s, radius, cams, fit_bias, prior_factor, no_masks, 0.0, scale_px,
            no_end, pixels, orientation, J, H, grad, no_points, moved, moved_axis, no_4d, no_3d,
            no_3d, no_3d, no_2d, no_2d, no_1d, no_1d, no_1d, no_points, no_points,
        )  # fmt: skip
        params, _, damping, accepted, _ = damped_step(
            H, grad, params, cost, damping, problem, 4, 1e-9, 1e-7
        )
        if not accepted:
            break
        moved_on = True
        clip_stretch(shape, params)
        theta, bias = split_params(params, n_theta, C, fit_bias)
        outline[:] = moved
        outline_normals(outline, moved_axis, normals)
    return theta, bias, moved_on


@numba.njit(cache=True, nogil=True)
def circle_start(ends, lengths):
    """Bending components (n, 2) from the section ends (n, 3).

    Section by section the arc tangent to its start frame through its measured end (as
    :func:`voke.shapes.pcc.fit_pcc_points` starts).
    """
    n = lengths.shape[0]
    kxy = np.zeros((n, 2))
    R = np.eye(3)
    p = np.zeros(3)
    R_arc = np.empty((3, 3))
    p_arc = np.empty(3)
    for k in range(n):
        local = R.T @ (ends[k] - p)
        radial, z = math.hypot(local[0], local[1]), local[2]
        if radial > 1e-12:
            kappa = 2.0 * radial / (radial * radial + z * z)
            kxy[k, 0] = kappa * local[0] / radial
            kxy[k, 1] = kappa * local[1] / radial
        arc(kxy[k, 0], kxy[k, 1], lengths[k], R_arc, p_arc)
        p = p + R @ p_arc
        R = R @ R_arc
    return kxy


@numba.njit(cache=True, nogil=True)
def fit_keypoints(points, shape, s, kxy0, max_iterations):
    """Bending components (n, 2) whose PCC backbone passes closest to ``points`` (K, 3).

    At arc lengths ``s`` (K,): Levenberg-Marquardt from ``kxy0`` (least squares, as
    :func:`voke.shapes.pcc.fit_pcc_points`); ``shape`` is the PCC model's kernels' view.
    """
    lengths = shape.lengths
    n = lengths.shape[0]
    K = s.shape[0]
    P = 2 * n
    params = kxy0.copy().ravel()
    centres = np.empty((K, 3))
    tangents = np.empty((K, 3))
    moved = np.empty((K, 3))
    J = np.empty((3 * K, P))
    h = 1e-7
    damping = 1e-3
    # the outline fits' fields stay empty
    no_masks, no_cams = np.empty((0, 0, 0), dtype=np.float32), np.empty((0, 30))
    no_pixels, no_4d = np.empty((0, 6), dtype=np.int64), np.empty((0, 0, 0, 0))
    no_3d, no_2d, no_1d = np.empty((0, 0, 0)), np.empty((0, 2)), np.empty(0)
    problem = Problem(
        KEYPOINTS, shape, s, 0.0, no_cams, False, 0.0, no_masks, 0.0, 0.0, no_1d, no_pixels,
        no_3d, no_4d, np.empty((0, 0)), no_1d, points, no_4d, no_3d, no_4d, no_3d, no_3d, no_3d,
        no_2d, no_2d, no_1d, no_1d, no_1d, moved, tangents,
    )  # fmt: skip
    backbone(params.reshape(n, 2), lengths, s, centres, tangents)
    cost = np.sum((centres - points) ** 2)
    for _ in range(max_iterations):
        for k in range(P):
            params_h = params.copy()
            params_h[k] += h
            backbone(params_h.reshape(n, 2), lengths, s, moved, tangents)
            J[:, k] = ((moved - centres) / h).ravel()
        r = (centres - points).ravel()
        params, cost, damping, improved, delta = damped_step(
            J.T @ J, J.T @ r, params, cost, damping, problem, 10, 1e-12, 1e-9
        )
        if improved:
            centres[:] = moved
        if not improved or np.max(np.abs(delta)) < 1e-10:
            break
    return params.reshape(n, 2)
