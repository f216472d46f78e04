"""Score a run on its test block raw and refined, with coverage and the novelty flag's hit rates.

::

    .venv/bin/python tools/coverage_analysis.py RUN [--refine none] [--calibrate [--reference REF]]

Writes ``RUN/coverage-analysis.json`` (and the evaluation report ``RUN/eval-test/``): the
network's, the refined and the nearest-training-pose lookup's mean tip error (mm), and the
novelty flag's hit rates (:mod:`voke.training.novelty`), each against the error of the
estimate it predicts: ``flag_network`` (the masks' distance from the training masks) against
the network's tip error, ``flag_refined`` (the fit's bend ratio) against the refined tip error;
large errors (above 3 % of the length) should be flagged, small ones (below 1 %) should not.
``--calibrate`` first writes the run's ``training_poses.npz`` and ``novelty.json`` again from
its validation split (a run trained before the current flag); the camera poses for the refined
threshold are the simulated rig's or ``--reference``'s (a file saved by ``voke-align save``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np

from voke.coverage import flag_rates
from voke.data.dataset import read_dataset
from voke.evaluate import evaluate_run, split_of
from voke.training.masks import load_or_compute_masks, unpack_masks
from voke.training.novelty import (
    LARGE_SHARE,
    SMALL_SHARE,
    load_novelty,
    tip_error_mm,
    write_run_novelty,
)
from voke.training.run import load_run
from voke.training.targets import tip_index


def calibrate_run(run_dir: Path, reference: str | None) -> dict | None:
    """Write the run's training poses and novelty thresholds again from its validation split."""
    from voke.refine import reference_poses

    run = load_run(run_dir)
    dataset = read_dataset(run.meta["dataset"])
    packed = load_or_compute_masks(
        dataset, run.preprocess, run.crops, None, False, backgrounds=run.backgrounds
    )
    splits = {name: split_of(run, dataset, name) for name in ("train", "val")}
    poses = reference_poses(reference) if reference else None
    return write_run_novelty(run_dir, dataset.keypoints, dataset.frame, packed, splits, poses)


def main() -> None:
    """Evaluate, print and write the analysis."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path)
    parser.add_argument("--refine", default="silhouette", choices=("none", "silhouette"))
    parser.add_argument("--calibrate", action="store_true", help="recalibrate novelty.json first")
    parser.add_argument("--reference", help="camera poses (voke-align save) for --calibrate")
    args = parser.parse_args()
    start = time.time()
    out: dict = {"run": str(args.run)}
    if args.calibrate:
        out["calibration"] = calibrate_run(args.run, args.reference)
        out["calibrate_s"] = round(time.time() - start, 1)
    report = evaluate_run(args.run, refine=args.refine, reference=args.reference, progress=False)
    run = load_run(args.run)
    tip = tip_index(run.robot)
    length_mm = run.robot.length_m * 1000
    large_mm, small_mm = LARGE_SHARE * length_mm, SMALL_SHARE * length_mm
    model = load_novelty(args.run, tip)
    raw_error = tip_error_mm(report.predicted, report.truth, tip)
    out.update(
        {
            "n_test": len(report.frames),
            "length_mm": length_mm,
            "net_tip_mean_mm": report.tip_stats().mean_mm,
            "net_tip_max_mm": report.tip_stats().max_mm,
            "lookup_tip_mean_mm": report.tip_stats(lookup=True).mean_mm,
            "train_tip_mean_mm": report.tip_stats(train=True).mean_mm,
            "coverage_tip_mean_mm": float(np.mean(report.coverage_tip_mm)),
            "novelty_mean_mm": float(np.nanmean(report.novelty_mm)),
        }
    )
    if model is not None:
        out["mask_threshold"] = model.mask_threshold
        out["bend_threshold"] = model.bend_threshold
        dataset = read_dataset(run.meta["dataset"])
        packed = load_or_compute_masks(
            dataset, run.preprocess, run.crops, None, False, backgrounds=run.backgrounds
        )
        test = split_of(run, dataset, "test")
        masks = unpack_masks(packed[test], run.preprocess.output_size)
        network_flag = model.flags(masks=masks)
        out["flag_network"] = dataclasses.asdict(
            flag_rates(network_flag, raw_error, large_mm, small_mm)
        )
    if report.refined is not None:
        refined_error = tip_error_mm(report.refined, report.truth, tip)
        worst = int(np.argmax(refined_error))
        out["refined_tip_mean_mm"] = report.tip_stats(refined=True).mean_mm
        out["refined_tip_max_mm"] = report.tip_stats(refined=True).max_mm
        out["refined_worst"] = {
            "frame": int(report.frames[worst]),
            "tip_error_mm": float(refined_error[worst]),
            "network_tip_error_mm": float(raw_error[worst]),
            "bend_ratio": float(report.refine_bend_ratio[worst]),
            "residual_px": [float(r) for r in report.refine_residual_px[worst]],
        }
        if model is not None:
            out["flag_refined"] = dataclasses.asdict(
                flag_rates(report.novel, refined_error, large_mm, small_mm)
            )
    out["eval_s"] = round(time.time() - start, 1)
    text = json.dumps(out, indent=1)
    print(text)
    (args.run / "coverage-analysis.json").write_text(text + "\n")


if __name__ == "__main__":
    main()
