"""``voke live`` and ``voke export``: the live engine and trained networks outside VOKE."""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time

from voke.command import (
    EXIT_OK,
    EXIT_PROBLEMS,
    CommandError,
    add_board_argument,
    add_rig_argument,
    add_robot_argument,
    positive_float,
    positive_int,
)
from voke.config import LiveConfig, load_board, load_config, load_rig, load_robot
from voke.live.backends import BACKENDS
from voke.live.sinks import sink_help
from voke.sources.spec import source_help


def _cmd_live(args: argparse.Namespace) -> int:
    from voke.live.session import (
        PIPED_STATUS_EVERY_S,
        format_report,
        open_session,
        status_changed,
    )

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
    printed: list = []  # piped: (time, stats) of the last line, see status_changed

    def status(stats) -> None:
        if args.quiet:
            return
        if tty:
            print("\r" + stats.status_line(), end="", file=sys.stderr, flush=True)
            return
        now = time.monotonic()
        last_time, last = printed[-1] if printed else (now, None)
        if now - last_time >= PIPED_STATUS_EVERY_S or status_changed(last, stats):
            print(stats.status_line(), file=sys.stderr, flush=True)
            printed[:] = [(now, stats)]

    try:
        report = session.run(status, 0.5 if tty else 2.0)
    except RuntimeError as err:  # a stage failed: a camera stopped, a sink broke, ...
        print(f"\nvoke: error: {err}", file=sys.stderr)
        return EXIT_PROBLEMS
    if tty and not args.quiet:
        print(file=sys.stderr)
    print(json.dumps(report, indent=2) if args.json else format_report(report))
    return EXIT_OK


def add_live(sub: argparse._SubParsersAction) -> None:
    """Add ``voke live``."""
    p = sub.add_parser(
        "live",
        help="run a trained network on live or replayed camera pairs",
        description=(
            "Run a trained run on synchronised camera pairs: capture, mask preprocessing and "
            "inference in separate threads with bounded drop-oldest queues (latency never "
            "grows), estimates to the sinks. Prints a one-line status (estimates per second, "
            "capture-to-estimate latency, queue depth, dropped frames; updated in place on a "
            "terminal, piped once a minute or when drops or the rate change) and a summary at "
            f"the end. Sources: {source_help()}. Sinks: {sink_help()}. A JSON estimate holds seq, "
            "t_capture, t_estimate, keypoints [[x, y, z], ...] in metres in the base frame, and "
            "pcc for PCC runs."
        ),
    )
    p.add_argument("--run", required=True, help="run folder of 'voke train'")
    p.add_argument("--source", required=True, help="frame source spec (see above)")
    p.add_argument(
        "--sink",
        action="append",
        default=[],
        help="sink spec (see above); repeat for several sinks",
    )
    p.add_argument("--frames", type=positive_int, help="stop after this many estimates")
    p.add_argument(
        "--backend",
        choices=("auto", *BACKENDS),
        help="inference back-end (default: the live config's, auto: the fastest of them on "
        "the run's own network whose key points agree with fp32 within 0.1 mm)",
    )
    p.add_argument(
        "--config",
        help="live config, a YAML file or a built-in name (default: LiveConfig's defaults)",
    )
    add_rig_argument(p, note="default: the run's rig; sim: its simulated rig")
    add_board_argument(p, default="base", note="sim")
    add_robot_argument(p, use="to simulate", note="sim; default: the run's robot")
    p.add_argument(
        "--rate",
        type=positive_float,
        help="source rate in Hz (sim: 30; replays: as fast as processed)",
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


def add_export(sub: argparse._SubParsersAction) -> None:
    """Add ``voke export``."""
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
