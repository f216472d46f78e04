"""MCAP recordings of the live estimates, for robotics tools (Foxglove, the ``mcap`` CLI).

``--sink mcap:out.mcap`` (estimates) or ``--sink mcap+images:out.mcap`` (also every camera's
image as JPEG and its mask as PNG). JSON messages, each channel with a JSON schema:

* ``/voke/estimate`` (``voke.Estimate``): :func:`voke.live.sinks.base.estimate_message` (seq, the
  capture and estimate times, key points in metres in the base frame, PCC, and for refined
  estimates the raw key points, per-camera residuals and ``doubtful``) plus ``latency_ms``,
  ``stage_ms``, ``index``, ``time_s`` and ``truth_keypoints`` when the source knows them: every
  value of the CSV recorder's row (:mod:`tests.test_mcap` compares the two).
* ``/voke/keypoints`` (``foxglove.SceneUpdate``): the key points as spheres and the backbone
  as a line strip in frame ``base``, which Foxglove's 3D panel draws.
* ``/<camera>/image`` and ``/<camera>/mask`` (``foxglove.CompressedImage``), with images.

Log time is the estimate time, publish time the capture time (nanoseconds of Unix time). The
file is written as ``.NAME.partial`` and renamed into place on close, like the CSV recorder
(:class:`voke.live.sinks.base.PartialFile`). Built on the ``mcap`` package (pure Python, with
zstd chunk compression).
"""

from __future__ import annotations

import base64
import json
import os
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from voke.live.sinks.base import PartialFile, SinkOptions, estimate_message

if TYPE_CHECKING:
    from voke.live.pipeline import Estimate

ESTIMATE_TOPIC = "/voke/estimate"
SCENE_TOPIC = "/voke/keypoints"
JPEG_QUALITY = 90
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
    },
    "required": ["seq", "t_capture", "t_estimate", "keypoints"],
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

#: Foxglove's ``foxglove.CompressedImage``.
COMPRESSED_IMAGE_SCHEMA = {
    "title": "foxglove.CompressedImage",
    "type": "object",
    "properties": {
        "timestamp": _TIME,
        "frame_id": {"type": "string"},
        "data": {"type": "string", "contentEncoding": "base64"},
        "format": {"type": "string", "description": "jpeg or png"},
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


def scene_message(estimate: Estimate) -> dict:
    """The ``/voke/keypoints`` message: spheres at the key points, a line through them."""
    points = [
        {"x": float(x), "y": float(y), "z": float(z)}
        for x, y, z in np.asarray(estimate.keypoints, float)
    ]
    red = {"r": 0.9, "g": 0.15, "b": 0.1, "a": 1.0}
    size = {axis: KEYPOINT_DIAMETER_M for axis in "xyz"}
    entity = {
        "timestamp": _stamp(estimate.t_capture_s),
        "frame_id": "base",
        "id": "voke-estimate",
        "lifetime": {"sec": 0, "nsec": 0},
        "frame_locked": False,
        "spheres": [
            {"pose": {**_IDENTITY_POSE, "position": p}, "size": size, "color": red} for p in points
        ],
        "lines": [
            {
                "type": 0,
                "pose": _IDENTITY_POSE,
                "thickness": BACKBONE_WIDTH_M,
                "scale_invariant": False,
                "points": [{"x": 0.0, "y": 0.0, "z": 0.0}, *points],
                "color": red,
            }
        ],
    }
    return {"deletions": [], "entities": [entity]}


def image_message(image: np.ndarray, fmt: str, t_capture_s: float, frame_id: str) -> dict:
    """A ``foxglove.CompressedImage`` of an RGB image (``jpeg``) or a bool mask (``png``)."""
    import cv2

    if fmt == "jpeg":
        bgr = cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
        ok, data = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    else:
        ok, data = cv2.imencode(".png", np.asarray(image, np.uint8) * 255)
    if not ok:
        raise ValueError(f"{frame_id}: could not encode the image as {fmt}")
    return {
        "timestamp": _stamp(t_capture_s),
        "frame_id": frame_id,
        "data": base64.b64encode(data.tobytes()).decode("ascii"),
        "format": fmt,
    }


class McapSink:
    """Records every estimate into an MCAP file (see the module docstring).

    Args:
        path: the MCAP file to write.
        keypoint_names: key point names (default ``p1``, ``p2``, ...).
        images: also record each camera's image (JPEG) and mask (PNG); the pipeline must keep
            images (``wants_images`` tells :func:`voke.live.session.open_session`).
        overwrite: replace an earlier MCAP file instead of refusing.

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
    ) -> None:
        from mcap.writer import Writer

        self._file = PartialFile(path, overwrite, binary=True, magic=MCAP_MAGIC)
        self.path, self.partial = self._file.path, self._file.partial
        self.name = f"mcap:{self.path}"
        self.queue_size = 10_000  # a recorder keeps every estimate while the disk catches up
        self.wants_images = images
        self.keypoint_names = None if keypoint_names is None else list(keypoint_names)
        self._writer = Writer(self._file.file)
        self._writer.start(profile="", library="voke")
        self._estimate_channel = self._channel(ESTIMATE_TOPIC, ESTIMATE_SCHEMA)
        self._scene_channel = self._channel(SCENE_TOPIC, SCENE_UPDATE_SCHEMA)
        self._image_schema: int | None = None
        self._image_channels: dict[str, int] = {}
        self.messages = 0  # on all channels
        self.rows = 0  # estimates recorded (the count voke live reports per sink)

    def _channel(self, topic: str, schema: dict, schema_id: int | None = None) -> int:
        if schema_id is None:
            schema_id = self._writer.register_schema(
                name=schema["title"], encoding="jsonschema", data=json.dumps(schema).encode()
            )
        return self._writer.register_channel(
            topic=topic, message_encoding="json", schema_id=schema_id
        )

    def _image_channel(self, topic: str) -> int:
        if topic not in self._image_channels:
            if self._image_schema is None:
                self._image_schema = self._writer.register_schema(
                    name=COMPRESSED_IMAGE_SCHEMA["title"],
                    encoding="jsonschema",
                    data=json.dumps(COMPRESSED_IMAGE_SCHEMA).encode(),
                )
            self._image_channels[topic] = self._channel(topic, {}, self._image_schema)
        return self._image_channels[topic]

    def _write(self, channel: int, message: dict, estimate: Estimate) -> None:
        self._writer.add_message(
            channel_id=channel,
            log_time=_ns(estimate.t_estimate_s),
            publish_time=_ns(estimate.t_capture_s),
            sequence=int(estimate.seq),
            data=json.dumps(message, separators=(",", ":")).encode(),
        )
        self.messages += 1

    def send(self, estimate: Estimate) -> None:
        self.write_keypoints(estimate)
        if self.wants_images and estimate.images is not None:
            self.write_images(estimate)
        self.rows += 1

    def write_keypoints(self, estimate: Estimate) -> None:
        """The estimate's ``/voke/estimate`` and ``/voke/keypoints`` messages."""
        if self.keypoint_names is None:
            self.keypoint_names = [f"p{i + 1}" for i in range(len(estimate.keypoints))]
        self._write(self._estimate_channel, record_message(estimate, self.keypoint_names), estimate)
        self._write(self._scene_channel, scene_message(estimate), estimate)

    def write_images(self, estimate: Estimate) -> None:
        """The estimate's images (JPEG) and masks (PNG), when it holds them."""
        cameras = list(estimate.images)
        for camera in cameras:
            message = image_message(estimate.images[camera], "jpeg", estimate.t_capture_s, camera)
            self._write(self._image_channel(f"/{camera}/image"), message, estimate)
        if estimate.masks is not None:
            for camera, mask in zip(cameras, estimate.masks):
                message = image_message(mask, "png", estimate.t_capture_s, camera)
                self._write(self._image_channel(f"/{camera}/mask"), message, estimate)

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
        options: key point names, overwrite.

    Raises:
        ValueError: no path.
        OSError: see :class:`McapSink`.
    """
    if not target:
        raise ValueError(f"sink {spec!r}: expected mcap:PATH")
    return McapSink(target, options.keypoint_names, overwrite=options.overwrite)


def open_mcap_images(spec: str, target: str, options: SinkOptions) -> McapSink:
    """The registry's factory: ``mcap+images:PATH``, the estimates, images and masks.

    Args:
        spec: the whole spec, for messages.
        target: the path.
        options: key point names, overwrite.

    Raises:
        ValueError: no path.
        OSError: see :class:`McapSink`.
    """
    if not target:
        raise ValueError(f"sink {spec!r}: expected mcap+images:PATH")
    return McapSink(target, options.keypoint_names, images=True, overwrite=options.overwrite)


def read_mcap(path: str | os.PathLike) -> list[tuple[str, str, int, int, dict]]:
    """Every message of a VOKE MCAP file, in log-time order.

    Each as ``(topic, schema name, log_time_ns, publish_time_ns, decoded JSON)``.
    """
    from mcap.reader import make_reader

    with open(path, "rb") as fh:
        return [
            (channel.topic, schema.name, msg.log_time, msg.publish_time, json.loads(msg.data))
            for schema, channel, msg in make_reader(fh).iter_messages(log_time_order=True)
        ]


__all__ = [
    "MCAP_MAGIC",
    "McapSink",
    "image_message",
    "open_mcap",
    "open_mcap_images",
    "read_mcap",
    "record_message",
    "scene_message",
]
