"""VOKE from a lab's own code: a trained run as a shape sensor in a control loop.

    from voke import ShapeSensor

    sensor = ShapeSensor.load("runs/wax")
    reading = sensor.estimate({"cam0": image0, "cam1": image1})  # (H, W, 3) uint8 RGB
    reading.keypoints      # (K, 3) metres, base frame
    reading.latency_s      # images in to key points out

    for reading in sensor.readings("dataset:datasets/wax", frames=100):
        ...                # latency_s counts from each frame's capture

Each call runs the live engine's path (masks, the network, decoding) in the calling thread; for
a threaded pipeline with sinks, use :func:`voke.live.session.open_session`.
"""

from __future__ import annotations

import os
import time
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ShapeReading:
    """One estimate of the robot's shape.

    Attributes:
        keypoints: (K, 3) key points, metres, in the base frame.
        names: the key points' names (``p1``, ``p2``, ...), in row order.
        pcc: (n, 2) kappa (1/m) and phi (rad) per section for PCC runs, else None.
        latency_s: seconds from the images (their capture, for :meth:`ShapeSensor.readings`)
            to the key points.
        seq: the frame pair's sequence number from a source, else None.
    """

    keypoints: np.ndarray
    names: tuple[str, ...]
    pcc: np.ndarray | None
    latency_s: float
    seq: int | None = None

    @property
    def tip(self) -> np.ndarray:
        """(3,) the last key point, metres, base frame."""
        return self.keypoints[-1]


class ShapeSensor:
    """A trained run that turns two camera images into key points.

    Args:
        run: a loaded run (:func:`voke.training.load_run`).
        estimator: its :class:`voke.live.pipeline.Estimator`.
    """

    def __init__(self, run, estimator) -> None:
        self.run = run
        self.estimator = estimator

    @classmethod
    def load(
        cls, run_dir: str | os.PathLike, backend: str = "compiled", threads: int | None = None
    ) -> ShapeSensor:
        """Load the run ``voke train --out`` wrote.

        Args:
            run_dir: the run folder.
            backend: an inference back-end (:data:`voke.live.backends.BACKENDS`).
            threads: intra-op threads of the back-end (default: the back-end's).

        Raises:
            ValueError: not a run folder, or an unreadable checkpoint (the message names it).
        """
        from voke.live.pipeline import Estimator
        from voke.training import load_run

        run = load_run(run_dir)
        return cls(run, Estimator.from_run(run, backend, threads))

    @property
    def cameras(self) -> tuple[str, ...]:
        """The camera names, in the network's input order."""
        return self.estimator.cameras

    @property
    def keypoint_names(self) -> tuple[str, ...]:
        return tuple(self.run.robot.keypoint_names)

    def estimate(self, images: Mapping[str, np.ndarray] | Sequence[np.ndarray]) -> ShapeReading:
        """Key points from one image per camera.

        Images as ``{camera: image}`` or in camera order; (H, W, 3) uint8 RGB at the rig's image
        size.
        """
        start = time.perf_counter()
        keypoints, pcc = self.estimator.estimate(images)
        return ShapeReading(keypoints, self.keypoint_names, pcc, time.perf_counter() - start)

    def readings(
        self,
        source: str,
        frames: int | None = None,
        rig=None,
        rate_hz: float | None = None,
    ) -> Iterator[ShapeReading]:
        """Readings of a live or recorded source, one per frame pair, until it ends.

        Args:
            source: a source spec (``sim``, ``dataset:DIR``, ``video:A,B``, ``uvc:0,1``,
                ``realsense:S0,S1``; see :func:`voke.sources.open_source`).
            frames: stop after this many readings.
            rig: the cameras (default: the run's rig).
            rate_hz: the source's rate (sim: 30 Hz; replays: as fast as read).
        """
        from voke.config import load_board
        from voke.sources import open_source

        rig = rig or self.run.rig
        self.run.check_fits(f"source {source!r}", rig=rig)
        with open_source(
            source,
            camera_names=self.cameras,
            rig=rig,
            robot=self.run.robot,
            board=load_board("base") if source == "sim" else None,
            rate_hz=rate_hz,
            frames=frames,
        ) as frame_source:
            delivered = 0
            while frames is None or delivered < frames:
                frame = frame_source.read()
                if frame is None:
                    return
                keypoints, pcc = self.estimator.estimate(frame.images)
                latency_s = time.time() - frame.t_capture_s
                yield ShapeReading(keypoints, self.keypoint_names, pcc, latency_s, frame.seq)
                delivered += 1


__all__ = ["ShapeReading", "ShapeSensor"]
