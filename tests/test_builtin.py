"""Built-in configs by name (voke.builtin, ``voke configs``): every config default of ``voke``
and ``voke-align`` resolves from any folder."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest

from voke.builtin import (
    CONFIG_FOLDERS,
    all_builtin,
    config_path,
    configs_dir,
    copy_builtin,
    find_builtin,
    is_builtin,
)
from voke.cli import build_parser, main
from voke.config import ConfigError, RigConfig, TrainConfig, load_config, load_rig, load_robot

REPO = Path(__file__).resolve().parents[1]

#: Option destinations that take a config (a file or a built-in name).
CONFIG_OPTIONS = {"robot", "rig", "board", "markers", "config", "train_config"}


def _subparsers(parser: argparse.ArgumentParser):
    """Every (sub)parser of ``parser``, depth first."""
    yield parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                yield from _subparsers(sub)


def _config_defaults(parser: argparse.ArgumentParser) -> list[tuple[str, str, str]]:
    """``(prog, option, default)`` of every config option with a default."""
    return [
        (p.prog, action.dest, action.default)
        for p in _subparsers(parser)
        for action in p._actions
        if action.dest in CONFIG_OPTIONS and isinstance(action.default, str)
    ]


def test_the_checkout_reads_the_repository_configs():
    assert configs_dir() == REPO / "configs"
    names = {(kind, name) for kind, name, _ in all_builtin()}
    assert {("robot", "waxcast-stripes"), ("rig", "sim"), ("board", "base")} <= names
    assert {("markers", "segment-arm"), ("train", "vgg-s-bn-cpu"), ("live", "default")} <= names
    assert len(names) == sum(len(list((REPO / "configs" / f).glob("*.yaml")))
                             for f in CONFIG_FOLDERS.values())  # fmt: skip


def test_names_and_paths_load_the_same_config(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # an empty folder: no configs/ below it
    assert load_rig("sim") == load_config(REPO / "configs/rigs/sim.yaml", RigConfig)
    assert load_robot("waxcast-stripes") == load_robot(REPO / "configs/robots/waxcast-stripes.yaml")
    assert load_config("vgg-s-bn-cpu", TrainConfig) == load_config(
        REPO / "configs/train/vgg-s-bn-cpu.yaml", TrainConfig
    )
    # a file in the current folder wins over a built-in name, a .yaml suffix makes it a path
    (tmp_path / "sim").write_text((REPO / "configs/rigs/sim.yaml").read_text())
    assert config_path("rig", "sim") == Path("sim")
    assert config_path("rig", "sim.yaml") == Path("sim.yaml")


def test_an_unknown_name_lists_the_built_in_ones():
    with pytest.raises(ConfigError, match=r"nope: .*no built-in rig .*built-in: sim"):
        load_rig("nope")


def test_every_config_default_of_both_commands_resolves_from_an_empty_folder(tmp_path, monkeypatch):
    from voke_align.cli import build_parser as align_parser

    monkeypatch.chdir(tmp_path)
    defaults = _config_defaults(build_parser()) + _config_defaults(align_parser())
    assert len(defaults) >= 10, defaults
    kinds = {"config": "train", "train_config": "train"}
    for prog, dest, default in defaults:
        path = config_path(kinds.get(dest, dest), default)
        assert path.is_file() and is_builtin(path), (prog, dest, default)


def test_configs_list_and_copy(tmp_path, capsys):
    assert main(["configs", "list"]) == 0
    listing = capsys.readouterr().out
    assert "rig      sim" in listing and "robot    waxcast-stripes" in listing
    assert main(["configs", "copy", "sim", str(tmp_path / "mine")]) == 0
    copied = tmp_path / "mine" / "sim.yaml"
    assert copied.read_text() == (REPO / "configs/rigs/sim.yaml").read_text()
    assert not is_builtin(copied)
    # an existing copy is kept; an ambiguous name names the choices; both are one-line errors
    copied.write_text("# my edits\n")
    assert main(["configs", "copy", "sim", str(tmp_path / "mine")]) == 2
    assert main(["configs", "copy", "segment-arm", str(tmp_path)]) == 2
    err = capsys.readouterr().err.splitlines()
    assert err[0].endswith("sim.yaml: exists already (delete it or copy elsewhere)")
    assert "robots/segment-arm, markers/segment-arm" in err[1] and len(err) == 2
    assert copied.read_text() == "# my edits\n"
    assert find_builtin("markers/segment-arm") == REPO / "configs/markers/segment-arm.yaml"
    assert copy_builtin("robots/segment-arm", tmp_path).name == "segment-arm.yaml"
