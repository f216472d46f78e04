"""``voke configs list | copy``: the built-in configs."""

from __future__ import annotations

import argparse

from voke.builtin import all_builtin, configs_dir, copy_builtin
from voke.command import (
    EXIT_OK,
)


def _cmd_configs_list(args: argparse.Namespace) -> int:
    print(f"built-in configs (in {configs_dir()}); give a name wherever a config file goes:")
    for kind, name, _path in all_builtin():
        print(f"  {kind:8s} {name}")
    return EXIT_OK


def _cmd_configs_copy(args: argparse.Namespace) -> int:
    print(copy_builtin(args.name, args.dir))
    return EXIT_OK


def add_configs(sub: argparse._SubParsersAction) -> None:
    """Add ``voke configs list | copy``."""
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
