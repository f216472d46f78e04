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
    ok, encoded = cv2.imencode(args.out[args.out.rfind(".") :], cv2.cvtColor(picture, cv2.COLOR_RGB2BGR))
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
    p.add_argument("--robot", default="configs/robots/waxcast-stripes.yaml", help="robot config (default: %(default)s)")
    p.add_argument("--rig", default="configs/rigs/sim.yaml", help="rig config (default: %(default)s)")
    p.add_argument("--board", default="configs/boards/base.yaml", help="board config (default: %(default)s)")
    p.add_argument("--time", type=float, default=0.0, help="simulated time in seconds (default: %(default)s)")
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


# --------------------------------------------------------------------------------------------


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text}")
    return value


#: Functions that each add one top-level subcommand, in the order `voke --help` lists them.
SUBCOMMANDS: list[Callable[[argparse._SubParsersAction], None]] = [_add_sim, _add_dataset]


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
