"""The edge search: where each outline point's mask edge lies along its normal (numba).

From each outline point the mask is searched along the outline's normal (the direction from
the projected backbone to the point); the nearest crossing from inside to outside of the
bilinearly interpolated mask (its 0.5 level, so sub-pixel; the mask blurred first by
:func:`blurred_masks`) is the point's edge. A point without such a crossing (the robot merged
with a tag-board blob, hidden behind itself, outside the crop) has no edge and no say. The
signed distances to the edges, less each camera's edge offset, are the edge fit's residuals
under a Cauchy loss (:func:`edge_residuals`).
"""

from __future__ import annotations

import math

import cv2
import numba
import numpy as np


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
SEARCH_STEP_PX = 0.5


@numba.njit(cache=True, nogil=True)
def find_edges(masks, outline, axis, expected, search_px, normals, offsets):
    """For every outline point, its outward normal and the distance along it to its edge.

    The normals (C, N, 2, 2); the signed distance along each to the inside-to-outside
    crossing of the mask nearest to where the edge is expected, ``expected[c]`` pixels out
    along the normal, within ``search_px`` of there (C, N, 2); NaN
    where there is none. The search walks from the expected place in both directions at once
    and stops at the first crossing.
    """
    n_steps = int(search_px / SEARCH_STEP_PX)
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
                offsets[c, j, side] = expected[c] + search_along(mask, qx, qy, nx, ny, n_steps)


@numba.njit(cache=True, nogil=True, inline="always")
def search_along(mask, qx, qy, nx, ny, n_steps):
    """The signed distance from (qx, qy) along the unit direction (nx, ny) to the nearest edge.

    The nearest inside-to-outside crossing of ``mask`` (S, S) within ``n_steps`` samples
    :data:`SEARCH_STEP_PX` apart in either direction, mask pixels; NaN where there is none.
    """
    step = SEARCH_STEP_PX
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
                return outward
            return inward
        out_prev, in_prev = out_value, in_value
    return np.nan


@numba.njit(cache=True, nogil=True)
def find_end_edges(masks, ends, end_normals, expected, search_px, end_offsets):
    """For each camera's tube end point (C, 2), the distance along its normal to the mask's end.

    As :func:`find_edges` for one point per camera whose normal ``end_normals`` (C, 2) is the
    projected tip tangent: ``end_offsets`` (C,), NaN where no edge was found.
    """
    n_steps = int(search_px / SEARCH_STEP_PX)
    for c in range(ends.shape[0]):
        nx, ny = end_normals[c, 0], end_normals[c, 1]
        end_offsets[c] = np.nan
        if not (np.isfinite(ends[c, 0]) and math.hypot(nx, ny) > 0.5):
            continue
        qx = ends[c, 0] + expected[c] * nx
        qy = ends[c, 1] + expected[c] * ny
        end_offsets[c] = expected[c] + search_along(masks[c], qx, qy, nx, ny, n_steps)


@numba.njit(cache=True, nogil=True)
def end_residuals(end_offsets, bias, scale, weight, end_r, end_w):
    """Residuals (C,), weights (C,) and robust cost of the tube's end points, as the outline's.

    Each end point counts ``weight`` outline points (0: no end term); one without an edge costs
    as much as one 3 scales off.
    """
    cost = 0.0
    if weight == 0.0:
        end_r[:] = 0.0
        end_w[:] = 0.0
        return cost
    far = scale * scale * 0.5 * math.log(1.0 + 9.0)
    for c in range(end_offsets.shape[0]):
        tau = end_offsets[c]
        if np.isnan(tau):
            end_r[c] = 0.0
            end_w[c] = 0.0
            cost += weight * far
            continue
        res = bias[c] - tau
        z = (res / scale) ** 2
        end_r[c] = res
        end_w[c] = weight / (1.0 + z)
        cost += weight * scale * scale * 0.5 * math.log(1.0 + z)
    return cost


@numba.njit(cache=True, nogil=True)
def edge_residuals(offsets, bias, scale, r, w):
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
def edge_reach(search_px, scale):
    """How far the edges are searched at a loss scale, mask pixels.

    A few scales, as edges farther away have next to no weight, and at most ``search_px``.
    """
    return min(search_px, 4.0 * scale + 2.0)


@numba.njit(cache=True, nogil=True)
def forget_beyond(offsets, bias, reach):
    """Drop (NaN) the edges (C, N, 2) found farther than ``reach`` from where expected.

    Expected at ``bias`` (C,); what is left is what a search within ``reach`` would find.
    """
    limit = int(reach / SEARCH_STEP_PX) * SEARCH_STEP_PX
    for c in range(offsets.shape[0]):
        for j in range(offsets.shape[1]):
            for side in range(2):
                if abs(offsets[c, j, side] - bias[c]) > limit:
                    offsets[c, j, side] = np.nan
