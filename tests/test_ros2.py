"""ROS 2: the rosbag2 recorder (voke.live.sinks.rosbag2) and `voke record --format rosbag2` read
back with rosbags, a `voke live` bag equal to its CSV twin value for value, and the example
publisher examples/ros2_publisher.py fed by VOKE's UDP sink."""

from __future__ import annotations

import contextlib

with contextlib.suppress(ImportError):
    # see test_train.py: triton must be loaded before any fixture renders
    import triton  # noqa: F401

import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from test_train import tiny_run

from voke.cli import main
from voke.errors import ConfigError
from voke.live.pipeline import Estimate
from voke.live.sinks import open_sink
from voke.live.sinks.mcap import record_message
from voke.live.sinks.rosbag2 import read_rosbag2
from voke.live.sinks.scene import rig_scene
from voke.sources import GroundTruth

REPO = Path(__file__).resolve().parents[1]
PUBLISHER = REPO / "examples" / "ros2_publisher.py"


def _estimates(n: int) -> list[Estimate]:
    rng = np.random.default_rng(7)
    return [
        Estimate(
            seq=i,
            t_capture_s=1_765_601_234.5 + i / 30,
            t_estimate_s=1_765_601_234.5 + i / 30 + 0.004,
            keypoints=rng.normal(0, 0.05, (3, 3)) + [0, 0, 0.1],
        )
        for i in range(n)
    ]


@pytest.fixture(scope="module")
def tiny(tmp_path_factory, sim_dataset):
    return tiny_run(tmp_path_factory, sim_dataset)


def _by_topic(path: Path) -> dict[str, list]:
    by_topic: dict[str, list] = {}
    for topic, msgtype, time_ns, message in read_rosbag2(path):
        by_topic.setdefault(topic, []).append((msgtype, time_ns, message))
    return by_topic


def _stamp_ns(message) -> int:
    return message.header.stamp.sec * 10**9 + message.header.stamp.nanosec


def _positions(pose_array) -> list[list[float]]:
    return [[p.position.x, p.position.y, p.position.z] for p in pose_array.poses]


def _images(seq: int) -> dict[str, np.ndarray]:
    x = np.linspace(0, 100, 64)[None, :, None] + seq
    return {
        c: np.clip(x + np.zeros((48, 64, 3)), 0, 255).astype(np.uint8) for c in ("cam0", "cam1")
    }


def test_a_bag_holds_standard_messages_that_read_back_as_written(rig, tmp_path):
    scene = rig_scene(rig, ["cam0", "cam1"], run="runs/wax", robot="waxcast-stripes")
    estimates = _estimates(40)  # 1.3 s at 30 Hz: transforms and camera infos twice
    truth = np.array(estimates[0].keypoints)
    truth[1] = np.nan  # a hidden marker
    for estimate in estimates:
        estimate.truth = GroundTruth(truth)
    path = tmp_path / "bag"
    sink = open_sink(f"rosbag2:{path}", ["p1", "p2", "p3"], scene=scene)
    for estimate in estimates:
        sink.send(estimate)
    sink.close()
    assert not (tmp_path / ".bag.partial").exists() and (path / "bag.db3").is_file()
    info = yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["version"] == 8 and info["storage_identifier"] == "sqlite3"
    assert info["custom_data"] == {
        "voke.rig": "sim", "voke.cameras": "cam0,cam1", "voke.run": "runs/wax",
        "voke.robot": "waxcast-stripes", "voke.poses": "simulated rig", "voke.keypoints": "p1,p2,p3",
    }  # fmt: skip
    by_topic = _by_topic(path)
    assert {topic: {t for t, _, _ in m} for topic, m in by_topic.items()} == {
        "/voke/keypoints": {"geometry_msgs/msg/PoseArray"},
        "/voke/truth/keypoints": {"geometry_msgs/msg/PoseArray"},
        "/voke/estimate": {"std_msgs/msg/String"},
        "/tf": {"tf2_msgs/msg/TFMessage"},
        "/cam0/camera_info": {"sensor_msgs/msg/CameraInfo"},
        "/cam1/camera_info": {"sensor_msgs/msg/CameraInfo"},
    }
    for estimate, (_, time_ns, poses), (_, _, text), (_, _, true) in zip(
        estimates, by_topic["/voke/keypoints"], by_topic["/voke/estimate"],
        by_topic["/voke/truth/keypoints"], strict=True,
    ):  # fmt: skip
        assert time_ns == round(estimate.t_estimate_s * 1e9)
        assert _stamp_ns(poses) == _stamp_ns(true) == round(estimate.t_capture_s * 1e9)
        assert poses.header.frame_id == "base"
        np.testing.assert_array_equal(_positions(poses), estimate.keypoints)
        np.testing.assert_array_equal(_positions(true), truth)  # NaN where unknown
        assert json.loads(text.data) == json.loads(
            json.dumps(record_message(estimate, ["p1", "p2", "p3"]))
        )
    views = {view.name: view for view in scene.cameras}
    transforms = by_topic["/tf"]
    assert [ns for _, ns, _ in transforms] == [
        round(estimates[i].t_estimate_s * 1e9) for i in (0, 30)
    ]
    from scipy.spatial.transform import Rotation

    for transform in transforms[0][2].transforms:
        view = views[transform.child_frame_id]
        assert transform.header.frame_id == "base"
        t, q = transform.transform.translation, transform.transform.rotation
        np.testing.assert_allclose([t.x, t.y, t.z], view.T_base_cam[:3, 3])
        R = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()
        np.testing.assert_allclose(R, view.T_base_cam[:3, :3], atol=1e-12)
    _, _, info0 = by_topic["/cam0/camera_info"][0]
    assert (info0.width, info0.height, info0.header.frame_id) == (640, 480, "cam0")
    np.testing.assert_allclose(info0.k.reshape(3, 3), views["cam0"].intrinsics.K)
    assert info0.distortion_model == "plumb_bob" and len(info0.d) == 5


def test_a_bag_with_images_has_a_camera_info_beside_every_image(rig, tmp_path):
    import cv2

    scene = rig_scene(rig, ["cam0", "cam1"])
    path = tmp_path / "images-bag"
    sink = open_sink(f"rosbag2+images:{path}", scene=scene)
    estimates = _estimates(3)
    for estimate in estimates:
        estimate.images = _images(estimate.seq)
        estimate.masks = np.random.default_rng(estimate.seq).random((2, 16, 16)) > 0.5
        sink.send(estimate)
    sink.close()
    by_topic = _by_topic(path)
    for c, camera in enumerate(("cam0", "cam1")):
        images = by_topic[f"/{camera}/image/compressed"]
        infos = by_topic[f"/{camera}/camera_info"]
        masks = by_topic[f"/{camera}/mask/compressed"]
        assert len(images) == len(infos) == len(masks) == 3
        for estimate, (msgtype, _, image), (_, _, info), (_, _, mask) in zip(
            estimates, images, infos, masks, strict=True
        ):
            assert msgtype == "sensor_msgs/msg/CompressedImage"
            assert image.format == "rgb8; jpeg compressed bgr8" and mask.format.startswith("mono8")
            assert _stamp_ns(image) == _stamp_ns(info) == round(estimate.t_capture_s * 1e9)
            decoded = cv2.cvtColor(cv2.imdecode(image.data, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
            assert np.abs(decoded.astype(int) - estimate.images[camera]).mean() < 4
            np.testing.assert_array_equal(
                cv2.imdecode(mask.data, cv2.IMREAD_UNCHANGED) > 0, estimate.masks[c]
            )


def test_a_bag_is_never_written_over_something_else(tmp_path):
    (tmp_path / "taken").mkdir()
    with pytest.raises(FileExistsError, match="taken: exists"):
        open_sink(f"rosbag2:{tmp_path / 'taken'}")
    with pytest.raises(ValueError, match="is not a rosbag2 folder; it is never replaced"):
        open_sink(f"rosbag2:{tmp_path / 'taken'}", overwrite=True)
    with pytest.raises(FileNotFoundError, match="does not exist; create it first"):
        open_sink(f"rosbag2:{tmp_path / 'missing' / 'bag'}")
    with pytest.raises(ValueError, match="expected rosbag2:DIR"):
        open_sink("rosbag2:")
    first = open_sink(f"rosbag2:{tmp_path / 'bag'}")
    first.send(_estimates(1)[0])
    first.close()
    replaced = open_sink(f"rosbag2:{tmp_path / 'bag'}", overwrite=True)
    for estimate in _estimates(2):
        replaced.send(estimate)
    replaced.close()
    assert len(_by_topic(tmp_path / "bag")["/voke/keypoints"]) == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bag", "taken"]
    unfinished = open_sink(f"rosbag2:{tmp_path / 'new'}")
    unfinished.discard()
    assert not (tmp_path / "new").exists() and not (tmp_path / ".new.partial").exists()


def test_without_rosbags_the_error_says_how_to_install_it(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "rosbags.typesys", None)  # import fails
    with pytest.raises(ConfigError, match=r"pip install 'voke\[ros2\]'"):
        open_sink(f"rosbag2:{tmp_path / 'bag'}")
    assert not (tmp_path / "bag").exists()


def _float(cell: str) -> float:
    return float("nan") if cell == "" else float(cell)


def test_voke_live_rosbag2_equals_its_csv_twin(tiny, sim_dataset, tmp_path):
    csv_path, bag = tmp_path / "live.csv", tmp_path / "live-bag"
    argv = ["live", "--run", str(tiny), "--source", f"dataset:{sim_dataset}", "--frames", "5",
            "--backend", "torch", "--sink", f"csv:{csv_path}", "--sink", f"rosbag2:{bag}"]  # fmt: skip
    assert main(argv) == 0
    with csv_path.open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    by_topic = _by_topic(bag)
    names = ["p1", "p2", "p3"]
    assert len(rows) == len(by_topic["/voke/keypoints"]) == len(by_topic["/voke/estimate"]) == 5
    for row, (_, time_ns, poses), (_, _, text), (_, _, true) in zip(
        rows, by_topic["/voke/keypoints"], by_topic["/voke/estimate"],
        by_topic["/voke/truth/keypoints"], strict=True,
    ):  # fmt: skip
        assert time_ns == round(float(row["t_estimate"]) * 1e9)
        assert _stamp_ns(poses) == round(float(row["t_capture"]) * 1e9)
        assert _positions(poses) == [[float(row[f"{n}_{a}"]) for a in "xyz"] for n in names]
        assert _positions(true) == [[float(row[f"true_{n}_{a}"]) for a in "xyz"] for n in names]
        message = json.loads(text.data)
        assert float(row["t_capture"]) == message["t_capture"]  # repr round trip: exact
        assert float(row["t_estimate"]) == message["t_estimate"]
        assert row["latency_ms"] == f"{message['latency_ms']:.3f}"
        assert row["preprocess_ms"] == f"{message['stage_ms']['preprocess']:.3f}"
        assert int(row["seq"]) == message["seq"] and int(row["index"]) == message["index"]
        assert _float(row["time_s"]) == message["time_s"]
    assert {t.child_frame_id for _, _, m in by_topic["/tf"] for t in m.transforms} == {
        "cam0",
        "cam1",
    }


def test_voke_record_format_rosbag2_holds_the_images_and_true_key_points(
    robot, rig, board, tmp_path
):
    import cv2

    from voke.sim.rig import SimRig

    out = tmp_path / "rec-bag"
    argv = ["record", "--source", "sim", "--robot", "waxcast-stripes", "--rig", "sim",
            "--frames", "3", "--format", "rosbag2", "--out", str(out)]  # fmt: skip
    assert main(argv) == 0
    by_topic = _by_topic(out)
    assert "/voke/keypoints" not in by_topic and "/voke/estimate" not in by_topic
    truths = by_topic["/voke/truth/keypoints"]
    images = by_topic["/cam0/image/compressed"]
    assert len(truths) == len(images) == len(by_topic["/cam0/camera_info"]) == 3
    for (_, _, truth), (_, _, image) in zip(truths, images, strict=True):
        assert _stamp_ns(truth) == _stamp_ns(image)
        assert cv2.imdecode(image.data, cv2.IMREAD_COLOR).shape == (480, 640, 3)
    sim = SimRig(robot, rig, board)
    try:  # the first pair is the simulation at time 0
        frame = sim.render(0.0)
        np.testing.assert_allclose(_positions(truths[0][2]), frame.keypoints, atol=1e-12)
        decoded = cv2.imdecode(images[0][2].data, cv2.IMREAD_COLOR)
        assert (
            np.abs(
                cv2.cvtColor(decoded, cv2.COLOR_BGR2RGB).astype(int) - frame.images["cam0"]
            ).mean()
            < 4
        )
    finally:
        sim.close()
    assert main([*argv[:-1], str(out)]) == 2, "an existing bag is refused"


def _read_bag(path: Path) -> dict[str, list]:
    from rosbags.highlevel import AnyReader

    by_topic: dict[str, list] = {}
    with AnyReader([path]) as reader:
        for connection, timestamp, raw in reader.messages():
            message = reader.deserialize(raw, connection.msgtype)
            by_topic.setdefault(connection.topic, []).append(
                (connection.msgtype, timestamp, message)
            )
    return by_topic


def test_the_publisher_example_turns_udp_estimates_into_ros2_messages(tmp_path):
    bag = tmp_path / "bag"
    estimates = _estimates(4)
    command = [sys.executable, str(PUBLISHER), "--udp", "127.0.0.1:0", "--bag", str(bag)]
    with subprocess.Popen(
        [*command, "--count", str(len(estimates)), "--idle-timeout", "30"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path,
    ) as example:  # fmt: skip
        first = example.stdout.readline()
        assert first.startswith("listening on 127.0.0.1:"), example.stderr.read()
        sink = open_sink(f"udp://127.0.0.1:{first.split(':')[-1].strip()}")
        for estimate in estimates:  # VOKE's own UDP sink sends the datagrams
            sink.send(estimate)
        sink.close()
        out, err = example.communicate(timeout=60)
    assert example.returncode == 0, err
    assert out.strip() == f"4 estimates published to {bag} (/voke/keypoints, /voke/tip)"
    by_topic = _read_bag(bag)
    assert set(by_topic) == {"/voke/keypoints", "/voke/tip"}
    for estimate, (msgtype, timestamp, poses), (tip_type, _, tip) in zip(
        estimates, by_topic["/voke/keypoints"], by_topic["/voke/tip"], strict=True
    ):
        assert (msgtype, tip_type) == (
            "geometry_msgs/msg/PoseArray",
            "geometry_msgs/msg/PointStamped",
        )
        stamp_ns = round(estimate.t_capture_s * 1e9)
        assert timestamp == stamp_ns
        assert poses.header.stamp.sec * 10**9 + poses.header.stamp.nanosec == stamp_ns
        assert poses.header.frame_id == tip.header.frame_id == "base"
        positions = [[p.position.x, p.position.y, p.position.z] for p in poses.poses]
        np.testing.assert_array_equal(positions, estimate.keypoints)  # float64 all the way
        assert all(p.orientation.w == 1.0 for p in poses.poses)
        np.testing.assert_array_equal(
            [tip.point.x, tip.point.y, tip.point.z], estimate.keypoints[-1]
        )


def test_the_publisher_example_without_ros_says_what_to_do(tmp_path):
    pytest.importorskip("rosbags")
    done = subprocess.run(
        [sys.executable, str(PUBLISHER), "--udp", "127.0.0.1:0", "--count", "1"],
        capture_output=True, text=True, timeout=60, cwd=tmp_path,
    )  # fmt: skip
    if done.returncode == 0:
        pytest.skip("rclpy is installed here: the example published to ROS 2")
    assert "rclpy not found: source your ROS 2 set-up, or pass --bag DIR" in done.stderr
    assert "Traceback" not in done.stderr
