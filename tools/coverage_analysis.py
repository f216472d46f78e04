"""Score a run on its test block raw and refined, with coverage and the novelty flag's hit rates.

::

    .venv/bin/python tools/coverage_analysis.py RUN [--refine none]

Writes ``RUN/coverage-analysis.json`` (and the evaluation report ``RUN/eval-test/``): the
network's, the refined and the nearest-training-pose lookup's mean tip error (mm), and the
novelty flag's hit rates against the network's own tip error (above 3 % of the length: should
be flagged; below 1 %: should not), with the novelty measured on the network's estimate
(``raw``) and on the refined one (``refined``), both against the run's threshold.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np

from voke.coverage import flag_rates, nearest_poses
from voke.evaluate import evaluate_run
from voke.training.novelty import load_novelty, read_training_poses
from voke.training.run import load_run
from voke.training.targets import tip_index


def main() -> None:
    """Evaluate, print and write the analysis."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path)
    parser.add_argument("--refine", default="silhouette", choices=("none", "silhouette"))
    args = parser.parse_args()
    start = time.time()
    report = evaluate_run(args.run, refine=args.refine, progress=False)
    run = load_run(args.run)
    tip = tip_index(run.robot)
    length_mm = run.robot.length_m * 1000
    train = read_training_poses(args.run)
    model = load_novelty(args.run, tip)
    raw_error = np.linalg.norm(report.predicted[:, tip] - report.truth[:, tip], axis=1) * 1000
    out = {
        "run": str(args.run),
        "n_test": len(report.frames),
        "length_mm": length_mm,
        "net_tip_mean_mm": report.tip_stats().mean_mm,
        "net_tip_max_mm": report.tip_stats().max_mm,
        "lookup_tip_mean_mm": report.tip_stats(lookup=True).mean_mm,
        "train_tip_mean_mm": report.tip_stats(train=True).mean_mm,
        "coverage_tip_mean_mm": float(np.mean(report.coverage_tip_mm)),
        "threshold_mm": None if model is None else model.threshold_mm,
    }
    estimates = {"raw": report.predicted}
    if report.refined is not None:
        out["refined_tip_mean_mm"] = report.tip_stats(refined=True).mean_mm
        out["refined_tip_max_mm"] = report.tip_stats(refined=True).max_mm
        estimates["refined"] = report.refined
    for name, points in estimates.items():
        novelty = nearest_poses(train, points, tip).mean_mm
        out[f"novelty_{name}_mean_mm"] = float(np.mean(novelty))
        if model is not None:
            rates = flag_rates(
                novelty > model.threshold_mm, raw_error, 0.03 * length_mm, 0.01 * length_mm
            )
            out[f"flag_{name}"] = dataclasses.asdict(rates)
    out["eval_s"] = round(time.time() - start, 1)
    text = json.dumps(out, indent=1)
    print(text)
    (args.run / "coverage-analysis.json").write_text(text + "\n")


if __name__ == "__main__":
    main()
