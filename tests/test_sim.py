"""The simulated rig: real MuJoCo rendering checked against its own ground truth and against real
AprilTag detection."""

from __future__ import annotations

import cv2
import numpy as np
import pupil_apriltags
import pytest

from voke.config import load_robot
from voke.geometry import project_world_points
from voke.shapes.pcc import pcc_forward, pcc_from_kxy
from voke.shapes.points import keypoints_from_pcc
from voke.sim.motion import BackboneOptions, backbone_frames, motion_kxy
from voke.sim.rig import SimOptions, SimRig

#: pupil-apriltags reports corners with the top-left pixel's centre at (0.5, 0.5); OpenCV and the
#: simulator's ground truth put it at (0, 0).
APRILTAG_TO_OPENCV_PX = -0.5


@pytest.fixture(scope="module")
def frame(sim_rig):
    return sim_rig.render(2.0, silhouettes=True)


def test_frame_shows_the_arm_and_the_board(frame, sim_rig):
    for cam in sim_rig.camera_names:
        img = frame.images[cam]
        assert img.shape == (480, 640, 3) and img.dtype == np.uint8
        sil = frame.silhouettes[cam]
        assert 2_000 < sil.sum() < 100_000, "the arm covers a plausible part of the image"
        assert img[sil].mean() > 100, "the arm is light"
        assert img[~sil].mean() < 40, "the background is dark"
        assert len(frame.tag_corners_px[cam]) >= 4, "the board's tags are in view"


def test_detected_tag_corners_match_ground_truth(frame, sim_rig):
    detector = pupil_apriltags.Detector(
        families="tag36h11", quad_decimate=1.0, refine_edges=False, decode_sharpening=1.0
    )
    for cam in sim_rig.camera_names:
        gray = cv2.cvtColor(frame.images[cam], cv2.COLOR_RGB2GRAY)
        detections = detector.detect(gray)
        truth = frame.tag_corners_px[cam]
        found = [d for d in detections if d.tag_id in truth]
        assert len(found) >= 4, f"{cam}: found only {[d.tag_id for d in detections]}"
        assert all(d.tag_id in sim_rig.board.tag_ids for d in detections)
        for det in found:
            error = np.abs(det.corners + APRILTAG_TO_OPENCV_PX - truth[det.tag_id]).max()
            assert error < 1.0, f"{cam} tag {det.tag_id}: corner error {error:.2f} px"


def test_keypoints_project_onto_the_rendered_arm(sim_rig):
    for t in (0.0, 1.3, 4.7, 9.1):
        frame = sim_rig.render(t, silhouettes=True)
        for cam in sim_rig.camera_names:
            uv = project_world_points(
                frame.keypoints, frame.T_base_cam[cam], sim_rig.intrinsics[cam]
            )
            for u, v in np.round(uv).astype(int):
                assert frame.silhouettes[cam][v, u], (
                    f"t={t} {cam}: key point at ({u}, {v}) is off the arm"
                )


def test_ground_truth_is_consistent(frame, sim_rig):
    # exact PCC by default: key points follow from the PCC parameters
    assert np.allclose(
        keypoints_from_pcc(sim_rig.robot, frame.kappa, frame.phi), frame.keypoints, atol=1e-9
    )


def test_camera_nudge_moves_the_view(sim_rig):
    before = sim_rig.project_tag_corners("cam0")
    T0 = sim_rig.T_base_cam["cam0"].copy()
    try:
        T1 = sim_rig.nudge_camera(
            "cam0", translation_cam_m=[0.002, 0, 0], rotvec_cam_rad=[0, 0.01, 0]
        )
        assert np.allclose(np.linalg.inv(T0) @ T1, _delta([0.002, 0, 0], [0, 0.01, 0]), atol=1e-12)
        after = sim_rig.project_tag_corners("cam0")
        shift = np.mean(
            [np.linalg.norm(after[i] - before[i], axis=1).mean() for i in after if i in before]
        )
        assert shift > 3.0  # 0.01 rad pan at f = 554 px moves the image by about 5.5 px
    finally:
        sim_rig.reset_cameras()
    assert np.allclose(sim_rig.T_base_cam["cam0"], T0)


def _delta(t, rotvec):
    from scipy.spatial.transform import Rotation

    from voke.geometry import make_T

    return make_T(Rotation.from_rotvec(rotvec).as_matrix(), t)


def test_non_pcc_backbone_deviates_from_its_pcc_fit(robot):
    kxy = motion_kxy(robot, 3.0)
    lengths = np.array(robot.sections_m)
    s = np.array(robot.keypoint_s_m)
    exact = backbone_frames(kxy, lengths, s, BackboneOptions())
    kappa, phi = pcc_from_kxy(kxy)
    assert np.allclose(exact, pcc_forward(kappa, phi, lengths, s=s), atol=1e-9)
    bent = backbone_frames(
        kxy, lengths, s, BackboneOptions(curvature_variation=0.5, gravity_sag=20.0)
    )
    deviation = np.linalg.norm(bent[:, :3, 3] - exact[:, :3, 3], axis=1)
    assert deviation[-1] > 0.003, "the non-PCC options change the shape by millimetres"


def test_non_pcc_rig_reports_fitted_pcc(robot, rig, board):
    options = SimOptions(backbone=BackboneOptions(curvature_variation=0.4, gravity_sag=15.0))
    with SimRig(robot, rig, board, options) as sim:
        kxy = sim.state_at(5.0)
        keypoints, kappa, phi, _ = sim._pose_robot(kxy)
    # PCC is no longer exact, but its fit stays close to the true key points
    error = np.linalg.norm(keypoints_from_pcc(robot, kappa, phi) - keypoints, axis=1)
    assert 1e-4 < error.max() < 0.02


@pytest.mark.parametrize("name", ["waxcast", "sopra", "fish"])
def test_motions(repo_root, name):
    robot = load_robot(repo_root / "configs" / "robots" / f"{name}.yaml")
    times = np.linspace(0, 30, 600)
    kxy = np.stack([motion_kxy(robot, t, seed=3) for t in times])
    kappa = np.linalg.norm(kxy, axis=-1)
    assert np.all(kappa <= np.array(robot.motion.max_curvature) + 1e-9)
    assert np.all(kappa.std(axis=0) > 0.1), "every section moves"
    assert np.allclose(motion_kxy(robot, 7.0, seed=3), motion_kxy(robot, 7.0, seed=3))
    if robot.motion.kind == "strokes":
        assert np.all(kxy[..., 1] == 0), "fish tail strokes are planar"
    if robot.motion.kind == "circles":
        period = robot.motion.periods_s[-1]
        phi = np.arctan2(kxy[:, -1, 1], kxy[:, -1, 0])
        phi_later = np.arctan2(*motion_kxy(robot, times[10] + period, seed=3)[-1, ::-1])
        assert np.isclose(np.angle(np.exp(1j * (phi_later - phi[10]))), 0, atol=1e-9)


def test_image_noise_and_light_jitter(robot, rig, board, sim_rig):
    kxy = sim_rig.state_at(1.0)
    clean = sim_rig.render(1.0, kxy=kxy).images["cam0"].astype(float)
    with SimRig(robot, rig, board, SimOptions(noise_sigma=4.0, seed=1)) as sim:
        a = sim.render(1.0, kxy=kxy).images["cam0"].astype(float)
        b = sim.render(1.0, kxy=kxy).images["cam0"].astype(float)
    mid_grey = (clean > 20) & (clean < 235)  # where clipping does not hide the noise
    assert np.std((a - clean)[mid_grey]) == pytest.approx(4.0, rel=0.15)
    assert not np.array_equal(a, b), "fresh noise every frame"
    with SimRig(robot, rig, board, SimOptions(light_jitter=0.5, seed=1)) as sim:
        means = [sim.render(1.0, kxy=kxy).images["cam0"].mean() for _ in range(4)]
    assert np.ptp(means) > 0.5, "the light changes from frame to frame"


def test_sim_frame_command_writes_a_picture(tmp_path, repo_root, capsys):
    import cv2

    from voke.cli import main

    out = tmp_path / "frame.png"
    configs = repo_root / "configs"
    args = ["sim", "frame", "--robot", str(configs / "robots/waxcast-stripes.yaml")]
    args += ["--rig", str(configs / "rigs/sim.yaml"), "--board", str(configs / "boards/base.yaml")]
    assert main([*args, "--time", "1.5", "--out", str(out)]) == 0
    picture = cv2.imread(str(out))
    assert picture.shape == (480, 1280, 3)
    assert (picture[..., 2] > 200).sum() > 50, "red key point markers are drawn"
    assert main([*args, "--out", str(tmp_path / "frame.gif")]) == 2
    assert ".png or .jpg" in capsys.readouterr().err
