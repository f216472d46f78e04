"""Robustness sweeps: the perturbations themselves, key point projections, a sweep on the tiny
run and ``voke robustness``."""

from __future__ import annotations

import contextlib

with contextlib.suppress(ImportError):
    # see test_train.py: triton must be loaded before any fixture renders
    import triton  # noqa: F401

import json

import numpy as np
import pytest
from test_train import mask_cache_dir, tiny_run

from voke.cli import main
from voke.data.dataset import read_dataset
from voke.evaluate import evaluate_run
from voke.robustness import (
    add_noise,
    keypoint_rows,
    occlude_rows,
    shift_brightness,
    sweep,
)
from voke.training import load_run


@pytest.fixture(scope="module")
def tiny(tmp_path_factory, sim_dataset):
    return tiny_run(tmp_path_factory, sim_dataset)


def test_brightness_shift_clips():
    img = np.array([[[0, 100, 250]]], np.uint8)
    assert shift_brightness(img, 10).tolist() == [[[10, 110, 255]]]
    assert shift_brightness(img, -100).tolist() == [[[0, 0, 150]]]


def test_noise_has_the_asked_sigma():
    img = np.full((200, 200, 3), 128, np.uint8)
    noisy = add_noise(img, 20.0, np.random.default_rng(0))
    assert noisy.dtype == np.uint8
    assert noisy.astype(float).std() == pytest.approx(20.0, rel=0.05)
    assert np.array_equal(add_noise(img, 0.0, np.random.default_rng(0)), img)


def test_occlusion_blacks_out_a_centred_strip():
    img = np.full((100, 50, 3), 200, np.uint8)
    out = occlude_rows(img, 40.0, 10)
    black = np.flatnonzero((out == 0).all(axis=(1, 2)))
    assert black.tolist() == list(range(35, 45))
    assert np.array_equal(occlude_rows(img, 40.0, 0), img)
    assert (occlude_rows(img, 2.0, 10)[:7] == 0).all()  # clipped at the top edge


def test_keypoint_rows_match_the_simulator(sim_rig, rig, robot):
    frame = sim_rig.render(1.0)
    rows = keypoint_rows(rig, rig.camera_names, frame.keypoints)
    from voke.geometry import project_world_points

    for c, name in enumerate(rig.camera_names):
        uv = project_world_points(
            frame.keypoints, sim_rig.T_base_cam[name], sim_rig.intrinsics[name]
        )
        assert np.allclose(rows[c], uv[:, 1], atol=1e-6)
    import dataclasses

    no_pose = dataclasses.replace(
        rig, cameras=tuple(dataclasses.replace(c, sim_pose=None) for c in rig.cameras)
    )
    with pytest.raises(ValueError, match="needs the pose of camera 'cam0'"):
        keypoint_rows(no_pose, rig.camera_names, frame.keypoints)


def test_sweep_at_zero_matches_evaluation_and_occlusion_hurts(tiny, sim_dataset, tmp_path_factory):
    run = load_run(tiny)
    dataset = read_dataset(sim_dataset)
    report = evaluate_run(tiny, cache_dir=mask_cache_dir(tmp_path_factory), write=False)
    position = {int(f): i for i, f in enumerate(dataset.frame)}
    indices = np.array([position[int(f)] for f in report.frames[:8]])
    (zero,) = sweep(run, dataset, indices, "brightness", [0], progress=False)
    tip_mm = np.linalg.norm(report.predicted[:8, 2] - report.truth[:8, 2], axis=1) * 1000
    assert zero.n == 8 and zero.tip_mean_mm == pytest.approx(tip_mm.mean(), rel=1e-4)
    assert zero.tip_max_mm == pytest.approx(tip_mm.max(), rel=1e-4)
    rows = sweep(run, dataset, indices, "occlusion", [0, 120], keypoint="p3", progress=False)
    assert [r.level for r in rows] == [0.0, 120.0]
    assert rows[0].tip_mean_mm == pytest.approx(zero.tip_mean_mm, rel=1e-6)
    assert rows[1].tip_mean_mm != pytest.approx(rows[0].tip_mean_mm, rel=1e-3)
    with pytest.raises(ValueError, match="unknown perturbation"):
        sweep(run, dataset, indices, "blur", [1], progress=False)


def test_cli_robustness_writes_tables_and_plots(tiny, tmp_path, capsys):
    out = tmp_path / "rob"
    args = ["robustness", "--run", str(tiny), "--frames", "4", "--out", str(out)]
    args += ["--brightness=-50,0,50", "--noise", "0,30", "--occlusion", "0,20", "--json"]
    assert main(args) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["n_frames"] == 4 and data["occluded_keypoint"] == "p2"
    kinds = [(r["perturbation"], r["level"]) for r in data["rows"]]
    assert kinds == [
        ("brightness", -50.0), ("brightness", 0.0), ("brightness", 50.0),
        ("noise", 0.0), ("noise", 30.0), ("occlusion", 0.0), ("occlusion", 20.0),
    ]  # fmt: skip
    for name in ("brightness", "noise", "occlusion"):
        assert (out / f"{name}.png").stat().st_size > 5000
    assert "## noise" in (out / "robustness.md").read_text()
    assert (out / "robustness.csv").read_text().count("\n") == 8
    assert main(["robustness", "--run", str(tiny), "--keypoint", "p9", "--frames", "2"]) == 2
    assert "unknown key point 'p9'" in capsys.readouterr().err
