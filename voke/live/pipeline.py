"""The online pipeline: capture, preprocessing and inference in threads, results to sinks.

::

    source.read() ─► [queue] ─► preprocess ─► [queue] ─► infer ─► Estimate ─► latest()
    (capture thread)            (preprocess thread)      (inference thread)  └─► sink workers

Each stage runs in its own thread; the queues between them are bounded (``queue_size``) and
drop their oldest item when full, so a slow stage makes the pipeline skip frames instead of
falling behind: the capture-to-estimate latency stays bounded by the stage times, whatever the
source's rate. (``lossless=True`` makes the queues block instead: for offline replays where
every frame must be estimated.) Every sink has its own thread and bounded queue, so a slow sink
(or a network receiver that reads nothing) never stalls inference.

The pipeline takes the work as callables, so it runs without a trained network in tests:

* ``preprocess(frame: StereoFrame) -> (C, S, S) bool`` masks,
* ``infer(masks) -> (keypoints (K, 3) metres base frame, pcc (n, 2) or None)``,
* optionally ``refine(masks, keypoints, pcc) -> voke.refine.Refinement`` (a
  :class:`SilhouetteRefiner`), run in the inference thread after ``infer`` and timed as its own
  stage: the estimate then carries the refined key points, the network's as ``raw_keypoints``,
  the fit and whether it is doubtful.

:class:`Estimator` bundles both for a trained run (:meth:`Estimator.from_run`) and also gives
the synchronous path ``estimate(images)`` that ``voke bench`` times.

For a user interface (the web app): ``start()`` runs the pipeline in the background;
``latest()`` returns the newest :class:`Estimate` (with the frame's images and the masks when
``keep_images``); ``stats()`` returns :class:`PipelineStats` (estimates per second, latency,
dropped frames, queue depths, per-stage times); ``stop()`` ends it. Sinks (the
:class:`voke.live.sinks.Sink` protocol) receive every estimate, in order, from their own thread.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from voke.refine import (
    CameraGeometry,
    RefineConfig,
    Refinement,
    refine_silhouette,
    start_from_keypoints,
)
from voke.shapes.pcc import pcc_to_kxy
from voke.sources import FrameSource, GroundTruth, StereoFrame

PreprocessFn = Callable[[StereoFrame], np.ndarray]
InferFn = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray | None]]
RefineFn = Callable[[np.ndarray, np.ndarray, np.ndarray | None], Refinement]


# --------------------------------------------------------------------------------------------
# Results
# --------------------------------------------------------------------------------------------


@dataclass
class Estimate:
    """The pipeline's result for one frame pair.

    Attributes:
        seq: the frame pair's sequence number (from the source).
        t_capture_s: host wall-clock time of the capture (``time.time()``).
        t_estimate_s: host wall-clock time when the estimate was ready.
        keypoints: (K, 3) key points, metres, base frame.
        pcc: (n, 2) kappa (1/m), phi (rad) per section for PCC runs, else None.
        stage_ms: milliseconds per stage: ``capture`` (inside ``source.read``), ``preprocess``,
            ``inference``, ``refine`` (when refined), ``queued`` (waiting between stages).
        truth: the source's ground truth, when it has one.
        index: position in a recording, or None.
        time_s: simulated or recorded time of the frame, or None.
        images: ``{camera: (H, W, 3) uint8 RGB}`` when the pipeline keeps images, else None.
        masks: (C, S, S) bool network input when the pipeline keeps images, else None.
        raw_keypoints: (K, 3) the network's key points when the estimate was refined (then
            ``keypoints`` and ``pcc`` are the refined ones), else None.
        refinement: the refinement's fit (per-camera residuals, matched share), or None.
        doubtful: the refinement's residual says the estimate should not be trusted.
        novelty_mm: distance from the estimate to the run's nearest training pose, mean over
            the key points, mm (:mod:`voke.training.novelty`), or None for a run without one.
        novel: ``novelty_mm`` is above the run's threshold: a pose unlike those trained on.
    """

    seq: int
    t_capture_s: float
    t_estimate_s: float
    keypoints: np.ndarray
    pcc: np.ndarray | None = None
    stage_ms: dict[str, float] = field(default_factory=dict)
    truth: GroundTruth | None = None
    index: int | None = None
    time_s: float | None = None
    images: dict[str, np.ndarray] | None = None
    masks: np.ndarray | None = None
    raw_keypoints: np.ndarray | None = None
    refinement: Refinement | None = None
    doubtful: bool = False
    novelty_mm: float | None = None
    novel: bool = False

    @property
    def latency_s(self) -> float:
        """Capture-to-estimate latency, seconds."""
        return self.t_estimate_s - self.t_capture_s


def _quantiles(values: Sequence[float]) -> dict[str, float]:
    if len(values) == 0:
        return {"median": float("nan"), "p90": float("nan")}
    arr = np.asarray(values, dtype=float)
    return {"median": float(np.median(arr)), "p90": float(np.percentile(arr, 90))}


@dataclass(frozen=True)
class PipelineStats:
    """A snapshot of a running (or finished) pipeline.

    Attributes:
        captured: frame pairs read from the source.
        estimates: estimates made.
        dropped: frame pairs dropped by the drop-oldest queues, ``{"preprocess": n,
            "inference": n}`` (the queue in front of each stage).
        source_dropped: frames the source discarded (no partner within the skew, no stamp,
            overflow), when the source reports it.
        fps: estimates per second over the recent window.
        latency_ms: capture-to-estimate latency over the recent window: ``median``, ``p90``.
        stage_ms: median milliseconds per stage over the recent window.
        queue_depth: items waiting in front of each stage now.
        sink_dropped: ``{sink name: estimates a sink's full queue dropped}``.
        elapsed_s: seconds since start.
        running: whether the threads still run.
    """

    captured: int
    estimates: int
    dropped: dict[str, int]
    source_dropped: int
    fps: float
    latency_ms: dict[str, float]
    stage_ms: dict[str, float]
    queue_depth: dict[str, int]
    sink_dropped: dict[str, int]
    elapsed_s: float
    running: bool

    @property
    def dropped_total(self) -> int:
        return sum(self.dropped.values()) + self.source_dropped

    def status_line(self) -> str:
        """One line for a terminal: rate, latency, queue depth, drops."""
        depth = "+".join(str(v) for v in self.queue_depth.values())
        return (
            f"{self.estimates} estimates | {self.fps:5.1f} fps | latency "
            f"{self.latency_ms['median']:5.1f} ms (p90 {self.latency_ms['p90']:5.1f}) | queue "
            f"{depth} | dropped {self.dropped_total}"
        )


# --------------------------------------------------------------------------------------------
# Queues and sink workers
# --------------------------------------------------------------------------------------------


class QueueClosedError(Exception):
    """Raised by :meth:`DropOldestQueue.get` when the queue is closed and empty."""


class DropOldestQueue:
    """A bounded FIFO whose ``put`` drops the oldest item when full (or blocks when lossless).

    Args:
        maxsize: capacity (>= 1).
        lossless: block in ``put`` until there is room instead of dropping.
    """

    def __init__(self, maxsize: int, lossless: bool = False) -> None:
        if maxsize < 1:
            raise ValueError(f"queue size must be >= 1, got {maxsize}")
        self.maxsize = maxsize
        self.lossless = lossless
        self._items: deque = deque()
        self._cond = threading.Condition()
        self._closed = False
        self.dropped = 0

    def __len__(self) -> int:
        with self._cond:
            return len(self._items)

    def put(self, item) -> bool:
        """Add ``item``; returns False if an old item was dropped to make room (or closed)."""
        with self._cond:
            if self.lossless:
                while len(self._items) >= self.maxsize and not self._closed:
                    self._cond.wait(0.1)
            if self._closed:
                return False
            dropped = len(self._items) >= self.maxsize
            if dropped:
                self._items.popleft()
                self.dropped += 1
            self._items.append(item)
            self._cond.notify_all()
            return not dropped

    def get(self, timeout: float | None = None):
        """The oldest item; waits for one.

        Raises QueueClosedError when closed and empty, TimeoutError after ``timeout`` seconds.
        """
        deadline = None if timeout is None else time.perf_counter() + timeout
        with self._cond:
            while not self._items:
                if self._closed:
                    raise QueueClosedError
                remaining = None if deadline is None else deadline - time.perf_counter()
                if remaining is not None and remaining <= 0:
                    raise TimeoutError("queue empty")
                self._cond.wait(0.1 if remaining is None else min(remaining, 0.1))
            item = self._items.popleft()
            self._cond.notify_all()
            return item

    def close(self) -> None:
        """No more puts; ``get`` drains what is left, then raises QueueClosedError."""
        with self._cond:
            self._closed = True
            self._cond.notify_all()


class SinkWorker:
    """Runs one sink in its own thread behind a bounded drop-oldest queue.

    Args:
        sink: the sink (``send(estimate)``, ``close()``, optional ``name``, optional
            ``queue_size``: its own capacity, e.g. large for a recorder).
        queue_size: estimates waiting at most when the sink names none; beyond, the oldest is
            dropped.
    """

    def __init__(self, sink, queue_size: int = 64) -> None:
        self.sink = sink
        self.name = getattr(sink, "name", type(sink).__name__)
        self.queue = DropOldestQueue(getattr(sink, "queue_size", queue_size))
        self.error: BaseException | None = None
        self.sent = 0
        self._sending = threading.Lock()  # held during send; close takes it, so never both
        self._closed = False
        self._thread = threading.Thread(target=self._loop, name=f"voke-sink-{self.name}")
        self._thread.daemon = True
        self._thread.start()

    def _loop(self) -> None:
        while True:
            try:
                estimate = self.queue.get()
            except QueueClosedError:
                return
            if self.error is not None:
                continue
            with self._sending:
                if self._closed:  # closed after the wait for the queue ran out: the rest is lost
                    return
                try:
                    self.sink.send(estimate)
                    self.sent += 1
                except Exception as err:  # reported by the pipeline; the sink is skipped now
                    self.error = err

    def put(self, estimate: Estimate) -> None:
        self.queue.put(estimate)

    def close(self, timeout_s: float = 10.0) -> None:
        """Deliver what is queued (up to ``timeout_s``), then close the sink.

        A send still running then finishes first, so a recorder is never finished (an MCAP
        footer written) in the middle of a message.
        """
        self.queue.close()
        self._thread.join(timeout_s)
        with self._sending:
            self._closed = True
            self.sink.close()


# --------------------------------------------------------------------------------------------
# The pipeline
# --------------------------------------------------------------------------------------------


@dataclass
class _Item:
    frame: StereoFrame
    t_read_s: float
    capture_ms: float
    masks: np.ndarray | None = None
    preprocess_ms: float = 0.0
    t_preprocessed_s: float = 0.0


class Pipeline:
    """Capture, preprocessing and inference in three threads; estimates to sinks.

    The source is read, and closed when the pipeline ends, in the capture thread (so sources
    bound to a thread, such as the simulator's OpenGL context, work).

    Args:
        source: the frame source (closed when the pipeline ends).
        preprocess: ``StereoFrame -> (C, S, S)`` masks.
        infer: masks -> ``(keypoints (K, 3), pcc (n, 2) or None)``.
        refine: optional ``(masks, keypoints, pcc) -> Refinement`` after ``infer`` (a
            :class:`SilhouetteRefiner`; its ``doubtful`` method marks estimates).
        sinks: receivers of every estimate (each gets its own thread).
        queue_size: capacity of each queue between stages (drop-oldest).
        lossless: block instead of dropping (offline replay).
        keep_images: hand each estimate's images and masks on (for views); the pipeline itself
            keeps only the latest estimate.
        window: number of recent estimates the rates and latencies are computed over.
        max_estimates: stop after this many estimates (None: until the source ends or stop()).
        sink_queue_size: capacity of a sink's queue when the sink names none.
        novelty: ``keypoints (K, 3) -> Novelty`` (:class:`voke.training.novelty.NoveltyModel`'s
            ``assess``) for each estimate, or None.
    """

    STAGES = ("preprocess", "inference")

    def __init__(
        self,
        source: FrameSource,
        preprocess: PreprocessFn,
        infer: InferFn,
        sinks: Sequence = (),
        queue_size: int = 2,
        refine: RefineFn | None = None,
        lossless: bool = False,
        keep_images: bool = False,
        window: int = 120,
        max_estimates: int | None = None,
        sink_queue_size: int = 64,
        novelty: Callable[[np.ndarray], object] | None = None,
    ) -> None:
        self.source = source
        self.novelty = novelty
        self.preprocess = preprocess
        self.infer = infer
        self.refine = refine
        self._sinks = list(sinks)
        self.sink_queue_size = sink_queue_size
        self.keep_images = keep_images
        self.max_estimates = max_estimates
        self.queues = {stage: DropOldestQueue(queue_size, lossless) for stage in self.STAGES}
        # (t_estimate_s, latency_s, stage_ms) of recent estimates (no images: they are big)
        self._recent: deque[tuple[float, float, dict]] = deque(maxlen=window)
        self._lock = threading.Lock()
        self._latest: Estimate | None = None
        self._captured = 0
        self._estimates = 0
        self._stop = threading.Event()
        self._done = threading.Event()
        self._threads: list[threading.Thread] = []
        self._workers: list[SinkWorker] = []
        self._errors: list[tuple[str, BaseException]] = []
        self._t_start = 0.0
        self._source_closed = False
        self._new_estimate = threading.Condition(self._lock)

    # -- threads ---------------------------------------------------------------------------

    def _fail(self, stage: str, err: BaseException) -> None:
        with self._lock:
            self._errors.append((stage, err))
        self._stop.set()

    def _capture_loop(self) -> None:
        queue = self.queues["preprocess"]
        try:
            while not self._stop.is_set():
                start = time.perf_counter()
                frame = self.source.read()
                if frame is None:
                    return
                t_read = time.time()
                with self._lock:
                    self._captured += 1
                queue.put(_Item(frame, t_read, (time.perf_counter() - start) * 1e3))
        except BaseException as err:
            self._fail("capture", err)
        finally:
            queue.close()
            self._close_source()

    def _close_source(self) -> None:
        """Close the source once, from the capture thread.

        Sources such as the simulator's OpenGL context must be closed in the thread that used them.
        """
        with self._lock:
            if self._source_closed:
                return
            self._source_closed = True
        try:
            self.source.close()
        except Exception as err:
            self._fail("source close", err)

    def _preprocess_loop(self) -> None:
        queue_in, queue_out = self.queues["preprocess"], self.queues["inference"]
        try:
            while True:
                try:
                    item = queue_in.get()
                except QueueClosedError:
                    return
                if self._stop.is_set():
                    return
                start = time.perf_counter()
                item.masks = self.preprocess(item.frame)
                item.preprocess_ms = (time.perf_counter() - start) * 1e3
                item.t_preprocessed_s = time.time()
                queue_out.put(item)
        except BaseException as err:
            self._fail("preprocess", err)
        finally:
            queue_out.close()

    def _inference_loop(self) -> None:
        queue = self.queues["inference"]
        try:
            while True:
                try:
                    item = queue.get()
                except QueueClosedError:
                    return
                if self._stop.is_set():
                    return
                start = time.perf_counter()
                keypoints, pcc = self.infer(item.masks)
                inference_ms = (time.perf_counter() - start) * 1e3
                raw_keypoints, refinement, refine_ms = None, None, 0.0
                if self.refine is not None:
                    start = time.perf_counter()
                    refinement = self.refine(item.masks, keypoints, pcc)
                    refine_ms = (time.perf_counter() - start) * 1e3
                    raw_keypoints, keypoints = keypoints, refinement.keypoints
                    pcc = None if pcc is None else refinement.pcc
                t_done = time.time()
                frame = item.frame
                latency_ms = (t_done - frame.t_capture_s) * 1e3
                stage_ms = {
                    "capture": item.capture_ms,
                    "preprocess": item.preprocess_ms,
                    "inference": inference_ms,
                }
                if self.refine is not None:
                    stage_ms["refine"] = refine_ms
                stage_ms["queued"] = max(
                    0.0,
                    latency_ms
                    - item.preprocess_ms
                    - inference_ms
                    - refine_ms
                    - (item.t_read_s - frame.t_capture_s) * 1e3,
                )
                novelty = None if self.novelty is None else self.novelty(keypoints)
                estimate = Estimate(
                    seq=frame.seq,
                    t_capture_s=frame.t_capture_s,
                    t_estimate_s=t_done,
                    keypoints=np.asarray(keypoints, dtype=float),
                    pcc=None if pcc is None else np.asarray(pcc, dtype=float),
                    stage_ms=stage_ms,
                    truth=frame.truth,
                    index=frame.index,
                    time_s=frame.time_s,
                    images=frame.images if self.keep_images else None,
                    masks=item.masks if self.keep_images else None,
                    raw_keypoints=raw_keypoints,
                    refinement=refinement,
                    doubtful=refinement is not None and self.refine.doubtful(refinement),
                    novelty_mm=None if novelty is None else novelty.novelty_mm,
                    novel=novelty is not None and novelty.novel,
                )
                self._publish(estimate)
                if self.max_estimates is not None and self._estimates >= self.max_estimates:
                    self._stop.set()
                    return
        except BaseException as err:
            self._fail("inference", err)
        finally:
            self._done.set()
            self._stop.set()

    def _publish(self, estimate: Estimate) -> None:
        for worker in self._workers:
            worker.put(estimate)
        with self._lock:
            self._latest = estimate
            self._recent.append((estimate.t_estimate_s, estimate.latency_s, estimate.stage_ms))
            self._estimates += 1
            self._new_estimate.notify_all()

    # -- control ---------------------------------------------------------------------------

    def start(self) -> Pipeline:
        """Start the threads (returns at once)."""
        if self._threads:
            raise RuntimeError("the pipeline was already started")
        self._t_start = time.perf_counter()
        self._workers = [SinkWorker(sink, self.sink_queue_size) for sink in self._sinks]
        for name, target in (
            ("capture", self._capture_loop),
            ("preprocess", self._preprocess_loop),
            ("inference", self._inference_loop),
        ):
            thread = threading.Thread(target=target, name=f"voke-{name}", daemon=True)
            thread.start()
            self._threads.append(thread)
        return self

    @property
    def running(self) -> bool:
        return bool(self._threads) and not self._done.is_set()

    @property
    def errors(self) -> list[tuple[str, BaseException]]:
        """``(stage, exception)`` for every stage or sink that failed."""
        with self._lock:
            errors = list(self._errors)
        return errors + [(f"sink {w.name}", w.error) for w in self._workers if w.error]

    def wait(self, timeout: float | None = None) -> bool:
        """Wait until the pipeline ends; returns whether it ended.

        It ends when the source is exhausted, at ``max_estimates`` or on an error.
        """
        return self._done.wait(timeout)

    def wait_for_estimates(self, count: int, timeout: float | None = None) -> bool:
        """Wait until at least ``count`` estimates were made (or the pipeline ended)."""
        deadline = None if timeout is None else time.perf_counter() + timeout
        with self._new_estimate:
            while self._estimates < count and not self._done.is_set():
                remaining = None if deadline is None else deadline - time.perf_counter()
                if remaining is not None and remaining <= 0:
                    return False
                self._new_estimate.wait(0.1 if remaining is None else min(0.1, remaining))
            return self._estimates >= count

    def stop(self, timeout_s: float = 10.0) -> PipelineStats:
        """Stop the threads, close the source, deliver what the sinks have queued and close them.

        Returns the final stats.
        """
        self._stop.set()
        for queue in self.queues.values():
            queue.close()
        for thread in self._threads:
            thread.join(timeout_s)
        self._done.set()
        try:
            if not any(t.name == "voke-capture" and t.is_alive() for t in self._threads):
                self._close_source()  # no-op when the capture thread closed it
        finally:
            for worker in self._workers:
                worker.close(timeout_s)
        return self.stats()

    def run(
        self,
        on_status: Callable[[PipelineStats], None] | None = None,
        status_every_s: float = 0.5,
    ) -> PipelineStats:
        """Run in the calling thread's control until the pipeline ends.

        Calls ``on_status`` every ``status_every_s``. Stops on KeyboardInterrupt too. Returns the
        final stats.

        Raises:
            RuntimeError: a stage failed (the first failure is chained).
        """
        self.start()
        try:
            while not self.wait(status_every_s):
                if on_status is not None:
                    on_status(self.stats())
        finally:
            stats = self.stop()
        failures = [(stage, err) for stage, err in self.errors]
        if failures:
            stage, err = failures[0]
            raise RuntimeError(f"the {stage} stage failed: {err}") from err
        return stats

    # -- results ---------------------------------------------------------------------------

    def latest(self) -> Estimate | None:
        """The newest estimate (None before the first)."""
        with self._lock:
            return self._latest

    def stats(self) -> PipelineStats:
        """Rates, latencies, drops and queue depths now."""
        with self._lock:
            recent = list(self._recent)
            captured, estimates = self._captured, self._estimates
        fps = 0.0
        if len(recent) >= 2:
            span = recent[-1][0] - recent[0][0]
            fps = (len(recent) - 1) / span if span > 0 else 0.0
        stages = ("capture", "preprocess", "inference")
        stages += ("refine", "queued") if self.refine is not None else ("queued",)
        matcher = getattr(self.source, "matcher", None)
        return PipelineStats(
            captured=captured,
            estimates=estimates,
            dropped={stage: q.dropped for stage, q in self.queues.items()},
            source_dropped=matcher.stats.dropped if matcher is not None else 0,
            fps=fps,
            latency_ms=_quantiles([latency * 1e3 for _, latency, _ in recent]),
            stage_ms={s: _quantiles([ms[s] for _, _, ms in recent])["median"] for s in stages},
            queue_depth={stage: len(q) for stage, q in self.queues.items()},
            sink_dropped={w.name: w.queue.dropped for w in self._workers},
            elapsed_s=time.perf_counter() - self._t_start if self._t_start else 0.0,
            running=self.running,
        )


# --------------------------------------------------------------------------------------------
# A trained run as preprocess + infer
# --------------------------------------------------------------------------------------------


def output_decoder(codec, robot) -> Callable[[np.ndarray], tuple[np.ndarray, np.ndarray | None]]:
    """The decoding of a run's network outputs.

    Args:
        codec: the run's ``voke.training.targets.TargetCodec`` (kind, training mean and std).
        robot: the run's robot (key point arc lengths, section lengths for PCC runs).

    Returns:
        ``(B, D) outputs -> ((B, K, 3) key points, metres, base frame; (B, n, 2) kappa (1/m),
        phi (rad) per section for PCC runs, else None)``.
    """
    from voke.shapes.pcc import pcc_from_kxy

    def decode(outputs: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        keypoints = codec.keypoints(outputs, robot)
        if codec.kind != "pcc":
            return keypoints, None
        kappa, phi = pcc_from_kxy(codec.decode(outputs).reshape(len(outputs), -1, 2))
        return keypoints, np.stack([kappa, phi], axis=-1)

    return decode


class SilhouetteRefiner:
    """The live refinement step: a network estimate moved onto its masks (:mod:`voke.refine`).

    Args:
        cameras: the cameras' geometry in mask order (intrinsics, measured ``T_base_cam``,
            crop boxes), e.g. :func:`voke.refine.rig_cameras`.
        robot: the run's robot.
        cfg: the fit's settings.
        max_residual_px: an estimate whose residual exceeds this in some camera (image
            pixels) is doubtful.
        min_matched: ... or whose share of outline points that found the mask's edge falls
            below this in some camera.
    """

    def __init__(
        self,
        cameras: Sequence[CameraGeometry],
        robot,
        cfg: RefineConfig | None = None,
        max_residual_px: float = 3.0,
        min_matched: float = 0.6,
    ) -> None:
        self.cameras = list(cameras)
        self.robot = robot
        self.cfg = cfg or RefineConfig()
        self.max_residual_px = max_residual_px
        self.min_matched = min_matched

    def __call__(
        self, masks: np.ndarray, keypoints: np.ndarray, pcc: np.ndarray | None
    ) -> Refinement:
        """Refine from the network's estimate.

        From its PCC parameters (n, 2) kappa, phi when it gives them, else from the PCC fit to its
        key points (K, 3).
        """
        if pcc is not None:
            start = pcc_to_kxy(pcc[:, 0], pcc[:, 1])
        else:
            start = start_from_keypoints(keypoints, self.robot)
        return refine_silhouette(masks, self.cameras, self.robot, start, self.cfg)

    def doubtful(self, refinement: Refinement) -> bool:
        """Whether the fit is too poor to trust the estimate, or bent beyond the arm's reach."""
        return bool(
            refinement.worst_residual_px() > self.max_residual_px
            or np.min(refinement.matched_fraction) < self.min_matched
            or refinement.ran_away
        )


class Estimator:
    """Two frames to key points with a trained run.

    Masks, forward pass, decoding, and optionally the refinement on the masks.

    Args:
        mask_fn: ``(images in camera order) -> (C, S, S) bool`` masks.
        backend: forward pass ``(B, C, S, S) bool or float32 masks -> (B, D)``.
        decode: ``(B, D) outputs -> ((B, K, 3) key points, (B, n, 2) pcc or None)``.
        cameras: camera names in input-channel order.
        refiner: refines every estimate (:class:`SilhouetteRefiner`), or None.
        novelty: the run's training poses and threshold
            (:class:`voke.training.novelty.NoveltyModel`), or None.
    """

    def __init__(
        self,
        mask_fn: Callable[[Sequence[np.ndarray]], np.ndarray],
        backend: Callable[[np.ndarray], np.ndarray],
        decode: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray | None]],
        cameras: Sequence[str],
        refiner: SilhouetteRefiner | None = None,
        novelty=None,
    ) -> None:
        self.mask_fn = mask_fn
        self.novelty = novelty
        self.backend = backend
        self.decode = decode
        self.cameras = tuple(cameras)
        self.refiner = refiner

    @classmethod
    def from_run(
        cls,
        run,
        backend="torch",
        threads: int | None = None,
        parallel: bool = True,
        model_file=None,
        refiner: SilhouetteRefiner | None = None,
    ) -> Estimator:
        """The estimator of a loaded run (``voke.training.load_run``).

        Args:
            run: the loaded run.
            backend: a back-end name (:data:`voke.live.backends.BACKENDS`), ``auto`` (timed:
                :mod:`voke.live.backend_choice`) or a built back-end.
            threads: intra-op threads of the back-end.
            parallel: preprocess the cameras in parallel threads.
            model_file: an exported model for the ``torchscript``/``onnx`` back-ends.
            refiner: refines every estimate, or None.
        """
        from voke.live.backend_choice import backend_for_run
        from voke.live.fast_preprocess import PairMasker
        from voke.training.novelty import load_novelty
        from voke.training.targets import tip_index

        forward = backend_for_run(run, backend, threads, model_file)
        masker = PairMasker(
            run.crops, run.preprocess, parallel=parallel, backgrounds=run.backgrounds
        )
        decode = output_decoder(run.codec, run.robot)
        novelty = load_novelty(run.path, tip_index(run.robot))
        return cls(masker, forward, decode, run.cameras, refiner, novelty)

    def masks(self, images: dict[str, np.ndarray] | Sequence[np.ndarray]) -> np.ndarray:
        """(C, S, S) bool masks from ``{camera: image}`` or images in camera order."""
        if isinstance(images, dict):
            missing = [c for c in self.cameras if c not in images]
            if missing:
                raise ValueError(
                    f"expected images of cameras {list(self.cameras)}, got {sorted(images)}"
                )
            images = [images[c] for c in self.cameras]
        return self.mask_fn(images)

    def predict(self, masks: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """(C, S, S) masks -> (key points (K, 3), pcc (n, 2) or None)."""
        outputs = self.backend(masks[None])
        keypoints, pcc = self.decode(outputs)
        return keypoints[0], None if pcc is None else pcc[0]

    def estimate(
        self, images: dict[str, np.ndarray] | Sequence[np.ndarray]
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """The whole path: images -> (key points (K, 3), pcc (n, 2) or None).

        Refined when the estimator has a refiner.
        """
        masks = self.masks(images)
        keypoints, pcc = self.predict(masks)
        if self.refiner is None:
            return keypoints, pcc
        refinement = self.refiner(masks, keypoints, pcc)
        return refinement.keypoints, None if pcc is None else refinement.pcc

    def preprocess_frame(self, frame: StereoFrame) -> np.ndarray:
        """The pipeline's preprocess callable."""
        return self.masks(frame.images)

    def pipeline(self, source: FrameSource, **kwargs) -> Pipeline:
        """A :class:`Pipeline` running this estimator on ``source`` (kwargs: Pipeline's)."""
        missing = [c for c in self.cameras if c not in source.camera_names]
        if missing:
            raise ValueError(
                f"the run expects cameras {list(self.cameras)}, the source has "
                f"{list(source.camera_names)}"
            )
        novelty = None if self.novelty is None else self.novelty.assess
        kwargs.setdefault("novelty", novelty)
        return Pipeline(source, self.preprocess_frame, self.predict, refine=self.refiner, **kwargs)


__all__ = [
    "QueueClosedError",
    "DropOldestQueue",
    "Estimate",
    "Estimator",
    "Pipeline",
    "PipelineStats",
    "SilhouetteRefiner",
    "SinkWorker",
    "output_decoder",
]
