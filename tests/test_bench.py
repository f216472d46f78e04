"""``voke bench``: the JSON it prints, the machine description, the accuracy check."""

from __future__ import annotations

import contextlib

with contextlib.suppress(ImportError):
    # see test_train.py: triton must be loaded before any fixture renders
    import triton  # noqa: F401

import json

import pytest
from test_train import mask_cache_dir, tiny_run

from voke.bench import accuracy_vs_fp32, cpu_model, format_bench, time_ms
from voke.cli import main


def test_time_ms_reports_quantiles():
    calls = []
    timing = time_ms(calls.append, repeats=20, warmup=3)
    assert len(calls) == 23 and timing["repeats"] == 20
    assert 0 <= timing["min"] <= timing["median"] <= timing["p90"]


def test_bench_json(capsys):
    argv = ["bench", "--json", "--repeats", "5", "--backends", "torch,onnx-int8,compiled",
            "--archs", "vgg_s_bn"]  # fmt: skip
    assert main(argv) == 0
    result = json.loads(capsys.readouterr().out)
    machine = result["machine"]
    assert machine["cpu"] == cpu_model() and machine["threads"] >= 1
    assert machine["logical_cores"] >= machine["usable_cores"] >= 1
    assert result["arch"] == "vgg_s_bn" and result["frame_size"] == [640, 480]
    # The default back-end is always timed, besides the ones asked for.
    assert set(result["forward_ms"]) == {"torch", "onnx-int8", "compiled", result["backend"]}
    for figure in (
        result["preprocess_ms"],
        result["end_to_end_ms"],
        *result["forward_ms"].values(),
    ):
        assert set(figure) >= {"median", "p90"} and 0 < figure["median"] <= figure["p90"]
    assert isinstance(result["meets_target"], bool) and result["target_ms"] == 5.0
    # the live default, backend: auto, timed on the benchmark's frames (no run: no test split)
    choice = result["backend_choice"]
    assert result["backend"] == choice["picked"] in choice["forward_ms"]
    assert choice["forward_ms"][choice["picked"]] == min(choice["forward_ms"].values())
    assert all(choice["agreement_mm"][name] <= 0.1 for name in choice["forward_ms"])
    assert "preprocess_paper_threshold_ms" not in result, "the paper's threshold is the run's"
    # An untrained network's fc1 inputs: ReLU and pooling zero a part, far from all.
    assert 0.05 < result["fc1_input_nonzero"] < 0.95
    vgg = result["archs"]["vgg_s_bn"]
    assert vgg["params_m"] == pytest.approx(8.30, abs=0.01) and vgg["forward_per_s"] > 0
    text = format_bench(result)
    assert machine["cpu"] in text and "end to end" in text and "VGG-s-bn" in text
    assert "non-zero fc1 inputs" in text and f"back-end auto picked {result['backend']}" in text


def test_bench_accuracy_against_fp32(tmp_path_factory, sim_dataset):
    from voke.training import load_run

    run = load_run(tiny_run(tmp_path_factory, sim_dataset))
    result = accuracy_vs_fp32(
        run, ["torch", "onnx", "onnx-int8"], threads=2, limit=16,
        cache_dir=mask_cache_dir(tmp_path_factory),
    )  # fmt: skip
    assert result["torch"]["max_mm"] == 0.0  # the reference against itself
    assert result["onnx"]["max_mm"] < 1e-3
    assert result["onnx-int8"]["frames"] == 16 and result["onnx-int8"]["max_mm"] < 10.0
