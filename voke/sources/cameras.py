"""Camera adapters: USB (UVC) cameras through OpenCV and Intel RealSense cameras."""

from __future__ import annotations

import time
from typing import TYPE_CHECKING

import cv2
import numpy as np

from voke.geometry import Intrinsics
from voke.sources.frames import CameraFrame, SourceError, to_rgb
from voke.sources.pairing import SyncedSource

if TYPE_CHECKING:
    from voke.sources.spec import SourceOptions


class OpenCVCameraReader:
    """A USB (UVC) camera through OpenCV, by index (``0``) or device path (``/dev/video2``).

    Time stamps are the host clock when a frame arrived (UVC drivers give no reliable device
    clock through OpenCV). Any target ``cv2.VideoCapture`` accepts works the same way (a stream
    URL, or a video file read as if it were a camera).

    Args:
        name: camera name (``cam0``).
        target: device index, device path or URL.
        image_size: (width, height) to request, or None for the camera's default.
        fps: frame rate to request, or None.
        intrinsics: the camera's calibration, when known.
    """

    def __init__(
        self,
        name: str,
        target: int | str,
        image_size: tuple[int, int] | None = None,
        fps: float | None = None,
        intrinsics: Intrinsics | None = None,
    ) -> None:
        self.name = name
        self.target = target
        self.description = f"uvc:{target}"
        self.image_size = image_size
        self.fps = fps
        self._intrinsics = intrinsics
        self._cap: cv2.VideoCapture | None = None

    @property
    def intrinsics(self) -> Intrinsics | None:
        return self._intrinsics

    def open(self) -> None:
        cap = cv2.VideoCapture(self.target)
        if not cap.isOpened():
            raise SourceError(f"camera {self.name!r}: cannot open {self.description}")
        if self.image_size is not None:
            cap.set(cv2.CAP_PROP_FRAME_WIDTH, self.image_size[0])
            cap.set(cv2.CAP_PROP_FRAME_HEIGHT, self.image_size[1])
        if self.fps is not None:
            cap.set(cv2.CAP_PROP_FPS, self.fps)
        self._cap = cap

    def read(self) -> CameraFrame | None:
        if self._cap is None:
            return None
        ok, image = self._cap.read()
        t_host = time.time()
        if not ok or image is None:
            return None
        return CameraFrame(to_rgb(image), t_host, t_host)

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None


def _import_pyrealsense():
    try:
        import pyrealsense2 as rs
    except ImportError as err:
        raise SourceError(
            "the RealSense source needs pyrealsense2, which is not installed; install the extra "
            "with: pip install 'voke[realsense]'"
        ) from err
    return rs


def intrinsics_from_realsense(rs_intrinsics) -> Intrinsics:
    """Convert ``pyrealsense2.intrinsics`` (factory calibration) to :class:`Intrinsics`.

    RealSense colour streams use the Brown-Conrady model with the same 5 coefficients as OpenCV
    (k1, k2, p1, p2, k3), and the same pixel convention (``ppx``, ``ppy`` with the top-left
    pixel centre at (0, 0)).
    """
    return Intrinsics(
        int(rs_intrinsics.width),
        int(rs_intrinsics.height),
        float(rs_intrinsics.fx),
        float(rs_intrinsics.fy),
        float(rs_intrinsics.ppx),
        float(rs_intrinsics.ppy),
        tuple(float(c) for c in rs_intrinsics.coeffs),
    )


class RealSenseReader:
    """The colour stream of an Intel RealSense camera, chosen by serial number.

    A thin adapter over ``pyrealsense2`` (optional extra ``realsense``). Time stamps are the
    frames' global-time-domain stamps (host clock, milliseconds, converted to seconds), so that
    two cameras' frames can be paired. After ``open()``, ``intrinsics`` holds the factory
    calibration of the colour stream at the chosen resolution.

    Args:
        name: camera name.
        serial: the camera's serial number.
        image_size: (width, height) of the colour stream.
        fps: frame rate of the colour stream.
        wait_timeout_s: longest wait for one frame inside ``read()``.
    """

    def __init__(
        self,
        name: str,
        serial: str,
        image_size: tuple[int, int] = (640, 480),
        fps: int = 30,
        wait_timeout_s: float = 0.5,
    ) -> None:
        self.name = name
        self.serial = serial
        self.description = f"realsense:{serial}"
        self.image_size = image_size
        self.fps = int(fps)
        self.wait_timeout_s = wait_timeout_s
        self._rs = None
        self._pipeline = None
        self._intrinsics: Intrinsics | None = None

    @property
    def intrinsics(self) -> Intrinsics | None:
        return self._intrinsics

    def open(self) -> None:
        rs = self._rs = _import_pyrealsense()
        config = rs.config()
        config.enable_device(self.serial)
        width, height = self.image_size
        config.enable_stream(rs.stream.color, width, height, rs.format.rgb8, self.fps)
        pipeline = rs.pipeline()
        try:
            profile = pipeline.start(config)
        except RuntimeError as err:
            raise SourceError(
                f"camera {self.name!r}: cannot start RealSense {self.serial} at {width}x{height} "
                f"{self.fps} Hz: {err}"
            ) from err
        stream = profile.get_stream(rs.stream.color).as_video_stream_profile()
        self._intrinsics = intrinsics_from_realsense(stream.get_intrinsics())
        self._pipeline = pipeline

    def read(self) -> CameraFrame | None:
        if self._pipeline is None:
            return None
        ok, frames = self._pipeline.try_wait_for_frames(int(self.wait_timeout_s * 1000))
        t_host = time.time()
        if not ok:
            return None
        color = frames.get_color_frame()
        if not color:
            return None
        image = np.asanyarray(color.get_data()).copy()
        domain = color.get_frame_timestamp_domain()
        stamp = (
            color.get_timestamp() / 1000.0
            if domain == self._rs.timestamp_domain.global_time
            else t_host
        )
        return CameraFrame(image, stamp, t_host)

    def close(self) -> None:
        if self._pipeline is not None:
            try:
                self._pipeline.stop()
            finally:
                self._pipeline = None


def _live_pair(readers: list, options: SourceOptions) -> SyncedSource:
    live = options.live
    return SyncedSource(
        readers, live.max_pair_skew_s, live.camera_timeout_s, live.reconnect, live=True
    )


def open_uvc(spec: str, targets: list[str], options: SourceOptions) -> SyncedSource:
    """The source table's factory of ``uvc:0,1``: USB cameras by index or device path.

    Args:
        spec: the spec.
        targets: one camera index or device path per camera, in camera order.
        options: the camera names, the rig's image sizes and intrinsics, the rate to request,
            pairing skew, camera timeout and reconnect.

    Returns:
        The cameras, paired by capture time.
    """
    readers = [
        OpenCVCameraReader(
            camera,
            int(target) if target.isdigit() else target,
            options.image_size(camera),
            options.rate_hz,
            options.intrinsics(camera),
        )
        for camera, target in zip(options.camera_names, targets)
    ]
    return _live_pair(readers, options)


def open_realsense(spec: str, targets: list[str], options: SourceOptions) -> SyncedSource:
    """The source table's factory of ``realsense:SERIAL,SERIAL``.

    Args:
        spec: the spec.
        targets: one serial number per camera, in camera order.
        options: the camera names, the rig's image sizes (default 640 x 480), the rate
            (default 30 Hz), pairing skew, camera timeout and reconnect.

    Returns:
        The cameras, paired by capture time.
    """
    readers = [
        RealSenseReader(
            camera, target, options.image_size(camera) or (640, 480), int(options.rate_hz or 30)
        )
        for camera, target in zip(options.camera_names, targets)
    ]
    return _live_pair(readers, options)
