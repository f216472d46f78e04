"""``voke sim dataset | frame``: the simulated rig, its datasets and preview pictures."""

from __future__ import annotations

import argparse
import os
import time

from voke.command import (
    EXIT_OK,
    CommandError,
    add_board_argument,
    add_rig_argument,
    add_robot_argument,
    finite_float,
    non_negative_float,
    number_in,
    positive_float,
    positive_int,
    rgb_color,
    seed_int,
)
from voke.config import load_board, load_rig, load_robot
from voke.io import atomic_write_bytes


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
    p.add_argument(
        "--clutter",
        type=number_in(0, 100, integer=True),
        default=0,
        help="objects behind the robot",
    )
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


def _section_values(text: str) -> float | tuple[float, ...]:
    """``1.2`` (every section) or ``0.1,1.3,1.2`` (one value per section)."""
    try:
        values = tuple(finite_float(part) for part in text.split(","))
    except argparse.ArgumentTypeError:
        raise argparse.ArgumentTypeError(
            f"expected a finite number or one per section (0.1,1.3,1.2), got {text!r}"
        ) from None
    return values[0] if len(values) == 1 else values


def _backbone_options(args: argparse.Namespace):
    """The BackboneOptions of the non-PCC flags."""
    from voke.sim.motion import BackboneOptions

    return BackboneOptions(
        curvature_variation=args.curvature_variation,
        gravity_sag=args.gravity_sag,
        lengthening=args.lengthening,
        curvature_profile=args.curvature_profile,
    )


def _add_backbone_arguments(p: argparse.ArgumentParser) -> None:
    """The flags of an arm that is not PCC (README, "Arms that are not PCC"); all off by default."""
    p.add_argument(
        "--curvature-variation",
        type=_section_values,
        default=0.0,
        metavar="V[,V,...]",
        help="curvature change along each section, one value or one per section: between 1-V/2 "
        "and 1+V/2 times the nominal (1.2: a factor of 4; at most 2; 0 = exact PCC)",
    )
    p.add_argument(
        "--curvature-profile",
        choices=("linear", "arch"),
        default="linear",
        help="linear: rising from each section's start to its end; arch: lowest at both ends, "
        "highest in the middle (default: %(default)s)",
    )
    p.add_argument(
        "--gravity-sag",
        type=non_negative_float,
        default=0.0,
        help="sag under gravity, 1/m per m of overhang (5: about 12 mm at the tip)",
    )
    p.add_argument(
        "--lengthening",
        type=non_negative_float,
        default=0.0,
        help="how much longer a section is at the motion's max_curvature, in proportion to its "
        "bending (0.1: 10 %% longer)",
    )


def _cmd_sim_dataset(args: argparse.Namespace) -> int:
    from voke.sim.dataset import write_sim_dataset

    options = _scene_options(
        args,
        backbone=_backbone_options(args),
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

    from voke.sim.preview import annotate_frame
    from voke.sim.rig import SimRig

    if not args.out.lower().endswith((".png", ".jpg", ".jpeg")):
        raise CommandError(f"--out must end in .png or .jpg, got {args.out!r}")
    robot, rig, board = load_robot(args.robot), load_rig(args.rig), load_board(args.board)
    options = _scene_options(args, backbone=_backbone_options(args))
    with SimRig(robot, rig, board, options) as sim:  # checks the options against the robot
        if os.path.lexists(args.out) and not args.force:
            raise CommandError(f"{args.out}: exists; choose another --out or pass --force")
        picture = annotate_frame(sim, sim.render(args.time))
    ok, encoded = cv2.imencode(
        args.out[args.out.rfind(".") :], cv2.cvtColor(picture, cv2.COLOR_RGB2BGR)
    )
    if not ok:
        raise CommandError(f"could not encode {args.out}")
    atomic_write_bytes(args.out, encoded.tobytes())
    print(f"wrote {args.out}")
    return EXIT_OK


def add_sim(sub: argparse._SubParsersAction) -> None:
    """Add ``voke sim dataset | frame``."""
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
    add_robot_argument(p, required=True, note="voke configs list")
    add_rig_argument(p, default="sim")
    add_board_argument(p, default="base")
    p.add_argument("--frames", type=positive_int, required=True, help="number of frame pairs")
    p.add_argument(
        "--seed", type=seed_int, default=0, help="motion and noise seed (default: %(default)s)"
    )
    p.add_argument(
        "--rate", type=positive_float, default=30.0, help="frame rate in Hz (default: %(default)s)"
    )
    p.add_argument(
        "--noise",
        type=number_in(0, 255),
        default=0.0,
        help="Gaussian image noise sigma, grey levels",
    )
    p.add_argument(
        "--light-jitter",
        type=number_in(0, 1),
        default=0.0,
        help="relative per-frame light change (0..1)",
    )
    _add_backbone_arguments(p)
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
    add_robot_argument(p, default="waxcast-stripes")
    add_rig_argument(p, default="sim")
    add_board_argument(p, default="base")
    p.add_argument(
        "--time",
        type=finite_float,
        default=0.0,
        help="simulated time in seconds (default: %(default)s)",
    )
    p.add_argument("--seed", type=seed_int, default=0, help="motion seed (default: %(default)s)")
    _add_backbone_arguments(p)
    _add_scene_arguments(p)
    p.add_argument("--out", required=True, help="picture to write (.png or .jpg)")
    p.add_argument("--force", action="store_true", help="replace an existing picture")
    p.set_defaults(handler=_cmd_sim_frame)
