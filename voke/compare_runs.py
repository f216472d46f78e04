"""One table across trained runs, in the shape of the paper's Table 2.

For each run: the network, its parameter count, its forward rate on this machine (batch 1),
the mean and maximum tip error on the test split (mm and percent of the robot length), and the
overfit ratio. Scores come from the run's ``eval-test/report.json``; a run without one is
evaluated first (which writes it).
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from voke.nets import count_parameters
from voke.training.run import load_run


@dataclass(frozen=True)
class RunRow:
    """One run in the comparison.

    Attributes:
        run: the run folder.
        net: network name.
        params_m: parameters, millions.
        forward_hz: forward passes per second, batch 1, this machine.
        load_1min: the machine's 1-minute load average when the rate was measured (a busy
            machine lowers the rate).
        test_tip_mean_mm, test_tip_max_mm: tip error on the test split, millimetres.
        test_tip_mean_pct, test_tip_max_pct: the same in percent of the robot length.
        overfit_ratio: test over train mean tip error.
    """

    run: str
    net: str
    params_m: float
    forward_hz: float
    test_tip_mean_mm: float
    test_tip_max_mm: float
    test_tip_mean_pct: float
    test_tip_max_pct: float
    overfit_ratio: float
    load_1min: float


def forward_rate_hz(net: torch.nn.Module, input_shape: Sequence[int], repeats: int = 30) -> float:
    """Forward passes per second of ``net`` in eval mode on one input of ``input_shape``.

    The median of ``repeats`` timed passes after 3 warm-up passes.
    """
    x = torch.zeros(1, *input_shape)
    net.eval()
    times = []
    with torch.no_grad():
        for i in range(repeats + 3):
            start = time.perf_counter()
            net(x)
            if i >= 3:
                times.append(time.perf_counter() - start)
    return 1.0 / float(np.median(times))


def load_test_report(run_dir: Path, progress: bool = True) -> dict:
    """The run's ``eval-test/report.json``, evaluating the run when it is missing."""
    path = run_dir / "eval-test" / "report.json"
    if not path.is_file():
        from voke.evaluate import evaluate_run

        evaluate_run(run_dir, split="test", progress=progress)
    return json.loads(path.read_text())


def compare_runs(
    run_dirs: Sequence[str | os.PathLike], repeats: int = 30, progress: bool = True
) -> list[RunRow]:
    """One :class:`RunRow` per run folder."""
    rows = []
    for run_dir in map(Path, run_dirs):
        run = load_run(run_dir)
        report = load_test_report(run_dir, progress)
        tip = next(k for k in report["keypoints"] if k["name"] == report["tip"])
        size = run.preprocess.output_size
        rows.append(
            RunRow(
                run=str(run_dir),
                net=run.meta["net"],
                params_m=count_parameters(run.net) / 1e6,
                forward_hz=forward_rate_hz(run.net, (len(run.cameras), size, size), repeats),
                test_tip_mean_mm=tip["mean_mm"],
                test_tip_max_mm=tip["max_mm"],
                test_tip_mean_pct=tip["mean_pct"],
                test_tip_max_pct=tip["max_pct"],
                overfit_ratio=report["overfit_ratio"],
                load_1min=os.getloadavg()[0],
            )
        )
    return rows


def rows_markdown(rows: Sequence[RunRow]) -> str:
    """The comparison as a Markdown table."""
    lines = [
        "| run | network | params (M) | forward (Hz) | test tip mean mm (%) | test tip max mm (%) "
        "| overfit ratio |",
        "| --- | --- | ---: | ---: | ---: | ---: | ---: |",
    ]
    for r in rows:
        lines.append(
            f"| {r.run} | {r.net} | {r.params_m:.2f} | {r.forward_hz:.1f} | "
            f"{r.test_tip_mean_mm:.2f} ({r.test_tip_mean_pct:.2f}) | "
            f"{r.test_tip_max_mm:.2f} ({r.test_tip_max_pct:.2f}) | {r.overfit_ratio:.2f} |"
        )
    loads = ", ".join(f"{r.load_1min:.1f}" for r in rows)
    lines += ["", f"Forward rates: batch 1, {os.cpu_count()} CPUs, 1-minute load average {loads}."]
    return "\n".join(lines) + "\n"


def rows_json(rows: Sequence[RunRow]) -> str:
    """The rows as JSON text: a list with one object of :class:`RunRow`'s fields per run."""
    return json.dumps([asdict(r) for r in rows], indent=2) + "\n"
