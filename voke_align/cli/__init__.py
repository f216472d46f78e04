"""The ``voke-align`` command: one module per group of subcommands.

AprilTag detection, the printable board, intrinsic calibration (:mod:`~voke_align.cli.board`),
saving and checking reference camera poses (:mod:`~voke_align.cli.realign`) and the web app
(:mod:`~voke_align.cli.serve`). Each subcommand is added by an ``add_NAME`` function listed in
:data:`SUBCOMMANDS`. Handlers parse and print only; the runner, the mapping of bad input to one
line and exit status 2, and the argument types and helpers are the command base
:mod:`voke.command`. Heavy modules are imported inside the handlers.

Exit status: 0 success (``check``: every camera aligned), 1 a check that ran and found problems
(``check``: some camera not aligned; ``detect``: no tag found), 2 bad input or an error (no tag
visible, unknown camera, unreadable or edited reference ...).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence

from voke.command import command_parser, run_command
from voke_align.cli import board, realign, serve

#: Functions that each add one top-level subcommand, in the order `voke-align --help` lists them.
SUBCOMMANDS: list[Callable[[argparse._SubParsersAction], None]] = [
    board.add_detect,
    board.add_board,
    board.add_calibrate,
    realign.add_save,
    realign.add_check,
    serve.add_serve,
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
