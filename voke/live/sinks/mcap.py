"""MCAP recordings of the live estimates, for robotics tools (Foxglove, the ``mcap`` CLI).

``--sink mcap:out.mcap`` (estimates) or ``--sink mcap+images:out.mcap`` (also every camera's
image as JPEG and its mask as PNG). VOKE's own messages and the 3D scene are JSON with JSON
schemas, Foxglove's camera types protobuf with Foxglove's own descriptors
(:mod:`voke.live.sinks.foxglove_messages`):

* ``/voke/estimate`` (``voke.Estimate``): :func:`voke.live.sinks.base.estimate_message` (seq, the
  capture and estimate times, key points in metres in the base frame, PCC, and for refined
  estimates the raw key points, per-camera residuals and ``doubtful``) plus ``latency_ms``,
  ``stage_ms``, ``index``, ``time_s`` and ``truth_keypoints`` when the source knows them: every
  value of the CSV recorder's row (:mod:`tests.test_mcap` compares the two).
* ``/voke/keypoints`` (``foxglove.SceneUpdate``): the key points as spheres and the backbone
  as a line strip in frame ``base``, which Foxglove's 3D panel draws.
* ``/voke/truth`` (``voke.Truth``: seq, capture time, names, key points with null where unknown)
  and ``/voke/truth/keypoints`` (``foxglove.SceneUpdate``, green), when the source knows the
  ground truth (the simulator, a dataset replay).
* with the session's scene (:class:`voke.live.sinks.scene.RecordingScene`): ``/tf``
  (``foxglove.FrameTransform`` ``base`` -> ``<camera>`` for every camera with a measured or
  simulated pose) and ``/<camera>/calibration`` (``foxglove.CameraCalibration``), at the first
  estimate and then once a second, and a metadata record ``voke`` (run, rig, robot, cameras,
  where the poses come from).
* ``/<camera>/image`` and ``/<camera>/mask`` (``foxglove.CompressedImage``), with images, and
  ``/<camera>/annotations`` (``foxglove.ImageAnnotations``: the key points and the ground truth
  projected onto the image) for every camera with a pose.

Log time is the estimate time, publish time the capture time (nanoseconds of Unix time). The
file is written as ``.NAME.partial`` and renamed into place on close, like the CSV recorder
(:class:`voke.live.sinks.base.PartialFile`). Built on the ``mcap`` package (pure Python, with
zstd chunk compression).
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from voke.live.sinks import foxglove_messages as fox
from voke.live.sinks.base import PartialFile, SinkOptions, encode_image, estimate_message

if TYPE_CHECKING:
    from google.protobuf.message import Message

    from voke.live.pipeline import Estimate
    from voke.live.sinks.scene import RecordingScene

ESTIMATE_TOPIC = "/voke/estimate"
SCENE_TOPIC = "/voke/keypoints"
TRUTH_TOPIC = "/voke/truth"
TRUTH_SCENE_TOPIC = "/voke/truth/keypoints"
TF_TOPIC = "/tf"
#: The transforms and calibrations are repeated this often (log time, seconds), so that a
#: viewer that starts playing in the middle finds them.
SCENE_EVERY_S = 1.0
#: How every MCAP file begins, checked before one is replaced.
MCAP_MAGIC = b"\x89MCAP0\r\n"
KEYPOINT_DIAMETER_M = 0.008
BACKBONE_WIDTH_M = 0.003

_NUMBER_ARRAY = {"type": "array", "items": {"type": "number"}}
_POINTS = {"type": "array", "items": _NUMBER_ARRAY}
_TIME = {
    "type": "object",
    "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}},
}
_VECTOR3 = {
    "type": "object",
    "properties": {axis: {"type": "number"} for axis in "xyz"},
}
_POSE = {
    "type": "object",
    "properties": {
        "position": _VECTOR3,
        "orientation": {"type": "object", "properties": {a: {"type": "number"} for a in "xyzw"}},
    },
}
_COLOR = {"type": "object", "properties": {c: {"type": "number"} for c in "rgba"}}

#: The schema of ``/voke/estimate``.
ESTIMATE_SCHEMA = {
    "title": "voke.Estimate",
    "type": "object",
    "properties": {
        "seq": {"type": "integer"},
        "t_capture": {"type": "number", "description": "Unix time, s"},
        "t_estimate": {"type": "number", "description": "Unix time, s"},
        "latency_ms": {"type": "number"},
        "stage_ms": {"type": "object", "additionalProperties": {"type": "number"}},
        "index": {"type": ["integer", "null"]},
        "time_s": {"type": ["number", "null"]},
        "keypoints": {**_POINTS, "description": "(K, 3) metres, base frame"},
        "names": {"type": "array", "items": {"type": "string"}},
        "pcc": {**_POINTS, "description": "(n, 2) kappa 1/m, phi rad"},
        "truth_keypoints": _POINTS,
        "raw_keypoints": _POINTS,
        "residual_px": _NUMBER_ARRAY,
        "doubtful": {"type": "boolean"},
        "novelty_mm": {"type": "number", "description": "distance to the nearest training pose"},
        "novel": {"type": "boolean"},
    },
    "required": ["seq", "t_capture", "t_estimate", "keypoints"],
}

#: The schema of ``/voke/truth``.
TRUTH_SCHEMA = {
    "title": "voke.Truth",
    "type": "object",
    "properties": {
        "seq": {"type": "integer"},
        "t_capture": {"type": "number", "description": "Unix time, s"},
        "index": {"type": ["integer", "null"]},
        "time_s": {"type": ["number", "null"]},
        "names": {"type": "array", "items": {"type": "string"}},
        "keypoints": {
            "type": "array",
            "items": {"type": "array", "items": {"type": ["number", "null"]}},
            "description": "(K, 3) metres, base frame; null where unknown",
        },
    },
    "required": ["seq", "t_capture", "keypoints"],
}

#: Foxglove's ``foxglove.SceneUpdate``, the fields VOKE writes.
SCENE_UPDATE_SCHEMA = {
    "title": "foxglove.SceneUpdate",
    "type": "object",
    "properties": {
        "deletions": {"type": "array", "items": {"type": "object"}},
        "entities": {
            "type": "array",
            "items": {
                "type": "object",
                "properties": {
                    "timestamp": _TIME,
                    "frame_id": {"type": "string"},
                    "id": {"type": "string"},
                    "lifetime": _TIME,
                    "frame_locked": {"type": "boolean"},
                    "spheres": {
                        "type": "array",
                        "items": {
                            "type": "object",
                            "properties": {"pose": _POSE, "size": _VECTOR3, "color": _COLOR},
                        },
                    },
                    "lines": {
                        "type": "array",
                        "items": {
                            "type": "object",
                            "properties": {
                                "type": {"type": "integer", "description": "0: LINE_STRIP"},
                                "pose": _POSE,
                                "thickness": {"type": "number"},
                                "scale_invariant": {"type": "boolean"},
                                "points": {"type": "array", "items": _VECTOR3},
                                "color": _COLOR,
                            },
                        },
                    },
                },
            },
        },
    },
}

_IDENTITY_POSE = {"position": {"x": 0, "y": 0, "z": 0}, "orientation": {"x": 0, "y": 0, "z": 0, "w": 1}}  # fmt: skip


def _ns(t_s: float) -> int:
    return int(round(t_s * 1e9))


def _stamp(t_s: float) -> dict:
    ns = _ns(t_s)
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def record_message(estimate: Estimate, keypoint_names: Sequence[str]) -> dict:
    """The ``/voke/estimate`` message: :func:`estimate_message` plus what the CSV row holds."""
    message = estimate_message(estimate)
    message["names"] = list(keypoint_names)
    message["latency_ms"] = float(estimate.latency_s * 1e3)
    message["stage_ms"] = {k: float(v) for k, v in estimate.stage_ms.items()}
    message["index"] = None if estimate.index is None else int(estimate.index)
    message["time_s"] = None if estimate.time_s is None else float(estimate.time_s)
    if estimate.truth is not None:
        message["truth_keypoints"] = np.asarray(estimate.truth.keypoints, float).tolist()
    return message


def scene_message(
    estimate: Estimate,
    keypoints: np.ndarray | None = None,
    entity_id: str = "voke-estimate",
    rgba: Sequence[float] = fox.ESTIMATE_RGBA,
) -> dict:
    """The ``/voke/keypoints`` message: spheres at the key points, a line through them.

    Args:
        estimate: the estimate (its key points and capture time).
        keypoints: (K, 3) other key points to draw instead (the ground truth), metres, base
            frame; rows that are not finite are left out.
        entity_id: the scene entity's id.
        rgba: the colour.
    """
    drawn = np.asarray(estimate.keypoints if keypoints is None else keypoints, float)
    points = [
        {"x": float(x), "y": float(y), "z": float(z)}
        for x, y, z in drawn[np.all(np.isfinite(drawn), axis=1)]
    ]
    color = dict(zip("rgba", (float(c) for c in rgba)))
    size = {axis: KEYPOINT_DIAMETER_M for axis in "xyz"}
    entity = {
        "timestamp": _stamp(estimate.t_capture_s),
        "frame_id": "base",
        "id": entity_id,
        "lifetime": {"sec": 0, "nsec": 0},
        "frame_locked": False,
        "spheres": [
            {"pose": {**_IDENTITY_POSE, "position": p}, "size": size, "color": color}
            for p in points
        ],
        "lines": [
            {
                "type": 0,
                "pose": _IDENTITY_POSE,
                "thickness": BACKBONE_WIDTH_M,
                "scale_invariant": False,
                "points": [{"x": 0.0, "y": 0.0, "z": 0.0}, *points],
                "color": color,
            }
        ],
    }
    return {"deletions": [], "entities": [entity]}


def truth_message(estimate: Estimate, keypoint_names: Sequence[str]) -> dict:
    """The ``/voke/truth`` message of an estimate with ground truth (null where unknown)."""
    truth = np.asarray(estimate.truth.keypoints, float)
    return {
        "seq": int(estimate.seq),
        "t_capture": float(estimate.t_capture_s),
        "index": None if estimate.index is None else int(estimate.index),
        "time_s": None if estimate.time_s is None else float(estimate.time_s),
        "names": list(keypoint_names),
        "keypoints": [[float(v) if np.isfinite(v) else None for v in row] for row in truth],
    }


class McapSink:
    """Records every estimate into an MCAP file (see the module docstring).

    Args:
        path: the MCAP file to write.
        keypoint_names: key point names (default ``p1``, ``p2``, ...).
        images: also record each camera's image (JPEG) and mask (PNG); the pipeline must keep
            images (``wants_images`` tells :func:`voke.live.session.open_session`).
        overwrite: replace an earlier MCAP file instead of refusing.
        scene: the cameras (calibrations, poses) and the metadata, or None.

    Raises:
        FileExistsError: ``path`` exists and ``overwrite`` is off.
        FileNotFoundError: the folder of ``path`` does not exist (it is never created).
        IsADirectoryError: ``path`` is a folder.
        ValueError: with ``overwrite``, ``path`` is not an MCAP file.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        keypoint_names: Sequence[str] | None = None,
        images: bool = False,
        overwrite: bool = False,
        scene: RecordingScene | None = None,
    ) -> None:
        from mcap.writer import Writer

        self._file = PartialFile(path, overwrite, binary=True, magic=MCAP_MAGIC)
        self.path, self.partial = self._file.path, self._file.partial
        self.name = f"mcap:{self.path}"
        self.queue_size = 10_000  # a recorder keeps every estimate while the disk catches up
        self.wants_images = images
        self.keypoint_names = None if keypoint_names is None else list(keypoint_names)
        self.scene = scene
        self._writer = Writer(self._file.file)
        self._writer.start(profile="", library="voke")
        if scene is not None:
            self._writer.add_metadata("voke", dict(scene.metadata))
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._scene_written_ns: int | None = None
        self.messages = 0  # on all channels
        self.rows = 0  # estimates recorded (the count voke live reports per sink)

    def _json_channel(self, topic: str, schema: dict) -> int:
        if topic not in self._channels:
            name = schema["title"]
            if name not in self._schemas:
                self._schemas[name] = self._writer.register_schema(
                    name=name, encoding="jsonschema", data=json.dumps(schema).encode()
                )
            self._channels[topic] = self._writer.register_channel(
                topic=topic, message_encoding="json", schema_id=self._schemas[name]
            )
        return self._channels[topic]

    def _protobuf_channel(self, topic: str, message: Message) -> int:
        if topic not in self._channels:
            name = message.DESCRIPTOR.full_name
            if name not in self._schemas:
                self._schemas[name] = self._writer.register_schema(
                    name=name, encoding="protobuf", data=fox.schema_data(type(message))
                )
            self._channels[topic] = self._writer.register_channel(
                topic=topic, message_encoding="protobuf", schema_id=self._schemas[name]
            )
        return self._channels[topic]

    def _add(self, channel: int, data: bytes, estimate: Estimate) -> None:
        self._writer.add_message(
            channel_id=channel,
            log_time=_ns(estimate.t_estimate_s),
            publish_time=_ns(estimate.t_capture_s),
            sequence=int(estimate.seq),
            data=data,
        )
        self.messages += 1

    def _write(self, topic: str, schema: dict, message: dict, estimate: Estimate) -> None:
        data = json.dumps(message, separators=(",", ":")).encode()
        self._add(self._json_channel(topic, schema), data, estimate)

    def _write_protobuf(self, topic: str, message: Message, estimate: Estimate) -> None:
        self._add(self._protobuf_channel(topic, message), message.SerializeToString(), estimate)

    def send(self, estimate: Estimate) -> None:
        self.write_scene(estimate)
        self.write_keypoints(estimate)
        if estimate.truth is not None:
            self.write_truth(estimate)
        if self.wants_images and estimate.images is not None:
            self.write_images(estimate)
        self.rows += 1

    def write_keypoints(self, estimate: Estimate) -> None:
        """The estimate's ``/voke/estimate`` and ``/voke/keypoints`` messages."""
        if self.keypoint_names is None:
            self.keypoint_names = [f"p{i + 1}" for i in range(len(estimate.keypoints))]
        message = record_message(estimate, self.keypoint_names)
        self._write(ESTIMATE_TOPIC, ESTIMATE_SCHEMA, message, estimate)
        self._write(SCENE_TOPIC, SCENE_UPDATE_SCHEMA, scene_message(estimate), estimate)

    def write_truth(self, estimate: Estimate) -> None:
        """The ground truth's ``/voke/truth`` and ``/voke/truth/keypoints`` messages."""
        truth = np.asarray(estimate.truth.keypoints, float)
        if self.keypoint_names is None:
            self.keypoint_names = [f"p{i + 1}" for i in range(len(truth))]
        message = truth_message(estimate, self.keypoint_names)
        self._write(TRUTH_TOPIC, TRUTH_SCHEMA, message, estimate)
        scene = scene_message(estimate, truth, "voke-truth", fox.TRUTH_RGBA)
        self._write(TRUTH_SCENE_TOPIC, SCENE_UPDATE_SCHEMA, scene, estimate)

    def write_scene(self, estimate: Estimate) -> None:
        """The cameras' transforms and calibrations, at the first estimate and once a second."""
        t_ns = _ns(estimate.t_estimate_s)
        last = self._scene_written_ns
        if self.scene is None or (last is not None and t_ns - last < SCENE_EVERY_S * 1e9):
            return
        self._scene_written_ns = t_ns
        for view in self.scene.posed:
            message = fox.frame_transform(view, estimate.t_capture_s)
            self._write_protobuf(TF_TOPIC, message, estimate)
        for view in self.scene.cameras:
            message = fox.camera_calibration(view, estimate.t_capture_s)
            self._write_protobuf(f"/{view.name}/calibration", message, estimate)

    def write_images(self, estimate: Estimate) -> None:
        """The estimate's images (JPEG), masks (PNG) and key points drawn on the images."""
        cameras = list(estimate.images)
        t_s = estimate.t_capture_s
        for camera in cameras:
            data = encode_image(estimate.images[camera], "jpeg", camera)
            message = fox.compressed_image(data, "jpeg", t_s, camera)
            self._write_protobuf(f"/{camera}/image", message, estimate)
        if estimate.masks is not None:
            for camera, mask in zip(cameras, estimate.masks):
                data = encode_image(mask, "png", camera)
                message = fox.compressed_image(data, "png", t_s, camera)
                self._write_protobuf(f"/{camera}/mask", message, estimate)
        truth = None if estimate.truth is None else np.asarray(estimate.truth.keypoints, float)
        keypoints = None if estimate.keypoints is None else np.asarray(estimate.keypoints, float)
        if self.scene is None or (truth is None and keypoints is None):
            return
        for view in self.scene.posed:
            if view.name in estimate.images:
                message = fox.keypoint_annotations(view, keypoints, t_s, truth)
                self._write_protobuf(f"/{view.name}/annotations", message, estimate)

    def close(self) -> None:
        """Finish the file (summary and footer) and rename it into place."""
        self._file.commit(self._writer.finish)

    def discard(self) -> None:
        """Remove the unfinished recording; ``path`` stays as it was."""
        self._file.discard()


def open_mcap(spec: str, target: str, options: SinkOptions) -> McapSink:
    """The registry's factory: ``mcap:PATH``, the estimates.

    Args:
        spec: the whole spec, for messages.
        target: the path.
        options: key point names, overwrite, the scene.

    Raises:
        ValueError: no path.
        OSError: see :class:`McapSink`.
    """
    if not target:
        raise ValueError(f"sink {spec!r}: expected mcap:PATH")
    return McapSink(
        target, options.keypoint_names, overwrite=options.overwrite, scene=options.scene
    )


def open_mcap_images(spec: str, target: str, options: SinkOptions) -> McapSink:
    """The registry's factory: ``mcap+images:PATH``, the estimates, images and masks.

    Args:
        spec: the whole spec, for messages.
        target: the path.
        options: key point names, overwrite, the scene.

    Raises:
        ValueError: no path.
        OSError: see :class:`McapSink`.
    """
    if not target:
        raise ValueError(f"sink {spec!r}: expected mcap+images:PATH")
    return McapSink(
        target, options.keypoint_names, images=True, overwrite=options.overwrite,
        scene=options.scene,
    )  # fmt: skip


def read_mcap(path: str | os.PathLike) -> list[tuple[str, str, int, int, dict | Message]]:
    """Every message of a VOKE MCAP file, in log-time order.

    Each as ``(topic, schema name, log_time_ns, publish_time_ns, message)``: the decoded JSON
    (a dict) of a JSON channel, the protobuf message of a protobuf one (its class from
    :data:`voke.live.sinks.foxglove_messages.MESSAGE_CLASSES`).
    """
    from mcap.reader import make_reader

    def decoded(schema, channel, data: bytes) -> dict | Message:
        if channel.message_encoding == "protobuf":
            return fox.decode(schema.name, data)
        return json.loads(data)

    with open(path, "rb") as fh:
        return [
            (
                channel.topic,
                schema.name,
                msg.log_time,
                msg.publish_time,
                decoded(schema, channel, msg.data),
            )
            for schema, channel, msg in make_reader(fh).iter_messages(log_time_order=True)
        ]


def read_mcap_metadata(path: str | os.PathLike) -> dict[str, dict[str, str]]:
    """The metadata records of an MCAP file: ``{name: {key: text}}``."""
    from mcap.reader import make_reader

    with open(path, "rb") as fh:
        return {record.name: dict(record.metadata) for record in make_reader(fh).iter_metadata()}


__all__ = [
    "MCAP_MAGIC",
    "McapSink",
    "read_mcap_metadata",
    "truth_message",
    "open_mcap",
    "open_mcap_images",
    "read_mcap",
    "record_message",
    "scene_message",
    "TRUTH_SCHEMA",
]
