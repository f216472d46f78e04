r"""A ROS 2 publisher for VOKE's UDP output: each estimate as standard ROS 2 messages.

    voke live --run runs/wax --source uvc:0,1 --sink udp://127.0.0.1:9870 &
    python examples/ros2_publisher.py --udp 127.0.0.1:9870              # publishes with rclpy
    python examples/ros2_publisher.py --udp 127.0.0.1:9870 --bag keypoints-bag  # no ROS needed

It receives the JSON datagrams of ``voke live --sink udp://HOST:PORT`` (one per estimate: ``seq``,
``t_capture``, ``t_estimate``, ``keypoints`` in metres in the robot's base frame) and turns each
into ``geometry_msgs/msg/PoseArray`` on ``/voke/keypoints`` (one pose per key point, frame
``base``, stamped with the capture time) and ``geometry_msgs/msg/PointStamped`` on
``/voke/tip``. The messages are built and serialised (CDR, ROS 2's wire format) with the pure
Python ``rosbags`` package (``pip install 'voke[ros2]'``). With a sourced ROS 2 installation they
are published through ``rclpy``; with ``--bag DIR`` they go into a rosbag2 instead, which
``ros2 bag play DIR`` publishes later. It stops after ``--count`` estimates or when no datagram
came for ``--idle-timeout`` seconds.
"""

from __future__ import annotations

import argparse
import importlib
import json
import socket
from pathlib import Path
from typing import Any, Protocol

from rosbags.rosbag2 import Writer
from rosbags.typesys import Stores, get_typestore
from rosbags.typesys.store import Typestore

KEYPOINTS_TOPIC = "/voke/keypoints"
TIP_TOPIC = "/voke/tip"
POSE_ARRAY = "geometry_msgs/msg/PoseArray"
POINT_STAMPED = "geometry_msgs/msg/PointStamped"
#: the messages above are the same in every ROS 2 release since Humble
TYPESTORE = get_typestore(Stores.ROS2_HUMBLE)


class Publisher(Protocol):
    """Where serialised messages go: a ROS 2 node or a bag."""

    def publish(self, topic: str, msgtype: str, stamp_ns: int, cdr: bytes) -> None:
        """Send one CDR-serialised message of type ``msgtype`` on ``topic``."""
        ...

    def close(self) -> None:
        """Release the node or finish the bag."""
        ...


def ros_messages(estimate: dict[str, Any], typestore: Typestore) -> dict[str, Any]:
    """``{topic: ROS 2 message}`` of one of VOKE's UDP estimates.

    Args:
        estimate: the decoded JSON datagram (``t_capture`` in seconds of Unix time,
            ``keypoints`` (K, 3) metres, base frame).
        typestore: the ROS 2 message types.
    """
    types = typestore.types
    stamp_ns = round(float(estimate["t_capture"]) * 1e9)
    stamp = types["builtin_interfaces/msg/Time"](
        sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000
    )
    header = types["std_msgs/msg/Header"](stamp=stamp, frame_id="base")
    point, pose = types["geometry_msgs/msg/Point"], types["geometry_msgs/msg/Pose"]
    identity = types["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)
    points = [point(x=float(x), y=float(y), z=float(z)) for x, y, z in estimate["keypoints"]]
    poses = [pose(position=p, orientation=identity) for p in points]
    return {
        KEYPOINTS_TOPIC: types[POSE_ARRAY](header=header, poses=poses),
        TIP_TOPIC: types[POINT_STAMPED](header=header, point=points[-1]),
    }


class BagPublisher:
    """Writes the messages into a new rosbag2 folder (``ros2 bag play DIR`` publishes it)."""

    def __init__(self, path: Path, typestore: Typestore) -> None:
        self.typestore = typestore
        self.writer = Writer(path, version=8)
        self.writer.open()
        self.connections: dict[str, Any] = {}

    def publish(self, topic: str, msgtype: str, stamp_ns: int, cdr: bytes) -> None:
        if topic not in self.connections:
            self.connections[topic] = self.writer.add_connection(
                topic, msgtype, typestore=self.typestore
            )
        self.writer.write(self.connections[topic], stamp_ns, cdr)

    def close(self) -> None:
        self.writer.close()


class RclpyPublisher:
    """Publishes the serialised messages from a ROS 2 node (needs a sourced ROS 2)."""

    def __init__(self, node_name: str) -> None:
        # imported by name: rclpy and the message packages come with ROS 2, not from PyPI
        try:
            self.rclpy = importlib.import_module("rclpy")
        except ImportError:
            raise SystemExit(
                "rclpy not found: source your ROS 2 set-up, or pass --bag DIR"
            ) from None
        self.rclpy.init()
        self.node = self.rclpy.create_node(node_name)
        self.publishers: dict[str, Any] = {}

    def publish(self, topic: str, msgtype: str, stamp_ns: int, cdr: bytes) -> None:
        if topic not in self.publishers:
            package, _, name = msgtype.split("/")
            message_class = getattr(importlib.import_module(f"{package}.msg"), name)
            self.publishers[topic] = self.node.create_publisher(message_class, topic, 10)
        self.publishers[topic].publish(cdr)  # rclpy publishes serialised bytes as they are

    def close(self) -> None:
        self.node.destroy_node()
        self.rclpy.shutdown()


def bind_udp(address: str) -> socket.socket:
    """A UDP socket bound to ``HOST:PORT`` (port 0: any free port)."""
    host, _, port = address.rpartition(":")
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind((host, int(port)))
    return sock


def relay(
    sock: socket.socket, publisher: Publisher, count: int | None, idle_timeout_s: float
) -> int:
    """Publish every estimate that arrives on ``sock``; returns how many were published."""
    sock.settimeout(idle_timeout_s)
    published = 0
    while count is None or published < count:
        try:
            datagram, _ = sock.recvfrom(65536)
        except TimeoutError:
            break
        estimate = json.loads(datagram)
        stamp_ns = round(float(estimate["t_capture"]) * 1e9)
        for topic, message in ros_messages(estimate, TYPESTORE).items():
            cdr = TYPESTORE.serialize_cdr(message, message.__msgtype__)
            publisher.publish(topic, message.__msgtype__, stamp_ns, bytes(cdr))
        published += 1
    return published


def main() -> None:
    """Receive VOKE's UDP estimates and publish them (rclpy) or write them (--bag)."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--udp", default="127.0.0.1:9870", help="HOST:PORT of voke's UDP sink")
    parser.add_argument("--bag", type=Path, help="write a rosbag2 folder instead of publishing")
    parser.add_argument("--count", type=int, help="stop after this many estimates")
    parser.add_argument("--idle-timeout", type=float, default=10.0, help="seconds (default: 10)")
    args = parser.parse_args()

    publisher: Publisher = (
        BagPublisher(args.bag, TYPESTORE) if args.bag else RclpyPublisher("voke_publisher")
    )
    sock = bind_udp(args.udp)
    host, port = sock.getsockname()
    print(f"listening on {host}:{port}", flush=True)
    try:
        published = relay(sock, publisher, args.count, args.idle_timeout)
    finally:
        sock.close()
        publisher.close()
    where = args.bag if args.bag else "ROS 2"
    print(f"{published} estimates published to {where} ({KEYPOINTS_TOPIC}, {TIP_TOPIC})")


if __name__ == "__main__":
    main()
