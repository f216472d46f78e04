"""Training: splits, targets, the mask cache, a tiny run, exact resume, 2-process DDP, the CLI.

Runs use small masks (64 px, lighter morphology) so that a few epochs on the session's
240-frame simulated dataset take seconds; the mask cache goes to a temporary folder (the shared
dataset is read-only).
"""

from __future__ import annotations

import contextlib

with contextlib.suppress(ImportError):
    # triton (imported by torch's optimizers and torchvision) crashes the process when first
    # loaded after MuJoCo created its Mesa EGL context; load it before any fixture renders.
    import triton  # noqa: F401

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from voke.cli import main
from voke.config import CropConfig, PreprocessConfig, TrainConfig, dump_config
from voke.data.dataset import read_dataset
from voke.preprocess import preprocess_pair
from voke.shapes.pcc import pcc_to_kxy
from voke.shapes.points import keypoints_from_pcc
from voke.training import load_run, train
from voke.training import loop as loop_module
from voke.training.masks import cache_path, load_or_compute_masks, unpack_masks
from voke.training.splits import block_split, resolve_split, split_indices
from voke.training.targets import TargetCodec, raw_targets

TINY_PREPROCESS = PreprocessConfig(
    output_size=64,
    median_ksize=3,
    threshold_block_size=5,
    morph_ksize=3,
    erode_iterations=1,
    dilate_iterations=1,
)
TINY = TrainConfig(
    lr=1e-3,
    batch_size=16,
    max_epochs=6,
    split_blocks=4,
    early_stopping_patience=0,
    preprocess=TINY_PREPROCESS,
)


def mask_cache_dir(tmp_path_factory) -> Path:
    """One mask cache folder for the whole session."""
    return tmp_path_factory.getbasetemp() / "estimator-mask-cache"


def tiny_run(tmp_path_factory, sim_dataset) -> Path:
    """The tiny key point run on ``sim_dataset``, trained once per session (other test modules
    of the estimator reuse it)."""
    out = tmp_path_factory.getbasetemp() / "estimator-tiny-run"
    if not (out / "eval-ready").is_file():
        train(sim_dataset, TINY, out, cache_dir=mask_cache_dir(tmp_path_factory), progress=False)
        (out / "eval-ready").touch()
    return out


@pytest.fixture(scope="module")
def tiny(tmp_path_factory, sim_dataset) -> Path:
    return tiny_run(tmp_path_factory, sim_dataset)


# --------------------------------------------------------------------------------------------
# Splits and targets
# --------------------------------------------------------------------------------------------


def test_block_split_is_contiguous_in_time():
    time_s = np.arange(100) / 30.0
    split = block_split(time_s, 0.9, 0.1)
    assert list(split[:81]) == ["train"] * 81
    assert list(split[81:90]) == ["val"] * 9
    assert list(split[90:]) == ["test"] * 10
    # time order, not row order, decides
    shuffled = np.random.default_rng(0).permutation(100)
    assert list(block_split(time_s[shuffled], 0.9, 0.1)) == list(split[shuffled])


def test_block_split_with_blocks_repeats_the_pattern():
    split = block_split(np.arange(200.0), 0.9, 0.1, blocks=4)
    for b in range(4):
        block = split[50 * b : 50 * (b + 1)]
        assert (block == "test").sum() == 5 and block[-1] == "test"
        assert (block == "val").sum() == 4 and block[0] == "train"


def test_split_column_wins_and_validation_is_carved():
    column = np.array(["train"] * 40 + ["test"] * 10 + ["train"] * 40 + [""] * 10)
    split = resolve_split(np.arange(100.0), column, 0.9, 0.25)
    assert list(split[40:50]) == ["test"] * 10 and list(split[90:]) == [""] * 10
    assert list(split[30:40]) == ["val"] * 10 and list(split[80:90]) == ["val"] * 10
    assert (split == "train").sum() == 60
    assert split_indices(split)["test"].tolist() == list(range(40, 50))
    with pytest.raises(ValueError, match="no 'train'"):
        resolve_split(np.arange(3.0), np.array(["test", "val", ""]), 0.9, 0.1)


def test_keypoint_targets_round_trip():
    kp = np.random.default_rng(1).normal(size=(20, 3, 3))
    y = raw_targets("keypoints", kp, None)
    codec = TargetCodec.fit("keypoints", y)
    encoded = codec.encode(y)
    assert np.allclose(encoded.mean(0), 0, atol=1e-6) and np.allclose(encoded.std(0), 1, atol=1e-5)
    assert np.allclose(codec.keypoints(encoded, None), kp, atol=1e-5)


def test_pcc_targets_decode_through_forward_kinematics(robot):
    rng = np.random.default_rng(2)
    kappa, phi = rng.uniform(0, 5, (10, 3)), rng.uniform(-np.pi, np.pi, (10, 3))
    y = raw_targets("pcc", np.zeros((10, 3, 3)), np.stack([kappa, phi], axis=-1))
    assert np.allclose(y.reshape(10, 3, 2), pcc_to_kxy(kappa, phi))
    codec = TargetCodec.fit("pcc", y)
    points = codec.keypoints(codec.encode(y), robot)
    expected = np.stack([keypoints_from_pcc(robot, k, p) for k, p in zip(kappa, phi)])
    assert np.allclose(points, expected, atol=1e-6)
    with pytest.raises(ValueError, match="needs PCC columns"):
        raw_targets("pcc", np.zeros((1, 3, 3)), None)


# --------------------------------------------------------------------------------------------
# Mask cache
# --------------------------------------------------------------------------------------------


def test_mask_cache_is_bit_packed_reused_and_keyed(sim_dataset, tmp_path, monkeypatch):
    dataset = read_dataset(sim_dataset)
    cfg = TINY_PREPROCESS
    crops = [None, CropConfig(100, 0, 400)]
    packed = load_or_compute_masks(dataset, cfg, crops, tmp_path, progress=False)
    assert packed.shape == (240, 2, 64, 8) and packed.dtype == np.uint8
    direct = preprocess_pair([dataset.load_image(c, 17) for c in ("cam0", "cam1")], crops, cfg)
    assert np.array_equal(unpack_masks(packed[17], 64).astype(bool), direct)
    path = cache_path(dataset, cfg, crops, tmp_path)
    assert path.is_file() and path.parent == tmp_path and path.name.startswith("masks-")

    def no_recompute(*args, **kwargs):
        raise AssertionError("the cached masks should have been reused")

    monkeypatch.setattr("voke.training.masks.compute_masks", no_recompute)
    assert np.array_equal(load_or_compute_masks(dataset, cfg, crops, tmp_path), packed)
    other = PreprocessConfig(output_size=64, median_ksize=5)
    assert cache_path(dataset, other, crops, tmp_path) != path
    assert cache_path(dataset, cfg, [None, None], tmp_path) != path
    assert not list(Path(sim_dataset).glob(".cache"))  # nothing written into the dataset


# --------------------------------------------------------------------------------------------
# Training runs
# --------------------------------------------------------------------------------------------


def test_tiny_training_lowers_the_validation_error(tiny, sim_dataset):
    rows = list(csv_rows(tiny / "metrics.csv"))
    assert [int(r["epoch"]) for r in rows] == list(range(1, 7))
    first, best = (
        float(rows[0]["val_tip_error_mm"]),
        min(float(r["val_tip_error_mm"]) for r in rows),
    )
    assert best < 0.7 * first
    # and beats always predicting the training mean
    run = load_run(tiny)
    dataset = read_dataset(sim_dataset)
    val = np.array(json.loads((tiny / "splits.json").read_text())["val"])
    mean_tip = run.codec.mean.reshape(-1, 3)[-1]
    baseline_mm = np.linalg.norm(dataset.keypoints[val, -1] - mean_tip, axis=1).mean() * 1000
    assert best < 0.6 * baseline_mm
    for name in ("run.yaml", "train.yaml", "preprocess.yaml", "network.yaml", "robot.yaml"):
        assert (tiny / name).is_file(), name
    for name in ("targets.json", "splits.json", "best.pt", "last.pt", "metrics.csv"):
        assert (tiny / name).is_file(), name
    targets = json.loads((tiny / "targets.json").read_text())
    assert targets["kind"] == "keypoints" and len(targets["mean"]) == 9
    assert targets["names"][:3] == ["p1_x", "p1_y", "p1_z"]
    # precision: auto timed every variant and kept the fastest; the plan is recorded
    meta = yaml.safe_load((tiny / "run.yaml").read_text())
    timings = meta["precision_choice"]["ms_per_sample"]
    picked = f"{meta['precision']} {meta['layout']}"
    assert meta["precision_choice"]["measured"] and timings[picked] == min(timings.values())
    assert meta["epochs_planned"] == meta["epochs_done"] == 6
    assert {int(r["planned_epochs"]) for r in rows} == {6}


def csv_rows(path: Path):
    import csv

    with open(path, newline="") as fh:
        yield from csv.DictReader(fh)


def test_load_run_predicts_keypoints_in_metres(tiny, sim_dataset):
    run = load_run(tiny)
    dataset = read_dataset(sim_dataset)
    assert run.kind == "keypoints" and run.cameras == ("cam0", "cam1")
    assert run.preprocess == TINY_PREPROCESS and run.robot.name == "waxcast-stripes"
    masks = run.masks([dataset.load_image(c, 5) for c in run.cameras])
    assert masks.shape == (2, 64, 64)
    single = run.predict_keypoints(masks)
    batch = run.predict_keypoints(np.stack([masks, masks]))
    assert single.shape == (3, 3) and batch.shape == (2, 3, 3)
    assert np.allclose(batch[0], single, atol=1e-6)
    # the tip is within a robot length of the base
    assert 0.05 < np.linalg.norm(single[-1]) < 0.4


def _state(path: Path) -> dict:
    return torch.load(path, weights_only=True)


#: The CPU recipe's parts: warm-up and cosine schedule, weight average, metric loss, bf16,
#: mask-space augmentation.
CPU_RECIPE = {
    "lr_schedule": "cosine",
    "warmup_epochs": 0.5,
    "ema_epochs": 0.5,
    "loss": "keypoint_mm",
    "precision": "bf16",
    "dropout": 0.0,
    "augment_shift_px": 2.0,
    "augment_erase": 0.2,
}


@pytest.mark.parametrize("recipe", [{}, CPU_RECIPE], ids=["paper", "cpu-recipe"])
def test_resume_after_interruption_gives_the_same_weights(
    sim_dataset, tmp_path_factory, monkeypatch, recipe
):
    cfg = dataclasses.replace(TINY, max_epochs=2, lr_halve_every_epochs=1, **recipe)
    cache = mask_cache_dir(tmp_path_factory)
    base = tmp_path_factory.mktemp("resume")
    train(sim_dataset, cfg, base / "straight", cache_dir=cache, progress=False)

    real_write = loop_module._write_checkpoint

    def interrupt_after_epoch_1(*args, **kwargs):
        real_write(*args, **kwargs)
        if kwargs["state"]["epoch"] == 1:
            raise KeyboardInterrupt

    monkeypatch.setattr(loop_module, "_write_checkpoint", interrupt_after_epoch_1)
    with pytest.raises(KeyboardInterrupt):
        train(sim_dataset, cfg, base / "interrupted", cache_dir=cache, progress=False)
    monkeypatch.undo()
    assert _state(base / "interrupted" / "last.pt")["state"]["epoch"] == 1
    with pytest.raises(ValueError, match="already exists"):
        train(sim_dataset, cfg, base / "interrupted", cache_dir=cache, progress=False)
    with pytest.raises(ValueError, match=r"differs .* \['lr'\]"):
        changed = dataclasses.replace(cfg, lr=0.5)
        train(sim_dataset, changed, base / "interrupted", resume=True, cache_dir=cache)
    result = train(
        sim_dataset, cfg, base / "interrupted", resume=True, cache_dir=cache, progress=False
    )
    assert result.epochs == 2
    a, b = _state(base / "straight" / "last.pt"), _state(base / "interrupted" / "last.pt")
    assert a["model"].keys() == b["model"].keys()
    for key in a["model"]:
        assert torch.equal(a["model"][key], b["model"][key]), key
    assert [r["train_loss"] for r in a["history"]] == [r["train_loss"] for r in b["history"]]
    if not recipe:
        assert [r["lr"] for r in b["history"]] == [1e-3, 5e-4]  # the scheduler state came back
    else:  # the weight average came back, and best.pt holds it
        assert a["average"]["n_averaged"] == b["average"]["n_averaged"] > 0
        for key, value in a["average"].items():
            assert torch.equal(value, b["average"][key]), key
        best = _state(base / "interrupted" / "best.pt")["model"]
        averaged = {k.removeprefix("module."): v for k, v in b["average"].items()}
        assert any(not torch.equal(best[k], b["model"][k]) for k in best)
        assert all(torch.equal(best[k], averaged[k]) for k in best) or (
            _state(base / "interrupted" / "best.pt")["epoch"] == 1
        )
    assert (base / "straight" / "metrics.csv").read_text().count("\n") == 3


def test_ddp_with_two_gloo_processes(sim_dataset, tmp_path_factory, tmp_path):
    cache = mask_cache_dir(tmp_path_factory)
    load_or_compute_masks(read_dataset(sim_dataset), TINY_PREPROCESS, [None, None], cache, False)
    config = tmp_path / "tiny.yaml"
    dump_config(TINY, config)
    out = tmp_path / "ddp"
    torchrun = Path(sys.executable).with_name("torchrun")
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(
        [
            str(torchrun),
            "--standalone",  # a free port on this machine: parallel test sessions do not clash
            "--nproc-per-node",
            "2",
            "-m",
            "voke",
            "train",
            "--dataset",
            str(sim_dataset),
            "--config",
            str(config),
            "--out",
            str(out),
            "--epochs",
            "2",
            "--cache-dir",
            str(cache),
            "--no-progress",
        ],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    meta = yaml.safe_load((out / "run.yaml").read_text())
    assert meta["world_size"] == 2
    rows = list(csv_rows(out / "metrics.csv"))
    assert len(rows) == 2 and all(np.isfinite(float(r["val_loss"])) for r in rows)
    assert float(rows[1]["train_loss"]) < float(rows[0]["train_loss"])
    assert load_run(out).predict_keypoints(np.zeros((2, 64, 64))).shape == (3, 3)


# --------------------------------------------------------------------------------------------
# Command line
# --------------------------------------------------------------------------------------------


def test_cli_train_with_overrides(sim_dataset, tmp_path_factory, tmp_path, capsys):
    config = tmp_path / "tiny.yaml"
    dump_config(TINY, config)
    out = tmp_path / "run"
    cache = str(mask_cache_dir(tmp_path_factory))
    args = ["train", "--dataset", str(sim_dataset), "--config", str(config), "--out", str(out)]
    args += ["--epochs", "1", "--batch-size", "32", "--cache-dir", cache, "--no-progress"]
    assert main(args) == 0
    assert "1 epochs" in capsys.readouterr().out
    saved = yaml.safe_load((out / "train.yaml").read_text())
    assert saved["max_epochs"] == 1 and saved["batch_size"] == 32
    assert (out / "learning_curve.png").stat().st_size > 1000
    # a second run into the same folder is refused; --resume with more epochs continues
    assert main(args) == 2
    assert "already exists" in capsys.readouterr().err
    assert main(["train", "--out", str(out), "--resume", "--epochs", "2", "--no-progress",
                 "--cache-dir", cache]) == 0  # fmt: skip
    assert len(list(csv_rows(out / "metrics.csv"))) == 2


def test_cli_train_bad_input(tmp_path, capsys):
    assert main(["train", "--out", str(tmp_path / "x")]) == 2
    assert "--dataset is required" in capsys.readouterr().err
    assert main(["train", "--out", str(tmp_path / "x"), "--resume"]) == 2
    assert "run.yaml: not found" in capsys.readouterr().err
    assert (
        main(["train", "--out", str(tmp_path), "--resume", "--rig", "configs/rigs/sim.yaml"]) == 2
    )
    assert "--resume keeps the run's" in capsys.readouterr().err


def test_time_budget_stops_before_an_epoch_that_would_overrun(sim_dataset, tmp_path_factory):
    cfg = dataclasses.replace(TINY, max_epochs=5, time_budget_min=1e-4)  # 6 ms
    out = tmp_path_factory.mktemp("budget") / "run"
    result = train(
        sim_dataset, cfg, out, cache_dir=mask_cache_dir(tmp_path_factory), progress=False
    )
    assert result.stop_reason == "time_budget" and result.epochs == 1
    assert len(list(csv_rows(out / "metrics.csv"))) == 1


def test_a_budget_run_plans_its_epochs_and_anneals_by_the_last(sim_dataset, tmp_path_factory):
    cfg = dataclasses.replace(
        TINY, max_epochs=3, lr_schedule="cosine", warmup_epochs=1, time_budget_min=60.0
    )
    out = tmp_path_factory.mktemp("budget-cosine") / "run"
    result = train(
        sim_dataset, cfg, out, cache_dir=mask_cache_dir(tmp_path_factory), progress=False
    )
    rows = list(csv_rows(out / "metrics.csv"))
    assert result.epochs == 3 and [int(r["planned_epochs"]) for r in rows] == [3, 3, 3]
    assert float(rows[-1]["lr_last"]) < 0.01 * cfg.lr, "annealed by the last step"
    meta = yaml.safe_load((out / "run.yaml").read_text())
    assert meta["epochs_planned"] == meta["epochs_done"] == 3
