"""``backend: auto``: the live back-end timed on the run's own network and test frames."""

from __future__ import annotations

import contextlib

with contextlib.suppress(ImportError):
    # see test_train.py: triton must be loaded before any fixture renders
    import triton  # noqa: F401

import numpy as np
import pytest
from test_train import tiny_run

from voke.live.backend_choice import FALLBACK, backend_for_run, choose_backend, run_test_masks
from voke.live.backends import BACKENDS
from voke.live.session import format_report, open_session
from voke.preprocess import preprocess_pair
from voke.training import load_run


@pytest.fixture(scope="module")
def tiny(tmp_path_factory, sim_dataset):
    return tiny_run(tmp_path_factory, sim_dataset)


def test_auto_keeps_the_fastest_backend_that_agrees_with_fp32(tiny):
    run = load_run(tiny)
    choice = choose_backend(run, threads=2, frames=6)
    assert choice.frames == 6 and set(choice.agreement_mm) == set(BACKENDS)
    for name in ("torch", "onnx", "compiled", "torchscript"):  # fp32: float rounding only
        assert choice.agreement_mm[name] < 1e-3, name
    agreeing = {k for k, v in choice.agreement_mm.items() if v <= choice.tolerance_mm}
    assert set(choice.forward_ms) == agreeing, "only the agreeing back-ends are timed"
    assert choice.forward_ms[choice.name] == min(choice.forward_ms.values())
    assert choice.backend.name == choice.name
    # the int8 back-ends move the key points; a tolerance below that leaves them out
    strict = choose_backend(run, threads=2, frames=6, tolerance_mm=1e-3)
    assert not {"torch-int8", "onnx-int8"} & set(strict.forward_ms)
    assert set(strict.forward_ms) == {k for k, v in strict.agreement_mm.items() if v <= 1e-3}
    with pytest.raises(ValueError, match="keeps the key points within"):
        choose_backend(run, frames=2, tolerance_mm=1e-9, candidates=["onnx-int8"])


def test_test_masks_are_the_reference_pipelines(tiny, sim_dataset):
    from voke.data.dataset import read_dataset

    run = load_run(tiny)
    masks = run_test_masks(run, 3)
    dataset = read_dataset(sim_dataset)
    assert masks.shape == (3, 2, 64, 64) and masks.dtype == bool
    import json

    test = json.loads((tiny / "splits.json").read_text())["test"]
    first = int(np.flatnonzero(np.isin(dataset.frame, test))[0])
    images = [dataset.load_image(c, first) for c in run.cameras]
    np.testing.assert_array_equal(
        masks[0], preprocess_pair(images, run.crops, run.preprocess, run.backgrounds)
    )


def test_without_the_runs_dataset_auto_falls_back_to_fp32(tiny):
    run = load_run(tiny)
    run.meta["dataset"] = str(tiny / "no-such-dataset")
    choice = choose_backend(run)
    assert choice.name == FALLBACK and not choice.forward_ms and "no test frames" in choice.note
    assert backend_for_run(run, "auto").name == FALLBACK
    assert backend_for_run(run, "onnx").name == "onnx"


def test_a_live_session_reports_the_pick(tiny, sim_dataset):
    session = open_session(tiny, f"dataset:{sim_dataset}", frames=3, lossless=True)
    assert session.backend in BACKENDS and session.backend_choice.name == session.backend
    report = session.run()
    assert report["estimates"] == 3 and report["backend_choice"]["picked"] == session.backend
    assert f"back-end auto picked {session.backend}" in format_report(report)
