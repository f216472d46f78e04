"""PCC kinematics against closed forms, and fit round trips."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from voke.shapes.pcc import (
    fit_pcc_frames,
    fit_pcc_points,
    pcc_forward,
    pcc_from_kxy,
    pcc_points,
    pcc_to_kxy,
)
from voke.shapes.points import flatten_keypoints, keypoint_columns, unflatten_keypoints


def _angle_diff(a, b):
    return np.abs(np.angle(np.exp(1j * (np.asarray(a) - np.asarray(b)))))


def test_straight_segment_is_exact():
    T = pcc_forward([0.0], [1.234], [0.2])
    assert np.array_equal(
        T[0], np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0.2], [0, 0, 0, 1.0]])
    )


@pytest.mark.parametrize("r", [0.05, 0.1, 0.3])
def test_quarter_circle_ends_at_r_0_r(r):
    T = pcc_forward([1 / r], [0.0], [np.pi * r / 2])[0]
    assert np.allclose(T[:3, 3], [r, 0, r], atol=1e-12)
    assert np.allclose(T[:3, 2], [1, 0, 0], atol=1e-12)  # tangent turned by 90 degrees


def test_bending_plane_and_twist_free_rotation():
    kappa, phi, L = 4.0, 0.7, 0.15
    T = pcc_forward([kappa], [phi], [L])[0]
    c = (1 - np.cos(kappa * L)) / kappa
    assert np.allclose(T[:3, 3], [c * np.cos(phi), c * np.sin(phi), np.sin(kappa * L) / kappa])

    def rz(a):
        return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])

    def ry(a):
        return np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])

    assert np.allclose(T[:3, :3], rz(phi) @ ry(kappa * L) @ rz(-phi), atol=1e-12)


def test_continuity_as_kappa_goes_to_zero():
    L = [0.1, 0.12]
    straight = pcc_forward([0.0, 0.0], [0.3, -1.0], L)
    assert np.allclose(straight[-1, :3, 3], [0, 0, 0.22])
    for kappa in [1e-1, 1e-3, 1e-6, 1e-9, 1e-12]:
        T = pcc_forward([kappa, kappa], [0.3, -1.0], L)
        assert np.all(np.isfinite(T))
        # rotation angle and lateral offset both vanish linearly with kappa
        assert np.abs(T - straight).max() <= kappa * sum(L) * 1.01


def test_chained_sections_and_sampling():
    kappa, phi, L = np.array([3.0, 5.0]), np.array([0.2, 2.0]), np.array([0.1, 0.12])
    ends = pcc_forward(kappa, phi, L)
    sampled = pcc_forward(kappa, phi, L, s=[0.0, 0.1, 0.22])
    assert np.allclose(sampled[0], np.eye(4))
    assert np.allclose(sampled[1:], ends, atol=1e-12)
    second = pcc_forward(kappa[1:], phi[1:], L[1:])[0]
    assert np.allclose(ends[1], ends[0] @ second, atol=1e-12)
    pts = pcc_points(kappa, phi, L, n_per_section=5)
    assert pts.shape == (11, 3)
    assert np.allclose(pts[5], ends[0, :3, 3]) and np.allclose(pts[-1], ends[1, :3, 3])
    # arc length along the sampled polyline approaches the section lengths from below
    seg = np.linalg.norm(np.diff(pcc_points(kappa, phi, L, 200), axis=0), axis=1)
    assert seg.sum() == pytest.approx(L.sum(), rel=1e-4)
    with pytest.raises(ValueError, match="arc lengths"):
        pcc_forward(kappa, phi, L, s=[0.3])


def test_kxy_round_trip():
    kappa, phi = np.array([0.5, 3.0, 7.0]), np.array([-3.0, 0.1, 3.1])
    k2, p2 = pcc_from_kxy(pcc_to_kxy(kappa, phi))
    assert np.allclose(k2, kappa) and np.allclose(_angle_diff(p2, phi), 0)


sections = st.integers(1, 3).flatmap(
    lambda n: st.tuples(
        st.lists(st.floats(0.5, 10.0), min_size=n, max_size=n),
        st.lists(st.floats(-np.pi, np.pi), min_size=n, max_size=n),
        st.lists(st.floats(0.05, 0.15), min_size=n, max_size=n),
    )
)


@settings(max_examples=40, deadline=None)
@given(sections)
def test_fit_frames_round_trip(params):
    kappa, phi, L = (np.array(p) for p in params)
    T = pcc_forward(kappa, phi, L)
    k_fit, p_fit = fit_pcc_frames(T, L)
    assert np.abs(k_fit - kappa).max() < 1e-6 and _angle_diff(p_fit, phi).max() < 1e-6
    k_fit, p_fit, L_fit = fit_pcc_frames(T, return_lengths=True)
    assert np.abs(k_fit - kappa).max() < 1e-6 and _angle_diff(p_fit, phi).max() < 1e-6
    assert np.abs(L_fit - L).max() < 1e-6


@settings(max_examples=40, deadline=None)
@given(sections)
def test_fit_points_round_trip(params):
    kappa, phi, L = (np.array(p) for p in params)
    ends = pcc_forward(kappa, phi, L)[:, :3, 3]
    k_fit, p_fit = fit_pcc_points(ends, L)
    assert np.abs(k_fit - kappa).max() < 1e-6 and _angle_diff(p_fit, phi).max() < 1e-6


@settings(max_examples=30, deadline=None)
@given(sections, st.floats(0.85, 1.2))
def test_variable_length_fit_recovers_extension(params, stretch):
    kappa, phi, L = (np.array(p) for p in params)
    ends = pcc_forward(kappa, phi, L * stretch)[:, :3, 3]
    k_fit, p_fit, L_fit = fit_pcc_points(ends, L, variable_length=True)
    assert np.abs(L_fit - L * stretch).max() < 1e-6
    assert np.abs(k_fit - kappa).max() < 1e-6 and _angle_diff(p_fit, phi).max() < 1e-6


def test_fit_points_at_arbitrary_arc_lengths():
    kappa, phi, L = np.array([6.0, 4.0]), np.array([0.0, np.pi]), np.array([0.0575, 0.0575])
    s = np.array([0.038, 0.076, 0.114])
    pts = pcc_forward(kappa, phi, L, s=s)[:, :3, 3]
    k_fit, p_fit = fit_pcc_points(pts, L, s=s)
    assert np.allclose(k_fit, kappa, atol=1e-6)


def test_keypoint_flattening_order():
    kp = np.arange(9.0).reshape(3, 3)
    assert keypoint_columns(["p1", "p2"]) == ["p1_x", "p1_y", "p1_z", "p2_x", "p2_y", "p2_z"]
    assert np.array_equal(flatten_keypoints(kp), np.arange(9.0))
    assert np.array_equal(unflatten_keypoints(np.arange(9.0)), kp)
