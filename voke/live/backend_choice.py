"""``backend: auto``: the live back-end chosen by timing every one on the run's own network.

Which back-end is fastest depends on the network as much as on the CPU: the ``compiled``
back-end's sparse fc1 pays when most of fc1's inputs are 0 (94 % on the accuracy benchmark's
trained VGG-s-bn), but on a network whose fc1 inputs are dense (58 % non-zero on a network
trained on background masks) ONNX Runtime's int8 fc1 was faster. So at session start
:func:`choose_backend`:

1. makes the masks of up to ``frames`` (8) test frames of the run's own dataset with the reference
   pipeline (:func:`run_test_masks`), the masks the network will see live;
2. builds every candidate back-end and compares its key points with fp32 eager PyTorch's on
   them (:func:`voke.live.backends.compare_backends`); a back-end whose key points move by more
   than ``tolerance_mm`` (0.1 mm by default, :data:`TOLERANCE_MM`) is left out, which is what
   keeps an int8 back-end out unless it agrees;
3. times the rest in interleaved rounds at batch 1 on the same masks
   (:func:`voke.timing.time_interleaved`) and keeps the fastest.

Without the run's dataset (a run moved to another machine without it) there is nothing to
check an int8 back-end against, and the pick is :data:`FALLBACK` (fp32, equal to PyTorch up to
float rounding), untimed.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from voke.live.backends import BACKENDS, Backend, TorchBackend, compare_backends, make_backend
from voke.timing import time_interleaved

#: How far a back-end's key points may lie from fp32 eager PyTorch's to be picked, mm.
TOLERANCE_MM = 0.1
#: Seconds of timed calls per back-end (at least one call per round).
TIMING_S = 0.3
#: The pick when no test frame can be read.
FALLBACK = "compiled"


@dataclass
class BackendChoice:
    """The back-end ``auto`` picked, and why.

    Attributes:
        name: the pick.
        backend: the built back-end.
        forward_ms: median forward time at batch 1 of every timed back-end, ms.
        agreement_mm: largest key point distance to fp32 eager PyTorch of every candidate, mm.
        tolerance_mm: the largest distance allowed.
        frames: test frames compared and timed on (0: none, the fallback).
        note: why nothing was timed, when it was not.
    """

    name: str
    backend: Backend
    forward_ms: dict[str, float] = field(default_factory=dict)
    agreement_mm: dict[str, float] = field(default_factory=dict)
    tolerance_mm: float = TOLERANCE_MM
    frames: int = 0
    note: str = ""

    def summary(self) -> dict:
        """The choice as plain values (for reports and JSON)."""
        return {
            "picked": self.name,
            "forward_ms": {k: round(v, 3) for k, v in self.forward_ms.items()},
            "agreement_mm": {k: float(f"{v:.3g}") for k, v in self.agreement_mm.items()},
            "tolerance_mm": self.tolerance_mm,
            "frames": self.frames,
            "note": self.note,
        }


def run_test_masks(run, frames: int) -> np.ndarray | None:
    """Masks of up to ``frames`` evenly spaced test frames of the run's dataset.

    Made with the reference pipeline (:func:`voke.preprocess.preprocess_pair`) and the run's
    crops, preprocessing and background images.

    Returns:
        (N, C, S, S) bool, or None when the dataset or its test split cannot be read.
    """
    from voke.data.dataset import read_dataset
    from voke.preprocess import preprocess_pair

    try:
        dataset = read_dataset(run.meta["dataset"])
        test = json.loads((run.path / "splits.json").read_text()).get("test", [])
    except (OSError, ValueError, KeyError):
        return None
    rows = np.flatnonzero(np.isin(dataset.frame, test))
    if len(rows) == 0:
        return None
    rows = rows[np.linspace(0, len(rows) - 1, min(frames, len(rows))).astype(int)]
    masks = [
        preprocess_pair(
            [dataset.load_image(c, int(i)) for c in run.cameras],
            run.crops,
            run.preprocess,
            run.backgrounds,
        )
        for i in rows
    ]
    return np.stack(masks)


def choose_backend(
    run,
    threads: int | None = None,
    *,
    tolerance_mm: float = TOLERANCE_MM,
    frames: int = 8,
    candidates: Sequence[str] = BACKENDS,
) -> BackendChoice:
    """The fastest back-end whose key points agree with fp32 on the run's own test frames.

    Args:
        run: the loaded run (``voke.training.load_run``).
        threads: intra-op threads of the back-ends.
        tolerance_mm: the largest key point distance to fp32 eager PyTorch allowed, mm.
        frames: test frames to compare and time on.
        candidates: back-end names to consider.

    Returns:
        The pick, built, with every candidate's timing and agreement (:func:`pick_backend`);
        :data:`FALLBACK` untimed when no test frame can be read.
    """
    masks = run_test_masks(run, frames)
    if masks is None:
        size = run.preprocess.output_size
        shape = (1, len(run.cameras), size, size)
        note = f"no test frames of {run.meta.get('dataset')} to compare with: the fp32 default"
        return BackendChoice(FALLBACK, make_backend(FALLBACK, run.net, shape, threads), note=note)

    def to_keypoints(outputs: np.ndarray) -> np.ndarray:
        return run.codec.keypoints(outputs, run.robot)

    return pick_backend(
        run.net, masks, to_keypoints, threads, tolerance_mm=tolerance_mm, candidates=candidates
    )


def pick_backend(
    net,
    masks: np.ndarray,
    to_keypoints: Callable[[np.ndarray], np.ndarray],
    threads: int | None = None,
    *,
    tolerance_mm: float = TOLERANCE_MM,
    candidates: Sequence[str] = BACKENDS,
    rounds: int = 5,
    repeats: int = 40,
) -> BackendChoice:
    """The fastest of ``candidates`` on ``masks`` whose key points agree with fp32's.

    Args:
        net: the network (eval mode).
        masks: (N, C, S, S) bool masks to compare and time on.
        to_keypoints: (B, D) outputs -> (B, K, 3) key points, metres.
        threads: intra-op threads of the back-ends.
        tolerance_mm: the largest key point distance to fp32 eager PyTorch allowed, mm.
        candidates: back-end names.
        rounds: interleaved timing rounds.
        repeats: timed forward passes (batch 1) per back-end.

    Returns:
        The pick, built, with every candidate's agreement and every agreeing one's timing.

    Raises:
        ValueError: no candidate agrees with fp32 within ``tolerance_mm``.
    """
    shape = (1, *masks.shape[1:])
    reference = TorchBackend(net, channels_last=False)
    built = {name: make_backend(name, net, shape, threads) for name in candidates}
    agreement = {
        name: float(compare_backends(reference, fn, masks, to_keypoints).max() * 1e3)
        for name, fn in built.items()
    }
    eligible = {name: fn for name, fn in built.items() if agreement[name] <= tolerance_mm}
    if not eligible:
        raise ValueError(
            f"no back-end of {list(candidates)} keeps the key points within {tolerance_mm:g} mm "
            f"of fp32 ({agreement}); add an fp32 back-end (compiled, onnx, torch)"
        )
    inputs = [m[None].astype(np.float32) for m in masks]
    calls = {name: (lambda i, f=fn: f(inputs[i % len(inputs)])) for name, fn in eligible.items()}
    timed = time_interleaved(calls, _repeats(calls, repeats, rounds), rounds, warmup=2)
    forward_ms = {name: t["median"] for name, t in timed.items()}
    best = min(forward_ms, key=forward_ms.get)
    return BackendChoice(
        best, eligible[best], forward_ms, agreement, tolerance_mm, frames=len(masks)
    )


def _repeats(calls: dict, most: int, rounds: int) -> dict[str, int]:
    """Timed calls per back-end: about :data:`TIMING_S` of each, at least one per round.

    A slow back-end (eager PyTorch on a loaded machine: a second a call) would otherwise hold
    up the session's start for minutes.
    """
    out = {}
    for name, call in calls.items():
        start = time.perf_counter()
        call(0)
        first_s = time.perf_counter() - start
        out[name] = int(np.clip(TIMING_S / max(first_s, 1e-6), rounds, most))
    return out


def backend_for_run(
    run, backend: str | Backend, threads: int | None = None, model_file=None
) -> Backend:
    """The forward pass of a run: ``auto`` chosen (:func:`choose_backend`), a name built.

    Args:
        run: the loaded run.
        backend: ``auto``, a name of :data:`voke.live.backends.BACKENDS`, or a built back-end
            (returned as it is).
        threads: intra-op threads.
        model_file: an exported model for a named back-end (see
            :func:`voke.live.backends.make_backend`); ``auto`` builds its own.
    """
    if not isinstance(backend, str):
        return backend
    if backend == "auto":
        return choose_backend(run, threads).backend
    size = run.preprocess.output_size
    return make_backend(backend, run.net, (1, len(run.cameras), size, size), threads, model_file)


__all__ = [
    "FALLBACK",
    "TOLERANCE_MM",
    "BackendChoice",
    "backend_for_run",
    "choose_backend",
    "pick_backend",
    "run_test_masks",
]
