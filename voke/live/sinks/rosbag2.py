"""ROS 2 bags of the live estimates: standard messages that ROS 2's tools play and RViz draws.

``--sink rosbag2:DIR`` (estimates) or ``--sink rosbag2+images:DIR`` (also every camera's image
as JPEG and its mask as PNG), and ``voke record --format rosbag2``. The folder is a rosbag2
(format version 8, SQLite storage, CDR messages), written by the pure-Python ``rosbags``
package (``pip install 'voke[ros2]'``; no ROS installation needed) inside a hidden
``.DIR.partial`` folder beside it and moved into place when the sink closes. Topics:

* ``/voke/keypoints`` (``geometry_msgs/msg/PoseArray``): one pose per key point, its position
  in metres, identity orientation, frame ``base``; ``/voke/truth/keypoints`` the same of the
  ground truth (NaN where unknown) when the source knows it.
* ``/voke/estimate`` (``std_msgs/msg/String``): the MCAP recorder's ``/voke/estimate`` JSON
  (:func:`voke.live.sinks.mcap.record_message`: latency, stage times, PCC, the refinement's
  residuals and ``doubtful``, novelty), for what no standard message holds.
* ``/tf`` (``tf2_msgs/msg/TFMessage``): ``base`` -> ``<camera>`` for every camera with a pose,
  and ``/<camera>/camera_info`` (``sensor_msgs/msg/CameraInfo``), at the first estimate and then
  once a second (with images: a camera info with every image, as image pipelines expect).
* with images: ``/<camera>/image/compressed`` and ``/<camera>/mask/compressed``
  (``sensor_msgs/msg/CompressedImage``, ``jpeg`` and ``png``).

Every header is stamped with the capture time, every message's bag time is the estimate time
(nanoseconds of Unix time), as MCAP's publish and log times. The bag's ``custom_data`` holds
the scene's metadata (run, rig, robot, cameras, where the poses come from) and the key point
names. The message definitions are ROS 2 Humble's; these types are the same in every later
release.
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from voke.errors import ConfigError
from voke.live.sinks.base import SinkOptions, encode_image, partial_path

if TYPE_CHECKING:
    from voke.live.pipeline import Estimate
    from voke.live.sinks.scene import CameraView, RecordingScene

KEYPOINTS_TOPIC = "/voke/keypoints"
TRUTH_TOPIC = "/voke/truth/keypoints"
ESTIMATE_TOPIC = "/voke/estimate"
TF_TOPIC = "/tf"
#: Transforms and camera infos without images are repeated this often (bag time, seconds).
SCENE_EVERY_S = 1.0
#: ``sensor_msgs/CompressedImage.format`` of the images and masks (the image_transport form).
IMAGE_FORMAT = "rgb8; jpeg compressed bgr8"
MASK_FORMAT = "mono8; png compressed mono8"
POSE_ARRAY = "geometry_msgs/msg/PoseArray"


def typestore() -> Any:
    """ROS 2 Humble's message types (``rosbags``).

    Raises:
        ConfigError: ``rosbags`` is not installed (the message says how to install it).
    """
    try:
        from rosbags.typesys import Stores, get_typestore
    except ImportError as err:
        raise ConfigError("ROS 2 bags need the rosbags package: pip install 'voke[ros2]'") from err
    return get_typestore(Stores.ROS2_HUMBLE)


def _ns(t_s: float) -> int:
    return int(round(t_s * 1e9))


def header(types: Any, t_s: float, frame_id: str) -> Any:
    """``std_msgs/msg/Header`` stamped ``t_s`` (Unix seconds)."""
    ns = _ns(t_s)
    stamp = types["builtin_interfaces/msg/Time"](
        sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000
    )
    return types["std_msgs/msg/Header"](stamp=stamp, frame_id=frame_id)


def pose_array(types: Any, keypoints: np.ndarray, t_s: float) -> Any:
    """``geometry_msgs/msg/PoseArray`` of key points (K, 3), metres, frame ``base``."""
    point, pose = types["geometry_msgs/msg/Point"], types["geometry_msgs/msg/Pose"]
    identity = types["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)
    poses = [
        pose(position=point(x=float(x), y=float(y), z=float(z)), orientation=identity)
        for x, y, z in np.asarray(keypoints, float)
    ]
    return types[POSE_ARRAY](header=header(types, t_s, "base"), poses=poses)


def tf_message(types: Any, views: Sequence[CameraView], t_s: float) -> Any:
    """``tf2_msgs/msg/TFMessage``: ``base`` -> each camera at its pose ``T_base_cam``."""
    from scipy.spatial.transform import Rotation

    transforms = []
    for view in views:
        x, y, z, w = Rotation.from_matrix(view.T_base_cam[:3, :3]).as_quat()
        tx, ty, tz = (float(v) for v in view.T_base_cam[:3, 3])
        transform = types["geometry_msgs/msg/Transform"](
            translation=types["geometry_msgs/msg/Vector3"](x=tx, y=ty, z=tz),
            rotation=types["geometry_msgs/msg/Quaternion"](
                x=float(x), y=float(y), z=float(z), w=float(w)
            ),
        )
        transforms.append(
            types["geometry_msgs/msg/TransformStamped"](
                header=header(types, t_s, "base"), child_frame_id=view.name, transform=transform
            )
        )
    return types["tf2_msgs/msg/TFMessage"](transforms=transforms)


def camera_info(types: Any, view: CameraView, t_s: float) -> Any:
    """``sensor_msgs/msg/CameraInfo`` of a camera (frame ``view.name``), unrectified.

    The distortion as :meth:`CameraView.distortion` names it; ``P`` is ``[K | 0]``.
    """
    intr = view.intrinsics
    model, dist = view.distortion()
    roi = types["sensor_msgs/msg/RegionOfInterest"](
        x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
    )
    return types["sensor_msgs/msg/CameraInfo"](
        header=header(types, t_s, view.name),
        height=intr.height,
        width=intr.width,
        distortion_model=model,
        d=np.array(dist, dtype=np.float64),
        k=intr.K.ravel().astype(np.float64),
        r=np.eye(3).ravel(),
        p=np.hstack([intr.K, np.zeros((3, 1))]).ravel().astype(np.float64),
        binning_x=0,
        binning_y=0,
        roi=roi,
    )


def compressed_image(types: Any, data: bytes, fmt: str, t_s: float, frame_id: str) -> Any:
    """``sensor_msgs/msg/CompressedImage`` of encoded bytes."""
    return types["sensor_msgs/msg/CompressedImage"](
        header=header(types, t_s, frame_id), format=fmt, data=np.frombuffer(data, np.uint8)
    )


def check_bag_path(path: str | os.PathLike, overwrite: bool, label: str = "") -> Path:
    """Check that a bag may be written to the folder ``path``; nothing is written.

    Args:
        path: the bag folder.
        overwrite: an existing bag (a folder with ``metadata.yaml``) may be replaced.
        label: what the messages name (``--sink rosbag2:DIR``); empty: the path.

    Raises:
        FileExistsError: ``path`` exists and ``overwrite`` is off, or the unfinished bag of an
            interrupted earlier run is beside it.
        FileNotFoundError: the folder that holds ``path`` does not exist.
        ValueError: with ``overwrite``, ``path`` is not a bag (it is never replaced).
    """
    path = Path(path)
    head = label or str(path)
    if not path.parent.is_dir():
        raise FileNotFoundError(f"{head}: the folder {path.parent} does not exist; create it first")
    if path.exists() or path.is_symlink():
        if not overwrite:
            raise FileExistsError(f"{head}: exists; choose another folder or remove it")
        if not (path.is_dir() and (path / "metadata.yaml").is_file()):
            raise ValueError(f"{head}: is not a rosbag2 folder; it is never replaced")
    if partial_path(path).exists():
        raise FileExistsError(
            f"{head}: {partial_path(path)} is the unfinished bag of an interrupted earlier run; "
            f"rename or remove it"
        )
    return path


class Rosbag2Sink:
    """Records every estimate into a rosbag2 folder (see the module docstring).

    Args:
        path: the bag folder to write (must not exist, unless ``overwrite``).
        keypoint_names: key point names (default ``p1``, ``p2``, ...).
        images: also record each camera's image (JPEG) and mask (PNG).
        overwrite: replace an earlier bag instead of refusing.
        scene: the cameras (calibrations, poses) and the metadata, or None.

    Raises:
        ConfigError: ``rosbags`` is not installed.
        OSError: see :func:`check_bag_path`.
        ValueError: see :func:`check_bag_path`.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        keypoint_names: Sequence[str] | None = None,
        images: bool = False,
        overwrite: bool = False,
        scene: RecordingScene | None = None,
    ) -> None:
        self.store = typestore()
        self.types = self.store.types
        from rosbags.rosbag2 import Writer

        self.path = check_bag_path(path, overwrite)
        self.partial = partial_path(self.path)
        self.name = f"rosbag2:{self.path}"
        self.queue_size = 10_000  # a recorder keeps every estimate while the disk catches up
        self.wants_images = images
        self.keypoint_names = None if keypoint_names is None else list(keypoint_names)
        self.scene = scene
        # rosbags' SQLite storage may only be used from the thread that opened it, and a sink is
        # opened, fed and closed from different threads: every writer call runs in this one
        self._thread = ThreadPoolExecutor(1, thread_name_prefix="voke-rosbag2")
        # the bag is built as .DIR.partial/DIR, so that its files keep the folder's name
        self.partial.mkdir()
        self._writer = Writer(self.partial / self.path.name, version=8)
        if scene is not None:
            for key, value in scene.metadata.items():
                self._writer.set_custom_data(f"voke.{key}", value)
        if self.keypoint_names is not None:
            self._writer.set_custom_data("voke.keypoints", ",".join(self.keypoint_names))
        self._call(self._writer.open)
        self._connections: dict[str, Any] = {}
        self._scene_written_ns: int | None = None
        self.messages = 0
        self.rows = 0

    def _call(self, function: Callable[..., Any], *args: Any) -> Any:
        """``function(*args)`` in the writer's thread; its result (or its exception)."""
        return self._thread.submit(function, *args).result()

    @property
    def closed(self) -> bool:
        """True once the bag was put in place or discarded."""
        return self._writer is None

    def _write(self, topic: str, message: Any, estimate: Estimate) -> None:
        msgtype = message.__msgtype__
        if topic not in self._connections:
            self._connections[topic] = self._call(
                partial(self._writer.add_connection, typestore=self.store), topic, msgtype
            )
        data = bytes(self.store.serialize_cdr(message, msgtype))
        self._call(self._writer.write, self._connections[topic], _ns(estimate.t_estimate_s), data)
        self.messages += 1

    def _names(self, count: int) -> list[str]:
        if self.keypoint_names is None:
            self.keypoint_names = [f"p{i + 1}" for i in range(count)]
            self._writer.set_custom_data("voke.keypoints", ",".join(self.keypoint_names))
        return self.keypoint_names

    def send(self, estimate: Estimate) -> None:
        from voke.live.sinks.mcap import record_message

        self.write_scene(estimate)
        names = self._names(len(estimate.keypoints))
        types, t_s = self.types, estimate.t_capture_s
        self._write(KEYPOINTS_TOPIC, pose_array(types, estimate.keypoints, t_s), estimate)
        text = json.dumps(record_message(estimate, names), separators=(",", ":"))
        self._write(ESTIMATE_TOPIC, types["std_msgs/msg/String"](data=text), estimate)
        if estimate.truth is not None:
            self.write_truth(estimate)
        if self.wants_images and estimate.images is not None:
            self.write_images(estimate)
        self.rows += 1

    def write_truth(self, estimate: Estimate) -> None:
        """The ground truth's ``/voke/truth/keypoints`` (NaN where unknown)."""
        truth = np.asarray(estimate.truth.keypoints, float)
        self._names(len(truth))
        self._write(TRUTH_TOPIC, pose_array(self.types, truth, estimate.t_capture_s), estimate)

    def write_scene(self, estimate: Estimate) -> None:
        """The cameras' transforms (and, without images, camera infos), once a second."""
        t_ns = _ns(estimate.t_estimate_s)
        last = self._scene_written_ns
        if self.scene is None or (last is not None and t_ns - last < SCENE_EVERY_S * 1e9):
            return
        self._scene_written_ns = t_ns
        t_s = estimate.t_capture_s
        if self.scene.posed:
            self._write(TF_TOPIC, tf_message(self.types, self.scene.posed, t_s), estimate)
        if not self.wants_images:
            for view in self.scene.cameras:
                message = camera_info(self.types, view, t_s)
                self._write(f"/{view.name}/camera_info", message, estimate)

    def write_images(self, estimate: Estimate) -> None:
        """The estimate's images (JPEG), masks (PNG) and each image's camera info."""
        cameras = list(estimate.images)
        t_s = estimate.t_capture_s
        views = {view.name: view for view in self.scene.cameras} if self.scene else {}
        for camera in cameras:
            data = encode_image(estimate.images[camera], "jpeg", camera)
            message = compressed_image(self.types, data, IMAGE_FORMAT, t_s, camera)
            self._write(f"/{camera}/image/compressed", message, estimate)
            if camera in views:
                info = camera_info(self.types, views[camera], t_s)
                self._write(f"/{camera}/camera_info", info, estimate)
        if estimate.masks is not None:
            for camera, mask in zip(cameras, estimate.masks):
                data = encode_image(mask, "png", camera)
                message = compressed_image(self.types, data, MASK_FORMAT, t_s, camera)
                self._write(f"/{camera}/mask/compressed", message, estimate)

    def close(self) -> None:
        """Finish the bag (its metadata.yaml) and rename the folder into place."""
        if self._writer is None:
            return
        writer, self._writer = self._writer, None
        try:
            try:
                self._call(writer.close)
            finally:
                self._thread.shutdown()
            old = self.path.with_name(f".{self.path.name}.replaced")
            if self.path.exists():  # overwrite: the old bag goes only once the new one is in place
                os.replace(self.path, old)
            os.replace(self.partial / self.path.name, self.path)
            self.partial.rmdir()
            shutil.rmtree(old, ignore_errors=True)
        except Exception as err:
            raise OSError(
                f"{self.path}: the bag could not be finished ({err}); what was written is kept "
                f"in {self.partial}"
            ) from err

    def discard(self) -> None:
        """Remove the unfinished bag; ``path`` stays as it was."""
        if self._writer is None:
            return
        writer, self._writer = self._writer, None
        try:
            self._call(writer.close)
        finally:
            self._thread.shutdown()
        shutil.rmtree(self.partial, ignore_errors=True)


def _factory(spec: str, target: str, options: SinkOptions, images: bool) -> Rosbag2Sink:
    kind = spec.partition(":")[0]
    if not target:
        raise ValueError(f"sink {spec!r}: expected {kind}:DIR")
    check_bag_path(target, options.overwrite, label=f"sink {spec}")
    return Rosbag2Sink(target, options.keypoint_names, images, options.overwrite, options.scene)


def open_rosbag2(spec: str, target: str, options: SinkOptions) -> Rosbag2Sink:
    """The registry's factory: ``rosbag2:DIR``, the estimates.

    Args:
        spec: the whole spec, for messages.
        target: the bag folder.
        options: key point names, overwrite, the scene.

    Raises:
        ValueError: no folder, or an existing folder that is not a bag.
        OSError: see :func:`check_bag_path`.
        ConfigError: ``rosbags`` is not installed.
    """
    return _factory(spec, target, options, images=False)


def open_rosbag2_images(spec: str, target: str, options: SinkOptions) -> Rosbag2Sink:
    """The registry's factory: ``rosbag2+images:DIR``, the estimates, images and masks.

    Args:
        spec: the whole spec, for messages.
        target: the bag folder.
        options: key point names, overwrite, the scene.

    Raises:
        ValueError: no folder, or an existing folder that is not a bag.
        OSError: see :func:`check_bag_path`.
        ConfigError: ``rosbags`` is not installed.
    """
    return _factory(spec, target, options, images=True)


def read_rosbag2(path: str | os.PathLike) -> list[tuple[str, str, int, Any]]:
    """Every message of a bag, in bag-time order: ``(topic, message type, time_ns, message)``.

    Raises:
        ConfigError: ``rosbags`` is not installed.
    """
    typestore()
    from rosbags.highlevel import AnyReader

    with AnyReader([Path(path)]) as reader:
        return [
            (
                connection.topic,
                connection.msgtype,
                time_ns,
                reader.deserialize(raw, connection.msgtype),
            )
            for connection, time_ns, raw in reader.messages()
        ]


__all__ = [
    "Rosbag2Sink",
    "camera_info",
    "check_bag_path",
    "open_rosbag2",
    "open_rosbag2_images",
    "pose_array",
    "read_rosbag2",
    "tf_message",
]
