"""Board pose: closed-form cases from projected corners, tag-size fit, ambiguity, rejection,
tag-set stability and the median over frames."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from voke.board import board_corners_base
from voke.config import BoardConfig, TagConfig
from voke.geometry import Intrinsics, invert_T, look_at, make_T, project_world_points
from voke_align.pose import (
    PoseError,
    check_image_size,
    detections_from_corners,
    estimate_board_pose,
    match_board,
    measure_camera_pose,
    median_pose,
    solve_pose,
    stable_tags,
)

INTR = Intrinsics(640, 480, 600.0, 602.0, 318.0, 243.0, (-0.12, 0.05, 0.0008, -0.0004, 0.0))


def _view(
    board: BoardConfig, T_base_cam: np.ndarray, intr: Intrinsics = INTR, noise_px=0.0, seed=0
):
    """Detections of every board tag as a camera at T_base_cam would see them (with distortion)."""
    rng = np.random.default_rng(seed)
    corners = {
        i: project_world_points(c, T_base_cam, intr) + rng.normal(0, noise_px, (4, 2))
        for i, c in board_corners_base(board).items()
    }
    return detections_from_corners(corners, board.family)


def _camera(position=(0.32, -0.3, 0.36)) -> np.ndarray:
    return look_at(np.array(position), np.zeros(3))


def _angle_deg(T_a, T_b) -> float:
    return float(np.degrees(Rotation.from_matrix(T_a[:3, :3].T @ T_b[:3, :3]).magnitude()))


def test_exact_corners_give_the_exact_pose(board):
    T = _camera()
    pose = estimate_board_pose(_view(board, T), board, INTR)
    assert np.linalg.norm(pose.T_base_cam[:3, 3] - T[:3, 3]) < 1e-7
    assert _angle_deg(pose.T_base_cam, T) < 1e-6
    assert pose.rms_px < 1e-5
    assert pose.tag_scale == pytest.approx(1.0, abs=1e-7)
    assert pose.tag_ids == board.tag_ids
    second_rms_px = solve_pose(match_board(_view(board, T), board), INTR)[2]
    assert not pose.ambiguous and second_rms_px > 5
    assert pose.warnings == ()


def test_shrunken_squares_are_fitted_not_absorbed_by_the_pose(board):
    """Black squares that look 2 % small (ink spread, overexposure) leave the pose exact."""
    T = _camera()
    shrunk = replace(board, tag_size_m=board.tag_size_m * 0.98)
    pose = estimate_board_pose(_view(shrunk, T), board, INTR)
    assert pose.tag_scale == pytest.approx(0.98, abs=1e-6)
    assert np.linalg.norm(pose.T_base_cam[:3, 3] - T[:3, 3]) < 1e-6
    assert pose.rms_px < 1e-4


def test_wrong_tag_size_is_rejected_with_the_size_seen(board):
    T = _camera()
    wrong = replace(board, tag_size_m=0.035)
    with pytest.raises(
        PoseError, match=r"look 45\.0 mm wide but board 'base' says tag_size_m 0\.035"
    ):
        measure_camera_pose([_view(board, T)], wrong, INTR)


def test_single_tag_works_with_a_warning(board):
    T = _camera()
    only = [d for d in _view(board, T, noise_px=0.05) if d.tag_id == 0]
    pose = estimate_board_pose(only, board, INTR)
    assert pose.tag_ids == (0,)
    assert pose.tag_scale == 1.0
    assert any("only one tag" in w for w in pose.warnings)
    assert np.linalg.norm(pose.T_base_cam[:3, 3] - T[:3, 3]) < 0.01


def test_small_far_tag_is_flagged_ambiguous():
    """A single small tag seen nearly head-on from afar: both IPPE solutions fit the corners."""
    board = BoardConfig("one", "tag36h11", 0.02, (TagConfig(3, (0.0, 0.0, 0.0)),))
    T = look_at(np.array([0.05, -0.04, 1.5]), np.zeros(3), up=(0, 1, 0))
    pose = estimate_board_pose(_view(board, T, noise_px=0.2, seed=2), board, INTR)
    assert pose.ambiguous
    assert any("ambiguous pose" in w for w in pose.warnings)


def test_no_tags_and_foreign_tags(board):
    T = _camera()
    with pytest.raises(PoseError, match="no tag36h11 tag visible"):
        estimate_board_pose([], board, INTR)
    other = replace(board, tags=tuple(replace(t, id=t.id + 10) for t in board.tags))
    with pytest.raises(PoseError, match=r"none of board 'base'.*wrong --board"):
        measure_camera_pose([_view(other, T)], board, INTR)
    mixed = _view(board, T)[:3] + _view(other, T)[:1]
    m = measure_camera_pose([mixed], board, INTR)
    assert m.tag_ids == (0, 1, 2)
    assert any("ignored tag ids [10]" in w for w in m.warnings)


def test_non_planar_board_uses_sqpnp(board):
    tilted = replace(
        board,
        tags=board.tags[:-1] + (TagConfig(9, (0.0, -0.09, 0.02), (0.6, 0.0, 0.0)),),
    )
    T = _camera()
    pose = estimate_board_pose(_view(tilted, T), tilted, INTR)
    assert np.linalg.norm(pose.T_base_cam[:3, 3] - T[:3, 3]) < 1e-6
    assert solve_pose(match_board(_view(tilted, T), tilted), INTR)[2] == np.inf


def test_frames_above_the_rms_limit_are_rejected(board):
    T = _camera()
    good = [_view(board, T, noise_px=0.1, seed=s) for s in range(4)]
    bad = _view(board, T, noise_px=3.0, seed=9)
    m = measure_camera_pose([*good, bad], board, INTR)
    assert m.n_frames == 4
    assert any("1 of 5 frame(s) rejected" in w for w in m.warnings)
    with pytest.raises(PoseError, match="all 1 frame"):
        measure_camera_pose([bad], board, INTR)
    with pytest.raises(PoseError, match="no frames"):
        measure_camera_pose([], board, INTR)


def test_a_flickering_tag_is_left_out_of_every_frame(board):
    """A tag seen in a minority of frames is dropped; a stable tag missing in a frame rejects it."""
    T = _camera()
    full = _view(board, T)
    without_5 = [d for d in full if d.tag_id != 5]
    frames = [without_5, without_5, full, without_5, [d for d in full if d.tag_id != 0]]
    assert stable_tags(frames, board, None) == (0, 1, 2, 3, 4)
    m = measure_camera_pose(frames, board, INTR)
    assert m.tag_ids == (0, 1, 2, 3, 4)
    assert m.n_frames == 4 and any("1 of 5 frame(s) rejected" in w for w in m.warnings)
    assert sorted(m.tag_corners_px) == [0, 1, 2, 3, 4]
    assert measure_camera_pose(frames, board, INTR, only_tags=(1, 2, 3)).tag_ids == (1, 2, 3)


def test_median_over_noisy_frames_beats_one_frame(board):
    T = _camera()
    frames = [_view(board, T, noise_px=0.3, seed=s) for s in range(15)]
    m = measure_camera_pose(frames, board, INTR)
    poses = [estimate_board_pose(f, board, INTR).T_base_cam for f in frames]
    single = [np.linalg.norm(p[:3, 3] - T[:3, 3]) for p in poses]
    assert np.linalg.norm(m.T_base_cam[:3, 3] - T[:3, 3]) < np.median(single)


@settings(max_examples=30, deadline=None)
@given(
    rotvec=st.lists(st.floats(-2.5, 2.5), min_size=3, max_size=3),
    t=st.lists(st.floats(-1, 1), min_size=3, max_size=3),
    outlier=st.lists(st.floats(-0.2, 0.2), min_size=3, max_size=3),
)
def test_median_pose_ignores_a_minority_of_outliers(rotvec, t, outlier):
    T = make_T(Rotation.from_rotvec(rotvec).as_matrix(), t)
    wild = T @ make_T(Rotation.from_rotvec(outlier).as_matrix(), np.array(outlier))
    M = median_pose(np.stack([T, T, wild]))
    assert np.allclose(M, T, atol=1e-9)
    assert np.allclose(median_pose(T[None]), T, atol=1e-12)


def test_image_size_must_match_the_intrinsics():
    check_image_size((480, 640, 3), INTR, "cam0")
    with pytest.raises(ValueError, match=r"cam0: the image is 320x240 pixels but .* 640x480"):
        check_image_size((240, 320, 3), INTR, "cam0")


def test_pose_is_the_inverse_of_the_board_in_the_camera(board):
    T = _camera((0.1, 0.4, 0.5))
    pose = estimate_board_pose(_view(board, T, noise_px=0.02), board, INTR)
    assert np.allclose(invert_T(pose.T_base_cam) @ T, np.eye(4), atol=1e-3)
