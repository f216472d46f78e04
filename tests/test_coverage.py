"""Coverage: nearest training poses, the lookup baseline, the novelty threshold, a recording's
summary; synthetic masks of the robot's model and pretraining; the run's novelty files."""

from __future__ import annotations

import contextlib

with contextlib.suppress(ImportError):
    # see test_train.py: triton must be loaded before any fixture renders
    import triton  # noqa: F401

import dataclasses
import json

import numpy as np
import pytest
from test_refine import synthetic_mask
from test_train import TINY, mask_cache_dir

from voke.coverage import (
    PoseIndex,
    block_distances,
    flag_rates,
    keypoints_of_kxy,
    lookup_predictions,
    nearest_poses,
    novelty_threshold,
    random_kxy,
    summarise_coverage,
    workspace_fill,
)
from voke.refine import rig_cameras
from voke.training.novelty import load_novelty, read_training_poses


def test_nearest_pose_distances_by_hand():
    train = np.array([[[0, 0, 0.1], [0, 0, 0.2]], [[0.01, 0, 0.1], [0.05, 0, 0.2]]])
    query = np.array([[[0.011, 0, 0.1], [0.052, 0, 0.2]], [[0, 0, 0.1], [0, 0.003, 0.2]]])
    found = nearest_poses(train, query, tip=1)
    assert found.index.tolist() == [1, 0]
    assert found.tip_mm == pytest.approx([2.0, 3.0])
    assert found.mean_mm == pytest.approx([1.5, 1.5])
    lookup = lookup_predictions(train, query, tip=1)
    assert np.array_equal(lookup, train[[1, 0]])


def test_queries_with_missing_points_get_nan_and_training_gaps_are_left_out():
    train = np.array([[[0, 0, 0.1]], [[np.nan, 0, 0.1]]])
    index = PoseIndex(train, tip=0)
    assert len(index) == 1
    found = index.query(np.array([[[np.nan, 0, 0]], [[0, 0, 0.1]]]))
    assert found.index.tolist() == [-1, 0]
    assert np.isnan(found.tip_mm[0]) and found.tip_mm[1] == 0.0
    with pytest.raises(ValueError, match="no training pose"):
        PoseIndex(np.full((2, 1, 3), np.nan), tip=0)


def test_novelty_threshold_sits_where_the_error_grows():
    novelty = np.linspace(0, 40, 400)
    error = np.where(novelty < 20, 2.0, 2.0 + (novelty - 20))  # flat, then growing
    found = novelty_threshold(novelty, error, factor=2.0, n_bins=8)
    assert found.base_error_mm == pytest.approx(2.0)
    # bins of 5 mm: the one from 20 to 25 mm has errors of 2-7 mm, median 4.5 > 2 x 2 mm
    assert found.threshold_mm == pytest.approx(20.0, abs=0.1)
    flat = novelty_threshold(novelty, np.full_like(novelty, 2.0))
    assert flat.threshold_mm == pytest.approx(40.0)  # no growth: nothing flagged
    with pytest.raises(ValueError, match="at least 8 frames"):
        novelty_threshold(novelty[:3], error[:3])


def test_flag_rates_count_each_side():
    rates = flag_rates(
        np.array([1, 1, 0, 1, 0], bool), np.array([12.0, 11.0, 15.0, 1.0, 2.0]), 10.0, 3.0
    )
    assert rates.large_flagged == pytest.approx(2 / 3) and rates.n_large == 3
    assert rates.small_flagged == pytest.approx(1 / 2) and rates.n_small == 2


def test_random_poses_stay_within_the_limits(robot):
    kxy = random_kxy(robot, 500, seed=3)
    assert np.linalg.norm(kxy, axis=-1).max() <= max(robot.motion.max_curvature) + 1e-12
    tips = keypoints_of_kxy(kxy, robot)[:, -1]
    assert np.linalg.norm(tips, axis=1).max() <= sum(robot.sections_m) + 1e-9
    share, visited, total = workspace_fill(tips[:250], tips, voxel_mm=20)
    assert 0 < share < 1 and visited < total
    assert workspace_fill(tips, tips, 20)[0] == 1.0


def test_a_held_out_block_of_a_repeating_motion_is_close_and_of_a_new_one_far():
    t = np.arange(400) / 10.0
    circle = np.stack([np.cos(t), np.sin(t), np.ones_like(t)], 1)[:, None] * 0.1
    near = block_distances(circle, t, tip=0, blocks=4)
    assert max(b.tip_max_mm for b in near) < 5  # every block's poses recur in the others
    drift = circle + np.column_stack([t, 0 * t, 0 * t])[:, None] * 0.01
    far = block_distances(drift, t, tip=0, blocks=4)
    assert far[-1].tip_mean_mm > 20


def test_summary_of_a_simulated_motion(robot):
    from voke.shapes.pcc import pcc_from_kxy
    from voke.sim.motion import motion_kxy

    t = np.arange(240) / 30.0  # 8 s of WaxCast's 100 s motion, no rendering needed
    kxy = np.stack([motion_kxy(robot, ti) for ti in t])
    kappa, phi = pcc_from_kxy(kxy.reshape(-1, 2))
    pcc = np.stack([kappa, phi], -1).reshape(kxy.shape)
    summary = summarise_coverage("wax", keypoints_of_kxy(kxy, robot), t, robot, pcc)
    assert summary.n_frames == 240 and summary.duration_s == pytest.approx(239 / 30)
    assert 0 < summary.workspace_share < 0.5
    assert len(summary.sections) == robot.n_sections
    assert all(0 < s.phi_covered <= 1 for s in summary.sections)
    assert len(summary.blocks) == 10 and summary.test_block.tip_mean_mm > 0


# --------------------------------------------------------------------------------------------
# Synthetic masks and pretraining
# --------------------------------------------------------------------------------------------


def test_model_masks_match_an_independent_rasterisation(robot, rig):
    from voke.training.synthetic import model_masks

    cameras = rig_cameras(rig, rig.camera_names)
    for kxy in random_kxy(robot, 3, seed=1):
        drawn = model_masks(kxy, robot, cameras, 256)
        for c, cam in enumerate(cameras):
            reference = synthetic_mask(kxy, robot, cam, 256)
            iou = (drawn[c] & reference).sum() / (drawn[c] | reference).sum()
            assert iou > 0.9


def test_measured_style_recovers_a_known_rim_and_blob(robot, rig):
    from voke.training.synthetic import _dilate, measure_mask_style, model_masks

    cameras = rig_cameras(rig, rig.camera_names)
    kxy = random_kxy(robot, 12, seed=2)
    blob = np.zeros((2, 256, 256), bool)
    blob[:, 200:230, 100:150] = True
    masks = np.stack(
        [np.stack([_dilate(m, 4) for m in model_masks(k, robot, cameras, 256)]) | blob for k in kxy]
    )
    style = measure_mask_style(masks, kxy, robot, cameras)
    assert style.rim_px.tolist() == [4, 4]
    assert style.static[blob].all()  # the blob, and the robot's base that never moves
    assert not (style.static & ~blob & ~masks.any(axis=0)).any()
    assert style.speckle.max() < 1e-3 and style.iou.min() > 0.99


def test_pretraining_writes_its_record_and_the_run_its_novelty_files(
    sim_dataset, tmp_path, tmp_path_factory
):
    from voke.evaluate import evaluate_run
    from voke.training.loop import train

    cfg = dataclasses.replace(
        TINY, max_epochs=2, pretrain="synthetic", pretrain_poses=64, pretrain_epochs=1
    )
    out = tmp_path / "run"
    train(sim_dataset, cfg, out, cache_dir=mask_cache_dir(tmp_path_factory), progress=False)
    record = json.loads((out / "pretrain.json").read_text())
    assert record["n_poses"] == 64 and record["epochs"] == 1
    assert np.isfinite(record["final_loss"]) and len(record["rim_px"]) == 2
    splits = json.loads((out / "splits.json").read_text())
    assert len(read_training_poses(out)) == len(splits["train"])
    model = load_novelty(out, tip=2)
    assert model is not None and model.mask_threshold > 0 and model.masks is not None
    novelty = json.loads((out / "novelty.json").read_text())
    assert novelty["version"] == 2 and novelty["refined"]["measure"] == "bend_ratio"
    assert novelty["refined"]["n_fits"] > 0  # the simulated rig's poses: refits were made
    report = evaluate_run(out, cache_dir=mask_cache_dir(tmp_path_factory), progress=False)
    assert report.lookup_stats is not None and len(report.coverage_tip_mm) == len(report.frames)
    # the lookup answers with the nearest training pose: its tip error is that pose's distance
    assert report.tip_stats(lookup=True).mean_mm == pytest.approx(
        float(np.mean(report.coverage_tip_mm))
    )
    assert (report.out_dir / "error_vs_coverage.png").is_file()
    assert "nearest-training-pose lookup" in (report.out_dir / "report.md").read_text()


# --------------------------------------------------------------------------------------------
# The novelty live: the estimate, its messages, the web app's line
# --------------------------------------------------------------------------------------------


def test_novelty_model_measures_the_distance_to_the_training_poses():
    from voke.training.novelty import NoveltyModel

    train = np.zeros((4, 2, 3))
    train[:, :, 2] = [[0.1, 0.2]] * 4
    train[:, 1, 0] = [0.0, 0.01, 0.02, 0.03]
    model = NoveltyModel(train, tip=1)
    near, far = train[1].copy(), train[3].copy()
    near[1, 0] += 0.002
    far[1, 0] += 0.02
    assert model.assess(near).novelty_mm == pytest.approx(1.0)
    assert model.assess(far).novelty_mm == pytest.approx(10.0)
    assert model.novelty_mm(np.stack([near, far])) == pytest.approx([1.0, 10.0])


def test_messages_and_the_live_view_carry_the_novelty(tmp_path):
    from voke.live.pipeline import Estimate
    from voke.live.sinks.base import csv_header, estimate_message
    from voke_align.app.live_view import novelty_markdown

    plain = Estimate(seq=1, t_capture_s=0.0, t_estimate_s=0.01, keypoints=np.zeros((3, 3)))
    novel = dataclasses.replace(plain, novelty_mm=23.5, novel=True)
    assert "novelty_mm" not in estimate_message(plain) and novelty_markdown(plain) == ""
    message = estimate_message(novel)
    assert message["novelty_mm"] == 23.5 and message["novel"] is True
    assert csv_header(["a"], novelty=True)[-2:] == ["novelty_mm", "novel"]
    assert "Novel pose" in novelty_markdown(novel) and "23.5 mm" in novelty_markdown(novel)
    assert "Novel pose" not in novelty_markdown(dataclasses.replace(novel, novel=False))
