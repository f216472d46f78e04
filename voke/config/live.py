"""The online pipeline's config (``voke live``, ``configs/live/*.yaml``)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from voke.config.ranges import UNIT_INTERVAL, within
from voke.errors import ConfigError


@dataclass(frozen=True)
class LiveConfig:
    """The online pipeline (``voke live``, ``configs/live/*.yaml``).

    Attributes:
        queue_size: frame pairs each queue between stages holds; a full queue drops its
            oldest pair (so latency cannot grow).
        max_pair_skew_s: largest difference of two cameras' capture stamps in a pair, seconds
            (hardware-synchronised cameras: a few ms; free-running ones: at least half a frame
            period, e.g. 0.017 at 30 Hz).
        camera_timeout_s: a live camera that delivers nothing this long has stopped, seconds.
        reconnect: reopen a stopped camera instead of ending with an error.
        backend: inference back-end (``voke.live.backends``): ``auto`` (the default: every
            back-end timed on the run's own network and test frames at start, the fastest
            whose key points stay within ``backend_tolerance_mm`` of fp32 kept;
            ``voke.live.backend_choice``), ``compiled`` (VGG-s-bn's first block and head as
            compiled kernels, the rest in ONNX Runtime), ``torch`` (eager, channels-last),
            ``torch-int8`` (int8 fully connected layers), ``torchscript``, ``onnx`` (ONNX
            Runtime), ``onnx-int8`` or ``compiled-w8`` (``compiled`` with fc1's weights in
            int8, one scale per output; inputs and sums fp32).
        backend_tolerance_mm: ``auto`` picks only back-ends whose key points lie within this
            of fp32 eager PyTorch's on the run's test frames, mm.
        threads: intra-op threads of the back-end.
        refine: ``silhouette`` refines every estimate on its masks with the cameras' measured
            poses (``voke.refine``); ``none`` keeps the network's.
        refine_max_residual_px: a refined estimate whose fit residual in some camera exceeds
            this (image pixels) is marked doubtful.
        refine_min_matched: ... or whose share of outline points that found the mask's edge
            falls below this in some camera.
    """

    queue_size: int = field(default=2, metadata=within(1, 1000))
    max_pair_skew_s: float = field(default=0.010, metadata=within(0, 60))
    camera_timeout_s: float = field(default=2.0, metadata=within(0, 3600, low_open=True))
    reconnect: bool = False
    backend: Literal[
        "auto", "torch", "torch-int8", "torchscript", "onnx", "onnx-int8", "compiled", "compiled-w8"
    ] = "auto"
    backend_tolerance_mm: float = field(default=0.1, metadata=within(0, 1e3))
    threads: int = field(default=2, metadata=within(1, 1024))
    refine: Literal["none", "silhouette"] = "none"
    refine_max_residual_px: float = field(default=3.0, metadata=within(0, 1e4, low_open=True))
    refine_min_matched: float = field(default=0.6, metadata=UNIT_INTERVAL)

    def __post_init__(self) -> None:
        if self.refine_max_residual_px <= 0 or not 0 <= self.refine_min_matched <= 1:
            raise ConfigError(
                f"expected refine_max_residual_px > 0 and 0 <= refine_min_matched <= 1, got "
                f"{self.refine_max_residual_px} and {self.refine_min_matched}"
            )
        if self.queue_size < 1 or self.threads < 1:
            raise ConfigError(
                f"queue_size and threads must be >= 1, got {self.queue_size} and {self.threads}"
            )
        if self.max_pair_skew_s < 0 or self.camera_timeout_s <= 0:
            raise ConfigError(
                f"expected max_pair_skew_s >= 0 and camera_timeout_s > 0, got "
                f"{self.max_pair_skew_s} and {self.camera_timeout_s}"
            )
