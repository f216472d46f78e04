"""Pose difference, pan/tilt/roll signs, guidance and the aligned state with hysteresis."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from voke.board import board_corners_base
from voke.geometry import Intrinsics, look_at, make_T
from voke_align.compare import (
    AlignmentState,
    Tolerances,
    guidance_sentences,
    guidance_steps,
    guidance_text,
    pose_delta,
    rotation_from_pan_tilt_roll,
)

INTR = Intrinsics(640, 480, 554.0, 554.0, 319.5, 239.5)
T_REF = look_at(np.array([0.35, -0.35, 0.37]), np.array([0.0, 0.0, 0.0]))


@pytest.fixture(scope="module")
def points(board):
    return np.concatenate(list(board_corners_base(board).values()))


def _moved(translation_cam_m=(0, 0, 0), pan_tilt_roll_deg=(0, 0, 0)) -> np.ndarray:
    R = rotation_from_pan_tilt_roll(np.radians(pan_tilt_roll_deg))
    return T_REF @ make_T(R, translation_cam_m)


def test_delta_reports_the_move_in_the_reference_camera_axes(points):
    T_cur = _moved((0.003, -0.001, 0.002), (0.2, -0.1, 0.05))
    d = pose_delta(T_REF, T_cur, INTR, points)
    assert np.allclose(d.translation_cam_m, [0.003, -0.001, 0.002])
    assert d.translation_m == pytest.approx(math.sqrt(14) * 1e-3)
    assert np.allclose(np.degrees(d.pan_tilt_roll_rad), [0.2, -0.1, 0.05])
    expected_angle = Rotation.from_matrix(
        rotation_from_pan_tilt_roll(np.radians([0.2, -0.1, 0.05]))
    ).magnitude()
    assert d.rotation_rad == pytest.approx(expected_angle)
    assert d.pixel_shift_px > 1


def test_a_pose_delta_describes_itself_in_one_wording(points):
    d = pose_delta(T_REF, _moved((0.003, -0.001, 0.002), (0.2, -0.1, 0.05)), INTR, points)
    angle_deg = math.degrees(d.rotation_rad)
    assert d.offset_text() == f"3.74 mm, {angle_deg:.3f}°"
    assert d.offset_text(axes=True, degrees=" degrees") == (
        f"3.74 mm (right +3.00, down -1.00, forward +2.00), {angle_deg:.3f} degrees "
        "(pan +0.200, tilt -0.100, roll +0.050)"
    )


def test_sign_conventions(points):
    """Pan right turns the optical axis to +x, tilt up to -y, roll clockwise turns x to +y."""
    R = rotation_from_pan_tilt_roll(np.radians([1, 0, 0]))
    assert (R @ [0, 0, 1])[0] > 0
    R = rotation_from_pan_tilt_roll(np.radians([0, 1, 0]))
    assert (R @ [0, 0, 1])[1] < 0
    R = rotation_from_pan_tilt_roll(np.radians([0, 0, 1]))
    assert (R @ [1, 0, 0])[1] > 0
    # A camera panned right by 0.5 degrees must be told to pan left.
    T_cur = _moved(pan_tilt_roll_deg=(0.5, 0, 0))
    d = pose_delta(T_REF, T_cur, INTR, points)
    steps = guidance_steps(d, T_cur, INTR, points, tolerances=Tolerances())
    assert [s.text for s in steps] == ["pan 0.50 degrees left"]


def test_guidance_puts_what_moves_the_image_most_first(points):
    # 3 mm to the right moves the board's image about 2.7 px; a 0.4 degree tilt about 3.9 px.
    T_cur = _moved((0.003, 0, 0), (0, 0.4, 0))
    d = pose_delta(T_REF, T_cur, INTR, points)
    steps = guidance_steps(d, T_cur, INTR, points, tolerances=Tolerances())
    assert [s.axis for s in steps] == ["tilt", "right"]
    assert guidance_text(steps, Tolerances()) == "Tilt 0.40 degrees down, then move 3.0 mm left."
    assert guidance_sentences(steps, Tolerances()) == [
        "Tilt 0.40 degrees down.",
        "Then move 3.0 mm left.",
    ]
    assert steps[0].pixel_effect_px > steps[1].pixel_effect_px


def test_small_axes_are_left_out_and_aligned_says_so(points):
    T_cur = _moved((0.0001, 0.002, 0.0), (0.01, 0, 0))
    d = pose_delta(T_REF, T_cur, INTR, points)
    steps = guidance_steps(d, T_cur, INTR, points, tolerances=Tolerances())
    assert [s.text for s in steps] == ["move 2.0 mm up"]
    T_ok = _moved((0.0002, 0.0001, 0.0), (0.01, 0.01, 0))
    d = pose_delta(T_REF, T_ok, INTR, points)
    assert guidance_steps(d, T_ok, INTR, points, tolerances=Tolerances()) == []
    assert guidance_sentences([], Tolerances())[0].startswith(
        "Aligned within 0.50 mm and 0.05 degrees"
    )


@settings(max_examples=40, deadline=None)
@given(
    move=st.lists(st.floats(-0.01, 0.01), min_size=3, max_size=3),
    ptr=st.lists(st.floats(-2, 2), min_size=3, max_size=3),
)
def test_following_the_guidance_brings_the_camera_back(board, move, ptr):
    points = np.concatenate(list(board_corners_base(board).values()))
    tol = Tolerances()
    T_cur = _moved(move, ptr)
    d = pose_delta(T_REF, T_cur, INTR, points)
    T = T_cur
    translations = [
        s
        for s in guidance_steps(d, T_cur, INTR, points, tolerances=tol)
        if s.axis in ("right", "down", "forward")
    ]
    rotations = {s.axis: s.amount for s in guidance_steps(d, T_cur, INTR, points, tolerances=tol)}
    step = np.zeros(3)
    for s in translations:
        step[("right", "down", "forward").index(s.axis)] = s.amount
    angles = [rotations.get(a, 0.0) for a in ("pan", "tilt", "roll")]
    T = T @ make_T(np.eye(3), step) @ make_T(rotation_from_pan_tilt_roll(angles), np.zeros(3))
    after = pose_delta(T_REF, T, INTR, points)
    assert after.translation_m <= tol.translation_m
    assert after.rotation_rad <= tol.rotation_rad


def test_aligned_state_has_hysteresis(points):
    state = AlignmentState(Tolerances(translation_m=0.0005, hysteresis=0.25))

    def delta(mm):
        return pose_delta(T_REF, _moved((mm / 1000, 0, 0)), INTR, points)

    assert state.update(delta(0.6)) is False
    assert state.update(delta(0.45)) is True  # enters below the tolerance
    assert state.update(delta(0.6)) is True  # stays within 1.25 x tolerance
    assert state.update(delta(0.65)) is False  # leaves beyond it
    assert state.update(delta(0.55)) is False  # and must come back below 0.5 mm
    assert state.update(delta(0.49)) is True


def test_tolerances_must_be_positive():
    with pytest.raises(ValueError, match="tolerances must be > 0"):
        Tolerances(translation_m=0)


def test_tolerances_come_from_the_flags_then_the_runs_offset_sweep_then_the_defaults(tmp_path):
    import json

    from voke_align.compare import resolve_tolerances

    mm, deg, said = resolve_tolerances(None, None, None)
    assert (mm, deg) == (0.5, 0.05) and "the default" in said
    mm, deg, said = resolve_tolerances(None, None, str(tmp_path))
    assert (mm, deg) == (0.5, 0.05) and "--camera-offset" in said  # says how to get better ones
    (tmp_path / "robustness").mkdir()
    sweep = tmp_path / "robustness" / "camera-offset.json"
    sweep.write_text(json.dumps({"tolerance_mm": 1.7, "tolerance_deg": 0.12}))
    mm, deg, said = resolve_tolerances(None, None, str(tmp_path))
    assert (mm, deg) == (1.7, 0.12) and str(sweep) in said
    mm, deg, said = resolve_tolerances(0.3, None, str(tmp_path))
    assert (mm, deg) == (0.3, 0.12) and "--tolerance-mm" in said and str(sweep) in said
