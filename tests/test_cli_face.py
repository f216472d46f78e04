"""What a user sees of the `voke` command around the work: `voke --version` and the status lines
of a piped `voke live` (one a minute, or when drops or the rate change)."""

from __future__ import annotations

import dataclasses
import importlib.metadata
import subprocess
import sys

import pytest

import voke
from voke.live.pipeline import PipelineStats
from voke.live.session import PIPED_STATUS_RATE_CHANGE, status_changed


def test_voke_version_prints_the_package_version():
    done = subprocess.run(
        [sys.executable, "-m", "voke", "--version"], capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == f"voke {voke.__version__}"
    assert voke.__version__ == importlib.metadata.version("voke")


def _stats(**changes) -> PipelineStats:
    stats = PipelineStats(
        captured=100, estimates=98, dropped={"preprocess": 0, "inference": 2}, source_dropped=0,
        fps=30.0, latency_ms={"median": 11.0, "p90": 14.0}, stage_ms={}, queue_depth={},
        sink_dropped={"csv:out.csv": 0}, elapsed_s=3.3, running=True,
    )  # fmt: skip
    return dataclasses.replace(stats, **changes)


def test_a_piped_status_line_comes_first_and_then_only_on_change():
    last = _stats()
    assert status_changed(None, last), "the first line is printed"
    # the steady state of an hour: more estimates, a little jitter in the rate -> no line
    assert not status_changed(last, _stats(estimates=108_000, captured=108_002, fps=31.5))
    assert not status_changed(last, _stats(fps=30.0 * (1 - PIPED_STATUS_RATE_CHANGE) + 0.1))
    # changes worth a line
    assert status_changed(last, _stats(dropped={"preprocess": 1, "inference": 2}))
    assert status_changed(last, _stats(source_dropped=3))
    assert status_changed(last, _stats(sink_dropped={"csv:out.csv": 1}))
    assert status_changed(last, _stats(fps=12.0))
    assert status_changed(last, _stats(running=False))
    assert status_changed(_stats(fps=0.0), _stats(fps=30.0)), "the rate appears after start-up"


@pytest.mark.parametrize("fps", [0.0, 30.0])
def test_the_same_stats_twice_are_no_change(fps):
    assert not status_changed(_stats(fps=fps), _stats(fps=fps))
