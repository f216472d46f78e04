"""Bad input, second sweep (issue 26): values are checked where they enter.

Each test names its case of the issue's list ("case 1" .. "case 15"; "unclear" for its paragraph
on unclear messages). Every bad input is one line ``PROG: error: ...`` naming the file, key or
flag, exit status 2 (``dataset validate``: 1), and nothing is written; a bad flag's message is one
line too (no usage block). Cases that crashed the process (a
segmentation fault) run in a subprocess.
"""

from __future__ import annotations

import contextlib

with contextlib.suppress(ImportError):
    # see test_train.py: triton must be loaded before any fixture renders
    import triton  # noqa: F401

import csv
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
import warnings
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
import yaml
from test_train import tiny_run

from voke.cli import main as voke
from voke.command import EXIT_INTERRUPTED, command_parser, run_command
from voke.config import ConfigError, load_rig, load_robot
from voke.geometry import rig_intrinsics
from voke_align.cli import main as voke_align

REPO = Path(__file__).resolve().parents[1]
RIG = REPO / "configs/rigs/sim.yaml"
BOARD = REPO / "configs/boards/base.yaml"
ROBOT = REPO / "configs/robots/waxcast-stripes.yaml"
FISH = REPO / "configs/robots/fish.yaml"


def error_line(stderr: str, prog: str) -> str:
    """The one line of stderr, after checking it is ``PROG[ SUB]: error: ...`` (a bad flag
    too: argparse's usage block is not printed, voke.command.OneLineErrorParser)."""
    assert "Traceback" not in stderr, stderr
    lines = stderr.strip().splitlines()
    assert len(lines) == 1, stderr
    assert lines[0].startswith(prog) and ": error: " in lines[0], stderr
    return lines[0]


def edited_yaml(src: Path, dst: Path, edit) -> Path:
    """``src`` as YAML, changed by ``edit(data)`` (in place), written to ``dst``."""
    data = yaml.safe_load(src.read_text())
    edit(data)
    dst.write_text(yaml.safe_dump(data, sort_keys=False))
    return dst


def copy_dataset(src: Path, dst: Path, edit_rows=None, meta_edit=None) -> Path:
    """A copy of dataset ``src`` with its images linked; ``edit_rows(header, rows)`` and
    ``meta_edit(meta)`` change it."""
    dst.mkdir(parents=True)
    (dst / "images").symlink_to(src / "images")
    edited_yaml(src / "dataset.yaml", dst / "dataset.yaml", meta_edit or (lambda meta: None))
    with (src / "frames.csv").open(newline="") as fh:
        header, *rows = list(csv.reader(fh))
    if edit_rows:
        edit_rows(header, rows)
    with (dst / "frames.csv").open("w", newline="") as fh:
        csv.writer(fh).writerows([header, *rows])
    return dst


def folder_state(folder: Path) -> dict[str, bytes]:
    """Every file under ``folder`` with its bytes (to check that nothing was written)."""
    return {str(p.relative_to(folder)): p.read_bytes() for p in folder.rglob("*") if p.is_file()}


def _set(path: str, value):
    """An edit for :func:`edited_yaml`: set the dotted ``path`` (``cameras.0.intrinsics.fx``)."""

    def edit(data):
        *parents, last = path.split(".")
        for key in parents:
            data = data[int(key)] if isinstance(data, list) else data[key]
        if isinstance(data, list):
            data[int(last)] = value
        else:
            data[last] = value

    return edit


@pytest.fixture(scope="module")
def tiny(tmp_path_factory, sim_dataset):
    return tiny_run(tmp_path_factory, sim_dataset)


@pytest.fixture(scope="module")
def still_images(tmp_path_factory, sim_rig):
    """One simulated frame pair as PNG files: ``{camera: path}``."""
    folder = tmp_path_factory.mktemp("sweep-still")
    paths = {}
    for cam, image in sim_rig.render(0.0).images.items():
        paths[cam] = folder / f"{cam}.png"
        cv2.imwrite(str(paths[cam]), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
    return paths


def _image_args(paths: dict) -> list[str]:
    return [arg for cam, path in paths.items() for arg in ("--image", f"{cam}={path}")]


# -- case 1: the detector's decimation ------------------------------------------------------------


@pytest.mark.parametrize("decimate", ["300", "500", "1e9", "nan"])
def test_case1_decimate_out_of_range_is_refused_not_a_crash(still_images, decimate):
    command = "import sys; from voke_align.cli import main; sys.exit(main(sys.argv[1:]))"
    argv = [sys.executable, "-c", command, "detect", str(still_images["cam0"]),
            "--decimate", decimate]  # fmt: skip
    done = subprocess.run(argv, capture_output=True, text=True, cwd=REPO)
    assert done.returncode == 2, done.stderr  # was 139, a segmentation fault
    assert "argument --decimate: expected a number in 1..64" in error_line(
        done.stderr, "voke-align"
    )


def test_case1_a_decimation_that_leaves_too_few_pixels_never_reaches_the_library():
    from voke_align.tags import DetectorSettings, detect_tags

    with pytest.raises(ValueError, match="decimating the 640x480 image by 64"):
        detect_tags(np.zeros((480, 640), np.uint8), settings=DetectorSettings(quad_decimate=64))
    with pytest.raises(ConfigError, match="quad_decimate: expected a finite number"):
        DetectorSettings(quad_decimate=float("nan"))


# -- case 2: tag ids outside the family ------------------------------------------------------------


@pytest.mark.parametrize("tag_id", [99999, 587, -1])
def test_case2_a_tag_id_outside_the_family_is_refused_at_load(tmp_path, capsys, tag_id):
    board = edited_yaml(BOARD, tmp_path / "board.yaml", _set("tags.0.id", tag_id))
    out = tmp_path / "out"
    out.mkdir()
    commands = {
        "sim frame": (voke, ["sim", "frame", "--board", str(board), "--out", str(out / "f.png")]),
        "board": (voke_align, ["board", "--board", str(board), "--out", str(out / "b.pdf")]),
        "serve": (voke_align, ["serve", "--rig", str(RIG), "--board", str(board), "--port", "0",
                               "--reference", str(out / "r.yaml")]),
    }  # fmt: skip
    for name, (main, argv) in commands.items():
        assert main(argv) == 2, name
        line = error_line(capsys.readouterr().err, "voke")
        assert f"{board}: " in line and "tags[0].id" in line, line
        assert "ids 0..586" in line or "expected a number >= 0" in line, line
    assert list(out.iterdir()) == []


# -- case 3: another network's checkpoint for --resume --------------------------------------------


def test_case3_resume_with_another_networks_checkpoint(tiny, sim_dataset, tmp_path, capsys):
    from voke.nets import build_net

    run = tmp_path / "run"
    shutil.copytree(tiny, run, ignore=shutil.ignore_patterns("eval-*", "robustness"))
    checkpoint = torch.load(run / "last.pt", weights_only=True)
    other = build_net("vgg_s_bn", 5, 0.5, in_channels=2, input_size=64)  # 5 outputs, not 9
    torch.save({**checkpoint, "model": other.state_dict()}, run / "last.pt")
    before = folder_state(run)
    argv = ["train", "--dataset", str(sim_dataset), "--out", str(run), "--resume",
            "--no-progress", "--cache-dir", str(tmp_path / "cache")]  # fmt: skip
    assert voke(argv) == 2
    line = error_line(capsys.readouterr().err, "voke")
    assert f"{run / 'last.pt'}: the weights do not fit network 'vgg_s_bn'" in line
    assert folder_state(run) == before


def test_case3_resume_on_a_dataset_of_another_robot(tiny, sim_dataset, tmp_path, capsys):
    run = tmp_path / "run"
    shutil.copytree(tiny, run, ignore=shutil.ignore_patterns("eval-*", "robustness"))
    fish = copy_dataset(sim_dataset, tmp_path / "fish", meta_edit=_fish_robot)
    before = folder_state(run)
    argv = ["train", "--dataset", str(fish), "--out", str(run), "--resume", "--no-progress",
            "--cache-dir", str(tmp_path / "cache")]  # fmt: skip
    assert voke(argv) == 2
    line = error_line(capsys.readouterr().err, "voke")
    assert f"{fish}: robot 'fish'" in line and "is not the robot run" in line
    assert folder_state(run) == before


# -- case 4: dataset.yaml's key points against its robot ------------------------------------------


def test_case4_two_key_points_for_a_three_key_point_robot(sim_dataset, tmp_path, capsys):
    dataset = copy_dataset(
        sim_dataset, tmp_path / "ds", meta_edit=lambda meta: meta.update(keypoints=["p1", "p2"])
    )
    assert voke(["dataset", "validate", str(dataset), "--no-images"]) == 1
    report = capsys.readouterr().out
    assert f"{dataset / 'dataset.yaml'}: " in report and "keypoints: lists 2 key points" in report
    out = tmp_path / "run"
    argv = ["train", "--dataset", str(dataset), "--out", str(out), "--no-progress",
            "--cache-dir", str(tmp_path / "cache")]  # fmt: skip
    assert voke(argv) == 2
    assert "robot 'waxcast-stripes' has 3" in error_line(capsys.readouterr().err, "voke")
    assert not out.exists()  # no run folder is made


# -- case 5: the board sheet's resolution ---------------------------------------------------------


def test_case5_a_huge_dpi_is_refused_before_drawing(tmp_path, capsys):
    from voke.config import load_board
    from voke_align.board_sheet import write_board_sheet

    out = tmp_path / "board.png"
    with pytest.raises(SystemExit) as exit_info:
        voke_align(["board", "--dpi", "20000", "--out", str(out)])
    assert exit_info.value.code == 2
    assert "argument --dpi: expected an integer in 72..1200" in error_line(
        capsys.readouterr().err, "voke-align"
    )
    with pytest.raises(ValueError, match="dpi: expected 72..1200"):
        write_board_sheet(load_board(BOARD), out, dpi=20000)
    assert not out.exists()


# -- case 6 and "unclear": numbers in configs, checked at load ------------------------------------

NAN = float("nan")
CONFIG_CASES = {
    # id: (config, dotted key, value, text the message must hold)
    "fx-nan": ("rig", "cameras.0.intrinsics.fx", NAN, "cameras[0].intrinsics.fx: expected a finite"),
    "fx-negative": ("rig", "cameras.0.intrinsics.fx", -500.0, "cameras[0].intrinsics.fx:"),
    "no-cameras": ("rig", "cameras", [], "cameras: needs at least one camera"),
    "position-nan": ("rig", "cameras.0.sim_pose.position_m.0", NAN, "sim_pose.position_m[0]"),
    "image-size-negative": ("rig", "cameras.0.image_size.0", -640, "image_size[0]"),
    "periods-nan": ("robot", "motion.periods_s.0", NAN, "motion.periods_s[0]: expected a finite"),
    "diameter-negative": ("robot", "diameter_m", -0.04, "diameter_m: expected a number in (0"),
    "color-nan": ("robot", "color_rgb.0", NAN, "color_rgb[0]: expected a finite number"),
    "color-out-of-range": ("robot", "color_rgb.1", 2.0, "color_rgb[1]: expected a number in [0, 1]"),
    "sections-inf": ("robot", "sections_m.1", float("inf"), "sections_m[1]: expected a finite"),
    "tag-size-nan": ("board", "tag_size_m", NAN, "tag_size_m: expected a finite number"),
    "board-size-negative": ("board", "board_size_m.0", -0.3, "board_size_m[0]:"),
    "family-unknown": ("board", "family", "tag99h9", "unknown tag family 'tag99h9'"),
}  # fmt: skip
CONFIG_FILES = {"rig": RIG, "robot": ROBOT, "board": BOARD}


@pytest.mark.parametrize("case", list(CONFIG_CASES), ids=list(CONFIG_CASES))
def test_unclear_numbers_in_configs_name_the_file_and_key(tmp_path, capsys, case):
    kind, key, value, expected = CONFIG_CASES[case]
    bad = edited_yaml(CONFIG_FILES[kind], tmp_path / f"{kind}.yaml", _set(key, value))
    out = tmp_path / "frame.png"
    assert voke(["sim", "frame", f"--{kind}", str(bad), "--out", str(out)]) == 2
    line = error_line(capsys.readouterr().err, "voke")
    assert line.startswith(f"voke: error: {bad}: ") and expected in line, line
    assert not out.exists()


@pytest.mark.parametrize("case", ["fx-nan", "no-cameras"])
def test_case6_serve_refuses_a_bad_rig_at_load(tmp_path, capsys, case):
    kind, key, value, expected = CONFIG_CASES[case]
    bad = edited_yaml(RIG, tmp_path / "rig.yaml", _set(key, value))
    argv = ["serve", "--rig", str(bad), "--board", str(BOARD), "--port", "0",
            "--reference", str(tmp_path / "r.yaml")]  # fmt: skip
    assert voke_align(argv) == 2  # the monitor thread died on a NaN focal length
    line = error_line(capsys.readouterr().err, "voke-align")
    assert f"{bad}: " in line and expected in line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rig.yaml"]


def test_unclear_a_yaml_alias_bomb_is_a_short_line(tmp_path, capsys):
    lines = ['a: &a ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]']
    for name, previous in zip("bcdefgh", "abcdefg"):
        lines.append(f"{name}: &{name} [{', '.join([f'*{previous}'] * 9)}]")
    bomb = tmp_path / "bomb.yaml"
    bomb.write_text("\n".join(lines[:-1] + ["name: *g"]) + "\n")
    robot = tmp_path / "robot.yaml"
    robot.write_text(f"name: *a\n{bomb.read_text().replace('name: *g', 'x: 1')}")
    for path in (bomb, robot):
        assert voke(["sim", "frame", "--robot", str(path), "--out", str(tmp_path / "f.png")]) == 2
        line = error_line(capsys.readouterr().err, "voke")
        assert len(line) < 400 and f"{path}: " in line, len(line)  # was a 580 KB line


def test_unclear_live_config_max_pair_skew_nan(tmp_path, capsys):
    config = tmp_path / "live.yaml"
    config.write_text("max_pair_skew_s: .nan\n")
    argv = ["live", "--run", str(tmp_path / "no-run"), "--source", "sim", "--config", str(config)]
    assert voke(argv) == 2
    line = error_line(capsys.readouterr().err, "voke")
    assert f"{config}: max_pair_skew_s: expected a finite number, got nan" in line


def test_unclear_train_config_numbers(sim_dataset, tmp_path, capsys):
    out = tmp_path / "run"
    for text, expected in [("lr: .nan\n", "lr: expected a finite number"),
                           ("batch_size: 0\n", "batch_size: expected a number in [1,"),
                           ("val_fraction: 1.5\n", "val_fraction: expected a number in [0, 1)")]:  # fmt: skip
        config = tmp_path / "train.yaml"
        config.write_text(text)
        argv = ["train", "--dataset", str(sim_dataset), "--config", str(config), "--out", str(out)]
        assert voke(argv) == 2
        assert f"{config}: {expected}" in error_line(capsys.readouterr().err, "voke")
        assert not out.exists()


def test_unclear_flag_overrides_of_a_recipe_keep_its_ranges(sim_dataset, tmp_path, capsys):
    out = tmp_path / "run"
    argv = ["train", "--dataset", str(sim_dataset), "--batch-size", "100000", "--out", str(out)]
    assert voke(argv) == 2
    line = error_line(capsys.readouterr().err, "voke")
    assert "the command line: batch_size: expected a number in [1, 65536], got 100000" in line
    assert not out.exists()


def test_unclear_serve_checks_the_port_before_serving():
    from voke_align.app.app import check_port_free

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        with pytest.raises(OSError, match=f"port {port} on 127.0.0.1 is taken"):
            check_port_free("127.0.0.1", port)
    check_port_free("127.0.0.1", 0)  # any free port


# -- case 7: calibration files ---------------------------------------------------------------------

ROS_CAMERA_INFO = """\
image_width: 640
image_height: 480
camera_name: cam0
camera_matrix:
  rows: 3
  cols: 3
  data: [554.2563, 0.0, 319.5, 0.0, 554.2563, 239.5, 0.0, 0.0, 1.0]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [0.0, 0.0, 0.0, 0.0, 0.0]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
"""


def _rig_with_calibration(tmp_path: Path, text: str) -> Path:
    (tmp_path / "cam0.yaml").write_text(text)

    def edit(rig):
        camera = rig["cameras"][0]
        del camera["intrinsics"]
        camera["calibration_file"] = "cam0.yaml"

    return edited_yaml(RIG, tmp_path / "rig.yaml", edit)


def test_case7_a_ros_camera_info_file_is_read(tmp_path, capsys):
    rig = _rig_with_calibration(tmp_path, ROS_CAMERA_INFO)
    intrinsics = rig_intrinsics(load_rig(rig))["cam0"]
    assert (intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy) == (
        554.2563, 554.2563, 319.5, 239.5
    )  # fmt: skip
    assert voke(["sim", "frame", "--rig", str(rig), "--out", str(tmp_path / "f.png")]) == 0


@pytest.mark.parametrize(
    "text, expected",
    [
        ("camera_matrix: [1, 2\n", "neither an OpenCV calibration file"),
        (ROS_CAMERA_INFO.replace("554.2563, 0.0, 319.5", ".nan, 0.0, 319.5"),
         "camera_matrix: expected finite numbers"),
        (ROS_CAMERA_INFO.replace("rows: 3\n  cols: 3\n  data: [554", "rows: 2\n  cols: 3\n  data: [554"),
         "camera_matrix: expected rows, cols and data"),
    ],
    ids=["garbage", "nan", "wrong-shape"],
)  # fmt: skip
def test_case7_a_bad_calibration_file_is_one_line_naming_it(tmp_path, capsys, text, expected):
    rig = _rig_with_calibration(tmp_path, text)
    out = tmp_path / "f.png"
    assert voke(["sim", "frame", "--rig", str(rig), "--out", str(out)]) == 2
    line = error_line(capsys.readouterr().err, "voke")
    assert f"{tmp_path / 'cam0.yaml'}: {expected}" in line, line
    assert not out.exists()


# -- case 8: a run against another robot ----------------------------------------------------------


def _fish_robot(meta: dict) -> None:
    from voke.config import config_to_dict

    meta["robot"] = config_to_dict(load_robot(FISH))


def test_case8_evaluate_refuses_a_dataset_of_another_robot(tiny, sim_dataset, tmp_path, capsys):
    fish = copy_dataset(sim_dataset, tmp_path / "fish", meta_edit=_fish_robot)
    run = tmp_path / "run"
    shutil.copytree(tiny, run, ignore=shutil.ignore_patterns("eval-*", "robustness"))
    before = folder_state(run)
    argv = ["evaluate", "--run", str(run), "--dataset", str(fish),
            "--cache-dir", str(tmp_path / "cache")]  # fmt: skip
    assert voke(argv) == 2  # was 216 mm errors and status 0
    line = error_line(capsys.readouterr().err, "voke")
    assert f"{fish}: robot 'fish' (sections [0.0575, 0.0575] m" in line
    assert "'waxcast-stripes'" in line
    assert folder_state(run) == before


def test_case8_live_refuses_a_simulated_robot_of_another_shape(tiny, tmp_path, capsys):
    out = tmp_path / "est.csv"
    argv = ["live", "--run", str(tiny), "--source", "sim", "--robot", str(FISH), "--frames", "1",
            "--sink", f"csv:{out}", "--quiet"]  # fmt: skip
    assert voke(argv) == 2
    line = error_line(capsys.readouterr().err, "voke")
    assert "source 'sim': robot 'fish'" in line and "is not the robot run" in line
    assert list(tmp_path.iterdir()) == []


def test_case8_the_check_allows_the_same_body_under_another_name(tiny):
    from voke.training import load_run

    run = load_run(tiny)
    run.check_fits("source", robot=load_robot("waxcast"))  # the same body without stripes
    rig = load_rig(RIG)
    renamed = replace(rig, cameras=(replace(rig.cameras[0], name="cam9"), rig.cameras[1]))
    with pytest.raises(ValueError, match="source: rig 'sim' has no camera 'cam0'"):
        run.check_fits("source", rig=renamed)
    smaller = replace(rig, cameras=tuple(replace(c, image_size=(320, 240)) for c in rig.cameras))
    with pytest.raises(ValueError, match="gives 320x240 images, run .* was trained on 640x480"):
        run.check_fits("source", rig=smaller)


# -- case 9: ground truth of absurd magnitude ------------------------------------------------------


def test_case9_ground_truth_of_1e308(sim_dataset, tmp_path, capsys):
    def huge(header, rows):
        rows[7][header.index("p3_x")] = "1e308"

    dataset = copy_dataset(sim_dataset, tmp_path / "ds", edit_rows=huge)
    assert voke(["dataset", "validate", str(dataset), "--no-images"]) == 1
    assert (
        "line 9 (frame 7): p3_x: expected a magnitude of at most 10000" in capsys.readouterr().out
    )
    out = tmp_path / "run"
    argv = ["train", "--dataset", str(dataset), "--out", str(out), "--no-progress",
            "--cache-dir", str(tmp_path / "cache")]  # fmt: skip
    assert voke(argv) == 2  # was train_loss inf, validation 0.0 mm and status 0
    line = error_line(capsys.readouterr().err, "voke")
    assert f"{dataset / 'frames.csv'}: line 9: p3_x: expected a magnitude" in line
    assert not out.exists()


def test_case10_time_stamps_must_be_finite(sim_dataset, tmp_path, capsys):
    def infinite(header, rows):
        rows[3][header.index("time_s")] = "inf"  # what --rate inf wrote: every stamp 0 or inf

    dataset = copy_dataset(sim_dataset, tmp_path / "ds", edit_rows=infinite)
    assert voke(["dataset", "validate", str(dataset), "--no-images"]) == 1
    assert "line 5 (frame 3): time_s: expected a finite number" in capsys.readouterr().out
    assert voke(["dataset", "info", str(dataset)]) == 2
    line = error_line(capsys.readouterr().err, "voke")
    assert f"{dataset / 'frames.csv'}: line 5: time_s: expected a finite number" in line


# -- case 10: flags and configs accepted without complaint -----------------------------------------

FLAG_CASES = {
    "rate-inf": (["sim", "dataset", "--robot", "waxcast", "--frames", "2", "--rate", "inf"],
                 "--rate: expected a finite positive number"),
    "noise-nan": (["sim", "dataset", "--robot", "waxcast", "--frames", "2", "--noise", "nan"],
                  "--noise: expected a number in 0..255"),
    "seed-negative": (["sim", "dataset", "--robot", "waxcast", "--frames", "2", "--seed", "-1"],
                      "--seed: expected an integer in 0..4294967295"),
    "colour-nan": (["sim", "frame", "--robot-color", "nan,0,0"], "--robot-color: expected R,G,B"),
    "variation-nan": (["sim", "frame", "--curvature-variation", "nan"],
                      "--curvature-variation: expected a finite number"),
    "time-inf": (["sim", "frame", "--time", "inf"], "--time: expected a finite number"),
    "live-rate-nan": (["live", "--run", "R", "--source", "sim", "--rate", "nan"],
                      "--rate: expected a finite positive number"),
    "record-duration-inf": (["record", "--source", "sim", "--duration", "inf"],
                            "--duration: expected a finite positive number"),
    "budget-nan": (["train", "--dataset", "D", "--time-budget-min", "nan"],
                   "--time-budget-min: expected a finite positive number"),
}  # fmt: skip


@pytest.mark.parametrize("case", list(FLAG_CASES), ids=list(FLAG_CASES))
def test_case10_flags_are_finite_and_in_range(tmp_path, capsys, case):
    argv, expected = FLAG_CASES[case]
    out = tmp_path / "out"
    with pytest.raises(SystemExit) as exit_info:
        voke([*argv, "--out", str(out)])
    assert exit_info.value.code == 2
    assert f"argument {expected}" in error_line(capsys.readouterr().err, "voke")
    assert not out.exists()


def test_case10_split_fractions_nan(sim_dataset, tmp_path, capsys):
    from voke.data.tools import split_labels

    dataset = copy_dataset(sim_dataset, tmp_path / "ds")
    before = (dataset / "frames.csv").read_bytes()
    with pytest.raises(SystemExit) as exit_info:
        voke(["dataset", "split", str(dataset), "--fractions", "nan", "0.5", "0.5"])
    assert exit_info.value.code == 2
    assert "argument --fractions: expected a number in 0..1" in error_line(
        capsys.readouterr().err, "voke"
    )
    assert (dataset / "frames.csv").read_bytes() == before  # was: every frame to train
    with pytest.raises(ValueError, match="fractions must be 3 values"):
        split_labels(np.arange(10.0), [NAN, 0.5, 0.5], 1.0)


def test_case10_sim_dataset_refuses_duplicate_key_point_names(tmp_path, capsys):
    robot = edited_yaml(ROBOT, tmp_path / "robot.yaml", _set("keypoints.1.name", "p1"))
    out = tmp_path / "ds"
    assert voke(["sim", "dataset", "--robot", str(robot), "--frames", "2", "--out", str(out)]) == 2
    line = error_line(capsys.readouterr().err, "voke")
    assert f"{robot}: " in line and "key point names must be unique, got 'p1' twice" in line
    assert not out.exists()


# -- case 11: SIGTERM and SIGHUP as Ctrl-C ---------------------------------------------------------


def _parser_with(handler):
    """A command with one subcommand ``go`` that runs ``handler(args)``."""

    def add_go(sub):
        sub.add_parser("go").set_defaults(handler=handler)

    return command_parser("prog", "test", [add_go])


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGHUP], ids=["SIGTERM", "SIGHUP"])
def test_case11_termination_signals_run_the_interrupt_path(capsys, signum):
    finished = []

    def handler(args):
        try:
            os.kill(os.getpid(), signum)
            threading.Event().wait(5)  # the signal interrupts this wait
            return 0
        finally:
            finished.append(True)  # the handler's cleanup (finalising files) runs

    before = signal.getsignal(signum)
    assert run_command(_parser_with(handler), ["go"]) == EXIT_INTERRUPTED
    assert finished == [True]
    assert capsys.readouterr().err.strip() == "prog: interrupted"
    assert signal.getsignal(signum) == before  # handlers are restored afterwards


def test_case11_sigterm_stops_a_dataset_writer_like_ctrl_c(tmp_path):
    out = tmp_path / "ds"
    argv = [sys.executable, "-m", "voke", "sim", "dataset", "--robot", "waxcast-stripes",
            "--frames", "5000", "--out", str(out)]  # fmt: skip
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    with subprocess.Popen(argv, stderr=subprocess.PIPE, text=True, cwd=tmp_path, env=env) as proc:
        deadline = time.monotonic() + 120
        while not list((out / "images" / "cam1").glob("*.png")) and time.monotonic() < deadline:
            time.sleep(0.2)
        proc.send_signal(signal.SIGTERM)
        _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == EXIT_INTERRUPTED, stderr
    assert stderr.strip().splitlines()[-1] == "voke: interrupted"
    from voke.data.dataset import validate_dataset

    assert validate_dataset(out) == []  # every finished frame is readable


# -- case 12 and 13: output targets ---------------------------------------------------------------


def test_case12_export_never_replaces_the_runs_own_files(tiny, tmp_path, capsys):
    run = tmp_path / "run"
    shutil.copytree(tiny, run, ignore=shutil.ignore_patterns("eval-*", "robustness"))
    before = folder_state(run)
    for name in ("best.pt", "run.yaml", "targets.json"):
        argv = ["export", "--run", str(run), "--format", "onnx", "--out", str(run / name),
                "--force"]  # fmt: skip
        assert voke(argv) == 2
        line = error_line(capsys.readouterr().err, "voke")
        assert f"{run / name}: is a file of run {run}, never replaced by an export" in line
    assert folder_state(run) == before


def test_case13_save_never_replaces_a_file_that_is_not_a_reference(still_images, tmp_path, capsys):
    rig_copy = tmp_path / "rig.yaml"
    shutil.copy(RIG, rig_copy)
    argv = ["save", "--rig", str(RIG), "--board", str(BOARD), "--out", str(rig_copy),
            *_image_args(still_images)]  # fmt: skip
    assert voke_align(argv) == 2
    line = error_line(capsys.readouterr().err, "voke-align")
    assert f"{rig_copy}: exists and is not a reference" in line
    assert rig_copy.read_bytes() == RIG.read_bytes()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rig.yaml"]  # no backup, no snapshot
    reference = tmp_path / "reference.yaml"
    argv[argv.index(str(rig_copy))] = str(reference)
    assert voke_align(argv) == 0
    assert voke_align(argv) == 0  # a reference is replaced, after a backup
    assert len(list(tmp_path.glob("reference.*.bak.yaml"))) == 1


def test_case13_sim_frame_keeps_an_existing_picture_without_force(tmp_path, capsys):
    picture = tmp_path / "frame.png"
    picture.write_bytes(b"mine")
    assert voke(["sim", "frame", "--out", str(picture)]) == 2
    assert f"{picture}: exists; choose another --out or pass --force" in error_line(
        capsys.readouterr().err, "voke"
    )
    assert picture.read_bytes() == b"mine"
    assert voke(["sim", "frame", "--out", str(picture), "--force"]) == 0
    assert cv2.imread(str(picture)).shape == (480, 1280, 3)


# -- case 15: MuJoCo writes nothing into the working folder ----------------------------------------


def test_case15_no_mujoco_log_in_the_working_folder(tmp_path, monkeypatch, capsys):
    import mujoco

    monkeypatch.chdir(tmp_path)
    robot = edited_yaml(ROBOT, tmp_path / "robot.yaml", _set("diameter_m", NAN))
    assert voke(["sim", "frame", "--robot", str(robot), "--out", "f.png"]) == 2
    assert "diameter_m: expected a finite number" in error_line(capsys.readouterr().err, "voke")
    assert voke(["sim", "frame", "--out", "f.png"]) == 0
    # a warning MuJoCo raises (here: an unstable state) becomes a Python warning, not a file
    model = mujoco.MjModel.from_xml_string(
        '<mujoco><worldbody><body><freejoint/><geom size="0.1"/></body></worldbody></mujoco>'
    )
    data = mujoco.MjData(model)
    data.qvel[0] = NAN
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        mujoco.mj_step(model, data)
    assert any("MuJoCo: Nan, Inf or huge value" in str(w.message) for w in caught)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f.png", "robot.yaml"]
