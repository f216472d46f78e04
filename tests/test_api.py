"""The Python API for a lab's own code: voke.ShapeSensor, voke_align.check_alignment, and the
example script examples/control_loop.py on a tiny trained run."""

from __future__ import annotations

import contextlib

with contextlib.suppress(ImportError):
    # see test_train.py: triton must be loaded before any fixture renders
    import triton  # noqa: F401

import json
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from test_train import tiny_run

import voke
import voke_align
from voke.data.dataset import read_dataset
from voke.live.pipeline import Estimator
from voke.training import load_run

REPO = Path(__file__).resolve().parents[1]
EXAMPLE = REPO / "examples" / "control_loop.py"


@pytest.fixture(scope="module")
def tiny(tmp_path_factory, sim_dataset):
    return tiny_run(tmp_path_factory, sim_dataset)


@pytest.fixture(scope="module")
def sensor(tiny):
    return voke.ShapeSensor.load(tiny, backend="torch")


def test_the_default_backend_is_auto_as_in_voke_live(tiny, sim_dataset):
    from voke.live.backends import BACKENDS

    with voke.ShapeSensor.load(tiny) as sensor:
        choice = sensor.backend_choice
        assert choice is not None and choice.name in BACKENDS and choice.frames > 0
        assert sensor.estimator.backend is choice.backend and choice.backend.name == choice.name
        assert choice.agreement_mm[choice.name] <= choice.tolerance_mm == 0.1
        assert choice.forward_ms[choice.name] == min(choice.forward_ms.values())
        images = _dataset_images(sim_dataset, 0)
        expected, _ = Estimator.from_run(load_run(tiny), "torch").estimate(images)
        error_m = np.linalg.norm(sensor.estimate(images).keypoints - expected, axis=-1)
        assert error_m.max() <= 0.1e-3
    assert voke.ShapeSensor.load(tiny, backend="torch").backend_choice is None


def _dataset_images(dataset_dir: Path, index: int) -> dict[str, np.ndarray]:
    dataset = read_dataset(dataset_dir)
    return {cam: dataset.load_image(cam, index) for cam in dataset.meta.cameras}


def test_estimate_gives_the_live_engines_key_points_in_metres_with_the_latency(
    sensor, tiny, sim_dataset
):
    images = _dataset_images(sim_dataset, 0)
    reading = sensor.estimate(images)
    expected, _ = Estimator.from_run(load_run(tiny), "torch").estimate(images)
    np.testing.assert_allclose(reading.keypoints, expected, atol=1e-9)
    assert reading.keypoints.shape == (len(reading.names), 3) and reading.names[-1] == "p3"
    assert np.all(np.abs(reading.keypoints) < 1.0), "metres, near the base"
    assert 0 < reading.latency_s < 5
    assert sensor.cameras == ("cam0", "cam1") and reading.pcc is None
    in_order = sensor.estimate([images["cam0"], images["cam1"]])
    np.testing.assert_array_equal(in_order.keypoints, reading.keypoints)
    # the run knows its training poses: the reading says how far it is from them
    novelty = sensor.estimator.novelty.assess(reading.keypoints)
    assert (reading.novelty_mm, reading.novel) == (novelty.novelty_mm, novelty.novel)
    assert reading.novelty_mm > 0 and isinstance(reading.novel, bool)


def test_readings_of_a_source_match_estimates_of_its_frames(sensor, sim_dataset):
    before = time.time()
    readings = list(sensor.readings(f"dataset:{sim_dataset}", frames=3))
    assert [r.seq for r in readings] == [0, 1, 2]
    dataset = read_dataset(sim_dataset)
    for i, reading in enumerate(readings):
        expected = sensor.estimate(_dataset_images(sim_dataset, i)).keypoints
        np.testing.assert_array_equal(reading.keypoints, expected)
        # stamped: the pair's capture (host clock), then the estimate, both after the start
        assert before <= reading.t_capture_s < reading.t_estimate_s <= time.time()
        assert reading.latency_s == reading.t_estimate_s - reading.t_capture_s > 0
        assert reading.time_s == pytest.approx(dataset.time_s[i])
        assert set(reading.stamps_s) == {"cam0", "cam1"}
        assert not reading.refined and reading.residual_px is None and not reading.doubtful
    assert readings[0].t_capture_s < readings[1].t_capture_s < readings[2].t_capture_s


def test_estimate_carries_the_callers_capture_stamp_and_sequence_number(sensor, sim_dataset):
    images = _dataset_images(sim_dataset, 1)
    t_capture = time.time() - 0.25  # the camera's stamp of a pair taken a quarter second ago
    reading = sensor.estimate(images, t_capture_s=t_capture, seq=41)
    assert reading.t_capture_s == t_capture and reading.seq == 41
    assert 0.25 <= reading.latency_s < 5
    unstamped = sensor.estimate(images)
    assert unstamped.seq is None and 0 < unstamped.latency_s < 0.25 + reading.latency_s


def test_images_that_are_not_rgb_uint8_of_the_rig_size_are_refused(sensor, sim_dataset):
    images = _dataset_images(sim_dataset, 0)
    gray = {**images, "cam1": cv2.cvtColor(images["cam1"], cv2.COLOR_RGB2GRAY)}
    with pytest.raises(ValueError, match=r"camera 'cam1': a grayscale image .*COLOR_GRAY2RGB"):
        sensor.estimate(gray)
    with pytest.raises(ValueError, match=r"camera 'cam0': expected uint8 pixels .*float64"):
        sensor.estimate({**images, "cam0": images["cam0"] / 255.0})
    rgba = np.dstack([images["cam0"], np.full(images["cam0"].shape[:2], 255, np.uint8)])
    with pytest.raises(ValueError, match=r"camera 'cam0': expected an \(H, W, 3\) RGB image"):
        sensor.estimate({**images, "cam0": rgba})
    height, width = images["cam0"].shape[:2]
    small = {**images, "cam0": images["cam0"][: height // 2]}
    with pytest.raises(ValueError, match=f"the rig's image size {width}x{height}, got"):
        sensor.estimate(small)
    with pytest.raises(ValueError, match="expected images of cameras"):
        sensor.estimate({"cam0": images["cam0"], "camX": images["cam1"]})
    with pytest.raises(ValueError, match="expected 2 images"):
        sensor.estimate([images["cam0"]])
    with pytest.raises(ValueError, match="expected a NumPy array, got list"):
        sensor.estimate({**images, "cam0": images["cam0"].tolist()})


def test_a_context_manager_closes_the_sensor_and_warm_up_runs_the_path(tiny, sim_dataset):
    images = _dataset_images(sim_dataset, 0)
    with voke.ShapeSensor.load(tiny, backend="torch") as sensor:
        assert sensor.warm_up(repeats=1) is sensor  # blank images of the rig's size
        assert sensor.warm_up(images, repeats=2) is sensor  # a pair like those to come
        with pytest.raises(ValueError, match="grayscale"):
            sensor.warm_up([images["cam0"][..., 0], images["cam1"]])
        reading = sensor.estimate(images)
        assert not sensor.closed
    assert sensor.closed
    assert sensor.estimator.mask_fn._pool is None, "the masking threads were stopped"
    with pytest.raises(RuntimeError, match="the shape sensor was closed"):
        sensor.estimate(images)
    with pytest.raises(RuntimeError, match="closed"):
        next(sensor.readings(f"dataset:{sim_dataset}", frames=1))
    sensor.close()  # twice is fine
    assert reading.keypoints.shape == (3, 3)


def test_a_refining_sensor_gives_each_readings_fit_quality(tiny, sim_dataset):
    images = _dataset_images(sim_dataset, 2)
    with voke.ShapeSensor.load(tiny, backend="torch", refine=True) as sensor:
        assert sensor.refines
        reading = sensor.estimate(images)
        masks = sensor.estimator.masks(images)
        raw, pcc = sensor.estimator.predict(masks)
        fit = sensor.estimator.refiner(masks, raw, pcc)
    assert reading.refined
    np.testing.assert_array_equal(reading.raw_keypoints, raw)
    np.testing.assert_allclose(reading.keypoints, fit.keypoints)
    np.testing.assert_allclose(reading.residual_px, fit.residual_px)
    assert reading.residual_px.shape == (2,)
    assert reading.doubtful == sensor.estimator.refiner.doubtful(fit)
    with pytest.raises(ValueError, match="only used with refine=True"):
        voke.ShapeSensor.load(tiny, backend="torch", reference="reference.yaml")


def _write_pngs(frame_images: dict[str, np.ndarray], folder: Path, name: str) -> dict[str, str]:
    paths = {}
    for cam, image in frame_images.items():
        paths[cam] = str(folder / f"{name}-{cam}.png")
        cv2.imwrite(paths[cam], cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
    return paths


def test_check_alignment_equals_voke_align_check_json(sim_dataset, tmp_path, capsys):
    from voke_align.cli import main

    rig, board = "sim", "base"
    saved = _write_pngs(_dataset_images(sim_dataset, 0), tmp_path, "ref")
    now = _write_pngs(_dataset_images(sim_dataset, 5), tmp_path, "now")
    reference = tmp_path / "reference.yaml"
    save = ["save", "--rig", rig, "--board", board, "--out", str(reference)]
    assert main([*save, *(f"--image={c}={p}" for c, p in saved.items())]) == 0
    capsys.readouterr()
    check = ["check", "--rig", rig, "--board", board, "--reference", str(reference), "--json"]
    rc = main([*check, *(f"--image={c}={p}" for c, p in now.items())])
    printed = json.loads(capsys.readouterr().out)
    images = {cam: cv2.cvtColor(cv2.imread(p), cv2.COLOR_BGR2RGB) for cam, p in now.items()}
    result = voke_align.check_alignment(rig, board, reference, images)
    assert result.to_json() == printed
    assert rc == (0 if result.aligned else 1)
    assert set(result.cameras) == {"cam0", "cam1"}
    with pytest.raises(ValueError, match="no images of camera 'cam1'"):
        voke_align.check_alignment(rig, board, reference, {"cam0": images["cam0"]})


def test_the_example_script_runs_on_a_source_and_on_two_images(tiny, sim_dataset, tmp_path):
    run = [sys.executable, str(EXAMPLE), "--run", str(tiny)]
    out = subprocess.run(
        [*run, "--source", f"dataset:{sim_dataset}", "--frames", "3"],
        cwd=tmp_path, capture_output=True, text=True, check=True, timeout=300,
    ).stdout  # fmt: skip
    lines = out.splitlines()
    assert [line.split(":")[0] for line in lines[:3]] == ["0", "1", "2"]
    assert "mm, latency" in lines[0]
    assert lines[-1].startswith("3 readings, median latency")
    images = _write_pngs(_dataset_images(sim_dataset, 0), tmp_path, "f")
    out = subprocess.run(
        [*run, *(f"--image={c}={p}" for c, p in images.items())],
        cwd=tmp_path, capture_output=True, text=True, check=True, timeout=300,
    ).stdout  # fmt: skip
    assert out.startswith("tip (") and "ms" in out
