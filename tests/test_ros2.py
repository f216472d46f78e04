"""ROS 2: the example publisher examples/ros2_publisher.py fed by VOKE's UDP sink, its bag read
back with rosbags."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from voke.live.pipeline import Estimate
from voke.live.sinks import open_sink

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
