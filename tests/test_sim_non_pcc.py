"""Simulated arms that are not PCC: curvature varying along each section, sag, sections that
lengthen as they bend; the ground truth follows the rendered backbone, and the default scene is
byte-identical to the one rendered before these options existed."""

from __future__ import annotations

import contextlib

with contextlib.suppress(ImportError):
    # see test_train.py: triton must be loaded before any fixture renders
    import triton  # noqa: F401

import hashlib

import numpy as np
import pytest

from voke.config import load_rig
from voke.data.dataset import read_dataset
from voke.geometry import project_world_points
from voke.sim.motion import (
    BackboneOptions,
    backbone_frames,
    curvature_variation_for_ratio,
    stretch_arc_lengths,
    stretched_lengths,
)
from voke.sim.rig import SimOptions, SimRig

#: sha256 of the default scene's frame at t = 1.7 s (images and silhouettes of cam0, cam1, then
#: key points, kappa, phi), rendered with MuJoCo 4.2.0 before the non-PCC options were added
DEFAULT_FRAME_SHA256 = "c4f85c6f52f78092da29bafa4fc971c21d77e2f6b8365e0c01217d2103682b50"
DEFAULT_FRAME_MUJOCO = "4.2.0"


def _frame_sha256(frame) -> str:
    digest = hashlib.sha256()
    for cam in sorted(frame.images):
        digest.update(frame.images[cam].tobytes())
        digest.update(frame.silhouettes[cam].tobytes())
    for values in (frame.keypoints, frame.kappa, frame.phi):
        digest.update(values.tobytes())
    return digest.hexdigest()


def test_the_default_scene_renders_the_same_bytes_as_before(robot, rig, board, sim_rig):
    import mujoco

    if mujoco.__version__ != DEFAULT_FRAME_MUJOCO:
        pytest.skip(f"the hash was taken with MuJoCo {DEFAULT_FRAME_MUJOCO}")
    assert _frame_sha256(sim_rig.render(1.7, silhouettes=True)) == DEFAULT_FRAME_SHA256
    zeros = BackboneOptions(0.0, 0.0, lengthening=0.0, curvature_profile="linear")
    assert zeros.is_pcc
    with SimRig(robot, rig, board, SimOptions(backbone=zeros)) as sim:
        assert _frame_sha256(sim.render(1.7, silhouettes=True)) == DEFAULT_FRAME_SHA256


def _curvature_along(frames: np.ndarray, step_m: float) -> np.ndarray:
    """Curvature (M-1,) between consecutive backbone frames (M, 4, 4) ``step_m`` apart, 1/m."""
    tangents = frames[:, :3, 2]
    cos = np.clip((tangents[:-1] * tangents[1:]).sum(axis=1), -1.0, 1.0)
    return np.arccos(cos) / step_m


@pytest.mark.parametrize("profile", ["linear", "arch"])
def test_curvature_varies_along_each_section_by_the_asked_factor(profile):
    lengths = np.array([0.1, 0.1])
    kxy = np.array([[4.0, 0.0], [0.0, 3.0]])
    variation = (curvature_variation_for_ratio(4.0), curvature_variation_for_ratio(2.0))
    assert variation[0] == pytest.approx(1.2)
    step = 0.0002
    options = BackboneOptions(curvature_variation=variation, curvature_profile=profile, step_m=step)
    s = np.linspace(0.0, 0.2, 1001)
    kappa = _curvature_along(backbone_frames(kxy, lengths, s, options), step)
    for section, (nominal, ratio) in enumerate(((4.0, 4.0), (3.0, 2.0))):
        along = kappa[section * 500 : section * 500 + 500]
        assert along.max() / along.min() == pytest.approx(ratio, rel=0.02)
        assert along.max() == pytest.approx(nominal * (1 + variation[section] / 2), rel=0.01)
        peak = int(np.argmax(along))
        assert (peak > 490) if profile == "linear" else (240 < peak < 260)


def test_backbone_options_reject_what_no_arm_does():
    for bad in (
        {"curvature_variation": 2.5},
        {"curvature_variation": ()},
        {"gravity_sag": -1.0},
        {"lengthening": 1.0},
        {"curvature_profile": "wavy"},
    ):
        with pytest.raises(ValueError):
            BackboneOptions(**bad)
    with pytest.raises(ValueError, match="2 values for 3 sections"):
        BackboneOptions(curvature_variation=[0.1, 0.2]).section_variations(3)
    assert BackboneOptions(curvature_variation=[0.1, 0.2]).curvature_variation == (0.1, 0.2)


def test_a_robot_config_describes_its_arm_by_its_shape_model(robot):
    from voke.config import load_robot
    from voke.sim.motion import robot_backbone

    soft = robot_backbone(load_robot("configs/robots/waxcast-stripes-soft.yaml"))
    assert soft == BackboneOptions(gravity_sag=5.0, lengthening=0.1) and not soft.is_pcc
    assert robot_backbone(robot).is_pcc


def test_sections_lengthen_with_their_bending_and_carry_the_material():
    rest = np.array([0.1, 0.2])
    kxy = np.array([[5.0, 0.0], [0.0, 2.5]])  # section 1 at max curvature, section 2 half
    stretched = stretched_lengths(kxy, rest, np.array([5.0, 5.0]), 0.1)
    assert stretched == pytest.approx([0.11, 0.21])
    assert np.array_equal(stretched_lengths(kxy, rest, np.array([5.0, 5.0]), 0.0), rest)
    # the middle of each section stays its middle; a point on the tip cap keeps its offset
    moved = stretch_arc_lengths(np.array([0.0, 0.05, 0.1, 0.2, 0.3, 0.31]), rest, stretched)
    assert moved == pytest.approx([0.0, 0.055, 0.11, 0.215, 0.32, 0.33])


@pytest.fixture(scope="module")
def small_rig(repo_root):
    return load_rig(repo_root / "tests/fixtures/mocap/sim-small-rig.yaml")


STRONG = BackboneOptions(curvature_variation=1.2, gravity_sag=5.0, lengthening=0.1)


def test_the_rendered_tube_and_its_key_points_follow_a_lengthened_backbone(robot, small_rig, board):
    kmax = np.array(robot.motion.max_curvature)
    kxy = np.column_stack([kmax, np.zeros_like(kmax)])  # every section fully bent
    rest = np.array(robot.sections_m)
    with SimRig(robot, small_rig, board, SimOptions(backbone=STRONG)) as sim:
        frame = sim.render(0.0, silhouettes=True, kxy=kxy)
        joints = sim.data.mocap_pos[sim._n_pieces : sim._n_pieces + len(sim._breaks) - 2]
        cap_centre = sim.data.mocap_pos[-1].copy()
    assert frame.section_lengths_m == pytest.approx(1.1 * rest)
    # the drawn tube is the stretched one: its joints run 10 % further along the arm
    tube = np.vstack([[0.0, 0.0, 0.0], joints, frame.keypoints[-1]])
    tube_length = np.linalg.norm(np.diff(tube, axis=0), axis=1).sum()
    assert tube_length == pytest.approx(1.1 * rest.sum(), rel=1e-3)
    # the tip key point is where the drawn tube ends and its cap begins
    cap_m = robot.length_m - rest.sum()
    assert np.linalg.norm(cap_centre - frame.keypoints[-1]) == pytest.approx(cap_m / 2, abs=1e-9)
    # every key point lies on the rendered silhouette in both cameras
    for cam, T_base_cam in frame.T_base_cam.items():
        intrinsics = sim.intrinsics[cam]
        uv = project_world_points(frame.keypoints, T_base_cam, intrinsics).round().astype(int)
        assert frame.silhouettes[cam][uv[:, 1], uv[:, 0]].all(), cam
    with SimRig(robot, small_rig, board) as plain:
        pcc = plain.render(0.0, kxy=kxy)
    assert np.linalg.norm(frame.keypoints[-1] - pcc.keypoints[-1]) > 0.02


def test_a_lengthening_dataset_holds_each_frames_section_lengths(tmp_path, robot, small_rig, board):
    from voke.sim.dataset import write_sim_dataset

    options = SimOptions(backbone=STRONG)
    out = write_sim_dataset(tmp_path / "ds", robot, small_rig, board, 2, 2.0, options, False)
    dataset = read_dataset(out)
    header = (out / "frames.csv").read_text().splitlines()[0].split(",")
    assert [h for h in header if h.endswith("_length")] == ["s1_length", "s2_length", "s3_length"]
    with SimRig(robot, small_rig, board, options) as sim:
        second = sim.render(0.5)
    assert dataset.pcc[1, :, 2] == pytest.approx(second.section_lengths_m)
    assert dataset.keypoints[1] == pytest.approx(second.keypoints)
    rest = np.array(robot.sections_m)
    assert np.all(dataset.pcc[:, :, 2] > rest) and np.all(dataset.pcc[:, :, 2] <= 1.1 * rest)


def test_the_sim_commands_take_the_non_pcc_flags(tmp_path, capsys):
    from voke.cli import main

    picture = tmp_path / "arm.png"
    strong = ["--curvature-variation", "0.2,1.3,1.2", "--gravity-sag", "5", "--lengthening", "0.1"]
    assert (
        main(["sim", "frame", *strong, "--curvature-profile", "arch", "--out", str(picture)]) == 0
    )
    assert picture.stat().st_size > 0
    capsys.readouterr()
    assert main(["sim", "frame", "--curvature-variation", "1,2", "--out", str(picture)]) == 2
    error = capsys.readouterr().err.strip().splitlines()
    assert error == ["voke: error: curvature_variation has 2 values for 3 sections"]
