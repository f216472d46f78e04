"""Strict config loading: every shipped config loads; bad keys and types name file and key;
written configs reload equal."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from voke.config import (
    BoardConfig,
    ConfigError,
    LiveConfig,
    RigConfig,
    RobotConfig,
    TrainConfig,
    config_from_dict,
    config_to_dict,
    dump_config,
    load_config,
)

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


@pytest.mark.parametrize("path", sorted((CONFIGS / "robots").glob("*.yaml")), ids=lambda p: p.name)
def test_robot_configs_load_and_round_trip(path, tmp_path):
    robot = load_config(path, RobotConfig)
    assert robot.keypoints, "every robot has key points"
    out = tmp_path / "robot.yaml"
    dump_config(robot, out)
    assert load_config(out, RobotConfig) == robot


def test_shipped_robots_match_their_descriptions():
    wax = load_config(CONFIGS / "robots" / "waxcast.yaml", RobotConfig)
    assert wax.sections_m == (0.110, 0.110, 0.110)
    assert wax.length_m == pytest.approx(0.335)
    assert wax.diameter_m == pytest.approx(0.040)
    assert wax.keypoint_s_m == pytest.approx((0.110, 0.220, 0.330))
    stripes = load_config(CONFIGS / "robots" / "waxcast-stripes.yaml", RobotConfig)
    assert stripes.stripes is not None and wax.stripes is None
    sopra = load_config(CONFIGS / "robots" / "sopra.yaml", RobotConfig)
    assert sum(sopra.sections_m) == pytest.approx(0.270) and len(sopra.keypoints) == 2
    fish = load_config(CONFIGS / "robots" / "fish.yaml", RobotConfig)
    assert fish.length_m == pytest.approx(0.115) and fish.n_sections == 2
    gaps = [b - a for a, b in zip(fish.keypoint_s_m, fish.keypoint_s_m[1:])]
    assert gaps == pytest.approx([0.038] * (len(fish.keypoints) - 1))


def test_sim_rig_and_board(rig, board):
    import numpy as np

    from voke.geometry import Intrinsics

    assert rig.camera_names == ("cam0", "cam1")
    for cam in rig.cameras:
        intr = Intrinsics.from_config(cam)
        assert (intr.width, intr.height) == (640, 480)
        assert np.degrees(intr.hfov_rad) == pytest.approx(60, abs=1)
    # the two cameras look at the robot from directions about 90 degrees apart
    a, b = (np.array(c.sim_pose.position_m[:2]) for c in rig.cameras)
    angle = np.degrees(np.arccos(a @ b / np.linalg.norm(a) / np.linalg.norm(b)))
    assert 60 < angle < 120
    assert board.family == "tag36h11" and len(board.tags) >= 4


@pytest.mark.parametrize("cls", [TrainConfig, LiveConfig])
def test_defaults_round_trip(cls, tmp_path):
    cfg = cls()
    dump_config(cfg, tmp_path / "c.yaml")
    assert load_config(tmp_path / "c.yaml", cls) == cfg


def _robot_dict() -> dict:
    return yaml.safe_load((CONFIGS / "robots" / "waxcast.yaml").read_text())


def _write(tmp_path, data) -> Path:
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def test_unknown_key_names_file_and_key(tmp_path):
    data = _robot_dict()
    data["motion"]["speed"] = 3
    path = _write(tmp_path, data)
    with pytest.raises(ConfigError) as err:
        load_config(path, RobotConfig)
    assert str(path) in str(err.value) and "motion.speed" in str(err.value)
    assert "unknown key" in str(err.value)


def test_missing_key_names_file_and_key(tmp_path):
    data = _robot_dict()
    del data["diameter_m"]
    path = _write(tmp_path, data)
    with pytest.raises(ConfigError, match=r"bad\.yaml: diameter_m: missing required key"):
        load_config(path, RobotConfig)


@pytest.mark.parametrize(
    ("edit", "key"),
    [
        (lambda d: d.update(length_m="long"), "length_m"),
        (lambda d: d["keypoints"][1].update(s_m=[1]), "keypoints[1].s_m"),
        (lambda d: d["motion"].update(kind="spiral"), "motion.kind"),
        (lambda d: d.update(sections_m=0.1), "sections_m"),
    ],
)
def test_wrong_type_names_key(tmp_path, edit, key):
    data = _robot_dict()
    edit(data)
    with pytest.raises(ConfigError) as err:
        load_config(_write(tmp_path, data), RobotConfig)
    assert key in str(err.value)


def test_semantic_checks():
    data = _robot_dict()
    data["keypoints"][2]["s_m"] = 0.5
    with pytest.raises(ConfigError, match="outside the backbone"):
        config_from_dict(data, RobotConfig, "robot.yaml")
    data = _robot_dict()
    data["motion"]["periods_s"] = [1.0]
    with pytest.raises(ConfigError, match="one per section"):
        config_from_dict(data, RobotConfig, "robot.yaml")


def test_rig_camera_lookup_and_errors(rig):
    assert rig.camera("cam1").name == "cam1"
    with pytest.raises(KeyError, match="cam7"):
        rig.camera("cam7")
    data = config_to_dict(rig)
    data["cameras"][1]["name"] = "cam0"
    with pytest.raises(ConfigError, match="unique"):
        config_from_dict(data, RigConfig)
    data = config_to_dict(rig)
    data["cameras"][0]["intrinsics"] = None
    with pytest.raises(ConfigError, match="exactly one of"):
        config_from_dict(data, RigConfig)


def test_unreadable_and_invalid_yaml(tmp_path):
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path / "nope.yaml", BoardConfig)
    bad = tmp_path / "broken.yaml"
    bad.write_text("name: [unclosed\n")
    with pytest.raises(ConfigError, match="invalid YAML"):
        load_config(bad, BoardConfig)


def test_atomic_write_keeps_permissions(tmp_path):
    import os
    import stat

    from voke.io import atomic_write_text

    old_mask = os.umask(0o022)
    try:
        path = tmp_path / "new.yaml"
        atomic_write_text(path, "a: 1\n")
        assert stat.S_IMODE(path.stat().st_mode) == 0o644, (
            "readable by others, like open() makes it"
        )
        path.chmod(0o600)
        atomic_write_text(path, "a: 2\n")
        assert stat.S_IMODE(path.stat().st_mode) == 0o600, "a replaced file keeps its mode"
        assert path.read_text() == "a: 2\n"
        assert [p.name for p in tmp_path.iterdir()] == ["new.yaml"], "no temporary file left"
    finally:
        os.umask(old_mask)
