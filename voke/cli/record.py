"""``voke record``: frame pairs (and mocap) from a live source into a session or MCAP file."""

from __future__ import annotations

import argparse

from voke.command import (
    EXIT_OK,
    CommandError,
    add_board_argument,
    add_rig_argument,
    add_robot_argument,
    finite_float,
    non_negative_float,
    positive_float,
    positive_int,
)
from voke.config import load_board, load_rig, load_robot
from voke.sources.spec import source_help


def _cmd_record(args: argparse.Namespace) -> int:
    from voke.record import (
        QtmStream,
        SimMocapStream,
        new_session_meta,
        record,
        record_mcap,
        record_rosbag2,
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
    if args.format in ("mcap", "rosbag2"):
        from voke.live.sinks.scene import rig_scene

        if args.qtm:
            raise CommandError(f"--format {args.format} records the cameras only; leave out --qtm")
        recorder = record_mcap if args.format == "mcap" else record_rosbag2
        with source:
            scene = None
            if rig is not None:
                about = {"robot": robot.name} if robot else {}
                scene = rig_scene(rig, source.camera_names, args.reference, **about)
            report = recorder(
                source, args.out, args.rate, robot.keypoint_names if robot else None,
                args.frames, args.duration, scene=scene,
            )  # fmt: skip
        print(report.describe())
        return EXIT_OK
    if args.reference:
        raise CommandError("--reference places the cameras of --format mcap or rosbag2 only")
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


def add_record(sub: argparse._SubParsersAction) -> None:
    """Add ``voke record``."""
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
        help=f"frame source: {source_help()}".replace("%", "%%"),
    )
    p.add_argument(
        "--out",
        required=True,
        help="new session folder (--format mcap: new file; rosbag2: new bag folder)",
    )
    p.add_argument(
        "--format",
        choices=("session", "mcap", "rosbag2"),
        default="session",
        help="session: a session folder for voke dataset import (default); mcap: one MCAP file "
        "with JPEG images, the cameras' calibrations and poses and, for the simulator, the true "
        "key points on their own topics (for Foxglove); rosbag2: the same as a ROS 2 bag with "
        "standard messages (needs the 'ros2' extra)",
    )
    p.add_argument(
        "--reference",
        help="--format mcap or rosbag2: the cameras' poses from a 'voke-align save' reference "
        "(default: the rig's simulated poses, where it has them)",
    )
    add_robot_argument(p, note="sim: required; stored in the session")
    add_rig_argument(p, note="the cameras and their image size")
    add_board_argument(p, default="base", note="sim")
    p.add_argument("--frames", type=positive_int, help="stop after N frame pairs")
    p.add_argument("--duration", type=positive_float, help="stop after this many seconds")
    p.add_argument("--rate", type=positive_float, default=30.0, help="frame rate, Hz (default: 30)")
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
        type=non_negative_float,
        default=100.0,
        help="sim: rate of the simulated mocap stream, Hz (0: none; default: %(default)s)",
    )
    p.add_argument(
        "--sim-mocap-offset",
        type=finite_float,
        default=0.0,
        help="sim: mocap clock minus the recorder's clock, seconds (default: %(default)s)",
    )
    p.set_defaults(handler=_cmd_record)
