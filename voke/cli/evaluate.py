"""``voke evaluate``, ``voke robustness``, ``voke compare``: scores, sweeps, tables of runs."""

from __future__ import annotations

import argparse
import json

from voke.command import (
    EXIT_OK,
    add_board_argument,
    comma_separated_floats,
    positive_int,
)
from voke.config import load_board
from voke.io import atomic_write_text


def _cmd_evaluate(args: argparse.Namespace) -> int:
    from voke.evaluate import evaluate_run

    report = evaluate_run(
        args.run,
        args.dataset,
        args.split,
        out_dir=args.out,
        cache_dir=args.cache_dir,
        progress=not args.json,
        refine=args.refine,
        reference=args.reference,
    )
    if args.json:
        print(json.dumps(report.to_dict(), indent=2))
    else:
        print((report.out_dir / "report.md").read_text())
        print(f"wrote {report.out_dir}")
    return EXIT_OK


def add_evaluate(sub: argparse._SubParsersAction) -> None:
    """Add ``voke evaluate``."""
    p = sub.add_parser(
        "evaluate",
        help="score a trained run: key point errors, report and plots",
        description=(
            "Score a run on a dataset split: for every key point the mean, standard deviation "
            "and maximum Euclidean error in mm and in percent of the robot length, the same on "
            "the training split, and the overfit ratio (split over train mean tip error). "
            "Writes report.md, report.csv, report.json, predictions.csv, keypoints_3d.png and "
            "errors.png."
        ),
    )
    p.add_argument("--run", required=True, help="run folder of 'voke train'")
    p.add_argument("--dataset", help="dataset folder (default: the run's training dataset)")
    p.add_argument(
        "--split",
        default="test",
        choices=("test", "val", "train", "all"),
        help="split to score (default: %(default)s)",
    )
    p.add_argument("--out", help="report folder (default: RUN/eval-SPLIT)")
    p.add_argument("--cache-dir", help="mask cache folder (default: DATASET/.cache)")
    p.add_argument(
        "--refine",
        default="none",
        choices=("none", "silhouette"),
        help="also score the estimates refined on the masks with the measured camera poses "
        "(default: %(default)s)",
    )
    p.add_argument(
        "--reference",
        help="camera poses for --refine: a reference saved by 'voke-align save' (default: the "
        "dataset's simulated rig)",
    )
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.set_defaults(handler=_cmd_evaluate)


def _cmd_camera_offset(args: argparse.Namespace) -> int:
    from voke.offset_sensitivity import (
        DEFAULT_ROTATIONS_DEG,
        DEFAULT_TRANSLATIONS_MM,
        camera_offset_sweep,
    )

    _, limits, out = camera_offset_sweep(
        args.run,
        load_board(args.board),
        camera=args.camera,
        dataset_root=args.dataset,
        frames=args.frames,
        translations_mm=args.translations or DEFAULT_TRANSLATIONS_MM,
        rotations_deg=args.rotations or DEFAULT_ROTATIONS_DEG,
        out_dir=args.out,
        progress=not args.json,
    )
    if args.json:
        print((out / "camera-offset.json").read_text())
    else:
        print((out / "camera-offset.md").read_text())
        print(f"wrote {out}")
    return EXIT_OK


def _cmd_robustness(args: argparse.Namespace) -> int:
    from voke.robustness import DEFAULT_LEVELS, run_robustness

    if args.camera_offset:
        return _cmd_camera_offset(args)

    levels = {
        name: getattr(args, name) for name in DEFAULT_LEVELS if getattr(args, name) is not None
    }
    rows, out = run_robustness(
        args.run,
        args.dataset,
        split=args.split,
        frames=args.frames,
        keypoint=args.keypoint,
        perturbations=args.only or tuple(DEFAULT_LEVELS),
        levels=levels,
        out_dir=args.out,
        progress=not args.json,
    )
    if args.json:
        print((out / "robustness.json").read_text())
    else:
        print((out / "robustness.md").read_text())
        print(f"wrote {out}")
    return EXIT_OK


def add_robustness(sub: argparse._SubParsersAction) -> None:
    """Add ``voke robustness``."""
    p = sub.add_parser(
        "robustness",
        help="tip error under brightness shifts, noise and occlusions",
        description=(
            "The paper's Figure 5: tip error of a run against a brightness shift "
            "(-100..+100 grey levels), Gaussian noise (sigma 0..50) and black strips of growing "
            "height (0..40 px) across a key point's projection, applied to the raw images "
            "before the mask pipeline. Writes a table (robustness.md/.csv/.json) and a plot "
            "per perturbation. --camera-offset instead re-renders test frames of a simulated "
            "dataset with one camera moved (0.25-5 mm along, 0.025-0.5 degrees about each of "
            "its axes), plots the tip error against the offset and records the offset at "
            "which the mean tip error grows by 10 %: voke-align check and serve with --run "
            "take it as their default tolerance."
        ),
    )
    p.add_argument("--run", required=True, help="run folder of 'voke train'")
    p.add_argument("--dataset", help="dataset folder (default: the run's training dataset)")
    p.add_argument(
        "--split", default="test", choices=("test", "val", "train", "all"), help="frames to use"
    )
    p.add_argument(
        "--frames",
        type=positive_int,
        default=100,
        help="evenly spaced frames of the split (default: %(default)s)",
    )
    p.add_argument(
        "--keypoint", help="key point the occlusion strips cover (default: the middle one)"
    )
    p.add_argument(
        "--only",
        nargs="+",
        choices=("brightness", "noise", "occlusion"),
        help="run only these sweeps",
    )
    p.add_argument(
        "--brightness",
        type=comma_separated_floats,
        help="levels, e.g. --brightness=-100,-50,0,50,100",
    )
    p.add_argument("--noise", type=comma_separated_floats, help="sigmas, e.g. 0,10,20")
    p.add_argument(
        "--occlusion", type=comma_separated_floats, help="strip heights in px, e.g. 0,20,40"
    )
    p.add_argument(
        "--camera-offset",
        action="store_true",
        help="the camera-offset sweep instead (simulated datasets only)",
    )
    p.add_argument("--camera", default="cam0", help="camera the offset sweep moves (default: cam0)")
    add_board_argument(p, default="base", use="the offset sweep renders")
    p.add_argument(
        "--translations", type=comma_separated_floats, help="offsets in mm, e.g. 0.5,1,2,5"
    )
    p.add_argument(
        "--rotations", type=comma_separated_floats, help="offsets in degrees, e.g. 0.05,0.2"
    )
    p.add_argument("--out", help="output folder (default: RUN/robustness)")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(handler=_cmd_robustness)


def _cmd_compare(args: argparse.Namespace) -> int:
    from voke.compare_runs import compare_runs, rows_json, rows_markdown

    rows = compare_runs(args.runs, repeats=args.repeats, progress=not args.json)
    text = rows_json(rows) if args.json else rows_markdown(rows)
    print(text, end="")
    if args.out:
        atomic_write_text(args.out, text)
    return EXIT_OK


def add_compare(sub: argparse._SubParsersAction) -> None:
    """Add ``voke compare``."""
    p = sub.add_parser(
        "compare",
        help="one table across trained runs (the paper's Table 2)",
        description=(
            "One table across runs: network, parameters, forward rate on this machine "
            "(batch 1), mean and maximum test tip error, overfit ratio. Runs without an "
            "eval-test report are evaluated first."
        ),
    )
    p.add_argument("runs", nargs="+", help="run folders")
    p.add_argument("--repeats", type=positive_int, default=30, help="timed forward passes per run")
    p.add_argument("--out", help="also write the table to this file")
    p.add_argument("--json", action="store_true", help="JSON instead of Markdown")
    p.set_defaults(handler=_cmd_compare)
