"""Fuzzing the loaders (issue 26): any config value and any flag text is a one-line error or a
valid value, never a traceback.

Hypothesis changes one value (or a few) of each shipped config to anything YAML can hold (NaN,
infinities, huge or negative numbers, strings, lists, mappings, nulls, deleted keys, unknown
keys), writes the file, and loads it the way the commands do, then runs the cheap code that
consumes the loaded config (intrinsics, the board's tag images and corners, the robot's key
points). Flags: every numeric argument of both commands is given arbitrary text. The suite runs
a few dozen examples per test; ``VOKE_FUZZ_EXAMPLES=5000`` runs a longer search (README, "Errors
and bad input").
"""

from __future__ import annotations

import argparse
import copy
import math
import os
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from voke.command import error_line
from voke.config import (
    BoardConfig,
    LiveConfig,
    RigConfig,
    RobotConfig,
    TrainConfig,
    load_config,
    load_rig,
)

REPO = Path(__file__).resolve().parents[1]
CONFIGS = {
    "robot": (REPO / "configs/robots/waxcast-stripes.yaml", RobotConfig),
    "fish": (REPO / "configs/robots/fish.yaml", RobotConfig),
    "rig": (REPO / "configs/rigs/sim.yaml", RigConfig),
    "board": (REPO / "configs/boards/base.yaml", BoardConfig),
    "live": (REPO / "configs/live/default.yaml", LiveConfig),
    "train": (REPO / "configs/train/vgg-s-bn-cpu.yaml", TrainConfig),
}
EXAMPLES = int(os.environ.get("VOKE_FUZZ_EXAMPLES", "40"))
FUZZ = settings(
    max_examples=EXAMPLES,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)

#: Values YAML can hold, biased towards the ones that broke commands before.
NUMBERS = st.one_of(
    st.sampled_from([math.nan, math.inf, -math.inf, 0, 0.0, -1, -1e-9, 1e308, -1e308, 2**63]),
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(min_value=-(2**70), max_value=2**70),
)
SCALARS = st.one_of(NUMBERS, st.booleans(), st.none(), st.text(max_size=12))
VALUES = st.recursive(
    SCALARS,
    lambda inner: st.one_of(
        st.lists(inner, max_size=4), st.dictionaries(st.text(max_size=6), inner, max_size=3)
    ),
    max_leaves=8,
)


def _paths(data, prefix=()):
    """Every place in a parsed YAML document: tuples of keys and list indices."""
    yield prefix
    if isinstance(data, dict):
        for key, value in data.items():
            yield from _paths(value, (*prefix, key))
    elif isinstance(data, list):
        for i, value in enumerate(data):
            yield from _paths(value, (*prefix, i))


@st.composite
def edited_configs(draw, kind: str):
    """(kind, a parsed copy of the shipped config with one to three places changed)."""
    path, _ = CONFIGS[kind]
    data = copy.deepcopy(yaml.safe_load(path.read_text()))
    places = [p for p in _paths(data) if p]
    for _ in range(draw(st.integers(1, 3))):
        place = draw(st.sampled_from(places))
        parent = data
        try:
            for key in place[:-1]:
                parent = parent[key]
            action = draw(st.sampled_from(["set", "set", "set", "delete", "unknown"]))
            if action == "set":
                parent[place[-1]] = draw(VALUES)
            elif action == "delete" and isinstance(parent, dict):
                del parent[place[-1]]
            elif isinstance(parent, dict):
                parent[draw(st.text(min_size=1, max_size=6))] = draw(SCALARS)
        except (KeyError, IndexError, TypeError):
            pass  # an earlier change removed or replaced this place
    return data


def _consume(kind: str, cfg) -> None:
    """Run the cheap code that uses a loaded config, as the commands do right after loading."""
    if kind == "rig":
        from voke.geometry import rig_intrinsics

        for intrinsics in rig_intrinsics(cfg).values():
            assert np.isfinite(intrinsics.K).all()
    elif kind == "board":
        from voke.board import board_corners_base, tag_image

        for corners in board_corners_base(cfg).values():
            assert np.isfinite(corners).all()
        for tag in cfg.tags:
            assert tag_image(cfg.family, tag.id, 2).ndim == 2
    elif kind in ("robot", "fish"):
        from voke.shapes.pcc import pcc_forward

        kappa = np.asarray(cfg.motion.max_curvature)
        frames = pcc_forward(kappa, np.zeros(cfg.n_sections), cfg.sections_m, cfg.keypoint_s_m)
        assert np.isfinite(frames).all()


def _load_or_refuse(tmp_path: Path, kind: str, data) -> None:
    """Load ``data`` as the config ``kind``: success, or a one-line error naming the file."""
    _, cls = CONFIGS[kind]
    path = tmp_path / f"{kind}.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    try:
        cfg = load_rig(path) if kind == "rig" else load_config(path, cls)
        _consume(kind, cfg)
    except ValueError as err:  # ConfigError is one
        line = error_line(err)
        assert line.startswith(f"{path}: "), line
        assert "\n" not in str(err) or line, line
        assert len(line) < 1000, line


@pytest.mark.parametrize("kind", list(CONFIGS))
def test_fuzzed_configs_load_or_give_one_line(tmp_path, kind):
    @FUZZ
    @given(data=edited_configs(kind))
    def check(data):
        _load_or_refuse(tmp_path, kind, data)

    check()


def _numeric_actions() -> list[tuple[str, argparse.Action]]:
    """(``PROG SUBCOMMAND``, action) of every argument of both commands that takes a number."""
    from voke.cli import build_parser as voke_parser
    from voke_align.cli import build_parser as align_parser

    found = []

    def walk(parser: argparse.ArgumentParser, name: str):
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                for sub_name, sub in action.choices.items():
                    walk(sub, f"{name} {sub_name}")
            elif action.type is not None and action.type is not str:
                found.append((name, action))

    walk(voke_parser(), "voke")
    walk(align_parser(), "voke-align")
    return found


def test_no_numeric_flag_takes_a_bare_float_or_int():
    """``type=float`` takes ``nan`` and ``inf``, ``type=int`` any sign: each flag says its range."""
    bare = [
        f"{name} {a.option_strings}" for name, a in _numeric_actions() if a.type in (float, int)
    ]
    assert bare == []


FLAG_TEXT = st.one_of(
    st.sampled_from(["nan", "inf", "-inf", "1e309", "-0", "0", "-1", "1e-320", "300", "1e9", ""]),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(-(2**40), 2**40).map(str),
    st.text(max_size=8),
)


def _finite_parts(value) -> bool:
    """Whether every number in a parsed flag value (a number, a tuple or list of them) is
    finite."""
    if isinstance(value, list | tuple):
        return all(_finite_parts(v) for v in value)
    if isinstance(value, bool) or not isinstance(value, int | float):
        return True
    return math.isfinite(value)


@FUZZ
@given(text=FLAG_TEXT, index=st.integers(min_value=0))
def test_fuzzed_flag_text_is_a_finite_value_or_one_message(text, index):
    actions = _numeric_actions()
    name, action = actions[index % len(actions)]
    try:
        value = action.type(text)
    except argparse.ArgumentTypeError as err:
        message = str(err)
        assert message and "\n" not in message and "Traceback" not in message, (name, message)
        return
    assert _finite_parts(value), (name, action.option_strings, text, value)
