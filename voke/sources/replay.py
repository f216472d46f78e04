"""Replays: a VOKE dataset with its ground truth, and one camera's video file or image folder."""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np

from voke.geometry import Intrinsics, rig_intrinsics
from voke.sources.frames import (
    CameraFrame,
    GroundTruth,
    Pacer,
    SourceBase,
    SourceError,
    StereoFrame,
    to_rgb,
)
from voke.sources.pairing import SyncedSource

if TYPE_CHECKING:
    from voke.sources.spec import SourceOptions

#: The image files an image folder is read from.
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


class DatasetSource(SourceBase):
    """Replay a VOKE dataset (format v1) with its ground truth.

    Args:
        root: the dataset folder.
        rate_hz: replay rate in Hz; ``None`` replays as fast as the consumer reads; ``"recorded"``
            keeps the recorded time stamps' spacing.
        split: only the rows of this split (``train``, ``val``, ``test``), or all rows.
        loop: start again after the last row (never exhausted).
        frames: stop after this many frames (None: at the end, or never with ``loop``).
    """

    def __init__(
        self,
        root: str | os.PathLike,
        rate_hz: float | str | None = None,
        split: str | None = None,
        loop: bool = False,
        frames: int | None = None,
    ) -> None:
        from voke.data.dataset import read_dataset

        super().__init__()
        self.dataset = read_dataset(root)
        rows = np.arange(len(self.dataset))
        if split is not None:
            if self.dataset.split is None:
                raise ValueError(f"{root}: has no split column, cannot replay split {split!r}")
            rows = rows[self.dataset.split == split]
        if len(rows) == 0:
            raise ValueError(f"{root}: no frames to replay (split {split!r})")
        self.rows = rows
        self.camera_names = tuple(self.dataset.meta.cameras)
        self.loop = loop
        self.frames = frames
        self._recorded = rate_hz == "recorded"
        if isinstance(rate_hz, str) and not self._recorded:
            raise ValueError(f"rate_hz must be a number, None or 'recorded', got {rate_hz!r}")
        self._pacer = Pacer(None if self._recorded else rate_hz)
        self._pos = 0
        self._t0_host: float | None = None
        self._t0_rec = 0.0

    @property
    def intrinsics(self) -> dict[str, Intrinsics] | None:
        """The intrinsics of the dataset's rig, or None when it holds no rig of its cameras.

        Raises:
            ConfigError: a calibration file the rig names is missing or does not match.
        """
        rig = self.dataset.meta.rig
        if rig is None or not set(self.camera_names) <= set(rig.camera_names):
            return None
        intrinsics = rig_intrinsics(rig)
        return {name: intrinsics[name] for name in self.camera_names}

    def _wait_recorded(self, t_rec: float) -> None:
        now = time.perf_counter()
        if self._t0_host is None:
            self._t0_host, self._t0_rec = now, t_rec
        due = self._t0_host + (t_rec - self._t0_rec)
        if due > now:
            time.sleep(due - now)

    def read(self) -> StereoFrame | None:
        if self.frames is not None and self._seq >= self.frames:
            return None
        if self._pos >= len(self.rows):
            if not self.loop:
                return None
            self._pos, self._t0_host = 0, None
        i = int(self.rows[self._pos])
        self._pos += 1
        ds = self.dataset
        t_rec = float(ds.time_s[i])
        if self._recorded:
            self._wait_recorded(t_rec)
        else:
            self._pacer.wait()
        images = {cam: ds.load_image(cam, i) for cam in self.camera_names}
        truth = GroundTruth(
            keypoints=ds.keypoints[i].copy(), pcc=None if ds.pcc is None else ds.pcc[i].copy()
        )
        return StereoFrame(
            seq=self._next_seq(),
            images=images,
            stamps_s=dict.fromkeys(self.camera_names, t_rec),
            t_capture_s=time.time(),
            truth=truth,
            index=int(ds.frame[i]),
            time_s=t_rec,
        )


class VideoFileReader:
    """A recorded video file; time stamps are the file's presentation times.

    Args:
        name: camera name.
        path: the video file.
        intrinsics: the recording camera's calibration, when known.
    """

    def __init__(self, name: str, path: str | os.PathLike, intrinsics: Intrinsics | None = None):
        self.name = name
        self.path = Path(path)
        self.description = f"video:{self.path}"
        self._intrinsics = intrinsics
        self._cap: cv2.VideoCapture | None = None
        self._index = 0

    @property
    def intrinsics(self) -> Intrinsics | None:
        return self._intrinsics

    def open(self) -> None:
        if not self.path.is_file():
            raise FileNotFoundError(f"camera {self.name!r}: video {self.path} not found")
        cap = cv2.VideoCapture(str(self.path))
        if not cap.isOpened():
            raise SourceError(f"camera {self.name!r}: cannot decode video {self.path}")
        self._cap, self._index = cap, 0

    def read(self) -> CameraFrame | None:
        if self._cap is None:
            return None
        ok, image = self._cap.read()
        if not ok or image is None:
            return None
        stamp = self._cap.get(cv2.CAP_PROP_POS_MSEC) / 1000.0
        frame = CameraFrame(to_rgb(image), stamp, time.time(), self._index)
        self._index += 1
        return frame

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None


class ImageFolderReader:
    """A folder of images of one camera, read in file-name order.

    Time stamps are ``index / rate_hz`` (image folders carry no clock).

    Args:
        name: camera name.
        folder: the folder (png, jpg, bmp, tif files).
        rate_hz: the rate the images were taken at.
        intrinsics: the recording camera's calibration, when known.
    """

    def __init__(
        self,
        name: str,
        folder: str | os.PathLike,
        rate_hz: float = 30.0,
        intrinsics: Intrinsics | None = None,
    ) -> None:
        if rate_hz <= 0:
            raise ValueError(f"rate_hz must be > 0, got {rate_hz}")
        self.name = name
        self.folder = Path(folder)
        self.description = f"images:{self.folder}"
        self.rate_hz = float(rate_hz)
        self._intrinsics = intrinsics
        self._files: list[Path] = []
        self._index = 0

    @property
    def intrinsics(self) -> Intrinsics | None:
        return self._intrinsics

    def open(self) -> None:
        if not self.folder.is_dir():
            raise FileNotFoundError(f"camera {self.name!r}: image folder {self.folder} not found")
        files = sorted(p for p in self.folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not files:
            raise SourceError(
                f"camera {self.name!r}: no images ({', '.join(IMAGE_SUFFIXES)}) in {self.folder}"
            )
        self._files, self._index = files, 0

    def read(self) -> CameraFrame | None:
        if self._index >= len(self._files):
            return None
        path = self._files[self._index]
        image = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if image is None:
            raise SourceError(f"camera {self.name!r}: cannot decode image {path}")
        frame = CameraFrame(to_rgb(image), self._index / self.rate_hz, time.time(), self._index)
        self._index += 1
        return frame

    def close(self) -> None:
        self._files = []


def open_dataset(spec: str, targets: list[str], options: SourceOptions) -> DatasetSource:
    """The source table's factory of ``dataset:DIR`` (:data:`voke.sources.spec.SOURCES`).

    Args:
        spec: the spec.
        targets: the dataset folder.
        options: the replay rate (None: as fast as read) and the frame count.

    Returns:
        The replay, with the dataset's ground truth.
    """
    return DatasetSource(targets[0], rate_hz=options.rate_hz, frames=options.frames)


def open_video(spec: str, targets: list[str], options: SourceOptions) -> SyncedSource:
    """The source table's factory of ``video:A,B``: one video file per camera, paired.

    Args:
        spec: the spec.
        targets: one video file per camera, in camera order.
        options: the camera names, the rig's intrinsics, the pairing skew, the replay rate.

    Returns:
        The files' frames paired by time stamp.
    """
    readers = [
        VideoFileReader(camera, target, options.intrinsics(camera))
        for camera, target in zip(options.camera_names, targets)
    ]
    return SyncedSource(readers, options.live.max_pair_skew_s, live=False, rate_hz=options.rate_hz)


def open_images(spec: str, targets: list[str], options: SourceOptions) -> SyncedSource:
    """The source table's factory of ``images:DIR_A,DIR_B``: one image folder per camera.

    Args:
        spec: the spec.
        targets: one image folder per camera, in camera order.
        options: the camera names, the rig's intrinsics, the pairing skew, the replay rate.

    Returns:
        The folders' images paired by time stamp.
    """
    readers = [
        ImageFolderReader(camera, target, intrinsics=options.intrinsics(camera))
        for camera, target in zip(options.camera_names, targets)
    ]
    return SyncedSource(readers, options.live.max_pair_skew_s, live=False, rate_hz=options.rate_hz)
