"""Rigid transforms, look-at, projection with distortion."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from voke.geometry import (
    Intrinsics,
    T_from_rvec_tvec,
    invert_T,
    look_at,
    make_T,
    mean_transform,
    project_points,
    project_world_points,
    read_opencv_calibration,
    rvec_tvec_from_T,
    transform_points,
    undistort_pixels,
)

vectors = st.lists(st.floats(-1, 1), min_size=3, max_size=3).map(np.array)


@settings(max_examples=50, deadline=None)
@given(rotvec=vectors, t=vectors)
def test_invert_and_rvec_round_trip(rotvec, t):
    T = T_from_rvec_tvec(rotvec * 2, t)
    assert np.allclose(T @ invert_T(T), np.eye(4), atol=1e-12)
    r2, t2 = rvec_tvec_from_T(T)
    assert np.allclose(T_from_rvec_tvec(r2, t2), T, atol=1e-12)


def test_transform_points_convention():
    # T_a_b maps points from b to a: a translation of b's origin by +x in a
    T_a_b = make_T(Rotation.from_euler("z", 90, degrees=True).as_matrix(), [1, 0, 0])
    assert np.allclose(transform_points(T_a_b, [[1, 0, 0]]), [[1, 1, 0]])


def test_look_at_is_an_opencv_camera():
    T = look_at([1, 0, 0], [0, 0, 0], up=[0, 0, 1])
    R = T[:3, :3]
    assert np.allclose(R.T @ R, np.eye(3)) and np.linalg.det(R) == pytest.approx(1)
    assert np.allclose(R[:, 2], [-1, 0, 0])  # z forward, towards the target
    assert R[2, 1] < 0  # camera y (down in the image) points against world up
    intr = Intrinsics.from_fov(640, 480, np.radians(60))
    uv = project_world_points(np.array([[0, 0, 0.0], [0, 0, 0.1]]), T, intr)
    assert np.allclose(uv[0], [319.5, 239.5])
    assert uv[1, 1] < uv[0, 1]  # a point above the target appears higher in the image


def test_projection_with_distortion_matches_the_formula():
    intr = Intrinsics(640, 480, 500, 510, 320, 240, (0.1, -0.05, 0.001, -0.002, 0.01))
    p = np.array([[0.1, -0.05, 1.0], [0.3, 0.2, 2.0]])
    x, y = p[:, 0] / p[:, 2], p[:, 1] / p[:, 2]
    k1, k2, p1, p2, k3 = intr.dist
    r2 = x * x + y * y
    radial = 1 + k1 * r2 + k2 * r2**2 + k3 * r2**3
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    expected = np.column_stack([intr.fx * xd + intr.cx, intr.fy * yd + intr.cy])
    uv = project_points(p, intr)
    assert np.allclose(uv, expected, atol=1e-9)
    ideal = undistort_pixels(uv, intr)
    assert np.allclose(
        ideal, np.column_stack([intr.fx * x + intr.cx, intr.fy * y + intr.cy]), atol=1e-3
    )
    assert np.isnan(project_points([[0, 0, -1.0]], intr)).all()


def test_mean_transform():
    Ts = np.stack([T_from_rvec_tvec([0, 0, a], [a, 0, 0]) for a in (-0.1, 0.0, 0.1)])
    assert np.allclose(mean_transform(Ts), np.eye(4), atol=1e-9)


def test_read_opencv_calibration(shared_data):
    intr = read_opencv_calibration(shared_data / "opencv-chessboard-left" / "left_intrinsics.yml")
    assert (intr.width, intr.height) == (640, 480)
    assert intr.fx == pytest.approx(535.92, abs=0.01) and intr.cx == pytest.approx(342.28, abs=0.01)
    assert len(intr.dist) == 5
    from voke.config import ConfigError

    with pytest.raises(ConfigError, match="calibrated for 640x480"):
        read_opencv_calibration(
            shared_data / "opencv-chessboard-left" / "left_intrinsics.yml",
            expected_size=(1280, 720),
        )
