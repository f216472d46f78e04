"""Model-based refinement: fit the robot's PCC model to both cameras' masks.

The network's estimate is a start; this module moves it until the outline of the robot's tube,
projected into each camera with the camera's measured pose, lies on the edge of that camera's
mask. Inputs are the masks the network saw (``S x S`` crops of the camera images), so the
refinement costs no extra image processing.

The model. The robot is a tube of radius ``diameter_m / 2`` around its PCC backbone
(:mod:`voke.shapes.pcc`), ``n_samples`` cross-sections evenly spaced over ``length_m`` (a rigid
tip cap beyond the sections continues straight along the tip's tangent). For a camera centred
at ``C``, the tube's outline in the image is the projection of two points per cross-section: on
the cross-section's circle (centre ``c``, tangent ``t``, radius ``r``) the points whose surface
normal is perpendicular to the viewing ray, ``c + r (cos a e1 +- sin a e2)`` with ``e1`` the
unit part of ``c - C`` normal to ``t``, ``e2 = t x e1`` and ``cos a = -r / |(c - C) normal to
t|``. Each outline point is projected (OpenCV's pinhole and distortion model) and mapped into
mask pixels through the crop box: ``u_mask = (u - crop.x + 0.5) * S / crop.size - 0.5``
(INTER_AREA's pixel-centre mapping; OpenCV's convention, pixel centres at integers).

The data. From each outline point the mask is searched along the outline's normal (the
direction from the projected backbone to the point) within ``search_px``; the nearest crossing
from inside to outside of the bilinearly interpolated mask (its 0.5 level, so sub-pixel) is the
point's edge. A point without such a crossing (the robot merged with a tag-board blob, hidden
behind itself, outside the crop) has no edge and no say.

The fit. Levenberg-Marquardt over the wrap-free bending components ``(kappa cos phi, kappa sin
phi)`` of every section, plus per camera an edge offset (the mask pipeline's outline lies a
few pixels outside the robot's: the adaptive threshold's dark rim), minimising a Cauchy loss of
the signed distances from the outline points to their edges. The edges are searched again at
every iteration (iterated closest points along the normals), and the loss's scale shrinks from
``search_px / 2`` to ``loss_scale_px`` over the first iterations, so that a start several
pixels off is pulled in before far points (blobs, clutter, another part of the tube) lose their
weight. Each iteration searches the edges once: the accepted step's edges serve the next.

The last step reads the binary mask itself. Where a blurred staircase crosses 0.5 is off the
true edge by a sawtooth of up to about half a pixel along an edge that runs nearly along the
pixel grid, and along such an edge the errors do not average out. The mask's pixel centres
carry more: each lies on its side of the true edge. So the fit ends with ``label_iterations``
of Levenberg-Marquardt on the logistic loss of the pixel labels next to the matched outline
points (a pixel costs ``log(1 + exp(-y d / label_scale_px))``, ``d`` its signed distance to
the model's edge, ``y`` = +1 outside the mask, -1 inside): with a small scale the edge settles
midway between the nearest pixel centres of either label. A mask that is no sampled tube (the
mask pipeline's scalloped rim: many pixels on the wrong side of any tube's edge) skips this
step and keeps the edge fit, which averages such a rim better. The kernels are compiled (numba):
a frame pair takes about 1.6 ms on the reference machine (README, "Refinement").

Results (:class:`Refinement`): PCC parameters, key points, and per camera the fit's residual
in image pixels, the share of outline points that found an edge and the fitted edge offset.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numba
import numpy as np

from voke.config import CropConfig, RigConfig, RobotConfig
from voke.geometry import Intrinsics, invert_T, look_at
from voke.preprocess import resolve_crop
from voke.shapes.pcc import pcc_from_kxy, pcc_to_kxy

# --------------------------------------------------------------------------------------------
# Inputs and outputs
# --------------------------------------------------------------------------------------------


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
        return resolve_crop(self.crop, self.intrinsics.width, self.intrinsics.height)


@dataclass(frozen=True)
class RefineConfig:
    """Settings of :func:`refine_silhouette`.

    Attributes:
        n_samples: cross-sections of the tube along its length.
        search_px: how far an outline point looks for its mask edge along its normal, mask
            pixels (and the start scale of the loss, halved).
        loss_scale_px: the Cauchy loss's final scale, mask pixels: points whose edge lies
            several times farther lose their weight.
        max_iterations: Levenberg-Marquardt iterations at most.
        fit_edge_offset: fit each camera's offset between the mask's edge and the robot's
            outline (True for the mask pipeline's masks, whose edge lies outside the robot).
        step_tol: stop the edge fit when no bending component moves more than this, 1/m
            (the pixel-label step after it needs a start within a fraction of a pixel, not a
            converged one).
        edge_blur_px: standard deviation of the Gaussian blur applied to the masks before
            their edges are searched, mask pixels (0: none). The blurred mask's 0.5 level
            runs through the staircase of a binary edge, which locates it to a fraction of a
            pixel.
        label_iterations: Levenberg-Marquardt iterations on the binary masks' pixel labels
            after the edge fit (0: none). One is enough: five moved the synthetic shapes'
            tips by at most 0.015 mm and did not lower the simulated rig's errors.
        label_scale_px: the pixel-label loss's scale, mask pixels: how far on its side a
            pixel centre must lie to cost next to nothing.
        label_max_wrong: the pixel-label step is skipped when more than this share of its
            pixels lie on the wrong side of the edge fit's outline: the mask is then no
            sampled tube but, say, the mask pipeline's scalloped rim, on which the step raised
            the simulated rig's largest errors. Measured after the edge fit: synthetic masks
            of a tube about 5-6 %; the simulated rig's rendered frames mostly 15-36 %, a few
            between 8 and 10 % (a gate of 10 % let those take the step, and they got worse).
    """

    n_samples: int = 64
    search_px: float = 12.0
    loss_scale_px: float = 1.0
    max_iterations: int = 30
    fit_edge_offset: bool = True
    step_tol: float = 2e-3
    edge_blur_px: float = 1.5
    label_iterations: int = 1
    label_scale_px: float = 0.05
    label_max_wrong: float = 0.08

    def __post_init__(self) -> None:
        if self.n_samples < 2 or self.max_iterations < 1:
            raise ValueError(
                f"need n_samples >= 2 and max_iterations >= 1, got {self.n_samples} and "
                f"{self.max_iterations}"
            )
        if self.edge_blur_px < 0:
            raise ValueError(f"edge_blur_px must be >= 0, got {self.edge_blur_px}")
        if self.label_iterations < 0 or not self.label_scale_px > 0:
            raise ValueError(
                f"need label_iterations >= 0 and label_scale_px > 0, got "
                f"{self.label_iterations} and {self.label_scale_px}"
            )
        if not 0 < self.loss_scale_px <= self.search_px:
            raise ValueError(
                f"need 0 < loss_scale_px <= search_px, got {self.loss_scale_px} and "
                f"{self.search_px}"
            )


@dataclass(frozen=True)
class Refinement:
    """The outcome of :func:`refine_silhouette`.

    Attributes:
        kappa, phi: (n,) refined curvature (1/m) and bending-plane angle (rad) per section.
        keypoints: (K, 3) the robot's key points for the refined parameters, metres, base
            frame.
        residual_px: (C,) per camera the root mean square distance from the outline points
            that found an edge to that edge (after the edge offset), image pixels.
        matched_fraction: (C,) per camera the share of outline points that found an edge
            within ``search_px`` and within 3 loss scales of it.
        edge_offset_px: (C,) per camera the fitted distance of the mask's edge outside the
            robot's outline, image pixels (0 when not fitted).
        iterations: Levenberg-Marquardt iterations run.
        converged: whether the last step was below ``step_tol``.
    """

    kappa: np.ndarray
    phi: np.ndarray
    keypoints: np.ndarray
    residual_px: np.ndarray
    matched_fraction: np.ndarray
    edge_offset_px: np.ndarray
    iterations: int
    converged: bool

    @property
    def kxy(self) -> np.ndarray:
        """(n, 2) refined wrap-free bending components, 1/m."""
        return pcc_to_kxy(self.kappa, self.phi)

    @property
    def pcc(self) -> np.ndarray:
        """(n, 2) kappa, phi per section (the live pipeline's ``pcc`` layout)."""
        return np.stack([self.kappa, self.phi], axis=-1)

    def worst_residual_px(self) -> float:
        """The larger camera residual, image pixels (what marks an estimate as doubtful)."""
        return float(np.max(self.residual_px))


# --------------------------------------------------------------------------------------------
# Compiled kernels
# --------------------------------------------------------------------------------------------


@numba.njit(cache=True, nogil=True)
def _sinc(x: float) -> float:
    """sin(x) / x, exact near 0."""
    if abs(x) < 1e-4:
        return 1.0 - x * x / 6.0
    return math.sin(x) / x


@numba.njit(cache=True, nogil=True)
def _arc(kx, ky, ell, R, p):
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
def _backbone(kxy, lengths, s, centres, tangents, first=0):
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
        _arc(kxy[k, 0], kxy[k, 1], lengths[k], R_loc, p_loc)
        R_starts[k + 1] = R_starts[k] @ R_loc
        p_starts[k + 1] = p_starts[k] + R_starts[k] @ p_loc
        s_starts[k + 1] = s_starts[k] + lengths[k]
    for j in range(first, s.shape[0]):
        k = 0
        while k < n - 1 and s[j] > s_starts[k + 1]:
            k += 1
        sigma = max(s[j] - s_starts[k], 0.0)
        beyond = max(sigma - lengths[k], 0.0)
        _arc(kxy[k, 0], kxy[k, 1], sigma - beyond, R_loc, p_loc)
        for i in range(3):
            t = R_starts[k, i, 0] * R_loc[0, 2] + R_starts[k, i, 1] * R_loc[1, 2]
            t += R_starts[k, i, 2] * R_loc[2, 2]
            pos = R_starts[k, i, 0] * p_loc[0] + R_starts[k, i, 1] * p_loc[1]
            pos += R_starts[k, i, 2] * p_loc[2]
            centres[j, i] = p_starts[k, i] + pos + beyond * t
            tangents[j, i] = t


@numba.njit(cache=True, nogil=True)
def _project_to_mask(p, cam, uv):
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


@numba.njit(cache=True, nogil=True)
def _outline(kxy, lengths, s, radius, cams, outline, axis, first=0, with_axis=True):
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
    _backbone(kxy, lengths, s, centres, tangents, first)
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
                _project_to_mask(centres[j], cam, axis[c, j])
            for side in range(2):
                sin_side = sin_a if side == 0 else -sin_a
                point[0] = centres[j, 0] + radius * (cos_a * e0 + sin_side * f0)
                point[1] = centres[j, 1] + radius * (cos_a * e1 + sin_side * f1)
                point[2] = centres[j, 2] + radius * (cos_a * e2 + sin_side * f2)
                _project_to_mask(point, cam, outline[c, j, side])


@numba.njit(cache=True, nogil=True)
def _bilinear(mask, x, y):
    """The mask (S, S) float32 bilinearly interpolated at (x, y); -1 outside the image."""
    S = mask.shape[0]
    if not (0.0 <= x <= S - 1.0 and 0.0 <= y <= S - 1.0):
        return -1.0
    x0 = min(int(x), S - 2)
    y0 = min(int(y), S - 2)
    fx, fy = x - x0, y - y0
    top = mask[y0, x0] * (1.0 - fx) + mask[y0, x0 + 1] * fx
    bottom = mask[y0 + 1, x0] * (1.0 - fx) + mask[y0 + 1, x0 + 1] * fx
    return top * (1.0 - fy) + bottom * fy


@numba.njit(cache=True, nogil=True)
def _crossing(before, after, tau_after, step):
    """Where the mask's 0.5 level lies between two samples ``step`` apart along a normal.

    The later sample is at ``tau_after``; NaN unless the mask goes from inside to outside.
    """
    if before >= 0.5 and 0.0 <= after < 0.5:
        return tau_after - step + step * (before - 0.5) / (before - after)
    return np.nan


#: Spacing of the mask samples along an outline point's normal in the edge search, mask pixels.
_SEARCH_STEP_PX = 0.5
#: The pixel-label fit looks at pixels this close to the model's edge, mask pixels.
_LABEL_BAND_PX = 1.0
#: A pixel the model puts on its side by this many label scales costs nothing.
_LABEL_SURE = 10.0
#: A pixel that the model puts farther than this on the wrong side has no say, mask pixels.
_LABEL_REJECT_PX = 1.0


@numba.njit(cache=True, nogil=True)
def _find_edges(masks, outline, axis, expected, search_px, normals, offsets):
    """For every outline point, its outward normal and the distance along it to its edge.

    The normals (C, N, 2, 2); the signed distance along each to the inside-to-outside
    crossing of the mask nearest to where the edge is expected, ``expected[c]`` pixels out
    along the normal, within ``search_px`` of there (C, N, 2); NaN
    where there is none. The search walks from the expected place in both directions at once
    and stops at the first crossing.
    """
    step = _SEARCH_STEP_PX
    n_steps = int(search_px / step)
    for c in range(outline.shape[0]):
        mask = masks[c]
        for j in range(outline.shape[1]):
            for side in range(2):
                nx, ny = (
                    outline[c, j, side, 0] - axis[c, j, 0],
                    outline[c, j, side, 1] - axis[c, j, 1],
                )
                norm = math.hypot(nx, ny)
                offsets[c, j, side] = np.nan
                if not norm > 1e-9:  # also NaN (behind the camera)
                    normals[c, j, side, 0] = 0.0
                    normals[c, j, side, 1] = 0.0
                    continue
                nx /= norm
                ny /= norm
                normals[c, j, side, 0] = nx
                normals[c, j, side, 1] = ny
                qx = outline[c, j, side, 0] + expected[c] * nx
                qy = outline[c, j, side, 1] + expected[c] * ny
                centre = _bilinear(mask, qx, qy)
                out_prev, in_prev = centre, centre
                for i in range(1, n_steps + 1):
                    tau = i * step
                    out_value = _bilinear(mask, qx + tau * nx, qy + tau * ny)
                    in_value = _bilinear(mask, qx - tau * nx, qy - tau * ny)
                    outward = _crossing(out_prev, out_value, tau, step)
                    inward = _crossing(in_value, in_prev, -tau + step, step)
                    if not np.isnan(outward) or not np.isnan(inward):
                        if np.isnan(inward) or (not np.isnan(outward) and outward < -inward):
                            offsets[c, j, side] = expected[c] + outward
                        else:
                            offsets[c, j, side] = expected[c] + inward
                        break
                    out_prev, in_prev = out_value, in_value


@numba.njit(cache=True, nogil=True)
def _residuals(offsets, bias, scale, r, w):
    """Residuals, Cauchy weights and the robust cost of the outline points' edges.

    ``r`` (C, N, 2): the signed distances of the outline points outside their edges, plus each
    camera's edge offset ``bias`` (C,), and their Cauchy weights ``w`` (0 without an edge);
    returns the robust cost (points without an edge cost as much as one 3 scales off).
    """
    cost = 0.0
    far = scale * scale * 0.5 * math.log(1.0 + 9.0)
    for c in range(offsets.shape[0]):
        for j in range(offsets.shape[1]):
            for side in range(2):
                tau = offsets[c, j, side]
                if np.isnan(tau):
                    r[c, j, side] = 0.0
                    w[c, j, side] = 0.0
                    cost += far
                    continue
                res = bias[c] - tau
                z = (res / scale) ** 2
                r[c, j, side] = res
                w[c, j, side] = 1.0 / (1.0 + z)
                cost += scale * scale * 0.5 * math.log(1.0 + z)
    return cost


@numba.njit(cache=True, nogil=True)
def _reach(search_px, scale):
    """How far the edges are searched at a loss scale, mask pixels.

    A few scales, as edges farther away have next to no weight, and at most ``search_px``.
    """
    return min(search_px, 4.0 * scale + 2.0)


@numba.njit(cache=True, nogil=True)
def _forget_beyond(offsets, bias, reach):
    """Drop (NaN) the edges (C, N, 2) found farther than ``reach`` from where expected.

    Expected at ``bias`` (C,); what is left is what a search within ``reach`` would find.
    """
    limit = int(reach / _SEARCH_STEP_PX) * _SEARCH_STEP_PX
    for c in range(offsets.shape[0]):
        for j in range(offsets.shape[1]):
            for side in range(2):
                if abs(offsets[c, j, side] - bias[c]) > limit:
                    offsets[c, j, side] = np.nan


@numba.njit(cache=True, nogil=True)
def _first_moved(lengths, s):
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
def _normal_jacobian(kxy, lengths, s, radius, cams, outline, normals, first, fit_bias, J):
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
        _outline(kxy_h, lengths, s, radius, cams, moved, moved_axis, first[k], False)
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


@numba.njit(cache=True, nogil=True)
def _normal_equations(J, r, w):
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
def _fit(
    masks,
    labels,
    kxy0,
    lengths,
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
):
    """Levenberg-Marquardt with iteratively re-searched edges and a shrinking Cauchy scale.

    Then ``label_iterations`` on the pixel labels of the binary masks ``labels`` (C, S, S).

    Returns (kxy (n, 2), bias (C,), residual r (C, N, 2), weights (C, N, 2), offsets (C, N,
    2), iterations, converged).
    """
    n = kxy0.shape[0]
    C = cams.shape[0]
    N = s.shape[0]
    P = 2 * n + (C if fit_bias else 0)
    kxy = kxy0.copy()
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
    damping = 1e-3
    converged = False
    iterations = 0
    scale = max(0.5 * search_px, loss_scale_px)
    first = _first_moved(lengths, s)
    _outline(kxy, lengths, s, radius, cams, outline, axis)
    # edges farther than a few loss scales have no weight: no need to look beyond
    reach = _reach(search_px, scale)
    _find_edges(masks, outline, axis, bias, reach, normals, offsets)
    for it in range(max_iterations):
        iterations = it + 1
        cost = _residuals(offsets, bias, scale, r, w)
        _normal_jacobian(kxy, lengths, s, radius, cams, outline, normals, first, fit_bias, J)
        A, g = _normal_equations(J, r, w)
        accepted = False
        for _ in range(4):
            M = A.copy()
            for k in range(P):
                M[k, k] += damping * (A[k, k] + 1e-9)
            delta = -np.linalg.solve(M, g)
            trial_kxy = kxy + delta[: 2 * n].reshape(n, 2)
            trial_bias = bias.copy()
            if fit_bias:
                trial_bias += delta[2 * n :]
            _outline(trial_kxy, lengths, s, radius, cams, moved, moved_axis)
            _find_edges(masks, moved, moved_axis, trial_bias, reach, trial_normals, trial_offsets)
            trial_cost = _residuals(trial_offsets, trial_bias, scale, trial_r, trial_w)
            if trial_cost <= cost:
                accepted = True
                kxy, bias = trial_kxy, trial_bias
                outline[:] = moved
                axis[:] = moved_axis
                normals[:] = trial_normals  # the accepted step's edges are the next ones
                offsets[:] = trial_offsets
                damping = max(damping / 3.0, 1e-7)
                break
            damping *= 4.0
        step = np.max(np.abs(delta[: 2 * n])) if accepted else 0.0
        at_final_scale = scale <= loss_scale_px
        scale = max(0.5 * scale, loss_scale_px)
        reach = _reach(search_px, scale)
        _forget_beyond(offsets, bias, reach)
        if at_final_scale and (not accepted or step < step_tol):
            converged = True  # no step lowers the cost, or the last one was negligible
            break
    if label_iterations > 0:
        _residuals(offsets, bias, scale, r, w)
        matched = np.isfinite(offsets) & (np.abs(r) < 3.0 * loss_scale_px)
        kxy, bias, moved_on = _fit_labels(
            labels, kxy, bias, lengths, s, radius, cams, matched, J, label_iterations,
            label_scale_px, label_max_wrong, fit_bias,
        )  # fmt: skip
        if moved_on:
            _outline(kxy, lengths, s, radius, cams, outline, axis)
            _find_edges(masks, outline, axis, bias, reach, normals, offsets)
    _residuals(offsets, bias, scale, r, w)
    return kxy, bias, r, w, offsets, iterations, converged


@numba.njit(cache=True, nogil=True)
def _outline_normals(outline, axis, normals):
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
def _logistic_loss(z):
    """log(1 + exp(-z)), without overflow."""
    if z > 0.0:
        return math.log1p(math.exp(-z))
    return -z + math.log1p(math.exp(z))


@numba.njit(cache=True, nogil=True)
def _chord(outline, c, j, side, orientation):
    """The chord from outline point ``j`` to ``j + 1`` (camera ``c``, side ``side``).

    Its start (2), unit direction (2), length and unit normal (2), the normal turned outward by
    ``orientation`` (+1 or -1).
    """
    ax, ay = outline[c, j, side, 0], outline[c, j, side, 1]
    bx, by = outline[c, j + 1, side, 0], outline[c, j + 1, side, 1]
    length = max(math.hypot(bx - ax, by - ay), 1e-9)
    ex, ey = (bx - ax) / length, (by - ay) / length
    return ax, ay, ex, ey, length, -ey * orientation, ex * orientation


@numba.njit(cache=True, nogil=True)
def _label_pixels(labels, outline, normals, bias, matched):
    """The mask pixels that the pixel-label fit uses.

    Those within :data:`_LABEL_BAND_PX` of the model's edge (the outline moved ``bias[c]``
    out along its normals) beside a chord between two matched outline points (``matched``
    (C, N, 2)), but not an isolated pixel (none of its 4 neighbours has its label: speckle).

    Returns (M, 6) int64 rows: camera, chord's first outline point j, side, pixel column,
    row, and the label +1 outside (False) or -1 inside (True); and (C, N, 2) the orientation
    (+1 or -1) that turns each chord's normal outward.
    """
    C, N = outline.shape[0], outline.shape[1]
    S = labels.shape[1]
    orientation = np.ones((C, N, 2))
    reach = _LABEL_BAND_PX + 1.0
    capacity = 0
    for c in range(C):
        for j in range(N - 1):
            for side in range(2):
                length = math.hypot(
                    outline[c, j + 1, side, 0] - outline[c, j, side, 0],
                    outline[c, j + 1, side, 1] - outline[c, j, side, 1],
                )
                if np.isfinite(length):
                    capacity += int((length + 2.0 * reach + 2.0 * abs(bias[c]) + 2.0) ** 2)
    pixels = np.empty((capacity, 6), dtype=np.int64)
    count = 0
    for c in range(C):
        for side in range(2):
            for j in range(N - 1):
                if not (matched[c, j, side] and matched[c, j + 1, side]):
                    continue
                ax, ay, ex, ey, length, mx, my = _chord(outline, c, j, side, 1.0)
                outward = mx * (normals[c, j, side, 0] + normals[c, j + 1, side, 0])
                outward += my * (normals[c, j, side, 1] + normals[c, j + 1, side, 1])
                if outward < 0.0:
                    orientation[c, j, side] = -1.0
                    mx, my = -mx, -my
                # the chord moved out to the model's edge, and its box
                ax, ay = ax + bias[c] * mx, ay + bias[c] * my
                bx, by = ax + length * ex, ay + length * ey
                u0 = max(int(math.floor(min(ax, bx) - reach)), 1)
                u1 = min(int(math.ceil(max(ax, bx) + reach)), S - 2)
                v0 = max(int(math.floor(min(ay, by) - reach)), 1)
                v1 = min(int(math.ceil(max(ay, by) + reach)), S - 2)
                for py in range(v0, v1 + 1):
                    for px in range(u0, u1 + 1):
                        vx, vy = px - ax, py - ay
                        lam = (vx * ex + vy * ey) / length
                        if lam < 0.0 or lam >= 1.0 or abs(vx * mx + vy * my) > _LABEL_BAND_PX:
                            continue
                        inside = labels[c, py, px]
                        if (
                            labels[c, py - 1, px] != inside
                            and labels[c, py + 1, px] != inside
                            and labels[c, py, px - 1] != inside
                            and labels[c, py, px + 1] != inside
                        ):
                            continue  # isolated: speckle
                        pixels[count, 0] = c
                        pixels[count, 1] = j
                        pixels[count, 2] = side
                        pixels[count, 3] = px
                        pixels[count, 4] = py
                        pixels[count, 5] = -1 if inside else 1
                        count += 1
    return pixels[:count], orientation


@numba.njit(cache=True, nogil=True)
def _label_loss(pixels, orientation, outline, bias, scale_px, J, H, grad, derivatives):
    """The pixel-label loss of an outline, and optionally its gradient and Hessian.

    The loss of the outline (C, N, 2, 2) and edge offsets ``bias`` (C,) over the pixels of
    :func:`_label_pixels`, and with ``derivatives`` its gradient ``grad`` (P,)
    and Gauss-Newton Hessian ``H`` (P, P) in the parameters whose outline Jacobian along the
    normals is ``J`` (C, N, 2, P).

    The model says a pixel centre is inside where its signed distance ``d`` to the model's
    edge (mask pixels, positive outside; measured from the chord between the pixel's two
    outline points moved out by the edge offset) is negative. A pixel costs the logistic loss
    of ``y d / scale_px`` (``y`` its label, +1 outside): near zero when the model puts it on
    its side by a few scales, growing linearly when on the wrong side; a small scale makes the
    fit put the edge midway between the nearest pixel centres of either label (the binary
    mask's own information), not where a blurred staircase crosses 0.5. A pixel on the wrong
    side by more than :data:`_LABEL_REJECT_PX` (clutter) costs a constant and pulls nothing.
    Returns the loss.
    """
    P = J.shape[3]
    if derivatives:
        H[:] = 0.0
        grad[:] = 0.0
    cost = 0.0
    rejected = _logistic_loss(-_LABEL_REJECT_PX / scale_px)
    C, N = outline.shape[0], outline.shape[1]
    chords = np.empty((C, N - 1, 2, 7))  # each chord's start, direction, length, normal
    for c in range(C):
        for j in range(N - 1):
            for side in range(2):
                chord = _chord(outline, c, j, side, orientation[c, j, side])
                for k in range(7):
                    chords[c, j, side, k] = chord[k]
    Ji = np.empty(P)  # a pixel's Jacobian, interpolated between its outline points'
    for i in range(pixels.shape[0]):
        c, j, side = pixels[i, 0], pixels[i, 1], pixels[i, 2]
        ax, ay, ex, ey = (
            chords[c, j, side, 0],
            chords[c, j, side, 1],
            chords[c, j, side, 2],
            chords[c, j, side, 3],
        )
        length, mx, my = chords[c, j, side, 4], chords[c, j, side, 5], chords[c, j, side, 6]
        vx, vy = pixels[i, 3] - ax, pixels[i, 4] - ay
        y = float(pixels[i, 5])
        d = vx * mx + vy * my - bias[c]
        if y * d < -_LABEL_REJECT_PX:
            cost += rejected
            continue
        z = y * d / scale_px
        if z > _LABEL_SURE:
            continue  # on its side by many scales: next to no cost and no pull
        cost += _logistic_loss(z)
        if not derivatives:
            continue
        lam = min(max((vx * ex + vy * ey) / length, 0.0), 1.0)
        p_wrong = 1.0 / (1.0 + math.exp(z))
        slope = -y * p_wrong / scale_px  # d(loss)/dd; dd/d(parameters) = -J
        curvature = p_wrong * (1.0 - p_wrong) / (scale_px * scale_px)
        for a in range(P):
            Ji[a] = (1.0 - lam) * J[c, j, side, a] + lam * J[c, j + 1, side, a]
        for a in range(P):
            grad[a] -= slope * Ji[a]
            for b in range(a + 1):
                H[a, b] += curvature * Ji[a] * Ji[b]
    if derivatives:
        for a in range(P):
            for b in range(a):
                H[b, a] = H[a, b]
    return cost


@numba.njit(cache=True, nogil=True)
def _share_on_wrong_side(pixels, orientation, outline, bias):
    """The share of the pixels of :func:`_label_pixels` on the wrong side of the model's edge.

    The other side than their label says; 0 when there are no pixels.
    """
    wrong = 0
    for i in range(pixels.shape[0]):
        c, j, side = pixels[i, 0], pixels[i, 1], pixels[i, 2]
        ax, ay, _, _, _, mx, my = _chord(outline, c, j, side, orientation[c, j, side])
        d = (pixels[i, 3] - ax) * mx + (pixels[i, 4] - ay) * my - bias[c]
        if pixels[i, 5] * d < 0.0:
            wrong += 1
    return wrong / max(pixels.shape[0], 1)


@numba.njit(cache=True, nogil=True)
def _fit_labels(
    labels, kxy, bias, lengths, s, radius, cams, matched, J, iterations, scale_px, max_wrong,
    fit_bias,
):  # fmt: skip
    """Levenberg-Marquardt on the pixel-label loss (:func:`_label_loss`).

    On the binary masks ``labels`` (C, S, S), from ``kxy`` (n, 2) and ``bias`` (C,), for at
    most ``iterations`` iterations, with the pixels beside the outline points ``matched``
    (C, N, 2). ``J`` (C, N, 2, P) is the outline's Jacobian along its normals at the start or
    one small step before it (the edge fit's last); the later iterations compute their own
    into it. When more than ``max_wrong`` of the pixels lie on the wrong side of the start's
    edge, the mask is no sampled tube (a rough rim) and the start is returned. Returns the
    new kxy and bias, and whether they moved.
    """
    n = kxy.shape[0]
    C, N = cams.shape[0], s.shape[0]
    P = 2 * n + (C if fit_bias else 0)
    first = _first_moved(lengths, s)
    outline = np.empty((C, N, 2, 2))
    axis = np.empty((C, N, 2))
    normals = np.empty((C, N, 2, 2))
    moved = np.empty((C, N, 2, 2))
    moved_axis = np.empty((C, N, 2))
    H = np.zeros((P, P))
    grad = np.zeros(P)
    kxy, bias = kxy.copy(), bias.copy()
    moved_on = False
    damping = 1e-3
    _outline(kxy, lengths, s, radius, cams, outline, axis)
    _outline_normals(outline, axis, normals)
    for it in range(iterations):
        if it > 0:
            _normal_jacobian(kxy, lengths, s, radius, cams, outline, normals, first, fit_bias, J)
        pixels, orientation = _label_pixels(labels, outline, normals, bias, matched)
        if it == 0 and _share_on_wrong_side(pixels, orientation, outline, bias) > max_wrong:
            break
        cost = _label_loss(pixels, orientation, outline, bias, scale_px, J, H, grad, True)
        accepted = False
        for _ in range(4):
            M = H.copy()
            for k in range(P):
                M[k, k] += damping * (H[k, k] + 1e-9)
            delta = -np.linalg.solve(M, grad)
            trial_kxy = kxy + delta[: 2 * n].reshape(n, 2)
            trial_bias = bias.copy()
            if fit_bias:
                trial_bias += delta[2 * n :]
            _outline(trial_kxy, lengths, s, radius, cams, moved, moved_axis)
            trial_cost = _label_loss(
                pixels, orientation, moved, trial_bias, scale_px, J, H, grad, False
            )
            if trial_cost <= cost:
                accepted = moved_on = True
                kxy, bias = trial_kxy, trial_bias
                outline[:] = moved
                _outline_normals(outline, moved_axis, normals)
                damping = max(damping / 3.0, 1e-7)
                break
            damping *= 4.0
        if not accepted:
            break
    return kxy, bias, moved_on


@numba.njit(cache=True, nogil=True)
def _circle_start(ends, lengths):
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
        _arc(kxy[k, 0], kxy[k, 1], lengths[k], R_arc, p_arc)
        p = p + R @ p_arc
        R = R @ R_arc
    return kxy


@numba.njit(cache=True, nogil=True)
def _fit_keypoints(points, lengths, s, kxy0, max_iterations):
    """Bending components (n, 2) whose backbone passes closest to ``points`` (K, 3).

    At arc lengths ``s`` (K,): Levenberg-Marquardt from ``kxy0`` (least squares, as
    :func:`voke.shapes.pcc.fit_pcc_points`).
    """
    n = lengths.shape[0]
    K = s.shape[0]
    P = 2 * n
    kxy = kxy0.copy()
    centres = np.empty((K, 3))
    tangents = np.empty((K, 3))
    moved = np.empty((K, 3))
    J = np.empty((3 * K, P))
    h = 1e-7
    damping = 1e-3

    def cost_of(c):
        return np.sum((c - points) ** 2)

    _backbone(kxy, lengths, s, centres, tangents)
    cost = cost_of(centres)
    for _ in range(max_iterations):
        for k in range(P):
            kxy_h = kxy.copy()
            kxy_h[k // 2, k % 2] += h
            _backbone(kxy_h, lengths, s, moved, tangents)
            J[:, k] = ((moved - centres) / h).ravel()
        r = (centres - points).ravel()
        A = J.T @ J
        g = J.T @ r
        improved = False
        for _ in range(10):
            M = A.copy()
            for k in range(P):
                M[k, k] += damping * (A[k, k] + 1e-12)
            delta = -np.linalg.solve(M, g)
            trial = kxy + delta.reshape(n, 2)
            _backbone(trial, lengths, s, moved, tangents)
            trial_cost = cost_of(moved)
            if trial_cost <= cost:
                kxy, cost, improved = trial, trial_cost, True
                centres[:] = moved
                damping = max(damping / 3.0, 1e-9)
                break
            damping *= 4.0
        if not improved or np.max(np.abs(delta)) < 1e-10:
            break
    return kxy


# --------------------------------------------------------------------------------------------
# Python interface
# --------------------------------------------------------------------------------------------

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


def outline_samples(robot: RobotConfig, n_samples: int) -> np.ndarray:
    """Arc lengths (n_samples,) of the tube's cross-sections, metres.

    Evenly spaced over the robot's whole length (tip cap included), centred in their intervals.
    """
    return robot.length_m * (np.arange(n_samples) + 0.5) / n_samples


def tube_outline(
    kxy: np.ndarray,
    robot: RobotConfig,
    cameras: Sequence[CameraGeometry],
    mask_size: int,
    n_samples: int = 64,
) -> tuple[np.ndarray, np.ndarray]:
    """The robot's projected outline in each camera's mask (for drawing and checks).

    Args:
        kxy: (n, 2) bending components, 1/m.
        robot: the robot (section lengths, length, diameter).
        cameras: one geometry per mask.
        mask_size: the masks' edge S, pixels.
        n_samples: cross-sections along the tube.

    Returns:
        outline (C, n_samples, 2, 2): per camera, cross-section and side the outline point
        (u, v) in mask pixels; axis (C, n_samples, 2): the projected backbone.
    """
    C = len(cameras)
    outline = np.empty((C, n_samples, 2, 2))
    axis = np.empty((C, n_samples, 2))
    _outline(
        np.ascontiguousarray(kxy, dtype=float).reshape(-1, 2),
        np.asarray(robot.sections_m, dtype=float),
        outline_samples(robot, n_samples),
        robot.diameter_m / 2,
        pack_cameras(cameras, mask_size),
        outline,
        axis,
    )
    return outline, axis


def backbone_points(kxy: np.ndarray, robot: RobotConfig, s: np.ndarray) -> np.ndarray:
    """Backbone positions (M, 3), metres, base frame, at arc lengths ``s`` (M,).

    Compiled; as :func:`voke.shapes.pcc.pcc_forward` within the sections, straight beyond
    them.
    """
    s = np.ascontiguousarray(s, dtype=float).ravel()
    centres = np.empty((len(s), 3))
    tangents = np.empty((len(s), 3))
    _backbone(
        np.ascontiguousarray(kxy, dtype=float).reshape(-1, 2),
        np.asarray(robot.sections_m, dtype=float),
        s,
        centres,
        tangents,
    )
    return centres


def blurred_masks(masks: np.ndarray, sigma_px: float) -> np.ndarray:
    """(C, S, S) bool masks as float32 in [0, 1], each blurred by a Gaussian.

    Of standard deviation ``sigma_px`` pixels (kernel of 2 ceil(2 sigma) + 1 taps; none for 0).
    """
    if sigma_px == 0:
        return np.ascontiguousarray(masks, dtype=np.float32)
    # filtering the 0/1 bytes straight into float32 equals cv2.GaussianBlur of the floats
    taps = 2 * math.ceil(2 * sigma_px) + 1
    kernel = cv2.getGaussianKernel(taps, sigma_px, cv2.CV_32F)
    ones = np.ascontiguousarray(masks, dtype=np.uint8)
    out = np.empty(ones.shape, dtype=np.float32)
    for mask, blurred in zip(ones, out):
        cv2.sepFilter2D(mask, cv2.CV_32F, kernel, kernel, dst=blurred)
    return out


def start_from_keypoints(keypoints: np.ndarray, robot: RobotConfig) -> np.ndarray:
    """A start for :func:`refine_silhouette` from key points.

    The PCC shape whose key points lie closest to them, by least squares as
    :func:`voke.shapes.pcc.fit_pcc_points` at the key points' arc lengths, but compiled and
    stopped after 5 iterations: with noisy key points the least-squares valley is so flat that
    further iterations move the key points by less than a millimetre (tested), far less than
    the network's error that the refinement removes.

    Args:
        keypoints: (K, 3) metres, base frame.
        robot: the robot (section lengths, key point arc lengths).

    Returns:
        (n, 2) bending components, 1/m.
    """
    points = np.ascontiguousarray(keypoints, dtype=float).reshape(-1, 3)
    lengths = np.asarray(robot.sections_m, dtype=float)
    s = np.asarray(robot.keypoint_s_m, dtype=float)
    at_section_ends = len(s) == len(lengths) and np.allclose(s, np.cumsum(lengths))
    start = _circle_start(points, lengths) if at_section_ends else np.zeros((len(lengths), 2))
    return _fit_keypoints(points, lengths, s, start, 5)


def start_off_by(
    kxy: np.ndarray, robot: RobotConfig, tip_offset_m: float, rng: np.random.Generator
) -> np.ndarray:
    """A perturbed start for measurements, (n, 2), 1/m.

    ``kxy`` (n, 2) moved along a random direction of the bending components until the tip
    is ``tip_offset_m`` (metres) away from its true position.
    """
    s = np.asarray(robot.keypoint_s_m)
    tip = backbone_points(kxy, robot, s)[-1]
    while True:  # a direction along which the tip never gets that far is drawn again
        direction = rng.normal(size=np.shape(kxy))
        for scale in np.linspace(0.001, 20.0, 20000):
            start = kxy + scale * direction
            if np.linalg.norm(backbone_points(start, robot, s)[-1] - tip) >= tip_offset_m:
                return start


def refine_silhouette(
    masks: np.ndarray,
    cameras: Sequence[CameraGeometry],
    robot: RobotConfig,
    kxy0: np.ndarray,
    cfg: RefineConfig | None = None,
) -> Refinement:
    """Fit the robot's PCC shape to the masks of its cameras.

    Args:
        masks: (C, S, S) bool, True on the robot: each camera's mask of its crop box (the
            network input).
        cameras: C camera geometries (intrinsics, ``T_base_cam``, crop box), in mask order.
        robot: the robot (section lengths, length with tip cap, diameter, key points).
        kxy0: (n, 2) start, bending components ``(kappa cos phi, kappa sin phi)``, 1/m (from a
            PCC run's output, or :func:`start_from_keypoints`).
        cfg: the fit's settings.

    Returns:
        The refined shape, key points and per-camera residuals.
    """
    cfg = cfg or RefineConfig()
    masks = np.asarray(masks)
    if masks.ndim != 3 or masks.shape[1] != masks.shape[2]:
        raise ValueError(f"masks must have shape (C, S, S), got {masks.shape}")
    if len(cameras) != len(masks):
        raise ValueError(f"expected one camera per mask, got {len(cameras)} and {len(masks)}")
    kxy0 = np.ascontiguousarray(kxy0, dtype=float).reshape(-1, 2)
    if len(kxy0) != robot.n_sections:
        raise ValueError(f"expected kxy0 of shape ({robot.n_sections}, 2), got {kxy0.shape}")
    size = masks.shape[1]
    cams = pack_cameras(cameras, size)
    kxy, bias, r, w, offsets, iterations, converged = _fit(
        blurred_masks(masks, cfg.edge_blur_px),
        np.ascontiguousarray(masks, dtype=np.bool_),
        kxy0,
        np.asarray(robot.sections_m, dtype=float),
        outline_samples(robot, cfg.n_samples),
        robot.diameter_m / 2,
        cams,
        float(cfg.search_px),
        float(cfg.loss_scale_px),
        int(cfg.max_iterations),
        bool(cfg.fit_edge_offset),
        float(cfg.step_tol),
        int(cfg.label_iterations),
        float(cfg.label_scale_px),
        float(cfg.label_max_wrong),
    )
    image_px = 1.0 / cams[:, 29]  # image pixels per mask pixel
    matched = np.isfinite(offsets) & (np.abs(r) < 3 * cfg.loss_scale_px)
    residual = np.array(
        [
            np.sqrt(np.mean(r[c][matched[c]] ** 2)) if matched[c].any() else np.inf
            for c in range(len(cams))
        ]
    )
    kappa, phi = pcc_from_kxy(kxy)
    return Refinement(
        kappa=kappa,
        phi=phi,
        keypoints=backbone_points(kxy, robot, np.asarray(robot.keypoint_s_m)),
        residual_px=residual * image_px,
        matched_fraction=matched.reshape(len(cams), -1).mean(axis=1),
        edge_offset_px=bias * image_px,
        iterations=int(iterations),
        converged=bool(converged),
    )


__all__ = [
    "CameraGeometry",
    "RefineConfig",
    "Refinement",
    "backbone_points",
    "blurred_masks",
    "outline_samples",
    "pack_cameras",
    "reference_poses",
    "refine_silhouette",
    "rig_cameras",
    "simulated_poses",
    "start_from_keypoints",
    "start_off_by",
    "tube_outline",
]
