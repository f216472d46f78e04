"""voke.prepare: artefacts made once, unfinished work in ``NAME.partial`` and continued from there.

The renderings are real and tiny (a few frames of the small simulated rig); the training's
resumption is tested end to end by tests/test_demo.py, which trains through these functions.
"""

from __future__ import annotations

import contextlib

with contextlib.suppress(ImportError):
    # see test_train.py: triton must be loaded before any fixture renders
    import triton  # noqa: F401

import csv
import dataclasses

import cv2
import pytest

from voke.config import TrainConfig, load_config, load_rig
from voke.data.dataset import read_dataset
from voke.prepare import (
    ensure_crop_rig,
    ensure_sim_backgrounds,
    ensure_sim_dataset,
    finished_run_result,
    partial_path,
    read_metrics_rows,
    resumable_epochs,
)
from voke.sim.rig import SimOptions


@pytest.fixture(scope="module")
def small_rig(repo_root):
    return load_rig(repo_root / "tests/fixtures/mocap/sim-small-rig.yaml")


class _CutError(Exception):
    """What a killed rendering raises in these tests."""


def _cut_after(frames: int):
    def on_frame(done: int, total: int) -> None:
        if done == frames:
            raise _CutError

    return on_frame


def test_partial_path_is_a_sibling_with_the_partial_suffix(tmp_path):
    assert partial_path(tmp_path / "run") == tmp_path / "run.partial"
    assert partial_path(str(tmp_path / "ds-1")) == tmp_path / "ds-1.partial"


def test_a_cut_rendering_stays_partial_and_continues_to_equal_an_uncut_one(
    tmp_path, robot, small_rig, board
):
    whole = ensure_sim_dataset(tmp_path / "whole", robot, small_rig, board, 4, progress=False)
    cut = tmp_path / "cut"
    with pytest.raises(_CutError):
        ensure_sim_dataset(cut, robot, small_rig, board, 4, progress=False, on_frame=_cut_after(2))
    assert not cut.exists()  # the final name only ever holds a complete dataset
    assert len(read_dataset(partial_path(cut))) == 2

    said, rendered = [], []
    ensure_sim_dataset(
        cut,
        robot,
        small_rig,
        board,
        4,
        progress=False,
        on_frame=lambda done, total: rendered.append(done),
        log=said.append,
    )
    assert rendered == [3, 4]  # only the missing frames
    assert said == ["continuing the rendering at frame pair 3"]
    assert not partial_path(cut).exists()
    assert (cut / "frames.csv").read_text() == (whole / "frames.csv").read_text()
    for image in sorted((whole / "images").rglob("*.png")):
        assert (cut / image.relative_to(whole)).read_bytes() == image.read_bytes()

    again = []
    ensure_sim_dataset(
        cut, robot, small_rig, board, 4, on_frame=lambda d, t: again.append(d), progress=False
    )
    assert again == []  # complete: nothing is rendered
    with pytest.raises(ValueError, match="holds 4 frame pairs, 5 are asked for"):
        ensure_sim_dataset(cut, robot, small_rig, board, 5, progress=False)


def test_a_partial_rendering_of_another_scene_is_rendered_again(tmp_path, robot, small_rig, board):
    path = tmp_path / "ds"
    with pytest.raises(_CutError):
        ensure_sim_dataset(
            path, robot, small_rig, board, 3, rate_hz=6.0, progress=False, on_frame=_cut_after(1)
        )
    said, rendered = [], []
    ensure_sim_dataset(
        path,
        robot,
        small_rig,
        board,
        3,
        options=SimOptions(seed=4),
        progress=False,
        on_frame=lambda done, total: rendered.append(done),
        log=said.append,
    )
    assert rendered == [1, 2, 3]
    assert len(said) == 1 and said[0].startswith(f"removing {partial_path(path)}")
    assert "seed 4" in read_dataset(path).meta.source


def test_the_crop_rig_is_proposed_once(tmp_path, sim_dataset):
    out = ensure_crop_rig(sim_dataset, tmp_path / "rig-autocrop.yaml", 0.1)
    rig = load_rig(out)
    crops = {cam.name: cam.crop for cam in rig.cameras}
    assert all(crop is not None and crop.size > 0 for crop in crops.values())
    written = out.read_bytes()
    out.write_text(written.decode() + "# kept\n")
    assert ensure_crop_rig(sim_dataset, out, 0.3) == out  # existing: not proposed again
    assert out.read_text().endswith("# kept\n")


def test_sim_backgrounds_are_the_empty_scene_and_a_rig_naming_them(
    tmp_path, robot, small_rig, board
):
    out = ensure_sim_backgrounds(tmp_path / "bg", robot, small_rig, board, n_frames=2)
    assert not partial_path(out).exists()
    rig = load_rig(out / "rig.yaml")
    for cam in rig.cameras:
        image = cv2.imread(cam.background_file)
        assert image.shape[:2] == (cam.image_size[1], cam.image_size[0])
    empty = read_dataset(tmp_path / "bg-empty-scene")
    assert "empty_scene=True" in empty.meta.source and len(empty) == 2


def _write_metrics(run_dir, val_losses):
    run_dir.mkdir(parents=True)
    with (run_dir / "metrics.csv").open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["epoch", "val_loss", "epoch_time_s", "elapsed_s"])
        for epoch, loss in enumerate(val_losses, start=1):
            writer.writerow([epoch, loss, 10.0, 10.0 * epoch])


def test_a_finished_runs_result_tells_why_it_stopped(tmp_path):
    cfg = dataclasses.replace(
        load_config("vgg-s-bn-cpu", TrainConfig), max_epochs=6, early_stopping_patience=2
    )
    _write_metrics(tmp_path / "all", [5, 4, 3, 2, 1, 0.5])
    done = finished_run_result(tmp_path / "all", cfg)
    assert (done.epochs, done.best_epoch, done.stop_reason) == (6, 6, "max_epochs")
    assert done.elapsed_s == 60.0 and done.best_val_loss == 0.5
    _write_metrics(tmp_path / "stalled", [5, 1, 2, 3])
    assert finished_run_result(tmp_path / "stalled", cfg).stop_reason == "early_stopping"
    _write_metrics(tmp_path / "budget", [5, 4, 3])
    assert finished_run_result(tmp_path / "budget", cfg).stop_reason == "time_budget"
    assert read_metrics_rows(tmp_path / "none") == []
    # a partial folder without a checkpoint is nothing to resume
    assert resumable_epochs(tmp_path / "budget-next", cfg) == []
