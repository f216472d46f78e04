"""MCAP recordings (voke.live.sinks.mcap): every message read back equals what was written, and
a recording of ``voke live`` equals its CSV twin value for value."""

from __future__ import annotations

import contextlib

with contextlib.suppress(ImportError):
    # see test_train.py: triton must be loaded before any fixture renders
    import triton  # noqa: F401

import base64
import csv

import cv2
import numpy as np
import pytest
from test_train import tiny_run

from voke.cli import main
from voke.live.pipeline import Estimate
from voke.live.sinks import open_sink
from voke.live.sinks.mcap import McapSink, read_mcap, record_message, scene_message
from voke.sources import GroundTruth
from voke.training import load_run

FRAMES = 6


@pytest.fixture(scope="module")
def tiny(tmp_path_factory, sim_dataset):
    return tiny_run(tmp_path_factory, sim_dataset)


def _smooth_image(shift: int) -> np.ndarray:
    """A (48, 64, 3) colour ramp (JPEG keeps smooth images within a few grey levels)."""
    x = np.linspace(0, 100, 64)[None, :, None]
    y = np.linspace(0, 30, 48)[:, None, None]
    return np.clip(x + y + shift + np.array([0, 20, 40]), 0, 255).astype(np.uint8)


def _estimates(n: int) -> list[Estimate]:
    rng = np.random.default_rng(3)
    out = []
    for seq in range(n):
        t = 1765601234.0 + seq / 30
        keypoints = rng.normal(0, 0.1, (3, 3))
        out.append(
            Estimate(
                seq=seq, t_capture_s=t, t_estimate_s=t + 0.004, keypoints=keypoints,
                pcc=rng.normal(0, 1, (3, 2)), stage_ms={"preprocess": 1.25, "inference": 1.8},
                truth=GroundTruth(keypoints=keypoints + 0.001), index=seq, time_s=seq / 30,
                images={"cam0": _smooth_image(seq), "cam1": _smooth_image(seq + 60)},
                masks=rng.random((2, 32, 32)) > 0.5,
            )
        )  # fmt: skip
    return out


def _decode_image(message: dict) -> np.ndarray:
    data = np.frombuffer(base64.b64decode(message["data"]), np.uint8)
    return cv2.imdecode(data, cv2.IMREAD_UNCHANGED)


def test_every_message_reads_back_as_written(tmp_path):
    estimates = _estimates(5)
    path = tmp_path / "rec.mcap"
    sink = open_sink(f"mcap+images:{path}", ["p1", "p2", "p3"])
    assert isinstance(sink, McapSink) and sink.wants_images
    for estimate in estimates:
        sink.send(estimate)
    sink.close()
    messages = read_mcap(path)
    assert len(messages) == sink.messages == 5 * 6  # estimate, scene, 2 images, 2 masks
    assert sink.rows == 5
    by_topic = {}
    for topic, schema, log_ns, publish_ns, message in messages:
        by_topic.setdefault(topic, []).append((schema, log_ns, publish_ns, message))
    assert set(by_topic) == {
        "/voke/estimate", "/voke/keypoints", "/cam0/image", "/cam1/image", "/cam0/mask",
        "/cam1/mask",
    }  # fmt: skip
    for i, estimate in enumerate(estimates):
        schema, log_ns, publish_ns, message = by_topic["/voke/estimate"][i]
        assert schema == "voke.Estimate" and message == record_message(estimate, ["p1", "p2", "p3"])
        assert (log_ns, publish_ns) == (
            round(estimate.t_estimate_s * 1e9),
            round(estimate.t_capture_s * 1e9),
        )
        np.testing.assert_array_equal(message["keypoints"], estimate.keypoints)
        schema, *_, scene = by_topic["/voke/keypoints"][i]
        assert schema == "foxglove.SceneUpdate" and scene == scene_message(estimate)
        spheres = scene["entities"][0]["spheres"]
        centres = [[s["pose"]["position"][a] for a in "xyz"] for s in spheres]
        np.testing.assert_array_equal(centres, estimate.keypoints)
        for c, camera in enumerate(("cam0", "cam1")):
            schema, *_, image = by_topic[f"/{camera}/image"][i]
            assert schema == "foxglove.CompressedImage" and image["format"] == "jpeg"
            decoded = cv2.cvtColor(_decode_image(image), cv2.COLOR_BGR2RGB)
            assert decoded.shape == (48, 64, 3)
            # JPEG is lossy: within a few grey levels of the image
            assert np.abs(decoded.astype(int) - estimate.images[camera]).mean() < 4
            *_, mask = by_topic[f"/{camera}/mask"][i]
            assert mask["format"] == "png" and mask["frame_id"] == camera
            np.testing.assert_array_equal(_decode_image(mask) > 0, estimate.masks[c])  # lossless
    assert not (tmp_path / ".rec.mcap.partial").exists()


def test_an_existing_file_is_refused(tmp_path):
    (tmp_path / "x.mcap").write_bytes(b"old")
    with pytest.raises(FileExistsError, match="x.mcap: exists"):
        open_sink(f"mcap:{tmp_path / 'x.mcap'}")
    with pytest.raises(ValueError, match="expected mcap:PATH"):
        open_sink("mcap:")


def _float(cell: str) -> float:
    return float("nan") if cell == "" else float(cell)


def test_voke_live_mcap_equals_its_csv_twin(tiny, sim_dataset, tmp_path):
    csv_path, mcap_path = tmp_path / "live.csv", tmp_path / "live.mcap"
    argv = ["live", "--run", str(tiny), "--source", f"dataset:{sim_dataset}", "--frames",
            str(FRAMES), "--backend", "torch", "--sink", f"csv:{csv_path}",
            "--sink", f"mcap+images:{mcap_path}"]  # fmt: skip
    assert main(argv) == 0
    with csv_path.open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    messages = read_mcap(mcap_path)
    estimates = [m for topic, _, _, _, m in messages if topic == "/voke/estimate"]
    assert len(rows) == len(estimates) == FRAMES
    names = estimates[0]["names"]
    assert names == ["p1", "p2", "p3"]
    for row, message in zip(rows, estimates):
        assert int(row["seq"]) == message["seq"]
        assert float(row["t_capture"]) == message["t_capture"]  # repr round trip: exact
        assert float(row["t_estimate"]) == message["t_estimate"]
        assert row["latency_ms"] == f"{message['latency_ms']:.3f}"
        assert row["preprocess_ms"] == f"{message['stage_ms']['preprocess']:.3f}"
        assert row["inference_ms"] == f"{message['stage_ms']['inference']:.3f}"
        assert int(row["index"]) == message["index"]
        assert _float(row["time_s"]) == message["time_s"]
        csv_keypoints = [[float(row[f"{n}_{a}"]) for a in "xyz"] for n in names]
        assert csv_keypoints == message["keypoints"]
        csv_truth = [[float(row[f"true_{n}_{a}"]) for a in "xyz"] for n in names]
        assert csv_truth == message["truth_keypoints"]
    image_topics = {topic for topic, *_ in messages if topic.startswith("/cam")}
    assert image_topics == {"/cam0/image", "/cam1/image", "/cam0/mask", "/cam1/mask"}
    masks = [m for topic, _, _, _, m in messages if topic == "/cam0/mask"]
    size = load_run(tiny).preprocess.output_size
    assert len(masks) == FRAMES and _decode_image(masks[0]).shape == (size, size)


def test_voke_record_format_mcap_holds_the_images_and_true_key_points(robot, rig, board, tmp_path):
    from voke.sim.rig import SimRig

    out = tmp_path / "rec.mcap"
    argv = ["record", "--source", "sim", "--robot", "waxcast-stripes", "--rig", "sim",
            "--frames", "3", "--format", "mcap", "--out", str(out)]  # fmt: skip
    assert main(argv) == 0
    messages = read_mcap(out)
    truths = [m for topic, _, _, _, m in messages if topic == "/voke/estimate"]
    images = [m for topic, _, _, _, m in messages if topic == "/cam0/image"]
    assert len(truths) == len(images) == 3
    sim = SimRig(robot, rig, board)
    try:
        for truth, image in zip(truths, images):
            frame = sim.render(truth["time_s"])
            np.testing.assert_allclose(truth["keypoints"], frame.keypoints, atol=1e-12)
            decoded = cv2.cvtColor(_decode_image(image), cv2.COLOR_BGR2RGB)
            assert np.abs(decoded.astype(int) - frame.images["cam0"]).mean() < 4
    finally:
        sim.close()
    assert main([*argv[:-1], str(tmp_path / "again.mcap"), "--qtm", "localhost"]) == 2
