"""``voke live`` and ``voke export`` end to end with a trained run, the back-ends on real masks."""

from __future__ import annotations

import contextlib

with contextlib.suppress(ImportError):
    # see test_train.py: triton must be loaded before any fixture renders
    import triton  # noqa: F401

import csv
import json
import socket
import threading

import numpy as np
import pytest
from test_train import tiny_run

from voke.cli import main
from voke.data.dataset import read_dataset
from voke.live.backends import BACKENDS, make_backend
from voke.live.pipeline import Estimator
from voke.training import load_run


@pytest.fixture(scope="module")
def tiny(tmp_path_factory, sim_dataset):
    return tiny_run(tmp_path_factory, sim_dataset)


class UdpListener:
    """Collects JSON datagrams on a local port in a thread."""

    def __init__(self, read: bool = True) -> None:
        self.socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.socket.bind(("127.0.0.1", 0))
        self.socket.settimeout(0.2)
        self.port = self.socket.getsockname()[1]
        self.messages: list[dict] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)
        if read:
            self._thread.start()

    def _loop(self) -> None:
        while not self._stop.is_set():
            try:
                self.messages.append(json.loads(self.socket.recv(65536)))
            except TimeoutError:
                continue

    def close(self) -> list[dict]:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(2)
        self.socket.close()
        return self.messages


def test_live_sim_delivers_every_estimate_to_udp_and_csv(tiny, tmp_path, capsys):
    listener = UdpListener()
    deaf = UdpListener(read=False)  # a receiver that reads nothing
    out_csv = tmp_path / "live.csv"
    argv = ["live", "--source", "sim", "--run", str(tiny), "--frames", "20", "--quiet", "--json",
            "--sink", f"udp://127.0.0.1:{listener.port}", "--sink", f"csv:{out_csv}",
            "--sink", f"udp://127.0.0.1:{deaf.port}"]  # fmt: skip
    assert main(argv) == 0
    report = json.loads(capsys.readouterr().out)
    messages = listener.close()
    deaf.close()
    assert report["estimates"] == 20
    assert [m["seq"] for m in messages] == sorted(m["seq"] for m in messages)
    assert len(messages) == 20
    assert all(np.shape(m["keypoints"]) == (3, 3) and "pcc" not in m for m in messages)
    assert all(m["t_estimate"] > m["t_capture"] for m in messages)
    assert report["sinks"][f"udp://127.0.0.1:{deaf.port}"]["sent"] == 20
    with out_csv.open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 20
    assert [int(r["seq"]) for r in rows] == [m["seq"] for m in messages]
    assert float(rows[-1]["p3_z"]) == pytest.approx(messages[-1]["keypoints"][2][2])
    assert rows[0]["error_p3_mm"] != ""  # the simulator's ground truth is recorded
    assert report["latency_ms"]["median"] > 0 and "tip_error_mm" in report


def test_live_dataset_replay_equals_the_runs_own_predictions(tiny, sim_dataset, tmp_path, capsys):
    out_csv = tmp_path / "replay.csv"
    argv = ["live", "--source", f"dataset:{sim_dataset}", "--run", str(tiny), "--frames", "8",
            "--lossless", "--backend", "torch", "--quiet", "--sink", f"csv:{out_csv}"]  # fmt: skip
    assert main(argv) == 0
    assert "8 estimates" in capsys.readouterr().out
    with out_csv.open() as fh:
        rows = list(csv.DictReader(fh))
    assert [int(r["index"]) for r in rows] == list(range(8))  # lossless: every frame, in order
    run = load_run(tiny)
    ds = read_dataset(sim_dataset)
    masks = np.stack([run.masks([ds.load_image(c, i) for c in run.cameras]) for i in range(8)])
    expected = run.predict_keypoints(masks)
    names = run.robot.keypoint_names
    got = np.array([[[float(r[f"{n}_{a}"]) for a in "xyz"] for n in names] for r in rows])
    np.testing.assert_allclose(got, expected, atol=1e-6)
    truth = np.array([[[float(r[f"true_{n}_{a}"]) for a in "xyz"] for n in names] for r in rows])
    np.testing.assert_array_equal(truth, ds.keypoints[:8])


def test_live_bad_input_exits_2_and_a_failing_camera_1(tiny, tmp_path, capsys):
    assert main(["live", "--source", "webcam:0", "--run", str(tiny)]) == 2
    assert "unknown source 'webcam:0'" in capsys.readouterr().err
    existing = tmp_path / "taken.csv"
    existing.write_text("keep me\n")
    argv = ["live", "--source", "sim", "--run", str(tiny), "--sink", f"csv:{existing}"]
    assert main(argv) == 2
    assert "exists" in capsys.readouterr().err and existing.read_text() == "keep me\n"
    missing = tmp_path / "no-such-camera"
    argv = ["live", "--source", f"uvc:{missing},{missing}", "--run", str(tiny), "--quiet"]
    assert main(argv) == 1  # the source failed while running
    assert "capture stage failed" in capsys.readouterr().err


def test_export_onnx_and_torchscript(tiny, tmp_path, capsys, sim_dataset):
    run = load_run(tiny)
    ds = read_dataset(sim_dataset)
    masks = np.stack(
        [run.masks([ds.load_image(c, i) for c in run.cameras]) for i in (5, 50, 200)]
    ).astype(np.float32)
    reference = make_backend("torch", run.net, masks[:1].shape)(masks)
    for fmt, backend in (("onnx", "onnx"), ("torchscript", "torchscript")):
        path = tmp_path / f"model.{fmt}"
        assert main(["export", "--run", str(tiny), "--format", fmt, "--out", str(path)]) == 0
        out = capsys.readouterr().out
        assert f"wrote {path}" in out and "key points by at most" in out
        exported = make_backend(backend, run.net, masks[:1].shape, model_file=path)
        np.testing.assert_allclose(exported(masks), reference, atol=1e-4)
        assert main(["export", "--run", str(tiny), "--format", fmt, "--out", str(path)]) == 2
        assert "exists" in capsys.readouterr().err
    assert main(["export", "--run", str(tiny), "--format", "torchscript", "--int8",
                 "--out", str(tmp_path / "x.ts")]) == 2  # fmt: skip


def test_backends_agree_on_real_masks(tiny, sim_dataset):
    run = load_run(tiny)
    ds = read_dataset(sim_dataset)
    masks = np.stack(
        [run.masks([ds.load_image(c, i) for c in run.cameras]) for i in range(0, 240, 40)]
    ).astype(np.float32)
    shape = masks[:1].shape
    reference = run.codec.keypoints(make_backend("torch", run.net, shape)(masks), run.robot)
    for name in BACKENDS:
        backend = make_backend(name, run.net, shape, threads=2)
        assert backend.name == name
        keypoints = run.codec.keypoints(backend(masks), run.robot)
        error_mm = np.linalg.norm(keypoints - reference, axis=-1).max() * 1e3
        # fp32 back-ends agree to float rounding; int8 weights move the key points, but by far
        # less than the robot's size (a broken quantisation gives metres, not millimetres).
        quantised = "int8" in name or name.endswith("-w8")
        assert error_mm < (10.0 if quantised else 0.001), (name, error_mm)


def test_estimator_from_run_equals_the_runs_prediction(tiny, sim_dataset):
    run = load_run(tiny)
    ds = read_dataset(sim_dataset)
    estimator = Estimator.from_run(run, backend="onnx", threads=2)
    images = {c: ds.load_image(c, 77) for c in run.cameras}
    keypoints, pcc = estimator.estimate(images)
    expected = run.predict_keypoints(run.masks([images[c] for c in run.cameras]))
    np.testing.assert_allclose(keypoints, expected, atol=1e-6)
    assert pcc is None
    with pytest.raises(ValueError, match="expected images of cameras"):
        estimator.estimate({"cam0": images["cam0"]})
    estimator.mask_fn.close()
