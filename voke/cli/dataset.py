"""``voke dataset validate | import | info | split | merge | coverage``: datasets (format v1)."""

from __future__ import annotations

import argparse
import json

from voke.command import (
    EXIT_OK,
    EXIT_PROBLEMS,
    add_rig_argument,
    add_robot_argument,
    non_negative_float,
    number_in,
    positive_float,
    seed_int,
)


def _cmd_dataset_validate(args: argparse.Namespace) -> int:
    from voke.data.dataset import validate_dataset

    problems = validate_dataset(args.dataset, check_images=not args.no_images, progress=True)
    if not problems:
        print(f"{args.dataset}: valid")
        return EXIT_OK
    for problem in problems:
        print(problem)
    print(f"{args.dataset}: {len(problems)} problem(s)")
    return EXIT_PROBLEMS


def add_dataset(sub: argparse._SubParsersAction) -> None:
    """Add ``voke dataset validate`` and the data-collection subcommands."""
    ds = sub.add_parser(
        "dataset", help="inspect and check datasets", description="Datasets (format v1)."
    )
    dssub = ds.add_subparsers(dest="dataset_command", required=True, metavar="COMMAND")
    p = dssub.add_parser(
        "validate",
        help="check a dataset and list every problem",
        description=(
            "Check dataset.yaml, the frames.csv columns and every row, and that every image "
            "exists, decodes and has the dataset's size. Lists every problem found. Exit status: "
            "0 valid, 1 problems found, 2 not a dataset."
        ),
    )
    p.add_argument("dataset", help="dataset folder")
    p.add_argument("--no-images", action="store_true", help="only check that image files exist")
    p.set_defaults(handler=_cmd_dataset_validate)
    _add_dataset_collection(dssub)


def _cmd_dataset_import(args: argparse.Namespace) -> int:
    from voke.data.mocap import read_mocap
    from voke.dataset_import import (
        fit_recording,
        import_dataset,
        import_inputs,
        parse_sync,
        write_mocap_fits,
    )
    from voke.record import read_session

    parse_sync(args.sync)
    session = read_session(args.session) if args.session else None
    inputs = import_inputs(
        session,
        images=args.images or (),
        mocap_only=args.mocap_only,
        mocap=args.mocap or (),
        robot=args.robot,
        markers=args.markers,
        columns=args.columns,
        rig=args.rig,
        fps=args.fps,
    )
    if args.mocap_only:
        fits = [
            fit_recording(
                read_mocap(f, inputs.columns),
                inputs.markers,
                inputs.robot,
                inputs.markers_path,
                args.fixed_length,
                True,
            )
            for f in inputs.mocap_files
        ]
        out = write_mocap_fits(args.out, fits, inputs.robot, inputs.markers)
        for mf in fits:
            s = mf.summary
            print(
                f"{s['file']}: {s['frames']} frames at {s['rate_hz']:g} Hz ({s['units_in_file']}), "
                f"{s['frames_fitted']} fitted; residual mean {s.get('residual_mean_mm', 0):.2f} "
                f"mm, max {s.get('residual_max_mm', 0):.2f} mm; kappa max "
                f"{', '.join(f'{k:.2f}' for k in s.get('kappa_max_per_m', []))} 1/m"
            )
            for note in mf.notes:
                print(f"  note: {note}")
        print(f"wrote {out}/report.json, {out}/curvature.png and one *-fit.csv per file")
        return EXIT_OK
    for note in session.notes if session else []:
        print(f"note: {note}")
    if inputs.unfinished:
        print(
            f"note: {args.session} was not closed cleanly; an unfinished last mocap row is skipped"
        )
    report = import_dataset(
        args.out,
        inputs.robot,
        inputs.cameras,
        read_mocap(inputs.mocap_files[0], inputs.columns, skip_partial_last_line=inputs.unfinished),
        inputs.markers,
        inputs.markers_path,
        sync=args.sync,
        max_offset_s=args.max_offset,
        fixed_length=args.fixed_length,
        rig=inputs.rig,
    )
    print("\n".join(report.describe()))
    return EXIT_OK


def _cmd_dataset_info(args: argparse.Namespace) -> int:
    from voke.data.tools import dataset_info, format_info

    info = dataset_info(args.dataset)
    print(json.dumps(info, indent=2) if args.json else format_info(info))
    return EXIT_OK


def _cmd_dataset_split(args: argparse.Namespace) -> int:
    from voke.data.tools import split_dataset

    counts = split_dataset(args.dataset, args.fractions, args.block, args.seed, args.force)
    print(f"{args.dataset}: " + ", ".join(f"{k} {v}" for k, v in counts.items()) + " frames")
    return EXIT_OK


def _cmd_dataset_coverage(args: argparse.Namespace) -> int:
    import dataclasses

    from voke.coverage import coverage_markdown, summarise_coverage
    from voke.data.dataset import read_dataset

    ds = read_dataset(args.dataset)
    pcc = None if ds.pcc is None else ds.pcc[..., :2]
    summary = summarise_coverage(
        ds.meta.name, ds.keypoints, ds.time_s, ds.meta.robot, pcc, args.voxel_mm, args.blocks
    )
    text = json.dumps(dataclasses.asdict(summary), indent=2) if args.json else None
    print(text or coverage_markdown(summary))
    return EXIT_OK


def _cmd_dataset_merge(args: argparse.Namespace) -> int:
    from voke.data.tools import merge_datasets

    n = merge_datasets(args.datasets, args.out)
    print(f"wrote {n} frames from {len(args.datasets)} datasets to {args.out}")
    return EXIT_OK


def _add_dataset_collection(dssub: argparse._SubParsersAction) -> None:
    p = dssub.add_parser(
        "import",
        help="cameras plus motion capture into a dataset",
        description=(
            "Turn camera recordings (image folders or videos, one per camera, or a 'voke record' "
            "session) and a motion-capture recording (C3D, QTM TSV 3D or 6DOF, or CSV with a "
            "column map) into a dataset (format v1). Marker rings at the base and at each "
            "section end become virtual frames (--markers), each camera frame gets the mocap "
            "sample at its synchronised time, and a PCC fit per frame gives the key points and "
            "PCC parameters. The report, a curvature plot and (for motion sync) the "
            "cross-correlation plot go to OUT/import/. With --mocap-only, fit mocap files alone "
            "(no cameras) and write the fits, report and curvature plot to OUT."
        ),
    )
    p.add_argument(
        "--images",
        action="append",
        metavar="CAM=DIR_OR_VIDEO",
        help="a camera's image folder or video (repeat per camera, in dataset order)",
    )
    p.add_argument("--session", help="a session folder written by 'voke record'")
    p.add_argument(
        "--mocap-only", action="store_true", help="fit the mocap file(s) alone, without cameras"
    )
    p.add_argument(
        "--mocap",
        action="append",
        metavar="FILE",
        help="mocap recording (.c3d, .tsv, .csv); repeat with --mocap-only (default: the "
        "session's)",
    )
    p.add_argument("--columns", help="column map of a CSV mocap file (YAML)")
    add_robot_argument(p, note="default: the session's")
    p.add_argument("--markers", help="marker rings YAML (default: the session's markers.yaml)")
    add_rig_argument(p, use="to store in dataset.yaml", note="default: the session's")
    p.add_argument(
        "--fps", type=positive_float, help="frame rate of image folders (overrides videos')"
    )
    p.add_argument(
        "--sync",
        default="auto",
        help="clock sync: auto (timestamps when the session has them, else motion), "
        "timestamps, motion, event:NAME=FRAME (mocap event NAME seen in camera frame FRAME) "
        "or offset:SECONDS (mocap time - camera time); default: %(default)s",
    )
    p.add_argument(
        "--max-offset",
        type=positive_float,
        default=10.0,
        help="motion sync: largest clock offset searched, seconds (default: %(default)s)",
    )
    p.add_argument(
        "--fixed-length", action="store_true", help="keep the robot's section lengths in the fit"
    )
    p.add_argument("--out", required=True, help="new dataset (or report) folder")
    p.set_defaults(handler=_cmd_dataset_import)

    p = dssub.add_parser(
        "info",
        help="frames, rate, missing ground truth, key point ranges",
        description=(
            "Print a dataset's frames, duration and measured rate, frames with missing ground "
            "truth (per key point), key point ranges (mm), PCC ranges and split sizes."
        ),
    )
    p.add_argument("dataset", help="dataset folder")
    p.add_argument("--json", action="store_true", help="print JSON (metres) instead of text")
    p.set_defaults(handler=_cmd_dataset_info)

    p = dssub.add_parser(
        "coverage",
        help="how the recording covers the robot's poses",
        description=(
            "Summarise a recording's coverage: the share of the tip's reachable workspace "
            "(random poses within the robot's limits, in cubes) its tips visit, the spread of "
            "each section's curvature and bending direction, and for each of --blocks "
            "consecutive blocks of time how far its poses lie from the nearest pose outside it "
            "(the last block is what a 90/10 block split tests on)."
        ),
    )
    p.add_argument("dataset", help="dataset folder")
    p.add_argument(
        "--voxel-mm", type=positive_float, default=10.0, help="workspace cube edge (default: 10)"
    )
    p.add_argument(
        "--blocks", type=number_in(2, 1000, integer=True), default=10, help="held-out blocks"
    )
    p.add_argument("--json", action="store_true", help="print JSON instead of Markdown")
    p.set_defaults(handler=_cmd_dataset_coverage)

    p = dssub.add_parser(
        "split",
        help="assign train/val/test in contiguous time blocks",
        description=(
            "Write a split column into frames.csv (atomically). Whole blocks of --block seconds "
            "go to one split, in random order, so that neighbouring, nearly identical frames do "
            "not land in both training and test. Refuses to replace an existing split without "
            "--force."
        ),
    )
    p.add_argument("dataset", help="dataset folder")
    p.add_argument(
        "--fractions",
        type=number_in(0, 1),
        nargs=3,
        default=(0.8, 0.1, 0.1),
        metavar=("TRAIN", "VAL", "TEST"),
        help="fractions of the frames (default: 0.8 0.1 0.1)",
    )
    p.add_argument(
        "--block",
        type=non_negative_float,
        default=2.0,
        help="block length, seconds (default: %(default)s)",
    )
    p.add_argument("--seed", type=seed_int, default=0, help="seed of the block order")
    p.add_argument("--force", action="store_true", help="replace an existing split column")
    p.set_defaults(handler=_cmd_dataset_split)

    p = dssub.add_parser(
        "merge",
        help="merge datasets of the same robot and cameras",
        description=(
            "Merge datasets with the same robot, cameras, image size and key points into a new "
            "dataset: frames renumbered, times shifted so that they keep increasing, images "
            "hard-linked (or copied), and source_dataset, source_frame and source_time_s columns "
            "saying where each row came from."
        ),
    )
    p.add_argument("datasets", nargs="+", help="dataset folders, in order")
    p.add_argument("--out", required=True, help="new dataset folder")
    p.set_defaults(handler=_cmd_dataset_merge)
