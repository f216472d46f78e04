"""``voke-align save`` and ``check``: every camera's pose saved as the reference, and checked.

Handlers parse and print only; they run the realignment flow of :mod:`voke_align.realign`.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
import time
from collections.abc import Sequence

from voke.command import (
    EXIT_OK,
    EXIT_PROBLEMS,
    CommandError,
    add_board_argument,
    add_rig_argument,
    add_robot_argument,
    non_negative_float,
    non_negative_int,
    positive_float,
    positive_int,
    print_warning,
)
from voke.config import load_board, load_rig

#: Live frames per measurement when --frames is left out.
DEFAULT_FRAMES = 10


def _load_rig_and_board(args: argparse.Namespace):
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


def _cmd_save(args: argparse.Namespace) -> int:
    from voke_align.realign import measure_rig, save_rig_reference

    rig, board, intrinsics = _load_rig_and_board(args)
    frames = _gather(args, rig, board, intrinsics)
    measurements = measure_rig(frames, board, intrinsics, options=_pose_options(args))
    for cam, m in measurements.items():
        for warning in m.warnings:
            print_warning("voke-align", f"{cam}: {warning}")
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


def _add_measurement_arguments(p: argparse.ArgumentParser) -> None:
    """The options of a measurement, ``save``'s and ``check``'s: the rig, board and frames."""
    add_rig_argument(p, required=True, note="sim, for example")
    add_board_argument(p, required=True, note="base, for example")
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
    add_robot_argument(p, use="for a simulated rig (source: sim)")
    p.add_argument(
        "--max-rms",
        type=positive_float,
        default=1.0,
        help="reject frames whose board reprojection RMS exceeds this, px (default: %(default)s)",
    )


def add_save(sub: argparse._SubParsersAction) -> None:
    """Add ``voke-align save``."""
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
    _add_measurement_arguments(p)
    p.add_argument("--out", required=True, help="reference file to write (.yaml)")
    p.set_defaults(handler=_cmd_save)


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
    lines = [
        f"{check.camera}: {'ALIGNED' if aligned else 'NOT ALIGNED'}  "
        f"{d.offset_text(axes=True, degrees=' degrees')}, image shift {d.pixel_shift_px:.2f} px",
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


def add_check(sub: argparse._SubParsersAction) -> None:
    """Add ``voke-align check``."""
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
    _add_measurement_arguments(p)
    p.add_argument("--reference", required=True, help="reference file written by 'save'")
    p.add_argument("--json", action="store_true", help="print one JSON object (per update)")
    p.add_argument("--watch", action="store_true", help="keep measuring from the live sources")
    p.add_argument(
        "--updates",
        type=non_negative_int,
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
        type=non_negative_float,
        default=0.25,
        help="with --watch: an aligned camera stays aligned until off by (1 + this) times a "
        "tolerance (default: %(default)s)",
    )
    p.set_defaults(handler=_cmd_check)
