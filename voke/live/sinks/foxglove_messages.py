"""Foxglove's own message types, protobuf-encoded, for the MCAP recorder's scene and images.

Built from ``foxglove-schemas-protobuf`` (Foxglove's published schemas as Python classes), so
every field is Foxglove's and a channel's schema is the exact descriptor set a viewer decodes
it with (:func:`schema_data`):

* :func:`camera_calibration`: ``foxglove.CameraCalibration`` of a camera (frame ``camN``: its
  image size, K, distortion), which places its image in 3D and draws its frustum;
* :func:`frame_transform`: ``foxglove.FrameTransform`` from ``base`` to ``camN``;
* :func:`keypoint_annotations`: ``foxglove.ImageAnnotations``: the key points projected onto a
  camera's image (circles joined by a line from the base), the ground truth's beside them;
* :func:`compressed_image`: ``foxglove.CompressedImage``, the JPEG or PNG bytes as they are
  (JSON would carry them as base64: a third larger before compression and 2.5 times the
  writing time, measured in the README).

Times are nanoseconds of Unix time in ``google.protobuf.Timestamp``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.Color_pb2 import Color
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
from foxglove_schemas_protobuf.Point2_pb2 import Point2
from foxglove_schemas_protobuf.PointsAnnotation_pb2 import PointsAnnotation
from google.protobuf import descriptor_pb2
from google.protobuf.message import Message

if TYPE_CHECKING:
    from voke.live.sinks.scene import CameraView

#: The estimate's colour in images and the 3D scene, and the ground truth's.
ESTIMATE_RGBA = (0.9, 0.15, 0.1, 1.0)
TRUTH_RGBA = (0.1, 0.75, 0.2, 1.0)
KEYPOINT_DIAMETER_PX = 9.0
LINE_THICKNESS_PX = 2.0

#: The message classes by schema name (what :func:`decode` reads back).
MESSAGE_CLASSES: dict[str, type[Message]] = {
    cls.DESCRIPTOR.full_name: cls
    for cls in (CameraCalibration, CompressedImage, FrameTransform, ImageAnnotations)
}


def schema_data(message_class: type[Message]) -> bytes:
    """The serialised ``FileDescriptorSet`` of a message type and every file it imports.

    What an MCAP schema record with encoding ``protobuf`` holds.
    """
    files = descriptor_pb2.FileDescriptorSet()
    seen: set[str] = set()

    def add(file_descriptor) -> None:  # dependencies first
        if file_descriptor.name in seen:
            return
        seen.add(file_descriptor.name)
        for dependency in file_descriptor.dependencies:
            add(dependency)
        file_descriptor.CopyToProto(files.file.add())

    add(message_class.DESCRIPTOR.file)
    return files.SerializeToString()


def decode(schema_name: str, data: bytes) -> Message:
    """A protobuf message of one of :data:`MESSAGE_CLASSES` from its bytes."""
    return MESSAGE_CLASSES[schema_name].FromString(data)


def _color(rgba: Sequence[float]) -> Color:
    r, g, b, a = rgba
    return Color(r=r, g=g, b=b, a=a)


def compressed_image(data: bytes, fmt: str, t_s: float, frame_id: str) -> CompressedImage:
    """``foxglove.CompressedImage`` of encoded image bytes (``fmt``: ``jpeg`` or ``png``)."""
    message = CompressedImage(frame_id=frame_id, data=data, format=fmt)
    message.timestamp.FromNanoseconds(round(t_s * 1e9))
    return message


def camera_calibration(view: CameraView, t_s: float) -> CameraCalibration:
    """``foxglove.CameraCalibration`` of a camera (frame ``view.name``), unrectified.

    The distortion as :meth:`CameraView.distortion` names it; ``P`` is ``[K | 0]``.
    """
    intr = view.intrinsics
    model, dist = view.distortion()
    K = intr.K
    P = np.hstack([K, np.zeros((3, 1))])
    message = CameraCalibration(
        frame_id=view.name,
        width=intr.width,
        height=intr.height,
        distortion_model=model,
        D=dist,
        K=K.ravel().tolist(),
        R=np.eye(3).ravel().tolist(),
        P=P.ravel().tolist(),
    )
    message.timestamp.FromNanoseconds(round(t_s * 1e9))
    return message


def frame_transform(view: CameraView, t_s: float) -> FrameTransform:
    """``foxglove.FrameTransform`` ``base`` -> ``view.name``: the camera's pose in the base frame.

    Raises:
        ValueError: the camera has no pose.
    """
    from scipy.spatial.transform import Rotation

    if view.T_base_cam is None:
        raise ValueError(f"camera {view.name!r}: no pose, so no transform from base")
    x, y, z, w = Rotation.from_matrix(view.T_base_cam[:3, :3]).as_quat()
    message = FrameTransform(parent_frame_id="base", child_frame_id=view.name)
    message.timestamp.FromNanoseconds(round(t_s * 1e9))
    tx, ty, tz = (float(v) for v in view.T_base_cam[:3, 3])
    message.translation.x, message.translation.y, message.translation.z = tx, ty, tz
    message.rotation.x, message.rotation.y = float(x), float(y)
    message.rotation.z, message.rotation.w = float(z), float(w)
    return message


def _draw_points(
    annotations: ImageAnnotations, uv: np.ndarray, rgba: Sequence[float], t_ns: int
) -> None:
    """Circles at the key points ``uv[1:]`` (pixels) and a line strip from the base ``uv[0]``.

    Points that are not finite (behind the camera, unknown) are left out.
    """
    color = _color(rgba)
    finite = np.all(np.isfinite(uv), axis=1)
    visible = uv[finite]
    for u, v in uv[1:][finite[1:]]:
        circle = annotations.circles.add(
            position=Point2(x=float(u), y=float(v)),
            diameter=KEYPOINT_DIAMETER_PX,
            thickness=LINE_THICKNESS_PX,
            outline_color=color,
            fill_color=color,
        )
        circle.timestamp.FromNanoseconds(t_ns)
    line = annotations.points.add(
        type=PointsAnnotation.LINE_STRIP,
        points=[Point2(x=float(u), y=float(v)) for u, v in visible],
        outline_color=color,
        thickness=LINE_THICKNESS_PX,
    )
    line.timestamp.FromNanoseconds(t_ns)


def keypoint_annotations(
    view: CameraView,
    keypoints: np.ndarray | None,
    t_s: float,
    truth: np.ndarray | None = None,
) -> ImageAnnotations:
    """``foxglove.ImageAnnotations``: the key points drawn onto a camera's image.

    Args:
        view: the camera (with a pose).
        keypoints: (K, 3) the estimate, metres, base frame (red circles and line), or None
            (a recording of the ground truth alone).
        t_s: the image's capture time, Unix seconds (the annotations' stamp: Foxglove matches
            them to the image by it).
        truth: (K, 3) the ground truth, metres, base frame (green), or None; rows that are NaN
            (a hidden marker) are left out.

    Raises:
        ValueError: the camera has no pose.
    """
    if view.T_base_cam is None:
        raise ValueError(f"camera {view.name!r}: no pose, so the key points cannot be projected")
    t_ns = round(t_s * 1e9)
    annotations = ImageAnnotations()
    origin = np.zeros((1, 3))
    if keypoints is not None:
        estimate_uv = view.project(np.vstack([origin, keypoints]))
        _draw_points(annotations, estimate_uv, ESTIMATE_RGBA, t_ns)
    if truth is not None:
        _draw_points(annotations, view.project(np.vstack([origin, truth])), TRUTH_RGBA, t_ns)
    return annotations


__all__ = [
    "ESTIMATE_RGBA",
    "MESSAGE_CLASSES",
    "TRUTH_RGBA",
    "camera_calibration",
    "compressed_image",
    "decode",
    "frame_transform",
    "keypoint_annotations",
    "schema_data",
]
