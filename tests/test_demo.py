"""The demo's background preparation (voke_align.app.demo): progress states, the terminal lines,
resuming an interrupted training, and the rendering's progress callback.

The preparations here are real and tiny: 20 rendered frame pairs and one or two epochs.
"""

from __future__ import annotations

import contextlib
import dataclasses

with contextlib.suppress(ImportError):
    # see test_train.py: triton must be loaded before any fixture renders
    import triton  # noqa: F401

import io
from pathlib import Path

import pytest

from voke.prepare import read_metrics_rows
from voke_align.app.demo import (
    DemoPreparation,
    PrepState,
    demo_setup,
    expected_epochs,
    terminal_reporter,
    training_seconds_left,
)

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
TINY_FRAMES = 20
WAIT_S = 300.0


def _rows(epoch_times_s):
    """Metrics rows of finished epochs that took ``epoch_times_s``."""
    rows, elapsed = [], 0.0
    for i, t in enumerate(epoch_times_s, start=1):
        elapsed += t
        rows.append({"epoch": i, "epoch_time_s": t, "elapsed_s": elapsed, "max_epochs": 200})
    return rows


# -- progress arithmetic and texts -------------------------------------------------------------


def test_expected_epochs_stop_where_the_time_budget_ends_like_train_does():
    rows = _rows([10.0, 12.0, 11.0])  # 33 s so far, the slowest recent epoch 12 s
    # a 2 min budget leaves 87 s: 7 more epochs of 12 s end within it, an 8th would not
    assert expected_epochs(rows, max_epochs=200, budget_min=2.0) == 3 + 7
    assert expected_epochs(rows, max_epochs=5, budget_min=2.0) == 5
    assert expected_epochs(rows, max_epochs=13, budget_min=None) == 13
    assert expected_epochs(_rows([70.0]), max_epochs=200, budget_min=1.0) == 1  # over already


def test_training_seconds_left_counts_the_remaining_epochs_at_the_recent_pace():
    rows = _rows([30.0, 10.0, 11.0, 12.0])
    assert training_seconds_left(rows, epochs_expected=10) == pytest.approx(6 * 11.0)
    assert training_seconds_left(rows, epochs_expected=4) == 0.0


def test_wait_reason_names_the_epoch_in_progress_and_the_minutes_left():
    training = PrepState("training", epochs_done=4, epochs_expected=13, seconds_left=130.0)
    assert training.wait_reason() == "the demo model is training: epoch 5 of about 13, 2 min left"
    assert training.percent == pytest.approx(100 * 4 / 13)
    last = PrepState("training", epochs_done=13, epochs_expected=13, seconds_left=0.0)
    assert last.wait_reason().endswith("epoch 13 of about 13, less than a minute left")
    masks = PrepState("training")
    assert masks.wait_reason() == (
        "the demo model is training: computing the masks, then the first epoch"
    )
    rendering = PrepState("rendering", frames_done=300, frames_total=1200, seconds_left=200.0)
    assert rendering.wait_reason() == (
        "the demo dataset is being rendered: 300 of 1200 frame pairs, 3 min left"
    )
    assert rendering.percent == pytest.approx(25.0)
    failed = PrepState("failed", message="disk full")
    assert failed.finished and not failed.ready
    assert failed.wait_reason() == "the demo model could not be prepared: disk full"
    assert PrepState("ready").wait_reason() == ""


def test_terminal_reporter_prints_one_line_per_stage_epoch_and_tenth_of_the_rendering():
    out = io.StringIO()
    report = terminal_reporter(out, detailed=True)
    for done in range(0, 101):
        report(PrepState("rendering", frames_done=done, frames_total=100))
    report(PrepState("cropping"))
    for epochs_done in (0, 0, 1, 1, 2):
        report(PrepState("training", epochs_done=epochs_done, epochs_expected=2))
    report(PrepState("ready", message="ready: trained 2 epochs"))
    lines = out.getvalue().splitlines()
    rendering = [line for line in lines if "rendered:" in line]
    assert len(rendering) == 11  # 0 %, 10 %, ..., 100 %
    assert rendering[-1] == "demo: the demo dataset is being rendered: 100 of 100 frame pairs"
    assert lines[11] == "demo: the demo dataset's crop boxes are being proposed"
    assert [line for line in lines if " done" in line] == [
        "demo: epoch 1 of about 2 done",
        "demo: epoch 2 of about 2 done",
    ]
    assert lines[-1] == "demo: ready: trained 2 epochs"
    assert len(lines) == 11 + 1 + 3 + 1
    # on a terminal (progress bars), one line per stage only
    short = io.StringIO()
    report = terminal_reporter(short, detailed=False)
    for done in range(0, 101):
        report(PrepState("rendering", frames_done=done, frames_total=100))
    for epochs_done in (0, 1, 2):
        report(PrepState("training", epochs_done=epochs_done, epochs_expected=2))
    assert len(short.getvalue().splitlines()) == 2


# -- the rendering's progress callback ---------------------------------------------------------


def test_write_sim_dataset_reports_every_frame_and_stops_when_the_callback_raises(
    tmp_path, robot, rig, board
):
    from voke.data.dataset import read_dataset
    from voke.sim.dataset import write_sim_dataset

    calls = []

    def on_frame(done, total):
        calls.append((done, total))
        if done == 2:
            raise KeyboardInterrupt  # what an interrupted preparation does

    with pytest.raises(KeyboardInterrupt):
        write_sim_dataset(tmp_path / "ds", robot, rig, board, 4, progress=False, on_frame=on_frame)
    assert calls == [(1, 4), (2, 4)]
    assert len(read_dataset(tmp_path / "ds")) == 2  # every finished frame is readable


def test_an_interrupted_rendering_resumes_and_equals_an_uninterrupted_one(
    tmp_path, robot, rig, board
):
    from voke.sim.dataset import write_sim_dataset

    def stop_after_two(done, total):
        if done == 2:
            raise KeyboardInterrupt

    whole = write_sim_dataset(tmp_path / "whole", robot, rig, board, 4, progress=False)
    part = tmp_path / "part"
    with pytest.raises(KeyboardInterrupt):
        write_sim_dataset(part, robot, rig, board, 4, progress=False, on_frame=stop_after_two)
    with (part / "frames.csv").open("a") as fh:
        fh.write("2,0.0666,images/cam0/000002.png")  # a row cut short by the kill
    rendered = []
    write_sim_dataset(
        part,
        robot,
        rig,
        board,
        4,
        progress=False,
        resume=True,
        on_frame=lambda done, total: rendered.append(done),
    )
    assert rendered == [3, 4]  # only the missing frames were rendered
    assert (part / "frames.csv").read_text() == (whole / "frames.csv").read_text()
    for image in sorted((whole / "images").rglob("*.png")):
        assert (part / image.relative_to(whole)).read_bytes() == image.read_bytes()


def test_a_rendering_does_not_continue_another_datasets_frames(tmp_path, robot, rig, board):
    from voke.data.dataset import DatasetError
    from voke.sim.dataset import write_sim_dataset

    write_sim_dataset(tmp_path / "ds", robot, rig, board, 2, rate_hz=30.0, progress=False)
    with pytest.raises(DatasetError, match="another description"):
        write_sim_dataset(tmp_path / "ds", robot, rig, board, 4, rate_hz=6.0, resume=True)
    with pytest.raises(DatasetError, match="not empty"):
        write_sim_dataset(tmp_path / "ds", robot, rig, board, 4, rate_hz=30.0, progress=False)


def test_the_demo_live_source_repeats_the_models_test_block():
    from voke.config import TrainConfig, load_config
    from voke_align.app.demo import DEMO_DATASET_RATE_HZ, DEMO_FRAMES, held_out_window_s

    recipe = load_config("vgg-s-bn-cpu", TrainConfig)
    start_s, length_s = held_out_window_s(DEMO_FRAMES, DEMO_DATASET_RATE_HZ, recipe)
    span_s = DEMO_FRAMES / DEMO_DATASET_RATE_HZ
    assert start_s + length_s == pytest.approx(span_s)  # the block split tests on the end
    assert length_s == pytest.approx(0.1 * span_s)  # 120 of 1200 frames
    shuffled = dataclasses.replace(recipe, split="shuffled")
    with pytest.raises(ValueError):  # a shuffled split has no test window to repeat
        held_out_window_s(DEMO_FRAMES, DEMO_DATASET_RATE_HZ, shuffled)


# -- a whole preparation, interrupted and resumed ----------------------------------------------


def _setup(cache: Path, **kwargs):
    return demo_setup(
        cache,
        rig_path=CONFIGS / "rigs" / "sim.yaml",
        board_path=CONFIGS / "boards" / "base.yaml",
        frames=TINY_FRAMES,
        **kwargs,
    )


def _record(preparation: DemoPreparation) -> list[PrepState]:
    states: list[PrepState] = []
    preparation.add_listener(states.append)
    return states


def test_an_interrupted_preparation_resumes_its_training_on_the_next_start(tmp_path):
    cache = tmp_path / "demo"
    setup, first = _setup(cache, train_minutes=30.0, epochs_at_most=2)
    assert setup.reference_path.is_file()  # made before any preparation: the page needs it
    assert not (cache / "sim-dataset").exists()  # the preparation's work
    states = _record(first)
    first.add_listener(lambda state: state.epochs_done == 1 and first.stop())
    first.start()
    assert first.wait(WAIT_S)
    assert [s.frames_done for s in states if s.stage == "rendering"] == list(range(TINY_FRAMES + 1))
    assert [s.stage for s in states if s.stage != "rendering"][:2] == ["cropping", "training"]
    assert states[-1].stage == "training" and states[-1].epochs_done == 1  # stopped there
    assert not (cache / "run").exists() and (cache / "run.partial" / "last.pt").is_file()
    first_epoch = read_metrics_rows(cache / "run.partial")
    assert [row["epoch"] for row in first_epoch] == [1]

    _, second = _setup(cache, train_minutes=30.0, epochs_at_most=2)
    states = _record(second)
    second.start()
    assert second.wait(WAIT_S)
    stages = [s.stage for s in states]
    assert "rendering" not in stages and "cropping" in stages  # the dataset was kept
    training = [s for s in states if s.stage == "training"]
    assert training[0].epochs_done == 1  # resumed, with the first epoch's metrics
    assert [s.epochs_done for s in training][-1] == 2
    assert states[-1].ready and "trained 2 epochs" in states[-1].message
    rows = read_metrics_rows(cache / "run")
    assert [row["epoch"] for row in rows] == [1, 2]
    assert rows[0] == first_epoch[0]  # epoch 1 was not trained again
    assert (cache / "run" / "best.pt").is_file() and not (cache / "run.partial").exists()

    _, third = _setup(cache)
    states = _record(third)
    third.run()  # everything cached: ready at once, in this thread
    assert [s.stage for s in states] == ["ready"]


def test_a_preparation_stopped_while_rendering_continues_the_rendering(tmp_path, capsys):
    from voke.data.dataset import read_dataset

    cache = tmp_path / "demo"
    _, first = _setup(cache, epochs_at_most=1)
    first.add_listener(lambda state: state.frames_done == 3 and first.stop())
    first.start()
    assert first.wait(WAIT_S)
    kept = len(read_dataset(cache / "sim-dataset.partial"))
    assert 3 <= kept < TINY_FRAMES  # the stop is seen at the next frame's callback

    _, second = _setup(cache, epochs_at_most=1)
    states = _record(second)
    second.run()
    rendered = [s.frames_done for s in states if s.stage == "rendering"]
    assert rendered == [0, *range(kept + 1, TINY_FRAMES + 1)]  # the kept frames stayed
    assert f"continuing the rendering at frame pair {kept + 1}" in capsys.readouterr().out
    assert len(read_dataset(cache / "sim-dataset")) == TINY_FRAMES
    assert states[-1].ready


def test_a_failing_preparation_reports_the_error(tmp_path):
    cache = tmp_path / "demo"
    _, preparation = _setup(cache)
    (cache / "sim-dataset").mkdir(parents=True)
    (cache / "sim-dataset" / "dataset.yaml").write_text("format: not-a-dataset\n")
    preparation.run()
    state = preparation.state
    assert state.stage == "failed" and state.finished
    assert "sim-dataset" in state.message
    assert state.wait_reason().startswith("the demo model could not be prepared: ")
