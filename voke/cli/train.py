"""``voke nets`` and ``voke train``: the networks and their training."""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
from pathlib import Path

from voke.command import (
    EXIT_OK,
    add_rig_argument,
    positive_float,
    positive_int,
)


def _cmd_nets(args: argparse.Namespace) -> int:
    from voke.nets import parameter_table

    rows = parameter_table(args.output_size)
    if args.json:
        print(json.dumps(rows, indent=2))
        return EXIT_OK
    print(f"networks for 2 input masks of 256x256 and {args.output_size} outputs")
    print(f"{'name':<20}{'paper name':<13}{'params (M)':>11}{'paper (M)':>11}{'diff %':>8}")
    for r in rows:
        paper = "-" if r["paper_params_m"] is None else f"{r['paper_params_m']:.2f}"
        diff = "-" if r["diff_pct"] is None else f"{r['diff_pct']:+.2f}"
        print(f"{r['name']:<20}{r['label']:<13}{r['params_m']:>11.2f}{paper:>11}{diff:>8}")
    return EXIT_OK


def add_nets(sub: argparse._SubParsersAction) -> None:
    """Add ``voke nets``."""
    p = sub.add_parser(
        "nets",
        help="list the networks with their parameter counts",
        description=(
            "List the registered networks (VGG-s-bn and the torchvision zoo of the paper's "
            "Table 2, adapted to 2 input masks and a regression head) with their parameter "
            "count for the given output size, next to the paper's count."
        ),
    )
    p.add_argument(
        "--output-size",
        type=positive_int,
        default=6,
        help="regression outputs (default: %(default)s)",
    )
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(handler=_cmd_nets)


def _cmd_train(args: argparse.Namespace) -> int:
    from voke.training import apply_overrides, train, train_inputs

    out = Path(args.out)
    cfg, dataset, rig = train_inputs(
        out, resume=args.resume, config=args.config, dataset=args.dataset, rig=args.rig
    )
    cfg = apply_overrides(cfg, args.epochs, args.batch_size, args.time_budget_min)
    if args.pretrain is not None:
        cfg = dataclasses.replace(cfg, pretrain=args.pretrain)
    poses = None
    if args.reference:
        from voke.refine import reference_poses

        poses = reference_poses(args.reference)
    result = train(
        dataset,
        cfg,
        out,
        rig=rig,
        resume=args.resume,
        cache_dir=args.cache_dir,
        progress=not args.no_progress,
        camera_poses=poses,
    )
    if int(os.environ.get("RANK", "0")) == 0:
        from voke.evaluate import plot_learning_curve

        plot_learning_curve(out / "metrics.csv", out / "learning_curve.png")
        best = result.history[result.best_epoch - 1] if result.best_epoch else None
        tip = f", validation tip error {best['val_tip_error_mm']:.2f} mm" if best else ""
        print(
            f"{result.epochs} epochs in {result.elapsed_s / 60:.1f} min (stopped by "
            f"{result.stop_reason}); best epoch {result.best_epoch}{tip}; run in {out}"
        )
    return EXIT_OK


def add_train(sub: argparse._SubParsersAction) -> None:
    """Add ``voke train``."""
    p = sub.add_parser(
        "train",
        help="train a network on a dataset",
        description=(
            "Train a network (VGG-s-bn by default) to regress key points or PCC parameters "
            "from the two cameras' masks. The dataset is split by contiguous blocks of time "
            "(a 'split' column in frames.csv wins); masks are computed once and cached next to "
            "the dataset. Writes the run folder: resolved configs, target statistics, "
            "metrics.csv, best.pt, last.pt and learning_curve.png. Several processes (GPUs or "
            "CPU gloo): torchrun --nproc-per-node N -m voke train ..."
        ),
    )
    p.add_argument("--dataset", help="dataset folder (default with --resume: the run's)")
    p.add_argument(
        "--config",
        help="training config, a YAML file or a built-in name (default: the paper's recipe; with "
        "--resume: the run's train.yaml)",
    )
    p.add_argument("--out", required=True, help="run folder (new, or the run to --resume)")
    add_rig_argument(p, use="with crop boxes", note="default: the dataset's rig")
    p.add_argument("--resume", action="store_true", help="continue the run in --out exactly")
    p.add_argument("--epochs", type=positive_int, help="override max_epochs")
    p.add_argument("--batch-size", type=positive_int, help="override batch_size")
    p.add_argument(
        "--time-budget-min", type=positive_float, help="override time_budget_min (minutes)"
    )
    p.add_argument(
        "--pretrain",
        choices=("none", "synthetic"),
        help="override pretrain: synthetic first trains on masks of the robot's model in random "
        "poses (pretrain_poses, pretrain_epochs in the recipe)",
    )
    p.add_argument(
        "--reference",
        help="camera poses, a reference saved by 'voke-align save': the synthetic pretraining "
        "draws its masks and the novelty flag refits its validation frames with them (default: "
        "the simulated rig's poses; a real rig needs it for --pretrain synthetic)",
    )
    p.add_argument("--cache-dir", help="mask cache folder (default: DATASET/.cache)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.set_defaults(handler=_cmd_train)
