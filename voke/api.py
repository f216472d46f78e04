"""VOKE from a lab's own code: a trained run as a shape sensor in a control loop.

    from voke import ShapeSensor

    with ShapeSensor.load("runs/wax") as sensor:
        sensor.warm_up()                                          # first call as fast as later
        reading = sensor.estimate({"cam0": image0, "cam1": image1})  # (H, W, 3) uint8 RGB
        reading.keypoints      # (K, 3) metres, base frame
        reading.t_capture_s    # when the images were taken (time.time(), or the caller's stamp)
        reading.t_estimate_s   # when the key points were ready
        reading.latency_s      # the difference

        for reading in sensor.readings("dataset:datasets/wax", frames=100):
            ...                # t_capture_s is each frame pair's capture

Each call runs the live engine's path (masks, the network, decoding, and with ``refine=True``
the silhouette refinement) in the calling thread; for a threaded pipeline with sinks, use
:func:`voke.live.session.open_session`. A reading carries its quality: refined, the network's own
key points, each camera's fit residual and whether the fit is too poor to trust (``doubtful``);
for a run that knows its training poses, how far the estimate is from them (``novelty_mm``,
``novel``).
"""

from __future__ import annotations

import os
import time
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, replace
from types import TracebackType
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from voke.config import RigConfig
    from voke.live.backend_choice import BackendChoice
    from voke.live.pipeline import Estimator
    from voke.training.run import LoadedRun

#: What :meth:`ShapeSensor.estimate` takes: ``{camera: image}`` or the images in camera order.
Images = Mapping[str, np.ndarray] | Sequence[np.ndarray]


@dataclass(frozen=True)
class ShapeReading:
    """One estimate of the robot's shape.

    Attributes:
        keypoints: (K, 3) key points, metres, in the base frame (the refined ones when the
            sensor refines).
        names: the key points' names (``p1``, ``p2``, ...), in row order.
        pcc: (n, 2) kappa (1/m) and phi (rad) per section for PCC runs, else None.
        t_capture_s: host wall-clock time of the capture (``time.time()``, seconds of Unix time):
            the frame pair's capture for :meth:`ShapeSensor.readings`, the caller's stamp or the
            call's start for :meth:`ShapeSensor.estimate`.
        t_estimate_s: host wall-clock time when the key points were ready, seconds of Unix time.
        seq: the frame pair's sequence number from a source or the caller, else None.
        stamps_s: ``{camera: capture stamp}`` on the source's clock (seconds), from a source;
            None for :meth:`ShapeSensor.estimate`.
        time_s: simulated or recorded time of the frame pair (seconds), or None.
        raw_keypoints: (K, 3) the network's key points before the refinement (metres, base
            frame), or None when not refined.
        residual_px: (C,) per camera the refinement's fit residual, image pixels, or None.
        doubtful: the refinement's fit is too poor to trust the estimate (False unrefined).
        novelty_mm: how unlike the run's training poses the estimate is (distance of the key
            points to the nearest training pose, mean over the key points, mm), or None for a run
            without its training poses (trained before VOKE wrote them).
        novel: the run's novelty flag: the reading's tip error is likely above 3 % of the
            length (a refined reading by its fit's bend ratio, an unrefined one by its masks'
            distance from the training masks, each above the run's threshold from its
            validation split: :mod:`voke.training.novelty`), or None without novelty.
    """

    keypoints: np.ndarray
    names: tuple[str, ...]
    pcc: np.ndarray | None
    t_capture_s: float
    t_estimate_s: float
    seq: int | None = None
    stamps_s: Mapping[str, float] | None = None
    time_s: float | None = None
    raw_keypoints: np.ndarray | None = None
    residual_px: np.ndarray | None = None
    doubtful: bool = False
    novelty_mm: float | None = None
    novel: bool | None = None

    @property
    def tip(self) -> np.ndarray:
        """(3,) the last key point, metres, base frame."""
        return self.keypoints[-1]

    @property
    def latency_s(self) -> float:
        """Seconds from the capture (``t_capture_s``) to the key points (``t_estimate_s``)."""
        return self.t_estimate_s - self.t_capture_s

    @property
    def refined(self) -> bool:
        """Whether the key points are the refinement's."""
        return self.raw_keypoints is not None


def check_images(
    images: Images, cameras: Sequence[str], image_sizes: Mapping[str, tuple[int, int]]
) -> list[np.ndarray]:
    """The images in camera order, checked: one (H, W, 3) uint8 RGB image per camera.

    Args:
        images: ``{camera: image}`` or the images in camera order.
        cameras: the camera names, in the network's input order.
        image_sizes: ``{camera: (width, height)}`` in pixels, for the cameras whose size is
            known (the run's rig).

    Raises:
        ValueError: a camera missing or unknown, the wrong number of images, or an image that is
            not a NumPy array, not uint8, grayscale (H, W), not 3 channels, or not of the camera's
            size; the message names the camera and what was expected.
    """
    if isinstance(images, Mapping):
        if sorted(images) != sorted(cameras):
            raise ValueError(f"expected images of cameras {list(cameras)}, got {sorted(images)}")
        ordered = [images[camera] for camera in cameras]
    else:
        ordered = list(images)
        if len(ordered) != len(cameras):
            raise ValueError(
                f"expected {len(cameras)} images (cameras {list(cameras)}), got {len(ordered)}"
            )
    for camera, image in zip(cameras, ordered):
        if not isinstance(image, np.ndarray):
            raise ValueError(
                f"camera {camera!r}: expected a NumPy array, got {type(image).__name__}"
            )
        if image.ndim == 2:
            raise ValueError(
                f"camera {camera!r}: a grayscale image {image.shape}; expected (H, W, 3) RGB "
                f"(cv2.cvtColor(image, cv2.COLOR_GRAY2RGB) converts one)"
            )
        if image.ndim != 3 or image.shape[2] != 3:
            raise ValueError(
                f"camera {camera!r}: expected an (H, W, 3) RGB image, got shape {image.shape}"
            )
        if image.dtype != np.uint8:
            raise ValueError(
                f"camera {camera!r}: expected uint8 pixels (0..255), got {image.dtype}"
            )
        if camera in image_sizes:
            width, height = image_sizes[camera]
            if image.shape[:2] != (height, width):
                raise ValueError(
                    f"camera {camera!r}: expected the rig's image size {width}x{height}, got "
                    f"{image.shape[1]}x{image.shape[0]}"
                )
    return ordered


class ShapeSensor:
    """A trained run that turns two camera images into key points.

    Use as a context manager (``with ShapeSensor.load(run) as sensor:``) or call :meth:`close`
    when done; a closed sensor refuses to estimate.

    Args:
        run: a loaded run (:func:`voke.training.load_run`).
        estimator: its :class:`voke.live.pipeline.Estimator` (with a refiner to refine).
        backend_choice: what ``backend="auto"`` timed and compared
            (:class:`voke.live.backend_choice.BackendChoice`), or None for a named back-end.
    """

    def __init__(
        self, run: LoadedRun, estimator: Estimator, backend_choice: BackendChoice | None = None
    ) -> None:
        self.run = run
        self.estimator = estimator
        self.backend_choice = backend_choice
        rig = run.rig
        self.image_sizes: dict[str, tuple[int, int]] = (
            {} if rig is None else {c.name: tuple(c.image_size) for c in rig.cameras}
        )
        self._closed = False

    @classmethod
    def load(
        cls,
        run_dir: str | os.PathLike[str],
        backend: str = "auto",
        threads: int | None = None,
        *,
        refine: bool = False,
        reference: str | os.PathLike[str] | None = None,
    ) -> ShapeSensor:
        """Load the run ``voke train --out`` wrote.

        Args:
            run_dir: the run folder.
            backend: an inference back-end (:data:`voke.live.backends.BACKENDS`), or ``auto``
                (the default, as ``voke live``'s: every back-end timed on the run's network and
                test frames, the fastest whose key points lie within 0.1 mm of fp32's kept,
                :func:`voke.live.backend_choice.choose_backend`, timed at load; the pick in
                :attr:`backend_choice`).
            threads: intra-op threads of the back-end (default: the back-end's).
            refine: refine every estimate on its masks (``voke live --refine silhouette``), so
                that readings carry the fit's residual and ``doubtful``.
            reference: the cameras' measured poses for ``refine``, a ``voke-align save`` file
                (default: the run's simulated camera poses).

        Raises:
            ValueError: not a run folder, or an unreadable checkpoint (the message names it);
                ``refine`` without camera poses.
        """
        from voke.config import LiveConfig
        from voke.live.backend_choice import choose_backend
        from voke.live.pipeline import Estimator
        from voke.live.session import live_refiner
        from voke.training import load_run

        run = load_run(run_dir)
        refiner = None
        if refine:
            refiner = live_refiner(run, LiveConfig(refine="silhouette"), run.rig, reference)
        elif reference is not None:
            raise ValueError(f"reference {reference}: only used with refine=True")
        choice = None
        if backend == "auto":
            tolerance_mm = LiveConfig().backend_tolerance_mm
            choice = choose_backend(run, threads, tolerance_mm=tolerance_mm)
        forward = backend if choice is None else choice.backend
        return cls(run, Estimator.from_run(run, forward, threads, refiner=refiner), choice)

    # -- lifetime --------------------------------------------------------------------------

    def __enter__(self) -> ShapeSensor:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self.close()

    def close(self) -> None:
        """Stop the preprocessing threads; later calls raise RuntimeError. Closing twice is fine."""
        if self._closed:
            return
        self._closed = True
        close = getattr(self.estimator.mask_fn, "close", None)
        if close is not None:
            close()

    @property
    def closed(self) -> bool:
        """Whether :meth:`close` was called."""
        return self._closed

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError(f"{self.run.path}: the shape sensor was closed")

    def warm_up(self, images: Images | None = None, repeats: int = 3) -> ShapeSensor:
        """Run the whole path ``repeats`` times before the first real estimate.

        The first estimate of a process pays for allocations, thread start-up and the back-end's
        first run. ``images`` like those to come (a pair from the cameras) take the path real
        estimates take; blank images of the rig's size (the default) give empty masks, which
        leave the network's sparse first layer almost no work (the README measures both).
        Returns the sensor, so that ``ShapeSensor.load(run).warm_up()`` chains.

        Args:
            images: one image per camera (as :meth:`estimate` takes), or None for blank ones.
            repeats: how many times to run the path.

        Raises:
            ValueError: ``images`` that :meth:`estimate` would refuse, or none and a run without
                a rig (so no image size).
            RuntimeError: the sensor was closed.
        """
        self._check_open()
        if images is not None:
            ordered = check_images(images, self.cameras, self.image_sizes)
        elif sorted(self.image_sizes) == sorted(self.cameras):
            sizes = [self.image_sizes[camera] for camera in self.cameras]
            ordered = [np.zeros((height, width, 3), np.uint8) for width, height in sizes]
        else:
            raise ValueError(f"{self.run.path}: the run has no rig.yaml, so no image size")
        for _ in range(repeats):
            self._reading(ordered, time.time())
        return self

    # -- estimates -------------------------------------------------------------------------

    @property
    def cameras(self) -> tuple[str, ...]:
        """The camera names, in the network's input order."""
        return self.estimator.cameras

    @property
    def keypoint_names(self) -> tuple[str, ...]:
        """The key points' names, in row order of every reading."""
        return tuple(self.run.robot.keypoint_names)

    @property
    def refines(self) -> bool:
        """Whether readings are refined (``load(refine=True)``)."""
        return self.estimator.refiner is not None

    def _reading(
        self,
        ordered: Sequence[np.ndarray],
        t_capture_s: float,
        seq: int | None = None,
        stamps_s: Mapping[str, float] | None = None,
        time_s: float | None = None,
    ) -> ShapeReading:
        """The path on checked images in camera order, as a reading with the fit's quality."""
        estimator = self.estimator
        masks = estimator.masks(list(ordered))
        keypoints, pcc = estimator.predict(masks)
        reading = ShapeReading(
            keypoints, self.keypoint_names, pcc, t_capture_s, time.time(), seq, stamps_s, time_s
        )
        if estimator.refiner is not None:
            fit = estimator.refiner(masks, keypoints, pcc)
            reading = replace(
                reading,
                keypoints=fit.keypoints,
                pcc=None if pcc is None else fit.pcc,
                raw_keypoints=keypoints,
                residual_px=np.asarray(fit.residual_px, dtype=float),
                doubtful=estimator.refiner.doubtful(fit),
            )
        if estimator.novelty is not None:  # of the key points given, as the live engine's
            fitted = fit if estimator.refiner is not None else None
            novelty = estimator.novelty.assess(reading.keypoints, masks, fitted)
            reading = replace(reading, novelty_mm=novelty.novelty_mm, novel=novelty.novel)
        if estimator.refiner is None and estimator.novelty is None:
            return reading
        return replace(reading, t_estimate_s=time.time())

    def estimate(
        self, images: Images, t_capture_s: float | None = None, seq: int | None = None
    ) -> ShapeReading:
        """Key points from one image per camera.

        Args:
            images: ``{camera: image}`` or in camera order; (H, W, 3) uint8 RGB at the rig's
                image size.
            t_capture_s: when the images were taken, host wall clock (``time.time()``); default:
                now, so ``latency_s`` is the computation alone.
            seq: a number to carry on the reading (a control loop's frame count).

        Raises:
            ValueError: an image of the wrong camera, shape, channels, size or dtype.
            RuntimeError: the sensor was closed.
        """
        self._check_open()
        start = time.time() if t_capture_s is None else float(t_capture_s)
        return self._reading(check_images(images, self.cameras, self.image_sizes), start, seq)

    def readings(
        self,
        source: str,
        frames: int | None = None,
        rig: RigConfig | None = None,
        rate_hz: float | None = None,
    ) -> Iterator[ShapeReading]:
        """Readings of a live or recorded source, one per frame pair, until it ends.

        Args:
            source: a source spec (``sim``, ``dataset:DIR``, ``video:A,B``, ``uvc:0,1``,
                ``realsense:S0,S1``; see :func:`voke.sources.open_source`).
            frames: stop after this many readings.
            rig: the cameras (default: the run's rig).
            rate_hz: the source's rate (sim: 30 Hz; replays: as fast as read).

        Raises:
            ValueError: the source's cameras or images do not fit the run.
            RuntimeError: the sensor was closed.
        """
        from voke.config import load_board
        from voke.sources import open_source

        self._check_open()
        rig = rig or self.run.rig
        self.run.check_fits(f"source {source!r}", rig=rig)
        sizes = self.image_sizes if rig is None else {c.name: c.image_size for c in rig.cameras}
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
                ordered = check_images(frame.images, self.cameras, sizes)
                yield self._reading(
                    ordered, frame.t_capture_s, frame.seq, dict(frame.stamps_s), frame.time_s
                )
                delivered += 1


__all__ = ["Images", "ShapeReading", "ShapeSensor", "check_images"]
