"""MCAP recordings (voke.live.sinks.mcap): every message read back equals what was written, every
Foxglove message fits Foxglove's own schema (foxglove-schemas-protobuf's descriptors), the scene
is complete (transforms, calibrations, annotations, metadata), and a recording of ``voke live``
equals its CSV twin value for value."""

from __future__ import annotations

import contextlib

with contextlib.suppress(ImportError):
    # see test_train.py: triton must be loaded before any fixture renders
    import triton  # noqa: F401

import csv
import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from test_train import tiny_run

from voke.cli import main
from voke.geometry import project_world_points
from voke.live.pipeline import Estimate
from voke.live.sinks import open_sink
from voke.live.sinks.mcap import (
    McapSink,
    read_mcap,
    read_mcap_metadata,
    record_message,
    scene_message,
    truth_message,
)
from voke.live.sinks.scene import rig_scene
from voke.sources import GroundTruth
from voke.training import load_run

FRAMES = 6
LAYOUT = Path(__file__).resolve().parents[1] / "examples" / "foxglove-layout.json"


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


def _decode_image(message) -> np.ndarray:
    """The pixels of a ``foxglove.CompressedImage`` (protobuf)."""
    return cv2.imdecode(np.frombuffer(message.data, np.uint8), cv2.IMREAD_UNCHANGED)


def _check_json_against(value, descriptor, where: str) -> None:
    """A JSON message fits a protobuf descriptor of foxglove-schemas-protobuf: every key is a
    field, every value has its field's type (times as Foxglove's JSON ``{sec, nsec}``)."""
    from google.protobuf.descriptor import FieldDescriptor as F

    if descriptor.full_name in ("google.protobuf.Timestamp", "google.protobuf.Duration"):
        assert isinstance(value, dict) and set(value) == {"sec", "nsec"}, where
        assert all(isinstance(v, int) for v in value.values()), where
        return
    assert isinstance(value, dict), where
    unknown = set(value) - set(descriptor.fields_by_name)
    assert not unknown, f"{where}: fields {unknown} are not in {descriptor.full_name}"
    for name, item in value.items():
        field = descriptor.fields_by_name[name]
        items = item if field.is_repeated else [item]
        assert isinstance(items, list), f"{where}.{name}"
        for i, v in enumerate(items):
            at = f"{where}.{name}[{i}]"
            if field.type == F.TYPE_MESSAGE:
                _check_json_against(v, field.message_type, at)
            elif field.type == F.TYPE_ENUM:
                assert v in {e.number for e in field.enum_type.values}, at
            elif field.type in (F.TYPE_DOUBLE, F.TYPE_FLOAT):
                assert isinstance(v, int | float) and not isinstance(v, bool), at
            elif field.type == F.TYPE_BOOL:
                assert isinstance(v, bool), at
            elif field.type == F.TYPE_STRING:
                assert isinstance(v, str), at
            else:
                assert isinstance(v, int) and not isinstance(v, bool), at


def _check_foxglove_messages(path: Path) -> set[str]:
    """Every ``foxglove.*`` message of a recording fits Foxglove's schema; returns the schemas.

    JSON messages are checked field by field against the descriptor of the same name, protobuf
    ones must carry that descriptor (their schema record) and parse with it."""
    import importlib

    from google.protobuf import descriptor_pb2
    from mcap.reader import make_reader

    seen = set()
    with open(path, "rb") as fh:
        for schema, channel, message in make_reader(fh).iter_messages():
            if not schema.name.startswith("foxglove."):
                continue
            name = schema.name.split(".")[1]
            cls = getattr(importlib.import_module(f"foxglove_schemas_protobuf.{name}_pb2"), name)
            if channel.message_encoding == "json":
                assert schema.encoding == "jsonschema"
                _check_json_against(json.loads(message.data), cls.DESCRIPTOR, channel.topic)
            else:
                assert (schema.encoding, channel.message_encoding) == ("protobuf", "protobuf")
                files = descriptor_pb2.FileDescriptorSet.FromString(schema.data)
                expected = descriptor_pb2.FileDescriptorProto()
                cls.DESCRIPTOR.file.CopyToProto(expected)
                assert expected in list(files.file), channel.topic
                parsed = cls.FromString(message.data)
                assert parsed.SerializeToString() == message.data, channel.topic
            seen.add(schema.name)
    return seen


def test_every_message_reads_back_as_written(tmp_path):
    estimates = _estimates(5)
    path = tmp_path / "rec.mcap"
    sink = open_sink(f"mcap+images:{path}", ["p1", "p2", "p3"])
    assert isinstance(sink, McapSink) and sink.wants_images
    for estimate in estimates:
        sink.send(estimate)
    sink.close()
    messages = read_mcap(path)
    # estimate, scene, truth, truth scene, 2 images, 2 masks
    assert len(messages) == sink.messages == 5 * 8
    assert sink.rows == 5
    by_topic = {}
    for topic, schema, log_ns, publish_ns, message in messages:
        by_topic.setdefault(topic, []).append((schema, log_ns, publish_ns, message))
    assert set(by_topic) == {
        "/voke/estimate", "/voke/keypoints", "/voke/truth", "/voke/truth/keypoints",
        "/cam0/image", "/cam1/image", "/cam0/mask", "/cam1/mask",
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
        schema, *_, truth = by_topic["/voke/truth"][i]
        assert schema == "voke.Truth" and truth == truth_message(estimate, ["p1", "p2", "p3"])
        np.testing.assert_array_equal(truth["keypoints"], estimate.truth.keypoints)
        *_, truth_scene = by_topic["/voke/truth/keypoints"][i]
        spheres = truth_scene["entities"][0]["spheres"]
        centres = [[s["pose"]["position"][a] for a in "xyz"] for s in spheres]
        np.testing.assert_array_equal(centres, estimate.truth.keypoints)
        for c, camera in enumerate(("cam0", "cam1")):
            schema, *_, image = by_topic[f"/{camera}/image"][i]
            assert schema == "foxglove.CompressedImage" and image.format == "jpeg"
            assert image.timestamp.ToNanoseconds() == round(estimate.t_capture_s * 1e9)
            decoded = cv2.cvtColor(_decode_image(image), cv2.COLOR_BGR2RGB)
            assert decoded.shape == (48, 64, 3)
            # JPEG is lossy: within a few grey levels of the image
            assert np.abs(decoded.astype(int) - estimate.images[camera]).mean() < 4
            *_, mask = by_topic[f"/{camera}/mask"][i]
            assert mask.format == "png" and mask.frame_id == camera
            np.testing.assert_array_equal(_decode_image(mask) > 0, estimate.masks[c])  # lossless
    assert not (tmp_path / ".rec.mcap.partial").exists()
    assert _check_foxglove_messages(path) == {"foxglove.SceneUpdate", "foxglove.CompressedImage"}


def test_a_recording_with_the_rig_holds_the_whole_foxglove_scene(rig, tmp_path):
    scene = rig_scene(rig, ["cam0", "cam1"], run="runs/wax", robot="waxcast-stripes")
    estimates = _estimates(40)  # 40 estimates at 30 Hz: 1.3 s, so the scene is repeated once
    path = tmp_path / "scene.mcap"
    sink = open_sink(f"mcap+images:{path}", ["p1", "p2", "p3"], scene=scene)
    for estimate in estimates:
        estimate.keypoints = estimate.keypoints * 0.2 + [0, 0, 0.12]  # in front of the cameras
        estimate.truth = GroundTruth(estimate.keypoints + 0.002)
        sink.send(estimate)
    sink.close()
    assert read_mcap_metadata(path) == {
        "voke": {
            "rig": "sim", "cameras": "cam0,cam1", "run": "runs/wax", "robot": "waxcast-stripes",
            "poses": "simulated rig",
        }
    }  # fmt: skip
    by_topic: dict[str, list] = {}
    for topic, schema, log_ns, _, message in read_mcap(path):
        by_topic.setdefault(topic, []).append((schema, log_ns, message))
    views = {view.name: view for view in scene.cameras}
    # transforms and calibrations at the first estimate and a second later
    transforms = by_topic["/tf"]
    assert len(transforms) == 2 * 2
    assert [ns for _, ns, _ in transforms[::2]] == [
        round(estimates[i].t_estimate_s * 1e9) for i in (0, 30)
    ]
    for schema, _, transform in transforms:
        view = views[transform.child_frame_id]
        assert schema == "foxglove.FrameTransform" and transform.parent_frame_id == "base"
        t, q = transform.translation, transform.rotation
        np.testing.assert_allclose([t.x, t.y, t.z], view.T_base_cam[:3, 3])
        from scipy.spatial.transform import Rotation

        R = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()
        np.testing.assert_allclose(R, view.T_base_cam[:3, :3], atol=1e-12)
    for camera, view in views.items():
        calibrations = by_topic[f"/{camera}/calibration"]
        assert len(calibrations) == 2
        schema, _, calibration = calibrations[0]
        assert schema == "foxglove.CameraCalibration" and calibration.frame_id == camera
        assert (calibration.width, calibration.height) == (640, 480)
        np.testing.assert_allclose(np.reshape(calibration.K, (3, 3)), view.intrinsics.K)
        assert calibration.distortion_model == "plumb_bob" and len(calibration.D) == 5
        # the key points and the truth drawn on every image, where the camera sees them
        annotations = by_topic[f"/{camera}/annotations"]
        assert len(annotations) == len(estimates)
        for estimate, (schema, _, drawn) in zip(estimates, annotations):
            assert schema == "foxglove.ImageAnnotations"
            expected = project_world_points(estimate.keypoints, view.T_base_cam, view.intrinsics)
            truth = project_world_points(estimate.truth.keypoints, view.T_base_cam, view.intrinsics)
            circles = [[c.position.x, c.position.y] for c in drawn.circles]
            np.testing.assert_allclose(circles, np.vstack([expected, truth]))
            assert all(0 <= u < 640 and 0 <= v < 480 for u, v in circles)
            assert [c.timestamp.ToNanoseconds() for c in drawn.circles[:1]] == [
                round(estimate.t_capture_s * 1e9)
            ]
            estimate_line, truth_line = drawn.points
            assert len(estimate_line.points) == len(truth_line.points) == 4  # base + 3
            assert estimate_line.outline_color.r > 0.5 and truth_line.outline_color.g > 0.5
    assert _check_foxglove_messages(path) == {
        "foxglove.SceneUpdate", "foxglove.CompressedImage", "foxglove.FrameTransform",
        "foxglove.CameraCalibration", "foxglove.ImageAnnotations",
    }  # fmt: skip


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
    camera_topics = {topic for topic, *_ in messages if topic.startswith("/cam")}
    assert camera_topics == {
        f"/{camera}/{kind}" for camera in ("cam0", "cam1")
        for kind in ("image", "mask", "calibration", "annotations")
    }  # fmt: skip
    masks = [m for topic, _, _, _, m in messages if topic == "/cam0/mask"]
    size = load_run(tiny).preprocess.output_size
    assert len(masks) == FRAMES and _decode_image(masks[0]).shape == (size, size)
    truths = [m for topic, _, _, _, m in messages if topic == "/voke/truth"]
    assert [t["keypoints"] for t in truths] == [m["truth_keypoints"] for m in estimates]
    assert {m.child_frame_id for topic, _, _, _, m in messages if topic == "/tf"} == {
        "cam0",
        "cam1",
    }
    assert read_mcap_metadata(mcap_path)["voke"]["run"] == str(tiny)
    # the layout of examples/ draws topics that a recording has
    layout = json.loads(LAYOUT.read_text())
    drawn = set()
    for config in layout["configById"].values():
        drawn |= set(config.get("topics", {}))
        image_mode = config.get("imageMode", {})
        drawn |= {image_mode.get("imageTopic"), image_mode.get("calibrationTopic")}
        drawn |= set(image_mode.get("annotations", {}))
        drawn |= {config.get("topicPath")} | {
            p["value"].split(".")[0] for p in config.get("paths", [])
        }
    drawn.discard(None)
    assert drawn == {
        "/voke/estimate", "/voke/keypoints", "/voke/truth/keypoints",
        *(f"/{camera}/{kind}" for camera in ("cam0", "cam1")
          for kind in ("image", "calibration", "annotations")),
    }  # fmt: skip
    assert drawn <= {topic for topic, *_ in messages}


def test_voke_record_format_mcap_holds_the_images_and_true_key_points(robot, rig, board, tmp_path):
    from voke.sim.rig import SimRig

    out = tmp_path / "rec.mcap"
    argv = ["record", "--source", "sim", "--robot", "waxcast-stripes", "--rig", "sim",
            "--frames", "3", "--format", "mcap", "--out", str(out)]  # fmt: skip
    assert main(argv) == 0
    messages = read_mcap(out)
    topics = {topic for topic, *_ in messages}
    assert "/voke/estimate" not in topics and "/voke/keypoints" not in topics, "no estimate"
    assert {"/voke/truth", "/voke/truth/keypoints", "/tf", "/cam0/calibration"} <= topics
    truths = [m for topic, _, _, _, m in messages if topic == "/voke/truth"]
    images = [m for topic, _, _, _, m in messages if topic == "/cam0/image"]
    drawn = [m for topic, _, _, _, m in messages if topic == "/cam0/annotations"]
    assert len(truths) == len(images) == len(drawn) == 3
    assert all(len(d.circles) == 3 for d in drawn), "the true key points drawn, no estimate"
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


def test_only_the_recorders_of_the_scene_make_a_session_build_it():
    from voke.live.sinks.registry import sinks_want_scene

    assert sinks_want_scene(["csv:a.csv", "mcap+images:b.mcap"])
    assert sinks_want_scene(["rosbag2:bag"])
    assert not sinks_want_scene(["csv:a.csv", "udp://127.0.0.1:9870", "zmq://127.0.0.1:9871"])
    assert not sinks_want_scene([])
