"""The ``voke`` command.

Each subcommand is a few lines: parse arguments, load configs, call library code. Heavy modules
(torch, mujoco, ...) are imported inside the handlers so that ``voke --help`` stays fast.

Exit status: 0 success, 1 a check that ran and found problems, 2 bad input (unreadable or
invalid file, bad argument).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence

EXIT_OK, EXIT_PROBLEMS, EXIT_BAD_INPUT = 0, 1, 2


class CommandError(Exception):
    """Bad input to a command: printed as ``voke: error: ...`` with exit status 2."""


# --------------------------------------------------------------------------------------------
# voke sim ...
# --------------------------------------------------------------------------------------------


def _cmd_sim_dataset(args: argparse.Namespace) -> int:
    import time

    from voke.config import load_board, load_rig, load_robot
    from voke.sim.dataset import write_sim_dataset
    from voke.sim.motion import BackboneOptions
    from voke.sim.rig import SimOptions

    options = SimOptions(
        backbone=BackboneOptions(args.curvature_variation, args.gravity_sag),
        light_jitter=args.light_jitter,
        noise_sigma=args.noise,
        seed=args.seed,
    )
    start = time.perf_counter()
    out = write_sim_dataset(
        args.out,
        load_robot(args.robot),
        load_rig(args.rig),
        load_board(args.board),
        args.frames,
        rate_hz=args.rate,
        options=options,
    )
    print(f"wrote {args.frames} frame pairs to {out} in {time.perf_counter() - start:.1f} s")
    return EXIT_OK


def _cmd_sim_frame(args: argparse.Namespace) -> int:
    import cv2

    from voke.config import atomic_write_bytes, load_board, load_rig, load_robot
    from voke.sim.preview import annotate_frame
    from voke.sim.rig import SimOptions, SimRig

    if not args.out.lower().endswith((".png", ".jpg", ".jpeg")):
        raise CommandError(f"--out must end in .png or .jpg, got {args.out!r}")
    robot, rig, board = load_robot(args.robot), load_rig(args.rig), load_board(args.board)
    with SimRig(robot, rig, board, SimOptions(seed=args.seed)) as sim:
        picture = annotate_frame(sim, sim.render(args.time))
    ok, encoded = cv2.imencode(
        args.out[args.out.rfind(".") :], cv2.cvtColor(picture, cv2.COLOR_RGB2BGR)
    )
    if not ok:
        raise CommandError(f"could not encode {args.out}")
    atomic_write_bytes(args.out, encoded.tobytes())
    print(f"wrote {args.out}")
    return EXIT_OK


def _add_sim(sub: argparse._SubParsersAction) -> None:
    sim = sub.add_parser("sim", help="the simulated rig", description="The simulated rig.")
    simsub = sim.add_subparsers(dest="sim_command", required=True, metavar="COMMAND")
    p = simsub.add_parser(
        "dataset",
        help="render a dataset (format v1) of the simulated robot",
        description=(
            "Render N frame pairs of the simulated robot's motion with both rig cameras and write "
            "them as a VOKE dataset (format v1) with exact ground truth: key points and PCC "
            "parameters per frame."
        ),
    )
    p.add_argument("--robot", required=True, help="robot config (configs/robots/*.yaml)")
    p.add_argument(
        "--rig", default="configs/rigs/sim.yaml", help="rig config (default: %(default)s)"
    )
    p.add_argument(
        "--board", default="configs/boards/base.yaml", help="board config (default: %(default)s)"
    )
    p.add_argument("--frames", type=_positive_int, required=True, help="number of frame pairs")
    p.add_argument(
        "--seed", type=int, default=0, help="motion and noise seed (default: %(default)s)"
    )
    p.add_argument(
        "--rate", type=float, default=30.0, help="frame rate in Hz (default: %(default)s)"
    )
    p.add_argument(
        "--noise", type=float, default=0.0, help="Gaussian image noise sigma, grey levels"
    )
    p.add_argument(
        "--light-jitter", type=float, default=0.0, help="relative per-frame light change (0..1)"
    )
    p.add_argument(
        "--curvature-variation",
        type=float,
        default=0.0,
        help="relative curvature change along each section (0 = exact PCC)",
    )
    p.add_argument(
        "--gravity-sag", type=float, default=0.0, help="gravity sag, 1/m per m of overhang"
    )
    p.add_argument("--out", required=True, help="new dataset folder (must not exist or be empty)")
    p.set_defaults(handler=_cmd_sim_dataset)
    p = simsub.add_parser(
        "frame",
        help="render one frame pair with its ground truth drawn over it",
        description=(
            "Render both rig cameras at one instant of the simulated motion and write a picture "
            "with the projected ground-truth key points and tag corners, to check a rig or board."
        ),
    )
    p.add_argument(
        "--robot",
        default="configs/robots/waxcast-stripes.yaml",
        help="robot config (default: %(default)s)",
    )
    p.add_argument(
        "--rig", default="configs/rigs/sim.yaml", help="rig config (default: %(default)s)"
    )
    p.add_argument(
        "--board", default="configs/boards/base.yaml", help="board config (default: %(default)s)"
    )
    p.add_argument(
        "--time", type=float, default=0.0, help="simulated time in seconds (default: %(default)s)"
    )
    p.add_argument("--seed", type=int, default=0, help="motion seed (default: %(default)s)")
    p.add_argument("--out", required=True, help="picture to write (.png or .jpg)")
    p.set_defaults(handler=_cmd_sim_frame)


# --------------------------------------------------------------------------------------------
# voke dataset ...
# --------------------------------------------------------------------------------------------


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


def _add_dataset(sub: argparse._SubParsersAction) -> None:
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


# --------------------------------------------------------------------------------------------
# voke dataset import | info | split | merge, voke record  (data collection, issue 7)
# --------------------------------------------------------------------------------------------


def _cmd_dataset_import(args: argparse.Namespace) -> int:
    from pathlib import Path

    from voke.config import load_rig, load_robot
    from voke.data.importer import (
        fit_recording,
        import_dataset,
        parse_image_specs,
        parse_sync,
        session_inputs,
        write_mocap_fits,
    )
    from voke.data.mocap import load_column_map, read_mocap
    from voke.data.rings import load_markers
    from voke.record import read_session

    parse_sync(args.sync)
    session = read_session(args.session) if args.session else None
    if sum(map(bool, (args.images, session, args.mocap_only))) != 1:
        raise CommandError("give exactly one of --images (repeated), --session and --mocap-only")
    if session is None and not args.mocap:
        raise CommandError("--mocap FILE is required without --session")
    root = Path(args.session) if session else None
    robot = load_robot(args.robot) if args.robot else (session.meta.robot if session else None)
    if robot is None:
        raise CommandError("--robot is required (the session does not name a robot)")
    markers_path = args.markers or (
        str(root / session.meta.markers) if session and session.meta.markers else None
    )
    if markers_path is None:
        raise CommandError("--markers MARKERS.yaml is required (which markers form which ring)")
    markers = load_markers(markers_path)
    columns = load_column_map(args.columns) if args.columns else None
    mocap_files = args.mocap or ([str(root / session.meta.mocap)] if session.meta.mocap else [])
    if not mocap_files:
        raise CommandError(f"{args.session}: the session has no mocap recording; give --mocap")
    if session is not None and not args.mocap and session.meta.mocap_columns:
        columns = load_column_map(root / session.meta.mocap_columns)
    if args.mocap_only:
        fits = [
            fit_recording(
                read_mocap(f, columns), markers, robot, markers_path, args.fixed_length, True
            )
            for f in mocap_files
        ]
        out = write_mocap_fits(args.out, fits, robot, markers)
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
    if len(mocap_files) != 1:
        raise CommandError("give one --mocap file when importing cameras")
    cameras = session_inputs(session) if session else parse_image_specs(args.images, args.fps)
    for note in session.notes if session else []:
        print(f"note: {note}")
    rig = load_rig(args.rig) if args.rig else (session.meta.rig if session else None)
    report = import_dataset(
        args.out,
        robot,
        cameras,
        read_mocap(mocap_files[0], columns),
        markers,
        markers_path,
        sync=args.sync,
        max_offset_s=args.max_offset,
        fixed_length=args.fixed_length,
        rig=rig,
    )
    print("\n".join(report.describe()))
    return EXIT_OK


def _cmd_dataset_info(args: argparse.Namespace) -> int:
    import json

    from voke.data.tools import dataset_info, format_info

    info = dataset_info(args.dataset)
    print(json.dumps(info, indent=2) if args.json else format_info(info))
    return EXIT_OK


def _cmd_dataset_split(args: argparse.Namespace) -> int:
    from voke.data.tools import split_dataset

    counts = split_dataset(args.dataset, args.fractions, args.block, args.seed, args.force)
    print(f"{args.dataset}: " + ", ".join(f"{k} {v}" for k, v in counts.items()) + " frames")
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
    p.add_argument("--robot", help="robot config (default: the session's)")
    p.add_argument("--markers", help="marker rings YAML (default: the session's markers.yaml)")
    p.add_argument("--rig", help="rig config to store in dataset.yaml (default: the session's)")
    p.add_argument("--fps", type=float, help="frame rate of image folders (overrides videos')")
    p.add_argument(
        "--sync",
        default="auto",
        help="clock sync: auto (timestamps when the session has them, else motion), "
        "timestamps, motion, event:NAME=FRAME (mocap event NAME seen in camera frame FRAME) "
        "or offset:SECONDS (mocap time - camera time); default: %(default)s",
    )
    p.add_argument(
        "--max-offset",
        type=float,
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
        type=float,
        nargs=3,
        default=(0.8, 0.1, 0.1),
        metavar=("TRAIN", "VAL", "TEST"),
        help="fractions of the frames (default: 0.8 0.1 0.1)",
    )
    p.add_argument(
        "--block", type=float, default=2.0, help="block length, seconds (default: %(default)s)"
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the block order")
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


def _cmd_record(args: argparse.Namespace) -> int:
    from voke.config import load_board, load_rig, load_robot
    from voke.live.sources import open_source
    from voke.record import (
        QtmStream,
        SessionMeta,
        SimMocapStream,
        now_iso,
        record,
        sim_marker_config,
    )

    robot = load_robot(args.robot) if args.robot else None
    rig = load_rig(args.rig) if args.rig else None
    is_sim = args.source == "sim"
    if is_sim and (robot is None or rig is None):
        raise CommandError("--source sim needs --robot and --rig")
    source = open_source(
        args.source,
        rig=rig,
        robot=robot,
        board=load_board(args.board) if is_sim else None,
        rate_hz=args.rate,
        frames=args.frames,
        realtime=args.realtime,
    )
    with source:
        mocap, markers = None, None
        if args.qtm:
            mocap = QtmStream(args.qtm, args.qtm_data)
        elif is_sim and args.sim_mocap_rate > 0:
            markers = sim_marker_config(robot)
            mocap = SimMocapStream(source.sim, markers, args.sim_mocap_rate, args.sim_mocap_offset)
        first = rig.cameras[0].image_size if rig else None
        meta = SessionMeta(
            source=args.source,
            cameras=tuple(source.camera_names),
            image_size=tuple(first) if first else (0, 0),
            rate_hz=float(args.rate),
            clock="simulated time, s" if is_sim else "host wall clock time.time(), s",
            started=now_iso(),
            robot=robot,
            rig=rig,
        )
        if first is None:
            raise CommandError("--rig is required to know the image size")
        try:
            report = record(
                source, args.out, meta, mocap, args.frames, args.duration, markers=markers
            )
        finally:
            if mocap is not None:
                mocap.close()
    print(report.describe())
    return EXIT_OK


def _add_record(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "record",
        help="record frame pairs (and mocap) into a session folder",
        description=(
            "Record synchronised frame pairs with their capture times from a live source into a "
            "session folder that 'voke dataset import --session' reads; with --qtm, also the "
            "Qualisys QTM real-time stream (3D markers or 6DOF bodies, needs the 'qualisys' "
            "extra) with its own time stamps and the arrival times. The simulated rig also "
            "plays the mocap system: virtual marker rings on its exact backbone, optionally "
            "with a clock offset. Every frame is written atomically and its row flushed, so a "
            "killed recorder leaves every frame written so far readable. Dropped frames (gaps "
            "in the capture times) are counted and reported. Ctrl-C stops and closes cleanly."
        ),
    )
    p.add_argument(
        "--source",
        required=True,
        help="frame source: sim, uvc:0,1, realsense:SERIAL,SERIAL, video:A,B, images:A,B",
    )
    p.add_argument("--out", required=True, help="new session folder")
    p.add_argument("--robot", help="robot config (sim: required; stored in the session)")
    p.add_argument("--rig", help="rig config (cameras, image size)")
    p.add_argument(
        "--board", default="configs/boards/base.yaml", help="board config (sim; %(default)s)"
    )
    p.add_argument("--frames", type=_positive_int, help="stop after N frame pairs")
    p.add_argument("--duration", type=float, help="stop after this many seconds")
    p.add_argument("--rate", type=float, default=30.0, help="frame rate, Hz (default: 30)")
    p.add_argument(
        "--realtime",
        action=argparse.BooleanOptionalAction,
        default=False,
        help="sim: pace frames on the wall clock (default: render frame i at i/rate)",
    )
    p.add_argument("--qtm", metavar="HOST", help="also record the QTM real-time stream")
    p.add_argument(
        "--qtm-data", choices=("3d", "6d"), default="3d", help="QTM data: 3d markers or 6d bodies"
    )
    p.add_argument(
        "--sim-mocap-rate",
        type=float,
        default=100.0,
        help="sim: rate of the simulated mocap stream, Hz (0: none; default: %(default)s)",
    )
    p.add_argument(
        "--sim-mocap-offset",
        type=float,
        default=0.0,
        help="sim: mocap clock minus the recorder's clock, seconds (default: %(default)s)",
    )
    p.set_defaults(handler=_cmd_record)


# --------------------------------------------------------------------------------------------


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text}")
    return value


#: Functions that each add one top-level subcommand, in the order `voke --help` lists them.
SUBCOMMANDS: list[Callable[[argparse._SubParsersAction], None]] = [
    _add_sim,
    _add_dataset,
    _add_record,
]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="voke",
        description=(
            "VOKE: shape estimation of soft robots from two cameras. Simulate a rig, build and "
            "check datasets, train and evaluate networks, and run the live pipeline."
        ),
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for add in SUBCOMMANDS:
        add(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``voke``; returns the exit status."""
    from voke.config import ConfigError

    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.handler(args)
    except (CommandError, ConfigError, FileNotFoundError, ValueError) as err:
        print(f"voke: error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("voke: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
