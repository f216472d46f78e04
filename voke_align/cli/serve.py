"""``voke-align serve``: build the web app from config files and serve it until Ctrl-C.

:func:`add_serve` adds the subcommand with the options of :func:`add_serve_arguments`,
:func:`build_app` turns parsed options into a :class:`~voke_align.app.app.VokeApp`, and
:func:`cmd_serve` is the handler. ``--demo`` fills in the simulated rig, a reference saved on
first start and a model prepared in the background on first start while the page is already
up (:mod:`voke_align.app.demo`). The app itself is :mod:`voke_align.app`, which knows nothing of
this command.
"""

from __future__ import annotations

import argparse
import dataclasses
import signal
import sys
from pathlib import Path

from voke.builtin import config_path
from voke.command import (
    CommandError,
    add_board_argument,
    add_rig_argument,
    add_robot_argument,
    finite_float,
    port_number,
    positive_float,
    positive_int,
)
from voke.config import LiveConfig, RobotConfig, load_board, load_config, load_rig, load_robot
from voke.live.backends import BACKENDS
from voke.sources.spec import source_help
from voke_align.app.demo import DEMO_FRAMES, DEMO_REFINE, DEMO_TRAIN_MINUTES

#: Built-in names (see voke.builtin), so that the demo works from any folder.
DEFAULT_RIG = "sim"
DEFAULT_BOARD = "base"


def add_serve_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``voke-align serve``."""
    add_rig_argument(p, note=f"--demo: {DEFAULT_RIG}")
    add_board_argument(p, note=f"--demo: {DEFAULT_BOARD}")
    p.add_argument(
        "--reference",
        help="reference file: read when it exists, written by 'Save reference' (default: "
        "RIG-reference.yaml beside the rig file RIG.yaml, in the current folder for a built-in rig; "
        "--demo: CACHE/reference.yaml)",
    )
    p.add_argument("--run", help="trained run (runs/NAME) for the live view")
    add_robot_argument(
        p, use="for the rest shape and a simulated rig", note="default: the run's robot"
    )
    p.add_argument(
        "--source",
        help=f"frame source instead of the rig's cameras: {source_help()}".replace("%", "%%"),
    )
    p.add_argument(
        "--rate",
        type=positive_float,
        default=30.0,
        help="camera rate of the simulated rig / replays, Hz (default: %(default)s)",
    )
    p.add_argument(
        "--host",
        default="127.0.0.1",
        help="address to listen on (default: %(default)s, this machine only; 0.0.0.0 shows the "
        "camera images to the whole network and prints a warning)",
    )
    p.add_argument(
        "--port",
        type=port_number,
        default=8080,
        help="port (default: %(default)s; 0: any free port; a taken port is an error)",
    )
    p.add_argument(
        "--live",
        action="store_true",
        help="open in the live view directly (needs --run; --demo: once the model is ready)",
    )
    p.add_argument(
        "--tolerance-mm",
        type=finite_float,
        help="a camera is aligned within this distance of its saved position, mm (default: "
        "what the --run's camera-offset sweep found, 'voke robustness --camera-offset', else "
        "0.5)",
    )
    p.add_argument(
        "--tolerance-deg",
        type=finite_float,
        help="and within this angle of its saved orientation, degrees (default: from the "
        "--run's camera-offset sweep, else 0.05)",
    )
    p.add_argument(
        "--backend",
        choices=("auto", *BACKENDS),
        help="inference back-end of the live view (default: the live config's, auto: timed "
        "on the run's network)",
    )
    p.add_argument(
        "--refine",
        choices=("none", "silhouette"),
        help="refine the live view's estimates on the masks with the reference's camera poses "
        f"(default: none; --demo: {DEMO_REFINE})",
    )
    p.add_argument(
        "--demo",
        action="store_true",
        help="the simulated rig with everything prepared on first start: a reference, then, "
        "while the page is up, a small model trained on a simulated dataset (cached under "
        ".cache/demo)",
    )
    p.add_argument(
        "--cache",
        default=".cache/demo",
        help="--demo: folder for the demo's dataset, model and reference (default: %(default)s "
        "in the current folder)",
    )
    p.add_argument(
        "--demo-frames",
        type=positive_int,
        default=DEMO_FRAMES,
        help="--demo, first start: frame pairs of the simulated dataset (default: %(default)s)",
    )
    p.add_argument(
        "--demo-minutes",
        type=positive_float,
        default=DEMO_TRAIN_MINUTES,
        help="--demo, first start: training time of the demo model at most, minutes (default: "
        "%(default)s; more gives a better model)",
    )
    p.add_argument(
        "--image-rate",
        type=positive_float,
        default=10.0,
        help="camera images sent to the browser per second at most (default: %(default)s)",
    )


def _source_spec(rig) -> str:
    """The source spec of a rig whose cameras all use one kind of source.

    See :func:`voke.sources.source_spec`.
    """
    from voke.sources import source_spec

    try:
        return source_spec(rig)
    except ValueError as err:
        raise CommandError(f"{err}; give --source") from None


def open_app_source(spec: str, rig, *, robot, board, rate_hz: float, motion_window_s=None):
    """The frame source and, for the simulated rig, the SimRig it owns.

    The SimRig is for nudging; it is closed with the source. ``motion_window_s`` (start, length
    in seconds), for the simulated rig: the robot repeats that window of its motion.

    Returns:
        (source, sim or None).
    """
    from voke.sources import SimSource, open_source

    if spec == "sim":
        if robot is None:
            raise CommandError(
                f"rig {rig.name!r} is simulated: give --robot (configs/robots/*.yaml) or --run"
            )
        start_s, loop_s = motion_window_s or (0.0, None)
        source = SimSource(
            robot, rig, board, rate_hz=rate_hz, realtime=True, start_time_s=start_s, loop_s=loop_s
        )
        return source, source.sim
    return open_source(spec, rig=rig, robot=robot, board=board, rate_hz=rate_hz), None


def _apply_demo(args: argparse.Namespace):
    """Fill in the demo's rig, board, robot, reference and run.

    Makes the reference when it is missing.

    Returns:
        (preparation, motion window): the preparation of the demo model (not started; the app
        starts it), or None when ``--run`` names another run; it prints one line per stage, and
        per epoch when stdout is not a terminal (on a terminal, progress bars). The motion
        window (start, length in seconds) is the demo model's test block, which the simulated
        robot repeats, so that the live view shows motion the model was not trained on.
    """
    from voke_align.app.demo import demo_setup, terminal_reporter

    if args.demo_frames < 10 or args.demo_minutes <= 0:
        raise CommandError("--demo-frames must be >= 10 and --demo-minutes > 0")
    on_terminal = sys.stdout.isatty()
    demo, preparation = demo_setup(
        Path(args.cache),
        rig_path=Path(args.rig or DEFAULT_RIG),
        board_path=Path(args.board or DEFAULT_BOARD),
        robot_path=Path(args.robot) if args.robot else None,
        frames=args.demo_frames,
        train_minutes=args.demo_minutes,
        progress_bars=on_terminal,
    )
    args.rig, args.board = str(demo.rig_path), str(demo.board_path)
    args.reference = args.reference or str(demo.reference_path)
    args.robot = args.robot or str(demo.robot_path)
    if args.run is not None:
        return None, None
    args.run = str(demo.run_dir)
    preparation.add_listener(terminal_reporter(detailed=not on_terminal))
    return preparation, demo.motion_window_s


def build_app(args: argparse.Namespace):
    """A :class:`~voke_align.app.app.VokeApp` from parsed ``serve`` options (not started)."""
    from voke.reference import default_reference_path
    from voke_align.app.app import AppOptions, VokeApp
    from voke_align.compare import alignment_tolerances

    preparation, motion_window_s = _apply_demo(args) if args.demo else (None, None)
    if args.rig is None or args.board is None:
        raise CommandError("give --rig and --board (or --demo for the simulated rig)")
    if args.live and args.run is None:
        raise CommandError("--live needs a trained run: give --run runs/NAME")
    if any(t is not None and t <= 0 for t in (args.tolerance_mm, args.tolerance_deg)):
        raise CommandError("--tolerance-mm and --tolerance-deg must be > 0")
    tolerances, tolerance_source = alignment_tolerances(
        args.tolerance_mm, args.tolerance_deg, args.run
    )
    print(tolerance_source, flush=True)
    rig_path = config_path("rig", args.rig)
    rig, board = load_rig(rig_path), load_board(args.board)
    if args.robot is not None:
        robot = load_robot(args.robot)
    elif args.run is not None:
        robot_file = Path(args.run) / "robot.yaml"
        if not robot_file.is_file():
            raise FileNotFoundError(f"{robot_file}: not found (is {args.run} a run folder?)")
        robot = load_config(robot_file, RobotConfig)
    else:
        raise CommandError("give --robot (for the rest shape) or --run")
    spec = args.source or _source_spec(rig)
    source, sim = open_app_source(
        spec, rig, robot=robot, board=board, rate_hz=args.rate, motion_window_s=motion_window_s
    )
    reference = Path(args.reference) if args.reference else default_reference_path(rig_path)
    options = AppOptions(
        host=args.host,
        port=args.port,
        image_rate_hz=args.image_rate,
        tolerances=tolerances,
        live=dataclasses.replace(
            LiveConfig(),
            refine=args.refine or (DEMO_REFINE if args.demo else "none"),
            **({"backend": args.backend} if args.backend else {}),
        ),
        start_live=args.live,
    )
    try:
        return VokeApp(
            rig, board, robot, source, reference, run_dir=args.run, sim=sim, options=options,
            preparation=preparation,
        )  # fmt: skip
    except BaseException:
        source.close()
        raise


def cmd_serve(args: argparse.Namespace) -> int:
    """Handler of ``voke-align serve``: serve until Ctrl-C."""
    from voke_align.app.app import warn_if_public

    warn_if_public(args.host)
    app = build_app(args)
    try:
        app.start()
    except BaseException:  # e.g. --live with a run that cannot be loaded: stop its threads
        app.stop()
        raise
    signal.signal(signal.SIGTERM, lambda signum, frame: app.request_stop())
    print(f"VOKE web app on {app.url} (Ctrl-C stops it)", flush=True)
    app.serve_forever()
    print("stopped", file=sys.stderr)
    return 0


def add_serve(sub: argparse._SubParsersAction) -> None:
    """Add ``voke-align serve``."""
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
    p.set_defaults(handler=cmd_serve)
