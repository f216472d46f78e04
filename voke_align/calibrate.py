"""Intrinsic camera calibration: chessboard or ChArUco views, or a RealSense's factory values.

The result is written in OpenCV's calibration YAML with the keys OpenCV's calibration sample
(``samples/cpp/calibration.cpp``) writes: ``calibration_time``, ``nframes``, ``image_width``,
``image_height``, ``board_width``, ``board_height``, ``square_size``, ``aspectRatio`` (with a
fixed aspect ratio), ``flags``, ``camera_matrix``, ``distortion_coefficients``,
``avg_reprojection_error``, ``per_view_reprojection_errors``, ``extrinsic_parameters``, plus
``view_files`` (the images, in the order of the per-view errors). :func:`voke.geometry.
read_opencv_calibration` and OpenCV's own readers read it, so a rig camera can point at it with
``calibration_file``.

Chessboard corners are found as the sample does (``findChessboardCorners`` with adaptive
threshold, normalised image and fast check, then ``cornerSubPix`` in an 11 x 11 window).
"""

from __future__ import annotations

import datetime as dt
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from voke.geometry import Intrinsics
from voke.io import atomic_write_text
from voke_align.tags import read_image_gray

_SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 30, 1e-4)
_CHESSBOARD_FLAGS = (
    cv2.CALIB_CB_ADAPTIVE_THRESH + cv2.CALIB_CB_NORMALIZE_IMAGE + cv2.CALIB_CB_FAST_CHECK
)

#: Fewest usable views for a calibration.
MIN_VIEWS = 3


class CalibrationError(ValueError):
    """The views cannot give a calibration (too few boards found, mixed image sizes ...)."""


@dataclass(frozen=True)
class ChessboardTarget:
    """A chessboard by its inner corners.

    Attributes:
        columns, rows: inner corners per row and per column (OpenCV's ``9x6``).
        square_m: edge of a square, metres.
    """

    columns: int
    rows: int
    square_m: float

    def object_points(self) -> np.ndarray:
        """(columns * rows, 3) corners on the board plane, metres, in OpenCV's order."""
        j, i = np.meshgrid(np.arange(self.columns), np.arange(self.rows))
        return np.column_stack(
            [j.ravel() * self.square_m, i.ravel() * self.square_m, np.zeros(j.size)]
        ).astype(np.float32)


@dataclass(frozen=True)
class CharucoTarget:
    """A ChArUco board.

    Attributes:
        columns, rows: squares per row and per column.
        square_m: edge of a chessboard square, metres.
        marker_m: edge of an ArUco marker, metres.
        dictionary: OpenCV dictionary name (``DICT_5X5_100``).
    """

    columns: int
    rows: int
    square_m: float
    marker_m: float
    dictionary: str = "DICT_5X5_100"

    def board(self) -> cv2.aruco.CharucoBoard:
        """The OpenCV board object."""
        if not hasattr(cv2.aruco, self.dictionary) or not self.dictionary.startswith("DICT_"):
            raise CalibrationError(f"unknown ArUco dictionary {self.dictionary!r}")
        if self.marker_m >= self.square_m:
            raise CalibrationError(
                f"the marker ({self.marker_m} m) must be smaller than the square ({self.square_m} m)"
            )
        dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        return cv2.aruco.CharucoBoard(
            (self.columns, self.rows), self.square_m, self.marker_m, dictionary
        )


@dataclass(frozen=True)
class View:
    """Board points found in one image.

    Attributes:
        file: the image's name (as given).
        object_points: (N, 3) float32 board points, metres.
        image_points: (N, 2) float32 pixels, OpenCV convention.
    """

    file: str
    object_points: np.ndarray
    image_points: np.ndarray


@dataclass(frozen=True)
class Calibration:
    """The result of :func:`calibrate`.

    Attributes:
        intrinsics: camera matrix and distortion (k1, k2, p1, p2, k3).
        rms_px: RMS reprojection error over all points, pixels.
        per_view_rms_px: (V,) RMS per view, pixels.
        views: the views used.
        rvecs, tvecs: (V, 3) board poses per view (OpenCV rotation vectors, metres).
        flags: OpenCV calibration flags used.
        aspect_ratio: fx / fy when the aspect ratio was fixed, else None.
        skipped: image files where no board was found.
    """

    intrinsics: Intrinsics
    rms_px: float
    per_view_rms_px: np.ndarray
    views: tuple[View, ...]
    rvecs: np.ndarray
    tvecs: np.ndarray
    flags: int
    aspect_ratio: float | None
    skipped: tuple[str, ...]

    def outlier_views(self, factor: float = 3.0, floor_px: float = 0.5) -> list[tuple[str, float]]:
        """Views whose RMS exceeds ``factor`` times the median and ``floor_px``: (file, rms)."""
        median = float(np.median(self.per_view_rms_px))
        limit = max(factor * median, floor_px)
        return [(v.file, float(e)) for v, e in zip(self.views, self.per_view_rms_px) if e > limit]

    def warnings(self) -> list[str]:
        """Sentences about outlier views and skipped images."""
        median = float(np.median(self.per_view_rms_px))
        out = [
            f"view {file}: reprojection error {err:.2f} px, {err / median:.1f} times the median "
            f"({median:.2f} px): check it for blur or a moved board, or leave it out"
            for file, err in self.outlier_views()
        ]
        if self.skipped:
            out.append(f"no board found in {len(self.skipped)} image(s): {', '.join(self.skipped)}")
        return out


def parse_grid(text: str) -> tuple[int, int]:
    """``"9x6"`` -> (9, 6); ValueError naming the text otherwise."""
    parts = text.lower().split("x")
    if len(parts) != 2 or not all(p.isdigit() and 2 <= int(p) <= 100 for p in parts):
        raise ValueError(f"expected COLUMNSxROWS such as 9x6 (each 2..100), got {text!r}")
    return int(parts[0]), int(parts[1])


def find_chessboard(gray: np.ndarray, target: ChessboardTarget) -> np.ndarray | None:
    """Sub-pixel inner corners (columns * rows, 2) float32, or None when the board is not found."""
    found, corners = cv2.findChessboardCorners(
        gray, (target.columns, target.rows), flags=_CHESSBOARD_FLAGS
    )
    if not found:
        return None
    corners = cv2.cornerSubPix(gray, corners, (11, 11), (-1, -1), _SUBPIX_CRITERIA)
    return corners.reshape(-1, 2)


def find_charuco(
    gray: np.ndarray, board: cv2.aruco.CharucoBoard, min_corners: int = 6
) -> tuple[np.ndarray, np.ndarray] | None:
    """ChArUco corners: (object points (N, 3), image points (N, 2)) float32, or None.

    None when fewer than ``min_corners`` (or only collinear ones) are found.
    """
    detector = cv2.aruco.CharucoDetector(board)
    corners, ids, _, _ = detector.detectBoard(gray)
    if ids is None or len(ids) < min_corners:
        return None
    if board.checkCharucoCornersCollinear(ids):
        return None
    obj, img = board.matchImagePoints(corners, ids)
    return obj.reshape(-1, 3).astype(np.float32), img.reshape(-1, 2).astype(np.float32)


def collect_views(
    files: Sequence[str | os.PathLike],
    target: ChessboardTarget | CharucoTarget,
    progress: bool = False,
) -> tuple[list[View], list[str], tuple[int, int]]:
    """Find the board in every image.

    Returns:
        (views, skipped files, (width, height)).

    Raises:
        CalibrationError: the images differ in size.
        FileNotFoundError: an image cannot be read.
    """
    from voke.progress import progress_bar

    board = target.board() if isinstance(target, CharucoTarget) else None
    views, skipped = [], []
    size = None
    for file in progress_bar(files, desc="finding the board", unit="image", disable=not progress):
        gray = read_image_gray(file)
        this_size = (gray.shape[1], gray.shape[0])
        if size is None:
            size = this_size
        elif this_size != size:
            raise CalibrationError(
                f"{file}: the image is {this_size[0]}x{this_size[1]}, the first was "
                f"{size[0]}x{size[1]}: calibrate each camera resolution separately"
            )
        name = str(file)
        if board is None:
            corners = find_chessboard(gray, target)
            if corners is None:
                skipped.append(name)
                continue
            views.append(View(name, target.object_points(), corners))
        else:
            found = find_charuco(gray, board)
            if found is None:
                skipped.append(name)
                continue
            views.append(View(name, *found))
    if size is None:
        raise CalibrationError("no images given")
    return views, skipped, size


def calibrate(
    views: Sequence[View],
    image_size: tuple[int, int],
    *,
    flags: int = 0,
    aspect_ratio: float | None = None,
    skipped: Sequence[str] = (),
) -> Calibration:
    """Calibrate a pinhole camera with 5 distortion terms from board views.

    Args:
        views: at least :data:`MIN_VIEWS` views.
        image_size: (width, height), pixels.
        flags: OpenCV ``CALIB_*`` flags.
        aspect_ratio: fix fx / fy to this value (adds ``CALIB_FIX_ASPECT_RATIO``).
        skipped: image files without a board (reported in the warnings).

    Raises:
        CalibrationError: too few views.
    """
    if len(views) < MIN_VIEWS:
        raise CalibrationError(
            f"the board was found in {len(views)} image(s); a calibration needs at least "
            f"{MIN_VIEWS} (better 10-20 from different angles)"
        )
    K0 = np.eye(3)
    if aspect_ratio is not None:
        flags |= cv2.CALIB_FIX_ASPECT_RATIO
        K0[0, 0] = aspect_ratio
    rms, K, dist, rvecs, tvecs, _, _, per_view = cv2.calibrateCameraExtended(
        [v.object_points for v in views],
        [v.image_points.reshape(-1, 1, 2) for v in views],
        tuple(image_size),
        K0,
        None,
        flags=flags,
    )
    dist = np.ravel(dist)[:5]
    intr = Intrinsics(
        int(image_size[0]),
        int(image_size[1]),
        float(K[0, 0]),
        float(K[1, 1]),
        float(K[0, 2]),
        float(K[1, 2]),
        tuple(float(d) for d in dist),
    )
    return Calibration(
        intrinsics=intr,
        rms_px=float(rms),
        per_view_rms_px=np.ravel(per_view).astype(float),
        views=tuple(views),
        rvecs=np.array([np.ravel(r) for r in rvecs]),
        tvecs=np.array([np.ravel(t) for t in tvecs]),
        flags=int(flags),
        aspect_ratio=aspect_ratio,
        skipped=tuple(skipped),
    )


def opencv_yaml(
    intr: Intrinsics,
    calibration: Calibration | None = None,
    target: ChessboardTarget | CharucoTarget | None = None,
    source: str | None = None,
) -> str:
    """The calibration as OpenCV YAML text (the sample's keys; see the module docstring).

    Args:
        intr: the intrinsics to write.
        calibration: the calibration they came from (for the errors and extrinsics), or None for
            intrinsics read from a device.
        target: the board used.
        source: where device intrinsics came from (``realsense:SERIAL``), written as a comment.
    """
    fs = cv2.FileStorage("calibration.yml", cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_MEMORY)
    fs.write("calibration_time", dt.datetime.now().astimezone().strftime("%c %z").strip())
    if source is not None:
        fs.writeComment(f"intrinsics read from {source} (factory calibration)")
    fs.write("nframes", len(calibration.views) if calibration else 0)
    fs.write("image_width", intr.width)
    fs.write("image_height", intr.height)
    if target is not None:
        fs.write("board_width", target.columns)
        fs.write("board_height", target.rows)
        fs.write("square_size", float(target.square_m))
    if calibration is not None:
        if calibration.aspect_ratio is not None:
            fs.write("aspectRatio", float(calibration.aspect_ratio))
        fs.write("flags", calibration.flags)
    fs.write("camera_matrix", intr.K)
    fs.write("distortion_coefficients", intr.dist_array.reshape(-1, 1))
    if calibration is not None:
        fs.write("avg_reprojection_error", calibration.rms_px)
        fs.write(
            "per_view_reprojection_errors",
            calibration.per_view_rms_px.reshape(-1, 1).astype(np.float32),
        )
        fs.write("extrinsic_parameters", np.hstack([calibration.rvecs, calibration.tvecs]))
        fs.startWriteStruct("view_files", cv2.FILE_NODE_SEQ)
        for view in calibration.views:
            fs.write("", view.file)
        fs.endWriteStruct()
    return fs.releaseAndGetString()


def write_calibration(path: str | os.PathLike, text: str, overwrite: bool = False) -> None:
    """Write calibration YAML atomically; FileExistsError unless ``overwrite``."""
    path = Path(path)
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path} exists; choose another --out or pass --force")
    atomic_write_text(path, text)


def realsense_intrinsics(
    serial: str | None, image_size: tuple[int, int] = (640, 480), fps: int = 30
) -> tuple[Intrinsics, str]:
    """The factory intrinsics of a RealSense colour stream (optional extra ``realsense``).

    Args:
        serial: the camera's serial number, or None for the only connected one.
        image_size: (width, height) of the colour stream.
        fps: frame rate of the colour stream.

    Returns:
        (intrinsics, source description ``realsense:SERIAL``).

    Raises:
        CalibrationError: pyrealsense2 is missing, or the camera cannot be started.
    """
    try:
        import pyrealsense2 as rs
    except ImportError:
        raise CalibrationError(
            "reading RealSense intrinsics needs pyrealsense2: pip install 'voke[realsense]'"
        ) from None
    from voke.sources import intrinsics_from_realsense

    pipeline, config = rs.pipeline(), rs.config()
    if serial:
        config.enable_device(serial)
    config.enable_stream(rs.stream.color, image_size[0], image_size[1], rs.format.rgb8, fps)
    try:
        profile = pipeline.start(config)
    except RuntimeError as err:
        raise CalibrationError(f"cannot start RealSense {serial or '(any)'}: {err}") from None
    try:
        device_serial = profile.get_device().get_info(rs.camera_info.serial_number)
        stream = profile.get_stream(rs.stream.color).as_video_stream_profile()
        intr = intrinsics_from_realsense(stream.get_intrinsics())
    finally:
        pipeline.stop()
    return intr, f"realsense:{device_serial}"
