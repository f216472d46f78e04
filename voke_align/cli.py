"""The ``voke-align`` command.

AprilTag detection, the printable board, intrinsic calibration, and saving and checking reference
camera poses.

Each subcommand is added by an ``_add_<name>`` function listed in :data:`SUBCOMMANDS` (the web
app adds ``serve`` the same way). Handlers parse and print only: ``save`` and ``check`` run the
realignment flow of :mod:`voke_align.realign`; the runner, the mapping of bad input to one line
and exit status 2, and the argument types are the command base :mod:`voke.command`. Heavy
modules are imported inside the handlers.

Exit status: 0 success (``check``: every camera aligned), 1 a check that ran and found problems
(``check``: some camera not aligned; ``detect``: no tag found), 2 bad input or an error (no tag
visible, unknown camera, unreadable or edited reference ...).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

from voke.command import (
    EXIT_OK,
    EXIT_PROBLEMS,
    CommandError,
    command_parser,
    positive_float,
    positive_int,
    run_command,
)

DEFAULT_FRAMES = 10


def _warn(text: str) -> None:
    print(f"voke-align: warning: {text}", file=sys.stderr)


# --------------------------------------------------------------------------------------------
# voke-align detect
# --------------------------------------------------------------------------------------------


def _cmd_detect(args: argparse.Namespace) -> int:
    from voke_align.tags import (
        DetectorSettings,
        detect_tags,
        detection_to_dict,
        format_detection,
        read_image_gray,
    )

    settings = DetectorSettings(
        quad_decimate=args.decimate,
        refine_edges=args.refine_edges,
        decode_sharpening=args.sharpening,
    )
    detections = detect_tags(
        read_image_gray(args.image), args.family, settings=settings, what=args.image
    )
    if args.json:
        print(
            json.dumps(
                {"image": args.image, "detections": [detection_to_dict(d) for d in detections]}
            )
        )
    else:
        for det in detections:
            print(format_detection(det))
        print(f"{len(detections)} {args.family} tag(s) in {args.image}", file=sys.stderr)
    return EXIT_OK if detections else EXIT_PROBLEMS


def _add_detect(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "detect",
        help="detect AprilTags in an image",
        description=(
            "Detect AprilTags in an image and print, per tag, its id, the four corners (x y in "
            "pixels, in the detector's convention: the top-left pixel's centre is (0.5, 0.5), "
            "corner order as the AprilTag library gives it), the decision margin and the "
            "hamming distance. The default settings reproduce the AprilTag C library's own "
            "test (full resolution, no edge refinement, decode sharpening 0.25). Exit status 1 "
            "when no tag is found."
        ),
    )
    p.add_argument("image", help="image file (any format OpenCV reads)")
    p.add_argument("--family", default="tag36h11", help="tag family (default: %(default)s)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument(
        "--decimate",
        type=positive_float,
        default=1.0,
        help="detect quads at 1/N resolution (2 is about 5x faster; default: %(default)s)",
    )
    p.add_argument("--refine-edges", action="store_true", help="snap edges to image gradients")
    p.add_argument(
        "--sharpening",
        type=float,
        default=0.25,
        help="decode sharpening (the C library's default: %(default)s)",
    )
    p.set_defaults(handler=_cmd_detect)


# --------------------------------------------------------------------------------------------
# voke-align board
# --------------------------------------------------------------------------------------------


def _cmd_board(args: argparse.Namespace) -> int:
    from voke.config import load_board
    from voke_align.board_sheet import write_board_sheet

    board = load_board(args.board)
    layout = write_board_sheet(
        board, args.out, args.paper, args.orientation, dpi=args.dpi, overwrite=args.force
    )
    w, h = layout.page_mm
    print(
        f"wrote {args.out}: board {board.name!r} ({len(board.tags)} {board.family} tags, "
        f"{board.tag_size_m * 1000:g} mm) on {args.paper.upper()} "
        f"{'landscape' if layout.landscape else 'portrait'} ({w:g} x {h:g} mm). Print at 100 % "
        f"(actual size) and check that both scale bars measure {layout.scale_length_mm:g} mm."
    )
    return EXIT_OK


def _add_board(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "board",
        help="write the printable tag board (PDF, SVG or PNG)",
        description=(
            "Write the tag board of a board file as a printable page at exact scale on A4 or "
            "Letter: every tag where the file puts it, its id beside it, the base origin and "
            "axes, and an L-shaped scale bar to check the print. The format follows the "
            "suffix of --out (.pdf, .svg, .png). An existing file is kept unless --force."
        ),
    )
    p.add_argument(
        "--board", default="base", help="board config, a file or a built-in name (default: base)"
    )
    p.add_argument("--out", required=True, help="output file: .pdf, .svg or .png")
    p.add_argument("--paper", choices=("a4", "letter"), default="a4", help="paper (default: a4)")
    p.add_argument(
        "--orientation",
        choices=("auto", "portrait", "landscape"),
        default="auto",
        help="page orientation (default: whichever fits)",
    )
    p.add_argument("--dpi", type=positive_int, default=600, help="PNG resolution (default: 600)")
    p.add_argument("--force", action="store_true", help="replace an existing output file")
    p.set_defaults(handler=_cmd_board)


# --------------------------------------------------------------------------------------------
# voke-align calibrate
# --------------------------------------------------------------------------------------------


def _parse_size(text: str) -> tuple[int, int]:
    from voke_align.calibrate import parse_grid

    try:
        return parse_grid(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def _cmd_calibrate(args: argparse.Namespace) -> int:
    from voke_align import calibrate as cal

    if Path(args.out).exists() and not args.force:
        raise CommandError(f"{args.out} exists; choose another --out or pass --force")
    if args.realsense is not None:
        if args.images or args.chessboard or args.charuco:
            raise CommandError(
                "--realsense reads the device's intrinsics: give no images or boards"
            )
        intr, source = cal.realsense_intrinsics(args.realsense or None, args.size)
        cal.write_calibration(args.out, cal.opencv_yaml(intr, source=source), args.force)
        print(f"wrote {args.out}: factory intrinsics of {source} at {intr.width}x{intr.height}")
        return EXIT_OK
    if (args.chessboard is None) == (args.charuco is None):
        raise CommandError("give exactly one of --chessboard COLSxROWS and --charuco COLSxROWS")
    if not args.images:
        raise CommandError("give the calibration images")
    if args.square is None:
        raise CommandError("--square (the square edge in metres) is required")
    if args.chessboard is not None:
        target = cal.ChessboardTarget(*args.chessboard, args.square)
    else:
        if args.marker is None:
            raise CommandError("--charuco needs --marker (the marker edge in metres)")
        target = cal.CharucoTarget(*args.charuco, args.square, args.marker, args.dictionary)
    views, skipped, size = cal.collect_views(args.images, target, progress=True)
    flags = 0
    if args.zero_tangent_dist:
        flags |= cal.cv2.CALIB_ZERO_TANGENT_DIST
    if args.fix_principal_point:
        flags |= cal.cv2.CALIB_FIX_PRINCIPAL_POINT
    result = cal.calibrate(
        views, size, flags=flags, aspect_ratio=args.fix_aspect_ratio, skipped=skipped
    )
    cal.write_calibration(args.out, cal.opencv_yaml(result.intrinsics, result, target), args.force)
    i = result.intrinsics
    print(
        f"calibrated {len(views)} view(s) of {size[0]}x{size[1]}: fx {i.fx:.2f}, fy {i.fy:.2f}, "
        f"cx {i.cx:.2f}, cy {i.cy:.2f} px, distortion {', '.join(f'{d:.4f}' for d in i.dist)}; "
        f"RMS reprojection error {result.rms_px:.3f} px"
    )
    for file, err in zip((v.file for v in result.views), result.per_view_rms_px):
        print(f"  {file}: {err:.3f} px")
    for warning in result.warnings():
        _warn(warning)
    print(f"wrote {args.out}")
    return EXIT_OK


def _add_calibrate(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "calibrate",
        help="intrinsic calibration (chessboard, ChArUco, RealSense)",
        description=(
            "Calibrate a camera's intrinsics (pinhole, 5 distortion terms) from images of a "
            "chessboard or a ChArUco board, or read a RealSense's factory intrinsics, and write "
            "them in OpenCV's calibration YAML (the keys of OpenCV's calibration sample), with "
            "the RMS reprojection error per view and a warning for outlier views. A rig camera "
            "uses the file through 'calibration_file'."
        ),
    )
    p.add_argument("images", nargs="*", help="calibration images (10-20 from different angles)")
    p.add_argument(
        "--chessboard", type=_parse_size, metavar="COLSxROWS", help="inner corners, e.g. 9x6"
    )
    p.add_argument("--charuco", type=_parse_size, metavar="COLSxROWS", help="squares, e.g. 5x7")
    p.add_argument("--square", type=positive_float, help="square edge, metres (e.g. 0.025)")
    p.add_argument("--marker", type=positive_float, help="ChArUco marker edge, metres")
    p.add_argument(
        "--dictionary",
        default="DICT_5X5_100",
        help="ChArUco ArUco dictionary (default: %(default)s)",
    )
    p.add_argument(
        "--fix-aspect-ratio",
        type=positive_float,
        nargs="?",
        const=1.0,
        metavar="FX/FY",
        help="keep fx/fy fixed (default ratio 1, as OpenCV's sample does with -a 1)",
    )
    p.add_argument("--zero-tangent-dist", action="store_true", help="fix p1 = p2 = 0")
    p.add_argument("--fix-principal-point", action="store_true", help="keep cx, cy at the centre")
    p.add_argument(
        "--realsense",
        nargs="?",
        const="",
        metavar="SERIAL",
        help="read the factory intrinsics of a RealSense (the only one connected, or SERIAL)",
    )
    p.add_argument(
        "--size",
        type=_parse_size,
        default=(640, 480),
        metavar="WxH",
        help="RealSense colour stream size (default: 640x480)",
    )
    p.add_argument("--out", required=True, help="output calibration file (.yaml)")
    p.add_argument("--force", action="store_true", help="replace an existing output file")
    p.set_defaults(handler=_cmd_calibrate)


# --------------------------------------------------------------------------------------------
# Frames for save / check: still images or live sources (voke_align.realign)
# --------------------------------------------------------------------------------------------


def _load_rig_and_board(args: argparse.Namespace):
    from voke.config import load_board, load_rig
    from voke.geometry import rig_intrinsics

    rig = load_rig(args.rig)
    board = load_board(args.board)
    return rig, board, rig_intrinsics(rig)


def _parse_images(specs: Sequence[str], rig) -> dict[str, list[str]]:
    """The --image arguments by camera.

    ``["cam0=a.png", "cam1=b.png", "cam0=c.png"]`` -> ``{cam0: [a, c], cam1: [b]}``: an image for
    every camera of the rig (or none at all), the same number for each.
    """
    out: dict[str, list[str]] = {}
    for spec in specs:
        name, sep, path = spec.partition("=")
        if not sep or not name or not path:
            raise CommandError(f"--image: expected CAM=PATH, got {spec!r}")
        if name not in rig.camera_names:
            raise CommandError(
                f"--image {spec}: camera {name!r} is not in rig {rig.name!r} "
                f"(cameras: {', '.join(rig.camera_names)})"
            )
        out.setdefault(name, []).append(path)
    missing = [c for c in rig.camera_names if c not in out]
    if out and missing:
        raise CommandError(
            f"--image is given for {', '.join(out)} but not for {', '.join(missing)}: give an "
            "image for every camera of the rig (or none, to use the live sources)"
        )
    counts = {cam: len(paths) for cam, paths in out.items()}
    if len(set(counts.values())) > 1:
        raise CommandError(f"give the same number of --image files for every camera, got {counts}")
    return out


@contextlib.contextmanager
def _live_source(args: argparse.Namespace, rig, board):
    """The rig's live source (:func:`voke_align.realign.open_rig_source`).

    A source that fails is bad input naming the rig.
    """
    from voke.sources import SourceError
    from voke_align.realign import open_rig_source

    try:
        with open_rig_source(rig, board, robot=args.robot) as source:
            yield source
    except SourceError as err:
        raise CommandError(f"live source of rig {rig.name!r}: {err}") from None


def _gather(args: argparse.Namespace, rig, board, intrinsics):
    """The frames to measure from (:class:`voke_align.realign.RigFrames`).

    The --image files, else --frames frames of the live sources.
    """
    from voke_align.realign import read_image_files, read_live_frames

    images = _parse_images(args.image or [], rig)
    if images:
        return read_image_files(images, board, intrinsics)
    with _live_source(args, rig, board) as source:
        return read_live_frames(source, args.frames, board, intrinsics, progress=True)


def _pose_options(args: argparse.Namespace):
    from voke_align.pose import PoseOptions

    return PoseOptions(max_rms_px=args.max_rms)


# --------------------------------------------------------------------------------------------
# voke-align save
# --------------------------------------------------------------------------------------------


def _cmd_save(args: argparse.Namespace) -> int:
    from voke_align.realign import measure_rig, save_rig_reference

    rig, board, intrinsics = _load_rig_and_board(args)
    frames = _gather(args, rig, board, intrinsics)
    measurements = measure_rig(frames, board, intrinsics, options=_pose_options(args))
    for cam, m in measurements.items():
        for warning in m.warnings:
            _warn(f"{cam}: {warning}")
    saved = save_rig_reference(args.out, rig, board, measurements, frames)
    for cam, m in measurements.items():
        x, y, z = m.T_base_cam[:3, 3] * 1000
        print(
            f"{cam}: at ({x:.1f}, {y:.1f}, {z:.1f}) mm in the base frame from tags "
            f"{list(m.tag_ids)}, {m.n_frames} frame(s), RMS {m.rms_px:.3f} px"
        )
    if saved.backup is not None:
        print(f"kept the previous reference as {saved.backup}")
    print(f"wrote {args.out}")
    return EXIT_OK


def _add_rig_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--rig", required=True, help="rig config, a file or a built-in name (sim)")
    p.add_argument("--board", required=True, help="board config, a file or a built-in name (base)")
    p.add_argument(
        "--image",
        action="append",
        metavar="CAM=PATH",
        help="measure from a still image of camera CAM (give one for every camera; repeat a "
        "camera for several frames); without it the rig's live sources are used",
    )
    p.add_argument(
        "--frames",
        type=positive_int,
        default=DEFAULT_FRAMES,
        help="live frames per measurement; the median pose is used (default: %(default)s)",
    )
    p.add_argument(
        "--robot", help="robot config for a simulated rig (source: sim), a file or a built-in name"
    )
    p.add_argument(
        "--max-rms",
        type=positive_float,
        default=1.0,
        help="reject frames whose board reprojection RMS exceeds this, px (default: %(default)s)",
    )


def _add_save(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "save",
        help="measure every camera's pose and save it as the reference",
        description=(
            "Measure each camera's pose from the tag board (all visible tags at once, the "
            "median over the frames) and write the reference file with a snapshot image per "
            "camera (in <reference>.snapshots/). An existing reference is first copied to a "
            "timestamped backup (<name>.<time>.bak.yaml), never overwritten silently."
        ),
    )
    _add_rig_arguments(p)
    p.add_argument("--out", required=True, help="reference file to write (.yaml)")
    p.set_defaults(handler=_cmd_save)


# --------------------------------------------------------------------------------------------
# voke-align check
# --------------------------------------------------------------------------------------------


def _tolerances(args: argparse.Namespace):
    """The check's tolerances; says where they came from.

    The flags, else the run's camera-offset sweep, else the defaults
    (:func:`voke_align.compare.alignment_tolerances`).
    """
    from voke_align.compare import alignment_tolerances

    tolerances, source = alignment_tolerances(
        args.tolerance_mm, args.tolerance_deg, args.run, hysteresis=args.hysteresis
    )
    if not args.json:
        print(source)
    return tolerances


def _format_check(check, aligned: bool) -> list[str]:
    d = check.delta
    right, down, forward = (v * 1000 for v in d.translation_cam_m)
    pan, tilt, roll = (math.degrees(v) for v in d.pan_tilt_roll_rad)
    lines = [
        f"{check.camera}: {'ALIGNED' if aligned else 'NOT ALIGNED'}  "
        f"{d.translation_m * 1000:.2f} mm (right {right:+.2f}, down {down:+.2f}, forward "
        f"{forward:+.2f}), {math.degrees(d.rotation_rad):.3f} degrees (pan {pan:+.3f}, tilt "
        f"{tilt:+.3f}, roll {roll:+.3f}), image shift {d.pixel_shift_px:.2f} px",
        f"  measured from tags {list(check.tags_compared)}, {check.measurement.n_frames} "
        f"frame(s), RMS {check.measurement.rms_px:.3f} px",
    ]
    lines += [f"  {sentence}" for sentence in check.guidance]
    lines += [f"  note: {note}" for note in check.notes]
    return lines


def _cmd_check(args: argparse.Namespace) -> int:
    from voke_align.realign import check_rig, load_rig_reference

    rig, board, intrinsics = _load_rig_and_board(args)
    reference = load_rig_reference(args.reference, rig, board, every_camera=True)
    tolerances = _tolerances(args)
    if args.watch:
        if args.image:
            raise CommandError("--watch measures from the live sources; leave out --image")
        return _watch(args, rig, board, intrinsics, reference, tolerances)
    frames = _gather(args, rig, board, intrinsics)
    checks = check_rig(
        reference, frames, board, intrinsics, tolerances=tolerances, options=_pose_options(args)
    )
    all_aligned = all(c.aligned for c in checks.values())
    if args.json:
        print(
            json.dumps(
                {"aligned": all_aligned, "cameras": {n: c.to_json() for n, c in checks.items()}}
            )
        )
    else:
        for check in checks.values():
            print("\n".join(_format_check(check, check.aligned)))
        print("all cameras aligned" if all_aligned else "some cameras are not aligned")
    return EXIT_OK if all_aligned else EXIT_PROBLEMS


def _format_update(update) -> tuple[list[str], dict]:
    """One --watch update (:class:`voke_align.realign.WatchUpdate`).

    Returns (text lines, JSON payload per camera).
    """
    lines, payload = [], {}
    for cam, check in update.checks.items():
        if isinstance(check, Exception):  # a hand in front of the board: say so, keep watching
            lines.append(f"{cam}: no measurement: {check}")
            payload[cam] = {"aligned": False, "error": str(check)}
            continue
        aligned = update.aligned[cam]
        lines += _format_check(check, aligned)
        payload[cam] = {**check.to_json(), "aligned": aligned}
    return lines, payload


def _watch(args, rig, board, intrinsics, reference, tolerances) -> int:
    """Measure again and again from the live sources and redraw the result in place."""
    from voke_align.realign import watch_rig

    redraw = sys.stdout.isatty() and not args.json
    drawn = 0
    last = None
    try:
        with _live_source(args, rig, board) as source:
            updates = watch_rig(
                source,
                reference,
                board,
                intrinsics,
                n_frames=args.frames,
                tolerances=tolerances,
                options=_pose_options(args),
                updates=args.updates,
            )
            for last in updates:
                lines, payload = _format_update(last)
                if args.json:
                    print(json.dumps({"aligned": last.all_aligned, "cameras": payload}), flush=True)
                    continue
                status = (
                    "all cameras aligned" if last.all_aligned else "some cameras are not aligned"
                )
                lines.append(f"{time.strftime('%H:%M:%S')}  {status}  (Ctrl-C to stop)")
                if redraw and drawn:
                    sys.stdout.write(f"\x1b[{drawn}F\x1b[J")  # back to the first line, clear
                print("\n".join(lines), flush=True)
                drawn = len(lines)
    except KeyboardInterrupt:
        pass
    return EXIT_OK if last is not None and last.all_aligned else EXIT_PROBLEMS


def _add_check(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "check",
        help="compare every camera's pose with the reference and say how to fix it",
        description=(
            "Measure each camera's pose as 'save' does and compare it with the reference: "
            "translation (total, and along the camera's right/down/forward axes) in mm, "
            "rotation (angle, and pan/tilt/roll) in degrees, the mean image shift of the "
            "board's corners, and what to do, most important first. --watch keeps measuring "
            "from the live sources and redraws in place, with hysteresis on the aligned state. "
            "Exit status: 0 every camera aligned, 1 some camera not aligned, 2 an error (no tag "
            "seen, unknown camera, unreadable or edited reference ...)."
        ),
    )
    _add_rig_arguments(p)
    p.add_argument("--reference", required=True, help="reference file written by 'save'")
    p.add_argument("--json", action="store_true", help="print one JSON object (per update)")
    p.add_argument("--watch", action="store_true", help="keep measuring from the live sources")
    p.add_argument(
        "--updates",
        type=int,
        default=0,
        help="with --watch: stop after this many updates (default: 0, until Ctrl-C)",
    )
    p.add_argument(
        "--tolerance-mm",
        type=positive_float,
        help="aligned when the camera centre is within this distance, mm (default: what the "
        "--run's camera-offset sweep found, 'voke robustness --camera-offset', else 0.5)",
    )
    p.add_argument(
        "--tolerance-deg",
        type=positive_float,
        help="and its rotation within this angle, degrees (default: from the --run's "
        "camera-offset sweep, else 0.05)",
    )
    p.add_argument(
        "--run",
        help="the trained run the cameras serve: its camera-offset sweep sets the default "
        "tolerances (the offset at which its tip error grows by 10 %%)",
    )
    p.add_argument(
        "--hysteresis",
        type=float,
        default=0.25,
        help="with --watch: an aligned camera stays aligned until off by (1 + this) times a "
        "tolerance (default: %(default)s)",
    )
    p.set_defaults(handler=_cmd_check)


# --------------------------------------------------------------------------------------------
# voke-align serve (the web app, voke_align/app)
# --------------------------------------------------------------------------------------------


def _cmd_serve(args: argparse.Namespace) -> int:
    from voke_align.app.serve import cmd_serve

    return cmd_serve(args)


def _add_serve(sub: argparse._SubParsersAction) -> None:
    from voke_align.app.serve import add_serve_arguments

    p = sub.add_parser(
        "serve",
        help="the web app: guided realignment in the browser, then the live 3D view",
        description=(
            "Serve the VOKE web app (viser) on http://127.0.0.1:8080: the realign view shows "
            "each camera's saved and current pose in 3D, its image with the saved and detected "
            "tag corners, guidance sentences and an aligned status, with buttons to save or "
            "reload the reference; 'Start live estimation' (once every camera is aligned) "
            "switches to the live view with the estimated key points, the camera images and "
            "masks, the rates and a tip plot. --demo serves the simulated rig with a reference "
            "and a model prepared (and cached) on first start."
        ),
    )
    add_serve_arguments(p)
    p.set_defaults(handler=_cmd_serve)


# --------------------------------------------------------------------------------------------


#: Functions that each add one top-level subcommand, in the order `voke-align --help` lists them.
SUBCOMMANDS: list[Callable[[argparse._SubParsersAction], None]] = [
    _add_detect,
    _add_board,
    _add_calibrate,
    _add_save,
    _add_check,
    _add_serve,
]


def build_parser() -> argparse.ArgumentParser:
    """The ``voke-align`` command's argument parser, with the subcommands of :data:`SUBCOMMANDS`."""
    return command_parser(
        "voke-align",
        "Camera realignment for VOKE rigs: detect AprilTags, print the tag board, calibrate "
        "intrinsics, save every camera's pose as a reference and guide the cameras back to it.",
        SUBCOMMANDS,
    )


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``voke-align``; returns the exit status."""
    return run_command(build_parser(), argv)


if __name__ == "__main__":
    sys.exit(main())
