"""The ``voke`` command: one module per group of subcommands.

Each subcommand is a few lines: parse arguments, load configs, call library code, print. Rules
about inputs (which defaults apply, what a session or a resumed run supplies) live in the library
modules they concern. Heavy modules (torch, mujoco, ...) are imported inside the handlers so that
``voke --help`` stays fast. The parser, the runner and the argument types and helpers are the
shared command base, :mod:`voke.command`.

The groups: :mod:`~voke.cli.sim`, :mod:`~voke.cli.dataset`, :mod:`~voke.cli.record`,
:mod:`~voke.cli.preprocess`, :mod:`~voke.cli.train` (nets, train), :mod:`~voke.cli.evaluate`
(evaluate, robustness, compare), :mod:`~voke.cli.bench` (bench-accuracy, bench),
:mod:`~voke.cli.live` (live, export) and :mod:`~voke.cli.configs`. A new subcommand goes into its
group's module as ``add_NAME(sub)`` and into :data:`SUBCOMMANDS` (ARCHITECTURE.md section 9).

Exit status: 0 success, 1 a check that ran and found problems, 2 bad input (unreadable or
invalid file, bad argument).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence

from voke import __version__
from voke.cli import bench, configs, dataset, evaluate, live, preprocess, record, sim, train
from voke.command import command_parser, run_command

#: Functions that each add one top-level subcommand, in the order `voke --help` lists them.
SUBCOMMANDS: list[Callable[[argparse._SubParsersAction], None]] = [
    sim.add_sim,
    dataset.add_dataset,
    record.add_record,
    preprocess.add_preprocess,
    train.add_nets,
    train.add_train,
    evaluate.add_evaluate,
    evaluate.add_robustness,
    evaluate.add_compare,
    bench.add_bench_accuracy,
    live.add_live,
    live.add_export,
    bench.add_bench,
    configs.add_configs,
]


def build_parser() -> argparse.ArgumentParser:
    """The ``voke`` command's argument parser, with the subcommands of :data:`SUBCOMMANDS`."""
    parser = command_parser(
        "voke",
        "VOKE: shape estimation of soft robots from two cameras. Simulate a rig, build and "
        "check datasets, train and evaluate networks, and run the live pipeline.",
        SUBCOMMANDS,
    )
    parser.add_argument("--version", action="version", version=f"voke {__version__}")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``voke``; returns the exit status."""
    return run_command(build_parser(), argv)


if __name__ == "__main__":
    sys.exit(main())
