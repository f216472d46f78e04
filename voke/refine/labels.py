"""The pixel-label step's loss: the binary mask's pixel centres beside the model's edge (numba).

Where a blurred staircase crosses 0.5 is off the true edge by a sawtooth of up to about half a
pixel along an edge that runs nearly along the pixel grid, and along such an edge the errors do
not average out. The mask's pixel centres carry more: each lies on its side of the true edge.
A pixel next to the matched outline costs ``log(1 + exp(-y d / label_scale_px))``, ``d`` its
signed distance to the model's edge, ``y`` = +1 outside the mask, -1 inside: with a small scale
the edge settles midway between the nearest pixel centres of either label. The solver that
minimises it is :func:`voke.refine.solve.fit_labels`.
"""

from __future__ import annotations

import math

import numba
import numpy as np

#: The pixel-label fit looks at pixels this close to the model's edge, mask pixels.
_LABEL_BAND_PX = 1.0
#: A pixel the model puts on its side by this many label scales costs nothing.
_LABEL_SURE = 10.0
#: A pixel that the model puts farther than this on the wrong side has no say, mask pixels.
_LABEL_REJECT_PX = 1.0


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
def label_pixels(labels, outline, normals, bias, matched):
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
def label_loss(pixels, orientation, outline, bias, scale_px, J, H, grad, derivatives):
    """The pixel-label loss of an outline, and optionally its gradient and Hessian.

    The loss of the outline (C, N, 2, 2) and edge offsets ``bias`` (C,) over the pixels of
    :func:`label_pixels`, and with ``derivatives`` its gradient ``grad`` (P,)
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
def share_on_wrong_side(pixels, orientation, outline, bias):
    """The share of the pixels of :func:`label_pixels` on the wrong side of the model's edge.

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
