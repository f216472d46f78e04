"""The ``voke`` command.

Each subcommand is a few lines: parse arguments, load configs, call library code, print. Rules
about inputs (which defaults apply, what a session or a resumed run supplies) live in the library
modules they concern. Heavy modules (torch, mujoco, ...) are imported inside the handlers so that
``voke --help`` stays fast. The parser, the runner and the argument types are the shared command
base, :mod:`voke.command`, which also says how to add a subcommand.

Exit status: 0 success, 1 a check that ran and found problems, 2 bad input (unreadable or
invalid file, bad argument).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence

from voke.command import (
    EXIT_OK,
    EXIT_PROBLEMS,
    CommandError,
    comma_separated_floats,
    command_parser,
    non_negative_float,
    non_negative_int,
    positive_int,
    rgb_color,
    run_command,
)
from voke.live.backends import BACKENDS

# --------------------------------------------------------------------------------------------
# voke sim ...
# --------------------------------------------------------------------------------------------


def _scene_options(args: argparse.Namespace, **changes):
    """The SimOptions of ``voke sim dataset`` / ``voke sim frame``.

    The scene flags plus ``changes``.
    """
    from voke.sim.rig import SimOptions

    return SimOptions(
        seed=args.seed,
        background=args.background,
        clutter_objects=args.clutter,
        robot_color_rgb=args.robot_color,
        light_color_rgb=args.light_color,
        light_orbit_period_s=args.light_orbit,
        exposure_jitter_stops=args.exposure_jitter,
        motion_blur_s=args.motion_blur,
        defocus_blur_px=args.defocus,
        empty_scene=args.empty_scene,
        **changes,
    )


def _add_scene_arguments(p: argparse.ArgumentParser) -> None:
    """The harder-scene flags (README, "Harder scenes"); all off by default."""
    p.add_argument(
        "--background",
        choices=("plain", "textured"),
        default="plain",
        help="plain: black void around the board; textured: a textured floor and walls",
    )
    p.add_argument("--clutter", type=non_negative_int, default=0, help="objects behind the robot")
    p.add_argument("--robot-color", type=rgb_color, help="robot body colour R,G,B (0..1)")
    p.add_argument(
        "--light-color",
        type=rgb_color,
        default=(1.0, 1.0, 1.0),
        help="key light colour R,G,B (0..1)",
    )
    p.add_argument(
        "--light-orbit",
        type=non_negative_float,
        default=0.0,
        help="the key light circles once in this many seconds (0: fixed)",
    )
    p.add_argument(
        "--exposure-jitter",
        type=non_negative_float,
        default=0.0,
        help="per-frame exposure change, +- stops",
    )
    p.add_argument(
        "--motion-blur", type=non_negative_float, default=0.0, help="shutter time, seconds"
    )
    p.add_argument(
        "--defocus", type=non_negative_float, default=0.0, help="defocus blur radius, pixels"
    )
    p.add_argument(
        "--empty-scene",
        action="store_true",
        help="leave the robot out (board, room and clutter stay): frames of the empty scene for "
        "'voke preprocess background'",
    )


def _cmd_sim_dataset(args: argparse.Namespace) -> int:
    import time

    from voke.config import load_board, load_rig, load_robot
    from voke.sim.dataset import write_sim_dataset
    from voke.sim.motion import BackboneOptions

    options = _scene_options(
        args,
        backbone=BackboneOptions(args.curvature_variation, args.gravity_sag),
        light_jitter=args.light_jitter,
        noise_sigma=args.noise,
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

    from voke.config import load_board, load_rig, load_robot
    from voke.io import atomic_write_bytes
    from voke.sim.preview import annotate_frame
    from voke.sim.rig import SimRig

    if not args.out.lower().endswith((".png", ".jpg", ".jpeg")):
        raise CommandError(f"--out must end in .png or .jpg, got {args.out!r}")
    robot, rig, board = load_robot(args.robot), load_rig(args.rig), load_board(args.board)
    with SimRig(robot, rig, board, _scene_options(args)) as sim:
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
    p.add_argument(
        "--robot",
        required=True,
        help="robot config: a YAML file or a built-in name (voke configs list)",
    )
    p.add_argument("--rig", default="sim", help="rig config (default: %(default)s)")
    p.add_argument("--board", default="base", help="board config (default: %(default)s)")
    p.add_argument("--frames", type=positive_int, required=True, help="number of frame pairs")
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
    _add_scene_arguments(p)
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
        default="waxcast-stripes",
        help="robot config (default: %(default)s)",
    )
    p.add_argument("--rig", default="sim", help="rig config (default: %(default)s)")
    p.add_argument("--board", default="base", help="board config (default: %(default)s)")
    p.add_argument(
        "--time", type=float, default=0.0, help="simulated time in seconds (default: %(default)s)"
    )
    p.add_argument("--seed", type=int, default=0, help="motion seed (default: %(default)s)")
    _add_scene_arguments(p)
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
    from voke.record import (
        QtmStream,
        SimMocapStream,
        new_session_meta,
        record,
        record_mcap,
        sim_marker_config,
    )
    from voke.sources import open_source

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
    if args.format == "mcap":
        if args.qtm:
            raise CommandError("--format mcap records the cameras only; leave out --qtm")
        with source:
            report = record_mcap(
                source, args.out, args.rate, robot.keypoint_names if robot else None,
                args.frames, args.duration,
            )  # fmt: skip
        print(report.describe())
        return EXIT_OK
    with source:
        meta = new_session_meta(args.source, source.camera_names, args.rate, robot, rig)
        mocap, markers = None, None
        if args.qtm:
            mocap = QtmStream(args.qtm, args.qtm_data)
        elif is_sim and args.sim_mocap_rate > 0:
            markers = sim_marker_config(robot)
            mocap = SimMocapStream(source.sim, markers, args.sim_mocap_rate, args.sim_mocap_offset)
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
    p.add_argument("--out", required=True, help="new session folder (--format mcap: new file)")
    p.add_argument(
        "--format",
        choices=("session", "mcap"),
        default="session",
        help="session: a session folder for voke dataset import (default); mcap: one MCAP file "
        "with JPEG images and, for the simulator, the true key points (for Foxglove)",
    )
    p.add_argument("--robot", help="robot config (sim: required; stored in the session)")
    p.add_argument("--rig", help="rig config (cameras, image size)")
    p.add_argument("--board", default="base", help="board config (sim; %(default)s)")
    p.add_argument("--frames", type=positive_int, help="stop after N frame pairs")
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
# The estimator: voke preprocess, nets, train, evaluate, robustness, compare, bench-accuracy
# --------------------------------------------------------------------------------------------


def _load_train_config(path: str | None):
    from voke.config import TrainConfig, load_config

    return TrainConfig() if path is None else load_config(path, TrainConfig)


def _dataset_rig(dataset, rig_path: str | None):
    """The rig given on the command line, else the dataset's (None when neither has one)."""
    from voke.config import load_rig

    return load_rig(rig_path) if rig_path else dataset.meta.rig


def _cmd_preprocess_auto_crop(args: argparse.Namespace) -> int:
    import json
    from pathlib import Path

    from voke.config import config_to_dict, dump_config
    from voke.data.dataset import read_dataset
    from voke.training.autocrop import (
        plot_crops,
        propose_crops,
        rig_with_crops,
        silhouette_unions,
    )

    dataset = read_dataset(args.dataset)
    if args.out and Path(args.out).exists() and not args.force:
        raise CommandError(f"{args.out}: already exists; choose another --out or add --force")
    unions = silhouette_unions(dataset, args.frames)
    crops = propose_crops(unions, args.margin)
    if args.json:
        print(json.dumps({cam: config_to_dict(c) for cam, c in crops.items()}, indent=2))
    else:
        for cam, c in crops.items():
            print(f"{cam}: crop: {{x: {c.x}, y: {c.y}, size: {c.size}}}")
    if args.out:
        rig = _dataset_rig(dataset, args.rig)
        if rig is None:
            raise CommandError(f"{args.dataset}: dataset.yaml holds no rig; give --rig")
        dump_config(rig_with_crops(rig, crops), args.out)
        print(f"wrote {args.out}")
    if args.plot:
        plot_crops(dataset, unions, crops, Path(args.plot))
        print(f"wrote {args.plot}")
    return EXIT_OK


def _cmd_preprocess_preview(args: argparse.Namespace) -> int:
    from pathlib import Path

    import cv2

    from voke.data.dataset import read_dataset
    from voke.io import atomic_write_bytes
    from voke.preprocess import preview_image, rig_backgrounds, rig_crops

    dataset = read_dataset(args.dataset)
    if not 0 <= args.frame < len(dataset):
        raise CommandError(f"--frame must be in 0..{len(dataset) - 1}, got {args.frame}")
    cfg = _load_train_config(args.config).preprocess
    rig, cameras = _dataset_rig(dataset, args.rig), dataset.meta.cameras
    images = [dataset.load_image(cam, args.frame) for cam in cameras]
    picture = preview_image(
        images, rig_crops(rig, cameras), cfg, list(cameras), rig_backgrounds(rig, cameras)
    )
    suffix = Path(args.out).suffix or ".png"
    ok, encoded = cv2.imencode(suffix, cv2.cvtColor(picture, cv2.COLOR_RGB2BGR))
    if not ok:
        raise CommandError(f"could not encode {args.out} (use .png or .jpg)")
    atomic_write_bytes(args.out, encoded.tobytes())
    print(f"wrote {args.out} ({picture.shape[1]}x{picture.shape[0]})")
    return EXIT_OK


def _cmd_preprocess_background(args: argparse.Namespace) -> int:
    from voke.data.dataset import read_dataset
    from voke.training.backgrounds import make_backgrounds

    dataset = read_dataset(args.dataset)
    rig = _dataset_rig(dataset, args.rig)
    written = make_backgrounds(
        dataset, args.out, args.frames, rig, force=args.force, progress=not args.no_progress
    )
    print(f"wrote {', '.join(str(path) for path in written)}")
    if rig is None:
        print("(no rig: give each camera's background_file in the rig config yourself)")
    return EXIT_OK


def _cmd_preprocess_compare_methods(args: argparse.Namespace) -> int:
    import time

    from voke.config import load_board, load_rig, load_robot
    from voke.sim.scenes import SCENES, compare_mask_methods, format_iou_table

    scenes = args.scene or list(SCENES)
    unknown = [s for s in scenes if s not in SCENES]
    if unknown:
        raise CommandError(f"unknown --scene {unknown[0]!r}; expected one of {list(SCENES)}")
    robot, rig, board = load_robot(args.robot), load_rig(args.rig), load_board(args.board)
    start = time.perf_counter()
    results = compare_mask_methods(
        robot, rig, board, scenes=scenes, n_frames=args.frames, seed=args.seed
    )
    print(format_iou_table(results))
    print(
        f"mean IoU with the exact silhouettes (worst in brackets) over {args.frames} frames x "
        f"{len(rig.cameras)} cameras per scene, seed {args.seed}; "
        f"{time.perf_counter() - start:.1f} s"
    )
    return EXIT_OK


def _add_preprocess(sub: argparse._SubParsersAction) -> None:
    pre = sub.add_parser(
        "preprocess",
        help="the mask pipeline: crop boxes, previews, background images",
        description="The image pipeline that turns camera images into the network's masks.",
    )
    presub = pre.add_subparsers(dest="preprocess_command", required=True, metavar="COMMAND")
    p = presub.add_parser(
        "auto-crop",
        help="propose each camera's square crop box from a dataset",
        description=(
            "Propose each camera's square crop box: the union of the robot's silhouette over "
            "the dataset's frames (what moves, together with the bright body it belongs to), "
            "plus a margin. Prints the boxes; --out writes a copy of the rig config with them."
        ),
    )
    p.add_argument("dataset", help="dataset folder")
    p.add_argument(
        "--margin",
        type=float,
        default=0.1,
        help="margin on each side, fraction of the silhouette's size (default: %(default)s)",
    )
    p.add_argument(
        "--frames",
        type=positive_int,
        default=300,
        help="frames to look at, evenly spaced (default: %(default)s)",
    )
    p.add_argument("--rig", help="rig config to add the boxes to (default: the dataset's rig)")
    p.add_argument("--out", help="write the rig config with the crop boxes here")
    p.add_argument("--force", action="store_true", help="overwrite --out if it exists")
    p.add_argument("--plot", help="write a picture of the silhouettes and boxes (.png)")
    p.add_argument("--json", action="store_true", help="print the boxes as JSON")
    p.set_defaults(handler=_cmd_preprocess_auto_crop)
    p = presub.add_parser(
        "preview",
        help="show raw, gray and mask of one frame for both cameras",
        description=(
            "Write one picture with a row per camera: the raw image with its crop box, the "
            "cropped grayscale (or the method's channel), the median-filtered image, the "
            "threshold, and the final mask the network sees."
        ),
    )
    p.add_argument("dataset", help="dataset folder")
    p.add_argument("--frame", type=int, default=0, help="frame index (default: %(default)s)")
    p.add_argument(
        "--config", help="training config whose preprocess section to use (default: paper's)"
    )
    p.add_argument("--rig", help="rig config with crop boxes (default: the dataset's rig)")
    p.add_argument("--out", required=True, help="picture to write (.png)")
    p.set_defaults(handler=_cmd_preprocess_preview)
    p = presub.add_parser(
        "background",
        help="each camera's image of the empty scene, for threshold_method background",
        description=(
            "Make each camera's image of the empty scene for the background mask method "
            "(threshold_method: background): the per-pixel median of --frames evenly spaced "
            "frames of the dataset, written as OUT/CAMERA.png, and OUT/rig.yaml, the rig "
            "(--rig, else the dataset's) with each camera's background_file naming its image. "
            "Record the empty scene from the cameras' places (voke record; for the simulated "
            "rig voke sim dataset --empty-scene). The median of a recording in which the robot "
            "moves also works, except where the robot is in half the frames or more (its base, "
            "a section that hardly moves): there the image shows the robot, and the masks miss "
            "it."
        ),
    )
    p.add_argument("dataset", help="dataset folder with frames of the empty scene")
    p.add_argument(
        "--frames",
        type=positive_int,
        default=25,
        help="frames per camera, evenly spaced (default: %(default)s)",
    )
    p.add_argument("--rig", help="rig config to add the images to (default: the dataset's rig)")
    p.add_argument("--out", required=True, help="folder to write the images and rig.yaml into")
    p.add_argument("--force", action="store_true", help="replace those files in --out")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(handler=_cmd_preprocess_background)
    p = presub.add_parser(
        "compare-methods",
        help="mask quality of each mask method on harder simulated scenes",
        description=(
            "Render a few frames of each simulated scene type (plain, textured, cluttered, "
            "coloured moving light, exposure changes, blur, another robot colour) and print a "
            "table of each mask method's intersection over union with the simulator's exact "
            "robot silhouettes, cropped and resized like the masks. The background method "
            "compares with each camera's median of renders of the same scene without the robot."
        ),
    )
    p.add_argument(
        "--robot",
        default="waxcast-stripes",
        help="robot config (default: %(default)s)",
    )
    p.add_argument("--rig", default="sim", help="rig config (default: %(default)s)")
    p.add_argument("--board", default="base", help="board config (default: %(default)s)")
    p.add_argument(
        "--frames", type=positive_int, default=4, help="frames per scene, at most 8 (default: 4)"
    )
    p.add_argument("--seed", type=int, default=0, help="scene seed (default: %(default)s)")
    p.add_argument("--scene", action="append", help="scene type to include (repeat; default: all)")
    p.set_defaults(handler=_cmd_preprocess_compare_methods)


def _cmd_nets(args: argparse.Namespace) -> int:
    import json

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


def _add_nets(sub: argparse._SubParsersAction) -> None:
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
    import os
    from pathlib import Path

    from voke.training import apply_overrides, train, train_inputs

    out = Path(args.out)
    cfg, dataset, rig = train_inputs(
        out, resume=args.resume, config=args.config, dataset=args.dataset, rig=args.rig
    )
    cfg = apply_overrides(cfg, args.epochs, args.batch_size, args.time_budget_min)
    result = train(
        dataset,
        cfg,
        out,
        rig=rig,
        resume=args.resume,
        cache_dir=args.cache_dir,
        progress=not args.no_progress,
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


def _add_train(sub: argparse._SubParsersAction) -> None:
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
    p.add_argument("--rig", help="rig config with crop boxes (default: the dataset's rig)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out exactly")
    p.add_argument("--epochs", type=positive_int, help="override max_epochs")
    p.add_argument("--batch-size", type=positive_int, help="override batch_size")
    p.add_argument("--time-budget-min", type=float, help="override time_budget_min (minutes)")
    p.add_argument("--cache-dir", help="mask cache folder (default: DATASET/.cache)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.set_defaults(handler=_cmd_train)


def _cmd_evaluate(args: argparse.Namespace) -> int:
    import json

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


def _add_evaluate(sub: argparse._SubParsersAction) -> None:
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
    from voke.config import load_board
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


def _add_robustness(sub: argparse._SubParsersAction) -> None:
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
    p.add_argument(
        "--board",
        default="base",
        help="board the offset sweep renders (default: %(default)s)",
    )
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
    from voke.io import atomic_write_text

    rows = compare_runs(args.runs, repeats=args.repeats, progress=not args.json)
    text = rows_json(rows) if args.json else rows_markdown(rows)
    print(text, end="")
    if args.out:
        atomic_write_text(args.out, text)
    return EXIT_OK


def _add_compare(sub: argparse._SubParsersAction) -> None:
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


def _cmd_bench_accuracy(args: argparse.Namespace) -> int:
    from voke.benchmarks.accuracy import bench_accuracy, bench_search, run_suffix
    from voke.builtin import config_path

    if args.search:
        if args.epochs is None:
            raise ValueError("--search needs --epochs (every variant trains that many epochs)")
        out = bench_search(
            config_path("train", args.search),
            args.epochs,
            args.workdir,
            args.frames,
            args.config,
            progress=not args.no_progress,
        )
        print((out / "results.md").read_text())
        return EXIT_OK
    result = bench_accuracy(
        args.workdir,
        args.frames,
        args.budget_min,
        args.config,
        progress=not args.no_progress,
        epochs=args.epochs,
        split=args.split,
        scene=args.scene,
    )
    print((result.workdir / f"summary{run_suffix(args.split, args.scene)}.md").read_text())
    return EXIT_OK if result.passed else EXIT_PROBLEMS


def _add_bench_accuracy(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "bench-accuracy",
        help="the accuracy benchmark: simulated WaxCast, VGG-s-bn, a fixed training budget",
        description=(
            "Render the simulated WaxCast-with-stripes dataset when missing, propose crop "
            "boxes, train VGG-s-bn for the recipe's fixed number of epochs (chosen to fit an "
            "hour on a quiet 2-core CPU; the wall time is reported beside the result), "
            "evaluate on the test split and write summary.md, the report and the learning "
            "curve. An interrupted benchmark resumes its run. --split shuffled trains a "
            "second run on the paper's shuffled frame split; --scene cluttered another on a "
            "cluttered scene. --search VARIANTS --epochs N "
            "trains every variant of a recipe search file (configs/search/cpu.yaml) "
            "for N epochs on the same data and writes a table and a plot. Exit status 0 when "
            "the mean tip error is at most 0.5 % and the maximum "
            "below 3 % of the robot length, 1 otherwise."
        ),
    )
    p.add_argument(
        "--workdir", default=".cache/bench-accuracy", help="work folder (default: %(default)s)"
    )
    p.add_argument(
        "--frames", type=positive_int, default=6000, help="frame pairs (default: %(default)s)"
    )
    p.add_argument(
        "--budget-min",
        type=float,
        help="also stop training before an epoch that would end after this many minutes "
        "(default: none; the recipe's epochs decide)",
    )
    p.add_argument(
        "--epochs", type=positive_int, help="epochs to train (default: the recipe's max_epochs)"
    )
    p.add_argument(
        "--split",
        choices=("blocks", "shuffled"),
        default="blocks",
        help="blocks of time (default, honest) or the paper's shuffled frames",
    )
    p.add_argument(
        "--scene",
        choices=("plain", "cluttered"),
        default="plain",
        help="plain (default) or cluttered: a textured floor and walls, 12 objects behind the "
        "robot, an orange robot masked by its colour key; the summary compares it with the "
        "plain scene's run of the same recipe (goal: at most 1.5 times its mean tip error)",
    )
    p.add_argument(
        "--search",
        help="a recipe search file (the repository's: configs/search/cpu.yaml)",
    )
    p.add_argument(
        "--config",
        default="vgg-s-bn-cpu",
        help="training config (default: %(default)s)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.set_defaults(handler=_cmd_bench_accuracy)


# --------------------------------------------------------------------------------------------
# voke live / export / bench (the live engine)
# --------------------------------------------------------------------------------------------


def _cmd_live(args: argparse.Namespace) -> int:
    import dataclasses
    import json
    import sys

    from voke.config import LiveConfig, load_board, load_config, load_rig, load_robot
    from voke.live.session import format_report, open_session

    live = load_config(args.config, LiveConfig) if args.config else LiveConfig()
    if args.refine is not None:
        live = dataclasses.replace(live, refine=args.refine)
    try:
        session = open_session(
            args.run,
            args.source,
            args.sink,
            live=live,
            backend=args.backend,
            rig=load_rig(args.rig) if args.rig else None,
            board=load_board(args.board),
            robot=load_robot(args.robot) if args.robot else None,
            rate_hz=args.rate,
            frames=args.frames,
            lossless=args.lossless,
            overwrite=args.overwrite,
            reference=args.reference,
        )
    except FileExistsError as err:
        raise CommandError(f"{err} (or pass --overwrite)") from None
    print(
        f"live: {args.source} -> {len(args.sink)} sink(s), back-end {session.backend}",
        file=sys.stderr,
    )
    tty = sys.stderr.isatty()

    def status(stats) -> None:
        if not args.quiet:
            print(("\r" if tty else "") + stats.status_line(), end="" if tty else "\n",
                  file=sys.stderr, flush=True)  # fmt: skip

    try:
        report = session.run(status, 0.5 if tty else 2.0)
    except RuntimeError as err:  # a stage failed: a camera stopped, a sink broke, ...
        print(f"\nvoke: error: {err}", file=sys.stderr)
        return EXIT_PROBLEMS
    if tty and not args.quiet:
        print(file=sys.stderr)
    print(json.dumps(report, indent=2) if args.json else format_report(report))
    return EXIT_OK


def _add_live(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "live",
        help="run a trained network on live or replayed camera pairs",
        description=(
            "Run a trained run on synchronised camera pairs: capture, mask preprocessing and "
            "inference in separate threads with bounded drop-oldest queues (latency never "
            "grows), estimates to the sinks. Prints a one-line status (estimates per second, "
            "capture-to-estimate latency, queue depth, dropped frames) and a summary at the "
            "end. Sources: sim (the simulated rig in real time, with ground truth), "
            "realsense:SERIAL,SERIAL, uvc:0,1 (indices or device paths), video:A,B, "
            "images:DIR_A,DIR_B, dataset:DIR (replay with ground truth). Sinks: "
            "udp://HOST:PORT and zmq://HOST:PORT (one JSON object per estimate: seq, "
            "t_capture, t_estimate, keypoints [[x, y, z], ...] in metres in the base frame, "
            "pcc for PCC runs), csv:PATH (a recording)."
        ),
    )
    p.add_argument("--run", required=True, help="run folder of 'voke train'")
    p.add_argument("--source", required=True, help="frame source spec (see above)")
    p.add_argument(
        "--sink",
        action="append",
        default=[],
        help="sink spec: udp://HOST:PORT, zmq://HOST:PORT, csv:PATH, mcap:PATH or "
        "mcap+images:PATH (also JPEG images and PNG masks); repeat for several sinks",
    )
    p.add_argument("--frames", type=positive_int, help="stop after this many estimates")
    p.add_argument(
        "--backend",
        choices=BACKENDS,
        help="inference back-end (default: the live config's, compiled)",
    )
    p.add_argument(
        "--config",
        help="live config, a YAML file or a built-in name (default: LiveConfig's defaults)",
    )
    p.add_argument("--rig", help="rig config (default: the run's rig; sim: its simulated rig)")
    p.add_argument("--board", default="base", help="board config (sim; %(default)s)")
    p.add_argument("--robot", help="simulated robot (sim; default: the run's robot)")
    p.add_argument(
        "--rate", type=float, help="source rate in Hz (sim: 30; replays: as fast as processed)"
    )
    p.add_argument(
        "--lossless", action="store_true", help="block instead of dropping frames (replays)"
    )
    p.add_argument("--overwrite", action="store_true", help="let csv: sinks replace files")
    p.add_argument(
        "--refine",
        choices=("none", "silhouette"),
        help="refine every estimate on its masks with the cameras' measured poses (default: "
        "the live config's, none)",
    )
    p.add_argument(
        "--reference",
        help="camera poses for --refine: a reference saved by 'voke-align save' (default: the "
        "simulated rig's poses)",
    )
    p.add_argument("--quiet", action="store_true", help="no status line")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(handler=_cmd_live)


def _cmd_export(args: argparse.Namespace) -> int:
    from voke.live.export import export_run

    try:
        result = export_run(args.run, args.format, args.out, int8=args.int8, overwrite=args.force)
    except FileExistsError as err:
        raise CommandError(str(err)) from None
    print(
        f"wrote {result.path} ({result.size_bytes / 1e6:.1f} MB, {result.format}"
        f"{', int8 fully connected layers' if result.int8 else ''}); against the eager model "
        f"on {result.check_inputs} inputs: outputs differ by at most {result.max_output_diff:.2e}, "
        f"key points by at most {result.max_keypoint_diff_m * 1e3:.4f} mm"
    )
    return EXIT_OK


def _add_export(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "export",
        help="export a trained network to ONNX or TorchScript",
        description=(
            "Write a run's best network as an ONNX (input 'masks' (B, C, S, S) float32, output "
            "'outputs' (B, D): standardised targets, see RUN/targets.json) or TorchScript "
            "file (by default RUN/export/model.onnx or model.ts) for use outside VOKE, and "
            "check it against the eager model."
        ),
    )
    p.add_argument("--run", required=True, help="run folder of 'voke train'")
    p.add_argument("--format", required=True, choices=("onnx", "torchscript"))
    p.add_argument("--out", help="file to write (default: RUN/export/model.onnx or model.ts)")
    p.add_argument(
        "--int8", action="store_true", help="ONNX: int8 weights in the fully connected layers"
    )
    p.add_argument("--force", action="store_true", help="replace an existing file")
    p.set_defaults(handler=_cmd_export)


def _cmd_bench(args: argparse.Namespace) -> int:
    import json

    from voke.bench import format_bench, make_setup, run_bench
    from voke.config import load_board, load_rig, load_robot
    from voke.nets import list_nets

    if args.train:
        return _bench_training(args)
    if args.archs == "all":
        archs = list_nets()
    else:
        archs = [a for a in (args.archs or "").split(",") if a]
    setup = make_setup(
        run_dir=args.run,
        dataset=args.dataset,
        robot=load_robot(args.robot) if args.robot else None,
        rig=load_rig(args.rig),
        board=load_board(args.board),
    )
    result = run_bench(
        setup,
        backends=args.backends.split(",") if args.backends else None,
        default_backend=args.backend,
        threads=args.threads,
        repeats=args.repeats,
        archs=archs,
        accuracy=args.accuracy,
        progress=not args.json,
        cache_dir=args.cache_dir,
    )
    print(json.dumps(result, indent=2) if args.json else format_bench(result))
    return EXIT_OK


def _bench_training(args: argparse.Namespace) -> int:
    import json

    import torch

    from voke.benchmarks.training_speed import bench_training, format_training_bench
    from voke.config import TrainConfig, load_config

    if args.threads:
        torch.set_num_threads(args.threads)
    cfg = load_config(args.train_config, TrainConfig)
    result = bench_training(
        cfg,
        "cuda" if torch.cuda.is_available() else "cpu",
        steps=args.train_steps,
        progress=not args.json,
    )
    print(json.dumps(result, indent=2) if args.json else format_training_bench(result), end="")
    return EXIT_OK


def _add_bench(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "bench",
        help="time the live path on this machine",
        description=(
            "Median and 90th percentile on this machine of: preprocessing one 640x480 frame "
            "(live and reference implementation), a camera pair, the network's forward pass "
            "per back-end (batch 1), and the whole path from two 640x480 frames to 3D key "
            "points with the default back-end; with --archs all the forward rate of every "
            "network of the paper's Table 2. Prints the machine (CPU, cores, threads). "
            "Frames are rendered by the simulated rig unless --dataset is given."
        ),
    )
    p.add_argument(
        "--run",
        help="trained run (default: an untrained VGG-s-bn; a trained one is faster with the "
        "compiled back-end, whose fc1 skips the weights of zero inputs)",
    )
    p.add_argument("--dataset", help="take the frames from this dataset instead of rendering")
    p.add_argument(
        "--robot",
        help="robot to render (default: the run's, or waxcast-stripes)",
    )
    p.add_argument("--rig", default="sim", help="rig to render (default: %(default)s)")
    p.add_argument("--board", default="base", help="board (default: %(default)s)")
    p.add_argument("--backend", help="default back-end to time end to end (default: live's)")
    p.add_argument("--backends", help="comma-separated back-ends to time (default: all)")
    p.add_argument("--threads", type=positive_int, help="threads (default: the live config's)")
    p.add_argument("--repeats", type=positive_int, default=300, help="timed calls per figure")
    p.add_argument("--archs", help="'all' or comma-separated registry names")
    p.add_argument(
        "--accuracy",
        action="store_true",
        help="with --run: each back-end's key points vs fp32 on the test split",
    )
    p.add_argument("--cache-dir", help="mask cache folder for --accuracy (default: DATASET/.cache)")
    p.add_argument(
        "--train",
        action="store_true",
        help="instead: ms per training sample in each precision and layout (fp32/bf16 "
        "autocast, NCHW/channels-last on a CPU; fp32/AMP on a GPU), side by side",
    )
    p.add_argument(
        "--train-config",
        default="vgg-s-bn-cpu",
        help="with --train: the recipe whose network, batch and loss are timed "
        "(default: %(default)s)",
    )
    p.add_argument(
        "--train-steps",
        type=positive_int,
        default=10,
        help="with --train: timed steps per variant (default: %(default)s)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(handler=_cmd_bench)


# --------------------------------------------------------------------------------------------
# voke configs (the built-in configs)
# --------------------------------------------------------------------------------------------


def _cmd_configs_list(args: argparse.Namespace) -> int:
    from voke.builtin import all_builtin, configs_dir

    print(f"built-in configs (in {configs_dir()}); give a name wherever a config file goes:")
    for kind, name, _path in all_builtin():
        print(f"  {kind:8s} {name}")
    return EXIT_OK


def _cmd_configs_copy(args: argparse.Namespace) -> int:
    from voke.builtin import copy_builtin

    print(copy_builtin(args.name, args.dir))
    return EXIT_OK


def _add_configs(sub: argparse._SubParsersAction) -> None:
    cfg = sub.add_parser(
        "configs",
        help="the built-in configs",
        description="The built-in robots, rigs, boards, marker rings, training and live configs. "
        "Every config option takes one of their names (--robot waxcast-stripes, --rig sim) "
        "or a path to a YAML file.",
    )
    cfgsub = cfg.add_subparsers(dest="configs_command", required=True, metavar="COMMAND")
    p = cfgsub.add_parser("list", help="list the built-in configs by kind and name")
    p.set_defaults(handler=_cmd_configs_list)
    p = cfgsub.add_parser(
        "copy", help="copy a built-in config into a folder to edit it (an existing file is kept)"
    )
    p.add_argument(
        "name", help="a name (sim) or FOLDER/NAME where two kinds share it (robots/segment-arm)"
    )
    p.add_argument("dir", help="destination folder (created when missing)")
    p.set_defaults(handler=_cmd_configs_copy)


#: Functions that each add one top-level subcommand, in the order `voke --help` lists them.
SUBCOMMANDS: list[Callable[[argparse._SubParsersAction], None]] = [
    _add_sim,
    _add_dataset,
    _add_record,
    _add_preprocess,
    _add_nets,
    _add_train,
    _add_evaluate,
    _add_robustness,
    _add_compare,
    _add_bench_accuracy,
    _add_live,
    _add_export,
    _add_bench,
    _add_configs,
]


def build_parser() -> argparse.ArgumentParser:
    """The ``voke`` command's argument parser, with the subcommands of :data:`SUBCOMMANDS`."""
    return command_parser(
        "voke",
        "VOKE: shape estimation of soft robots from two cameras. Simulate a rig, build and "
        "check datasets, train and evaluate networks, and run the live pipeline.",
        SUBCOMMANDS,
    )


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``voke``; returns the exit status."""
    return run_command(build_parser(), argv)


if __name__ == "__main__":
    sys.exit(main())
