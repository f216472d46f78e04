"""Synthetic pretraining on any rig: the robot config's shape model sampled within its limits,
the camera poses of a voke-align reference, one line without either, and the PCC masks of the
simulated rig unchanged."""

from __future__ import annotations

import contextlib

with contextlib.suppress(ImportError):
    # see test_train.py: triton must be loaded before any fixture renders
    import triton  # noqa: F401

import dataclasses
import json

import numpy as np
import pytest
from test_train import TINY, mask_cache_dir

from voke.config import load_robot
from voke.coverage import keypoints_of_kxy, random_kxy
from voke.refine import backbone_points, reference_poses, rig_cameras, simulated_poses
from voke.refine.models import ShapeModel
from voke.training.synthetic import (
    MaskStyle,
    model_masks,
    pretrain_cameras,
    random_shapes,
    shape_keypoints,
    synthetic_masks,
    synthetic_targets,
)

SOFT = "configs/robots/waxcast-stripes-soft.yaml"


def _style() -> MaskStyle:
    return MaskStyle(np.array([4, 4]), np.zeros((2, 256, 256), bool), np.array([1e-3, 2e-3]))


def _real_rig(rig):
    """The simulated rig's cameras as a real rig's: no simulated poses."""
    cameras = tuple(dataclasses.replace(c, sim_pose=None) for c in rig.cameras)
    return dataclasses.replace(rig, cameras=cameras)


def _save_reference(path, rig, board, shift_m: float = 0.0) -> None:
    """A ``voke-align save`` reference of the simulated rig's poses, moved by ``shift_m`` in x."""
    from voke.reference import (
        FORMAT,
        Reference,
        ReferenceBoard,
        make_camera_reference,
        now_iso,
        save_reference,
        write_snapshot,
    )

    stamp, cams = now_iso(), []
    for name, T in simulated_poses(rig).items():
        T[0, 3] += shift_m
        size = tuple(rig.camera(name).image_size)
        snapshot = write_snapshot(path, name, np.zeros((size[1], size[0], 3), np.uint8), stamp)
        corners = {0: np.array([[1.0, 2.0], [3.0, 2.0], [3.0, 4.0], [1.0, 4.0]])}
        cams.append(
            make_camera_reference(
                name,
                T,
                rms_px=0.05,
                tag_corners_px=corners,
                image_size=size,
                n_frames=10,
                time=stamp,
                snapshot=snapshot,
            )
        )
    save_reference(path, Reference(FORMAT, rig.name, ReferenceBoard.of(board), tuple(cams)))


def test_a_pcc_robot_on_the_simulated_rig_keeps_its_shapes_and_masks(robot, rig):
    model = ShapeModel.of(robot)
    assert model == ShapeModel()
    kxy, theta = random_shapes(robot, model, 12, seed=3)
    assert np.array_equal(kxy, random_kxy(robot, 12, 3))  # the same stream as before
    assert np.array_equal(theta, kxy.reshape(12, -1))
    cameras = pretrain_cameras(rig, rig.camera_names)
    for mine, sims in zip(cameras, rig_cameras(rig, rig.camera_names), strict=True):
        assert np.array_equal(mine.T_base_cam, sims.T_base_cam)
    # the parameter rows draw exactly the masks and targets the (N, sections, 2) form did
    by_rows = synthetic_masks(theta, robot, cameras, 256, _style(), seed=5)
    by_kxy = synthetic_masks(kxy, robot, cameras, 256, _style(), seed=5)
    assert np.array_equal(by_rows, by_kxy)
    targets = synthetic_targets(theta, robot, "keypoints")
    assert np.array_equal(targets, synthetic_targets(kxy, robot, "keypoints"))
    assert np.allclose(targets.reshape(12, -1, 3), keypoints_of_kxy(kxy, robot))


def test_richer_shape_models_are_sampled_within_the_arms_limits(rig):
    soft = load_robot(SOFT)
    model = ShapeModel.of(soft)
    assert model.kind == "linear" and model.lengthening > 0
    kxy, theta = random_shapes(soft, model, 40, seed=1)
    assert theta.shape == (40, model.n_params(soft.n_sections))
    assert max(model.bend_ratio(t, soft) for t in theta) <= 1 + 1e-9
    variation = theta.reshape(40, soft.n_sections, model.coefficients, 2)[:, :, 1:]
    assert np.abs(variation).max() > 0.1  # the curvature does vary along the sections
    assert np.allclose(theta.reshape(40, soft.n_sections, -1, 2)[:, :, 0], kxy)
    points = shape_keypoints(theta, soft, model)
    s = np.asarray(soft.keypoint_s_m)
    assert np.allclose(points[0], backbone_points(theta[0], soft, s, model))
    lengths = np.stack([model.section_lengths(t, soft) for t in theta])
    assert (lengths >= np.asarray(soft.sections_m) - 1e-12).all() and lengths.max() > 0.11
    # drawn as the model, not as the PCC shape of each section's mean bending
    cameras = rig_cameras(rig, rig.camera_names)
    drawn = model_masks(theta[0], soft, cameras, 256, model)
    pcc = model_masks(kxy[0], soft, cameras, 256)
    assert (drawn ^ pcc).sum() > 100
    stretching = ShapeModel("quadratic", 6, stretch=(0.97, 1.12))
    _, stretched = random_shapes(soft, stretching, 30, seed=2)
    relative = stretched[:, -soft.n_sections :]
    assert relative.min() >= -0.03 - 1e-12 and relative.max() <= 0.12 + 1e-12
    assert relative.std() > 0.02
    assert max(stretching.bend_ratio(t, soft) for t in stretched) <= 1 + 1e-9
    targets = synthetic_targets(stretched, soft, "pcc", stretching)
    assert targets.shape == (30, 2 * soft.n_sections)


def test_a_real_rig_draws_with_a_reference_and_stops_with_one_line_without(tmp_path, rig, board):
    real = _real_rig(rig)
    with pytest.raises(ValueError, match="give --reference") as err:
        pretrain_cameras(real, real.camera_names)
    assert "\n" not in str(err.value) and "cam0" in str(err.value)
    path = tmp_path / "reference.yaml"
    _save_reference(path, rig, board, shift_m=0.004)
    saved = reference_poses(path)
    cameras = pretrain_cameras(real, real.camera_names, saved)
    simulated = simulated_poses(rig)
    for name, cam in zip(real.camera_names, cameras, strict=True):
        assert np.allclose(cam.T_base_cam, saved[name])
        assert cam.T_base_cam[0, 3] == pytest.approx(simulated[name][0, 3] + 0.004)
    # on the simulated rig too the reference's poses win over the simulated ones
    on_sim = pretrain_cameras(rig, rig.camera_names, saved)
    assert np.allclose(on_sim[0].T_base_cam, saved[rig.camera_names[0]])


def test_voke_train_pretrains_on_a_real_rig_with_its_reference(
    sim_dataset, tmp_path, tmp_path_factory, rig, board, capsys
):
    from voke.cli import main
    from voke.config import dump_config

    real = _real_rig(rig)
    rig_file, config = tmp_path / "real.yaml", tmp_path / "train.yaml"
    dump_config(real, rig_file)
    tiny = dataclasses.replace(
        TINY, max_epochs=1, pretrain="synthetic", pretrain_poses=16, pretrain_epochs=1
    )
    dump_config(tiny, config)
    common = ["train", "--dataset", str(sim_dataset), "--config", str(config)]
    common += ["--rig", str(rig_file), "--cache-dir", str(mask_cache_dir(tmp_path_factory))]
    assert main([*common, "--out", str(tmp_path / "none"), "--no-progress"]) == 2
    message = capsys.readouterr().err.strip()
    assert len(message.splitlines()) == 1 and "--reference" in message
    reference = tmp_path / "reference.yaml"
    _save_reference(reference, rig, board)
    out = tmp_path / "run"
    assert main([*common, "--out", str(out), "--reference", str(reference), "--no-progress"]) == 0
    assert json.loads((out / "pretrain.json").read_text())["n_poses"] == 16
    novelty = json.loads((out / "novelty.json").read_text())
    assert novelty["refined"]["n_fits"] > 0  # the reference's poses refitted the validation
