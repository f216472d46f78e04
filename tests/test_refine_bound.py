"""How well can a binary mask pin the robot's shape? A bound on exact recovery (voke.refine).

A 256 px mask of a 455-467 px crop has pixels 1.8 mm wide. Each pixel centre lies on its side of
the tube's true outline; every shape that keeps all of them on their sides (to within the
synthetic rasteriser's own tolerance) explains the masks as well as the true one. A linear
programme around the true shape finds how far such shapes take the tip.
"""

from __future__ import annotations

import numpy as np
import pytest
from test_refine import synthetic_cases  # noqa: F401 (the fixture)

from voke.refine import backbone_points, tube_outline

#: How far a pixel centre may lie on the wrong side, mask pixels: the synthetic masks' own
#: disagreement with the ideal tube (OpenCV's polygon fill on an 8x grid) reaches 1/16 px.
TOLERANCE_PX = 0.02


def outline_jacobian(kxy: np.ndarray, robot, cameras, size: int, h: float = 1e-6):
    """Outline (C, N, 2, 2), projected backbone (C, N, 2) and the outline's derivative
    (C, N, 2, 2, 2 n) in the bending components, mask pixels per 1/m (forward differences)."""
    outline, axis = tube_outline(kxy, robot, cameras, size)
    steps = []
    for k in range(kxy.size):
        moved = kxy.copy().ravel()
        moved[k] += h
        steps.append(
            (tube_outline(moved.reshape(kxy.shape), robot, cameras, size)[0] - outline) / h
        )
    return outline, axis, np.stack(steps, axis=-1)


def pixel_constraints(kxy, robot, cameras, masks):
    """Linear constraints ``A delta <= b`` on a change ``delta`` of the bending components and
    of each camera's edge offset (mask pixels) that keep every edge pixel's centre on its side
    of the outline to within :data:`TOLERANCE_PX`."""
    C, size = len(cameras), masks.shape[1]
    outline, axis, d_outline = outline_jacobian(kxy, robot, cameras, size)
    n_bend = kxy.size
    rows, bounds = [], []
    for c in range(C):
        label = masks[c]
        padded = np.pad(label, 1, mode="edge")
        edge = np.zeros_like(label)
        for dy, dx in ((0, 1), (2, 1), (1, 0), (1, 2)):
            edge |= padded[dy : dy + size, dx : dx + size] != label
        ys, xs = np.nonzero(edge)
        pixels = np.stack([xs, ys], axis=1).astype(float)
        sign = np.where(label[ys, xs], -1.0, 1.0)  # +1 outside the mask
        for side in range(2):
            # chords between consecutive outline points, the tube's flat end faces left out
            a, b = outline[c, 2:-3, side], outline[c, 3:-2, side]
            length = np.linalg.norm(b - a, axis=1)
            along = (b - a) / length[:, None]
            normal = np.stack([-along[:, 1], along[:, 0]], axis=1)  # the chord's, outward:
            outward = np.sum(normal * (a - axis[c, 2:-3]), axis=1) > 0  # away from the axis
            normal[~outward] *= -1
            rel = pixels[:, None, :] - a[None]
            lam = np.einsum("mkd,kd->mk", rel, along) / length
            dist = np.einsum("mkd,kd->mk", rel, normal)
            near = (lam >= 0) & (lam < 1) & (np.abs(dist) <= 1.0)
            for m, k in zip(*np.nonzero(near)):
                j = k + 2
                motion = (1 - lam[m, k]) * d_outline[c, j, side] + lam[m, k] * d_outline[
                    c, j + 1, side
                ]
                row = np.zeros(n_bend + C)
                row[:n_bend] = -(normal[k] @ motion)  # the distance's change
                row[n_bend + c] = -1.0  # the edge offset moves the edge out
                # sign * (dist + row . delta) >= -TOLERANCE_PX
                rows.append(-sign[m] * row)
                bounds.append(sign[m] * dist[m, k] + TOLERANCE_PX)
    return np.array(rows), np.array(bounds)


def tip_reach_mm(kxy, robot, cameras, masks) -> float:
    """The farthest the tip gets, along any of the base frame's axes, for shapes that keep
    every edge pixel on its side (linearised), mm."""
    from scipy.optimize import linprog

    A, b = pixel_constraints(kxy, robot, cameras, masks)
    s = np.asarray(robot.keypoint_s_m)
    tip = backbone_points(kxy, robot, s)[-1]
    G = np.zeros((3, A.shape[1]))
    for k in range(kxy.size):
        moved = kxy.copy().ravel()
        moved[k] += 1e-6
        G[:, k] = (backbone_points(moved.reshape(kxy.shape), robot, s)[-1] - tip) / 1e-6
    reach = 0.0
    for direction in np.concatenate([np.eye(3), -np.eye(3)]):
        result = linprog(-(direction @ G), A_ub=A, b_ub=b, bounds=(-50, 50), method="highs")
        assert result.status == 0, result.message
        reach = max(reach, -result.fun * 1e3)
    return reach


def test_the_masks_leave_the_tip_free_by_more_than_a_tenth_of_a_millimetre(
    robot,
    synthetic_cases,  # noqa: F811
):
    """For every shape of the recovery test, shapes whose outlines keep all the masks' edge
    pixels on their sides move the tip by 0.19 to 0.61 mm (measured): 0.1 mm is about as
    close as 1.8 mm pixels let a fit get, not a guarantee they give."""
    pytest.importorskip("scipy")
    for kxy, cameras, clean, _, _ in synthetic_cases:
        assert tip_reach_mm(kxy, robot, cameras, clean) > 0.15
