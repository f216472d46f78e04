"""Timing of short calls: medians and 90th percentiles, and interleaved rounds.

``voke bench`` (the live path), ``voke bench --train`` and ``precision: auto``
(:mod:`voke.training.speed`) time with these, so that their figures mean the same.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np


def time_ms(fn: Callable[[int], object], repeats: int, warmup: int = 10) -> dict:
    """Median and 90th percentile of ``fn(i)`` in milliseconds over ``repeats`` calls."""
    for i in range(warmup):
        fn(i)
    times = np.empty(repeats)
    for i in range(repeats):
        start = time.perf_counter()
        fn(i)
        times[i] = time.perf_counter() - start
    times *= 1e3
    return {
        "median": float(np.median(times)),
        "p90": float(np.percentile(times, 90)),
        "min": float(times.min()),
        "repeats": repeats,
    }


def time_interleaved(
    fns: dict[str, Callable[[int], object]],
    repeats: dict[str, int],
    rounds: int = 5,
    warmup: int = 5,
    progress: bool = False,
) -> dict[str, dict]:
    """Time several functions in interleaved rounds, so that every figure sees the same load.

    The rounds interleave so that the functions share the background load. Returns
    :func:`time_ms`-style figures over all samples of each.
    """
    from voke.progress import progress_bar

    for fn in fns.values():
        for i in range(warmup):
            fn(i)
    samples: dict[str, list[float]] = {name: [] for name in fns}
    for _ in progress_bar(range(rounds), desc="bench rounds", unit="round", disable=not progress):
        for name, fn in fns.items():
            time.sleep(0.02)  # let the previous figure's worker threads go idle
            for i in range(max(1, repeats[name] // rounds)):
                start = time.perf_counter()
                fn(i)
                samples[name].append((time.perf_counter() - start) * 1e3)
    out = {}
    for name, values in samples.items():
        arr = np.asarray(values)
        out[name] = {
            "median": float(np.median(arr)),
            "p90": float(np.percentile(arr, 90)),
            "min": float(arr.min()),
            "repeats": len(arr),
        }
    return out


__all__ = ["time_interleaved", "time_ms"]
