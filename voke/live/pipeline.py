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

The modules, by idea (import the names from here): :mod:`voke.live.estimate` (the
:class:`Estimate` and the :class:`PipelineStats`), :mod:`voke.live.queues` (the drop-oldest
queue and the sink worker), :mod:`voke.live.engine` (the threads: :class:`Pipeline`) and
:mod:`voke.live.estimator` (a trained run as preprocess and infer: :class:`Estimator`,
:class:`SilhouetteRefiner`).
"""

from __future__ import annotations

from voke.live.engine import InferFn, Pipeline, PreprocessFn, RefineFn
from voke.live.estimate import Estimate, PipelineStats
from voke.live.estimator import Estimator, SilhouetteRefiner, output_decoder
from voke.live.queues import DropOldestQueue, QueueClosedError, SinkWorker

__all__ = [
    "DropOldestQueue",
    "Estimate",
    "Estimator",
    "InferFn",
    "Pipeline",
    "PipelineStats",
    "PreprocessFn",
    "QueueClosedError",
    "RefineFn",
    "SilhouetteRefiner",
    "SinkWorker",
    "output_decoder",
]
