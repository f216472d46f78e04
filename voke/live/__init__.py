"""voke.live: the online estimator (ARCHITECTURE.md section 1).

From your own code:

- :class:`Estimator` (a trained run's masks, network and decoder; ``estimate(images)`` for one
  pair) and :class:`Pipeline` (capture, preprocessing and inference threads, sinks), with the
  :class:`Estimate` and :class:`PipelineStats` they give (:mod:`voke.live.pipeline`);
- :func:`open_session` and :class:`LiveSession`: what ``voke live`` runs, from a run folder, a
  source spec and sink specs (:mod:`voke.live.session`);
- sinks (:mod:`voke.live.sinks`): the :class:`Sink` protocol, :func:`open_sink` for a
  ``udp://``, ``zmq://``, ``csv:`` or ``mcap:`` spec, :func:`estimate_message` (the JSON every
  network sink sends);
- :func:`make_backend` (inference back-ends, :mod:`voke.live.backends`) and :func:`export_run`
  (ONNX and TorchScript files, :mod:`voke.live.export`).

For :class:`ShapeSensor`, the shortest way from images to key points, see :mod:`voke.api`.
Each name is imported on first use, so ``import voke.live`` loads neither torch nor OpenCV.
"""

from voke.lazy import lazy_exports

#: The names this package exports, and the module each comes from.
_EXPORTS = {
    "Estimate": "voke.live.pipeline",
    "Estimator": "voke.live.pipeline",
    "Pipeline": "voke.live.pipeline",
    "PipelineStats": "voke.live.pipeline",
    "LiveSession": "voke.live.session",
    "open_session": "voke.live.session",
    "Sink": "voke.live.sinks",
    "estimate_message": "voke.live.sinks",
    "open_sink": "voke.live.sinks",
    "make_backend": "voke.live.backends",
    "export_run": "voke.live.export",
}


__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, globals())

__all__ = list(_EXPORTS)
