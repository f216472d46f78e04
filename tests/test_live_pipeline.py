"""The threaded pipeline: drop-oldest queues, bounded latency, lossless replay, slow sinks,
failures; over a real dataset replay and the real mask preprocessing."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from voke.config import PreprocessConfig
from voke.live.pipeline import DropOldestQueue, Pipeline, QueueClosedError
from voke.preprocess import preprocess_pair
from voke.sources import DatasetSource

CFG = PreprocessConfig()


def _preprocess(frame):
    return preprocess_pair([frame.images["cam0"], frame.images["cam1"]], [None, None], CFG)


def _mask_centroid_infer(delay_s: float = 0.0):
    """A stand-in network: the key points are a function of the masks (so every estimate is
    traceable to its own frame), after ``delay_s`` of work."""

    def infer(masks):
        if delay_s:
            time.sleep(delay_s)
        ys, xs = np.nonzero(masks[0])
        return np.array([[xs.mean(), ys.mean(), masks.sum()]], dtype=float), None

    return infer


class Collect:
    """A sink keeping every estimate."""

    name = "collect"

    def __init__(self):
        self.received = []

    def send(self, estimate):
        self.received.append(estimate)

    def close(self):
        pass


def test_queue_drops_oldest_when_full():
    q = DropOldestQueue(2)
    assert q.put(1) and q.put(2)
    assert not q.put(3)  # 1 is dropped
    assert q.dropped == 1 and len(q) == 2
    assert [q.get(), q.get()] == [2, 3]
    q.close()
    with pytest.raises(QueueClosedError):
        q.get()


def test_queue_lossless_blocks_instead_of_dropping():
    q = DropOldestQueue(1, lossless=True)
    q.put("a")
    done = threading.Event()
    threading.Thread(target=lambda: (q.put("b"), done.set()), daemon=True).start()
    assert not done.wait(0.2)  # the producer waits for room
    assert q.get() == "a"
    assert done.wait(2.0)
    assert q.get() == "b" and q.dropped == 0


def test_queue_get_times_out():
    with pytest.raises(TimeoutError):
        DropOldestQueue(1).get(timeout=0.05)


class Recording:
    """Wraps a real source and notes, for every pair it hands out, how many estimates were
    finished at that moment."""

    def __init__(self, source, finished: list[int]) -> None:
        self.source, self.camera_names = source, source.camera_names
        self.finished, self.finished_at_read = finished, {}

    def read(self):
        frame = self.source.read()
        if frame is not None:
            self.finished_at_read[frame.seq] = self.finished[0]
        return frame

    def close(self) -> None:
        self.source.close()


def test_slow_inference_drops_oldest_and_the_wait_stays_bounded(sim_dataset):
    # The replay delivers as fast as it decodes; the stand-in network takes 100 ms a pair, far
    # longer than decoding a pair even on a loaded machine (with 40 ms a run at load 9 once
    # decoded no faster than it inferred, so nothing was dropped).
    finished = [0]
    source = Recording(DatasetSource(sim_dataset, loop=True), finished)
    seq_of, ahead = {}, []

    def preprocess(frame):
        masks = _preprocess(frame)
        seq_of[id(masks)] = frame.seq
        return masks

    def infer(masks):
        seq = seq_of.pop(id(masks))
        ahead.append(finished[0] - source.finished_at_read[seq])
        result = _mask_centroid_infer(0.100)(masks)
        finished[0] += 1
        return result

    collect = Collect()
    pipe = Pipeline(source, preprocess, infer, sinks=[collect], queue_size=2, max_estimates=20)
    stats = pipe.run()
    estimates = collect.received
    assert stats.estimates == 20 and len(estimates) == 20
    assert stats.dropped["preprocess"] + stats.dropped["inference"] > 0
    seqs = [e.seq for e in estimates]
    assert seqs == sorted(seqs) and len(set(seqs)) == 20
    assert seqs[-1] - seqs[0] > 20  # frames were skipped, never queued up
    # Between reading a pair and estimating it, at most the pairs that were ahead of it
    # (2 + 2 queued, one in each stage) are estimated, however long the run: the wait, and so
    # the latency, cannot grow. (Queues that kept every pair would make this grow with time.)
    assert max(ahead) <= 2 + 2 + 2
    # Each estimate belongs to its own frame: recompute the stand-in output from the frame.
    ds = source.source.dataset
    last = estimates[-1]
    masks = preprocess_pair(
        [ds.load_image("cam0", last.index), ds.load_image("cam1", last.index)], [None, None], CFG
    )
    np.testing.assert_allclose(last.keypoints, _mask_centroid_infer()(masks)[0])
    np.testing.assert_array_equal(last.truth.keypoints, ds.keypoints[last.index])


def test_lossless_replay_estimates_every_frame_in_order(sim_dataset):
    source = DatasetSource(sim_dataset, frames=12)
    pipe = Pipeline(source, _preprocess, _mask_centroid_infer(0.01), lossless=True,
                    keep_images=True)  # fmt: skip
    stats = pipe.run()
    assert stats.estimates == 12 and stats.dropped_total == 0
    latest = pipe.latest()
    assert latest.seq == 11 and latest.index == 11
    assert latest.masks.shape == (2, 256, 256) and latest.images["cam0"].shape == (480, 640, 3)
    assert set(latest.stage_ms) == {"capture", "preprocess", "inference", "queued"}
    assert latest.stage_ms["inference"] >= 10.0


def test_a_sink_that_hangs_never_stalls_the_pipeline(sim_dataset):
    release = threading.Event()

    class HangingSink:
        name = "hanging"

        def __init__(self):
            self.received = []

        def send(self, estimate):
            self.received.append(estimate.seq)
            release.wait()  # a receiver that takes nothing until the end

        def close(self):
            pass

    hanging = HangingSink()
    source = DatasetSource(sim_dataset, loop=True)
    pipe = Pipeline(source, _preprocess, _mask_centroid_infer(), sinks=[hanging],
                    max_estimates=15, sink_queue_size=3)  # fmt: skip
    pipe.start()
    try:
        assert pipe.wait(60), "the pipeline stalled behind its sink"
        assert len(hanging.received) == 1  # all 15 estimates were made while it hung
    finally:
        release.set()
    stats = pipe.stop()
    assert stats.estimates == 15 and stats.sink_dropped["hanging"] == 15 - 1 - 3


def test_background_run_reports_stats_and_latest(sim_dataset):
    source = DatasetSource(sim_dataset, rate_hz=60, loop=True)
    pipe = Pipeline(source, _preprocess, _mask_centroid_infer()).start()
    try:
        assert pipe.wait_for_estimates(8, timeout=30)
        stats = pipe.stats()
        assert stats.running and stats.estimates >= 8 and stats.fps > 0
        assert stats.latency_ms["median"] > 0 and stats.stage_ms["preprocess"] > 0
        line = stats.status_line()
        assert "fps" in line and "latency" in line and "dropped" in line
        assert pipe.latest().seq >= 7
    finally:
        final = pipe.stop()
    assert not final.running


def test_failing_stage_is_reported(sim_dataset):
    def broken(masks):
        raise ValueError("network exploded")

    pipe = Pipeline(DatasetSource(sim_dataset, frames=3), _preprocess, broken)
    with pytest.raises(RuntimeError, match="inference stage failed: network exploded"):
        pipe.run()


def test_pcc_outputs_decode_to_the_forward_kinematics(robot):
    from voke.live.pipeline import output_decoder
    from voke.shapes.pcc import pcc_to_kxy
    from voke.shapes.points import keypoints_from_pcc
    from voke.training.targets import TargetCodec

    n = robot.n_sections
    kappa, phi = np.linspace(4.0, 2.0, n), np.linspace(0.3, -2.0, n)
    kxy = pcc_to_kxy(kappa, phi).reshape(1, -1)
    codec = TargetCodec("pcc", mean=np.full(2 * n, 0.5), std=np.full(2 * n, 2.0))
    keypoints, pcc = output_decoder(codec, robot)(codec.encode(kxy))
    np.testing.assert_allclose(pcc[0], np.column_stack([kappa, phi]), atol=1e-6)
    np.testing.assert_allclose(keypoints[0], keypoints_from_pcc(robot, kappa, phi), atol=1e-7)
    points_codec = TargetCodec("keypoints", mean=np.zeros(3 * 3), std=np.ones(3 * 3))
    keypoints, pcc = output_decoder(points_codec, robot)(np.arange(9.0).reshape(1, 9))
    assert pcc is None and keypoints.shape == (1, 3, 3) and keypoints[0, 2, 1] == 7.0
