"""The online pipeline's results: one :class:`Estimate` per frame pair, :class:`PipelineStats`."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from voke.refine import Refinement
from voke.sources import GroundTruth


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
        novel: the run's novelty flag: the estimate's tip error is likely above 3 % of the
            length (a refined estimate by its fit's bend ratio, an unrefined one by its masks'
            distance from the training masks, each above the run's threshold from its
            validation split: :mod:`voke.training.novelty`).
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
