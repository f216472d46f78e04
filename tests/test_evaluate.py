"""Evaluation: statistics against a hand computation, the report of a tiny run, PCC runs,
``voke evaluate`` and ``voke compare``."""

from __future__ import annotations

import contextlib

with contextlib.suppress(ImportError):
    # see test_train.py: triton must be loaded before any fixture renders
    import triton  # noqa: F401

import dataclasses
import json

import numpy as np
import pytest
from test_train import TINY, mask_cache_dir, tiny_run

from voke.benchmarks.accuracy import clutter_ratio
from voke.cli import main
from voke.config import TrainConfig, load_config
from voke.data.dataset import read_dataset
from voke.evaluate import evaluate_run, keypoint_stats
from voke.nets import count_parameters
from voke.preprocess import preprocess_pair
from voke.training import load_run, train


@pytest.fixture(scope="module")
def tiny(tmp_path_factory, sim_dataset):
    return tiny_run(tmp_path_factory, sim_dataset)


def test_keypoint_stats_by_hand():
    truth = np.zeros((4, 2, 3))
    predicted = truth.copy()
    predicted[:, 0] = [[0.003, 0.004, 0], [0, 0, 0.001], [0, 0.002, 0], [0.006, 0, 0.008]]
    predicted[:, 1, 0] = [0.01, 0.02, 0.03, 0.04]
    truth[3, 1] = np.nan  # missing ground truth: left out of p2's statistics
    stats = keypoint_stats(predicted, truth, ["p1", "p2"], length_m=0.5)
    p1, p2 = stats
    # p1 errors: 5, 1, 2, 10 mm
    assert p1.n == 4 and p1.mean_mm == pytest.approx(4.5)
    assert p1.std_mm == pytest.approx(np.sqrt(((0.5**2) + 3.5**2 + 2.5**2 + 5.5**2) / 4))
    assert p1.max_mm == pytest.approx(10.0) and p1.max_pct == pytest.approx(2.0)
    assert p1.mean_pct == pytest.approx(0.9)
    # p2 errors: 10, 20, 30 mm (frame 4 missing)
    assert p2.n == 3 and p2.mean_mm == pytest.approx(20.0) and p2.max_mm == pytest.approx(30.0)
    assert p2.std_mm == pytest.approx(np.sqrt(200 / 3))


def test_report_matches_a_hand_computation(tiny, sim_dataset, tmp_path_factory):
    report = evaluate_run(tiny, cache_dir=mask_cache_dir(tmp_path_factory), progress=False)
    run = load_run(tiny)
    dataset = read_dataset(sim_dataset)
    splits = json.loads((tiny / "splits.json").read_text())
    assert report.frames.tolist() == splits["test"] and len(report.frames) == 24

    # masks straight from the images (not the cache), predictions, errors by hand
    def predict(indices):
        masks = [
            preprocess_pair(
                [dataset.load_image(c, i) for c in run.cameras], run.crops, run.preprocess
            )
            for i in indices
        ]
        return run.predict_keypoints(np.stack(masks))

    def tip_errors_mm(indices):
        return np.linalg.norm(predict(indices)[:, 2] - dataset.keypoints[indices, 2], axis=1) * 1e3

    tip_err_mm = tip_errors_mm(splits["test"])
    saved = json.loads((report.out_dir / "report.json").read_text())
    tip = next(k for k in saved["keypoints"] if k["name"] == "p3")
    assert saved["tip"] == "p3" and saved["n_frames"] == 24
    assert tip["mean_mm"] == pytest.approx(tip_err_mm.mean(), rel=1e-4)
    assert tip["max_mm"] == pytest.approx(tip_err_mm.max(), rel=1e-4)
    assert tip["std_mm"] == pytest.approx(tip_err_mm.std(), rel=1e-3)
    assert tip["mean_pct"] == pytest.approx(tip_err_mm.mean() / 335 * 100, rel=1e-4)
    train_err_mm = tip_errors_mm(splits["train"])
    train_tip = next(k for k in saved["train_keypoints"] if k["name"] == "p3")
    assert train_tip["n"] == len(splits["train"])
    assert train_tip["mean_mm"] == pytest.approx(train_err_mm.mean(), rel=1e-4)
    assert saved["overfit_ratio"] == pytest.approx(
        tip_err_mm.mean() / train_err_mm.mean(), rel=1e-4
    )
    csv_text = (report.out_dir / "report.csv").read_text().splitlines()
    # header, then the split's, the nearest-training-pose lookup's and the training rows
    assert csv_text[0].startswith("split,keypoint,n,mean_mm") and len(csv_text) == 10
    assert sum(r.startswith("test-lookup,") for r in csv_text) == 3
    assert "| p3 | 24 |" in (report.out_dir / "report.md").read_text()
    for plot in ("keypoints_3d.png", "errors.png"):
        assert (report.out_dir / plot).stat().st_size > 5000


def test_pcc_run_is_scored_on_forward_kinematics(sim_dataset, tmp_path_factory, robot):
    cfg = dataclasses.replace(TINY, target="pcc", max_epochs=1)
    out = tmp_path_factory.mktemp("pcc") / "run"
    train(sim_dataset, cfg, out, cache_dir=mask_cache_dir(tmp_path_factory), progress=False)
    run = load_run(out)
    assert run.kind == "pcc" and run.codec.size == 6
    report = evaluate_run(out, cache_dir=mask_cache_dir(tmp_path_factory), write=False)
    p = report.predicted
    # key points from PCC lie on an arc-length-parametrised backbone: chords never exceed arcs
    assert np.all(np.linalg.norm(p[:, 0], axis=1) <= robot.keypoint_s_m[0] + 1e-9)
    assert np.all(np.linalg.norm(p[:, 1] - p[:, 0], axis=1) <= 0.110 + 1e-9)
    assert np.all(np.isfinite([s.mean_mm for s in report.stats]))


def test_cli_evaluate_json_and_errors(tiny, tmp_path, tmp_path_factory, capsys):
    cache = str(mask_cache_dir(tmp_path_factory))
    args = ["evaluate", "--run", str(tiny), "--split", "val", "--out", str(tmp_path / "ev")]
    assert main([*args, "--cache-dir", cache, "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["split"] == "val" and [k["name"] for k in data["keypoints"]] == ["p1", "p2", "p3"]
    assert (tmp_path / "ev" / "report.md").is_file()
    assert main(["evaluate", "--run", str(tmp_path)]) == 2
    assert "run.yaml: not found" in capsys.readouterr().err


def test_cli_compare_gives_one_row_per_run(tiny, tmp_path, tmp_path_factory, capsys):
    evaluate_run(tiny, cache_dir=mask_cache_dir(tmp_path_factory), progress=False)
    out = tmp_path / "table.md"
    assert main(["compare", str(tiny), str(tiny), "--repeats", "3", "--out", str(out)]) == 0
    table = capsys.readouterr().out
    assert table == out.read_text() and table.count("| vgg_s_bn |") == 2
    assert main(["compare", str(tiny), "--repeats", "3", "--json"]) == 0
    (row,) = json.loads(capsys.readouterr().out)
    saved = json.loads((tiny / "eval-test" / "report.json").read_text())
    tip = next(k for k in saved["keypoints"] if k["name"] == "p3")
    assert row["test_tip_mean_mm"] == tip["mean_mm"] and row["forward_hz"] > 0
    assert row["params_m"] == pytest.approx(count_parameters(load_run(tiny).net) / 1e6)


def test_cli_bench_accuracy_end_to_end(tmp_path, capsys):
    """The benchmark's whole path at toy size: render, auto-crop, train, evaluate, summarise
    (30 frames in 4 blocks: 1 test frame per block, rounded)."""
    from voke.config import dump_config

    config = tmp_path / "toy.yaml"
    dump_config(dataclasses.replace(TINY, max_epochs=1), config)
    work = tmp_path / "bench"
    args = ["bench-accuracy", "--workdir", str(work), "--frames", "30", "--budget-min", "5"]
    assert main([*args, "--config", str(config), "--no-progress"]) == 1  # goals not met
    assert "goals (mean <= 0.5 %, max < 3.0 %): NOT met" in capsys.readouterr().out
    summary = json.loads((work / "summary.json").read_text())
    assert summary["frames"] == 30 and summary["epochs"] == 1 and summary["passed"] is False
    assert summary["test_frames"] == 4 and summary["test_tip_mean_mm"] > 0
    assert (work / "run" / "learning_curve.png").is_file()
    assert (work / "rig-autocrop.yaml").is_file()
    assert (work / "run" / "eval-test" / "report.json").is_file()
    # the paper's protocol, trained separately on the same data: shuffled test frames
    shuffled = [*args, "--config", str(config), "--no-progress", "--split", "shuffled"]
    assert main(shuffled) == 1
    assert "split: shuffled frames (the paper's protocol" in capsys.readouterr().out
    summary = json.loads((work / "summary-shuffled.json").read_text())
    assert summary["split"] == "shuffled" and summary["test_frames"] == 3
    report = json.loads((work / "run-shuffled" / "eval-test" / "report.json").read_text())
    assert report["split_mode"] == "shuffled"
    blocks = json.loads((work / "run" / "splits.json").read_text())["test"]
    mixed = json.loads((work / "run-shuffled" / "splits.json").read_text())["test"]
    assert sorted(mixed) != sorted(blocks)
    # the cluttered scene with the same recipe: its own rendering, colour-key masks, and the
    # ratio to the plain scene's mean tip error
    cluttered = [*args, "--config", str(config), "--no-progress", "--scene", "cluttered"]
    assert main(cluttered) == 1
    out = capsys.readouterr().out
    assert "scene: cluttered" in out and "against the plain scene (same recipe" in out
    summary = json.loads((work / "summary-cluttered.json").read_text())
    plain = json.loads((work / "summary.json").read_text())
    assert summary["scene"] == "cluttered" and summary["split"] == "blocks"
    assert summary["clutter_ratio"] == pytest.approx(
        summary["test_tip_mean_mm"] / plain["test_tip_mean_mm"]
    )
    assert summary["clutter_passed"] == (summary["clutter_ratio"] <= 1.5)
    cluttered_run = load_config(work / "run-cluttered" / "train.yaml", TrainConfig)
    assert cluttered_run.preprocess.threshold_method == "color_key"
    assert cluttered_run.preprocess.largest_component
    source = read_dataset(work / "waxcast-stripes-30-cluttered").meta.source
    assert "textured" in source and "clutter" in source
    assert (work / "rig-autocrop-cluttered.yaml").is_file()
    # only the same recipe on as many frames compares
    assert clutter_ratio(work, summary, cluttered_run)["clutter_ratio"] == summary["clutter_ratio"]
    assert clutter_ratio(work, summary | {"frames": 31}, cluttered_run) == {}
    other = dataclasses.replace(cluttered_run, lr=cluttered_run.lr * 2)
    assert clutter_ratio(work, summary, other) == {}
    # a recipe search: every variant for the same epochs on the benchmark's data, one table
    variants = tmp_path / "search.yaml"
    variants.write_text(f"base: {config}\nvariants:\n  - {{name: a}}\n  - {{name: b, lr: 0.01}}\n")
    search = ["bench-accuracy", "--workdir", str(work), "--frames", "30", "--no-progress"]
    assert main([*search, "--search", str(variants)]) == 2  # needs --epochs
    assert "--search needs --epochs" in capsys.readouterr().err
    assert main([*search, "--search", str(variants), "--epochs", "1"]) == 0
    table = capsys.readouterr().out
    assert "| a | (base) |" in table and "| b | lr=0.01 |" in table
    folder = work / "search-search-1ep"
    assert (folder / "curves.png").is_file() and len(
        (folder / "results.csv").read_text().splitlines()
    ) == 3
