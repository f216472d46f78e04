"""The online pipeline's engine: capture, preprocessing and inference in three threads.

See :mod:`voke.live.pipeline` for the flow; :class:`Pipeline` takes the work as callables
(``preprocess``, ``infer``, optionally ``refine``), so it runs without a trained network.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from voke.live.estimate import Estimate, PipelineStats
from voke.live.queues import DropOldestQueue, QueueClosedError, SinkWorker
from voke.refine import Refinement
from voke.sources import FrameSource, StereoFrame

PreprocessFn = Callable[[StereoFrame], np.ndarray]


InferFn = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray | None]]


RefineFn = Callable[[np.ndarray, np.ndarray, np.ndarray | None], Refinement]


def _quantiles(values: Sequence[float]) -> dict[str, float]:
    if len(values) == 0:
        return {"median": float("nan"), "p90": float("nan")}
    arr = np.asarray(values, dtype=float)
    return {"median": float(np.median(arr)), "p90": float(np.percentile(arr, 90))}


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
        novelty: ``(keypoints (K, 3), masks (C, S, S), refinement or None) -> Novelty``
            (:class:`voke.training.novelty.NoveltyModel`'s ``assess``) for each estimate, or
            None.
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
        novelty: Callable[[np.ndarray, np.ndarray, object], object] | None = None,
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
                novelty = (
                    None
                    if self.novelty is None
                    else self.novelty(keypoints, item.masks, refinement)
                )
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
