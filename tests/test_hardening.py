"""Bad input, tried as a hostile but realistic user would (issue 12): every case is a one-line
error with exit status 2 (or a reported problem), never a crash or a traceback, and nothing is
written outside the folders a command was given.

Each test names its case of the issue. Commands run in this process through ``main`` (their
stderr is captured), except where the old behaviour was a segmentation fault, which would take
the test session with it: those run in a subprocess.
"""

from __future__ import annotations

import contextlib

with contextlib.suppress(ImportError):
    # see test_train.py: triton must be loaded before any fixture renders
    import triton  # noqa: F401

import csv
import dataclasses
import os
import shutil
import socket
import subprocess
import sys
import threading
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
import yaml
from test_train import TINY, tiny_run

from voke.cli import main as voke
from voke.config import LiveConfig, dump_config, load_config
from voke_align.cli import main as voke_align

REPO = Path(__file__).resolve().parents[1]
RIG = str(REPO / "configs/rigs/sim.yaml")
BOARD = str(REPO / "configs/boards/base.yaml")
ROBOT = str(REPO / "configs/robots/waxcast-stripes.yaml")


def one_line_error(stderr: str, prog: str) -> str:
    """The error line of a command's stderr, after checking it is the only line and no
    traceback."""
    lines = stderr.strip().splitlines()
    assert "Traceback" not in stderr, stderr
    assert len(lines) == 1, stderr
    assert lines[0].startswith(f"{prog}: error: "), stderr
    return lines[0]


@pytest.fixture
def read_only_dir(tmp_path):
    """A folder nobody can write into: mode 0555, and immutable (chattr +i) when the tests run
    as root, who writes into 0555 folders anyway."""
    folder = tmp_path / "read-only"
    folder.mkdir()
    folder.chmod(0o555)
    immutable = os.geteuid() == 0
    if immutable and subprocess.run(["chattr", "+i", str(folder)]).returncode != 0:
        pytest.skip("running as root without chattr +i: cannot make a read-only folder")
    yield folder
    if immutable:
        subprocess.run(["chattr", "-i", str(folder)], check=True)
    folder.chmod(0o755)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory, sim_dataset):
    return tiny_run(tmp_path_factory, sim_dataset)


@pytest.fixture(scope="module")
def still_images(tmp_path_factory, sim_rig):
    """One simulated frame pair as PNG files: ``{camera: path}``."""
    folder = tmp_path_factory.mktemp("hardening-still")
    frame = sim_rig.render(0.0)
    paths = {}
    for cam, image in frame.images.items():
        paths[cam] = folder / f"{cam}.png"
        cv2.imwrite(str(paths[cam]), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
    return paths


def _image_args(paths: dict) -> list[str]:
    return [arg for cam, path in paths.items() for arg in ("--image", f"{cam}={path}")]


def _copy_dataset(src: Path, dst: Path, edit_rows=None, meta_edit=None) -> Path:
    """A copy of dataset ``src`` in ``dst`` whose images are a link to the original's (read
    only); ``edit_rows(header, rows)`` and ``meta_edit(meta dict)`` change it."""
    dst.mkdir(parents=True)
    (dst / "images").symlink_to(src / "images")
    meta = yaml.safe_load((src / "dataset.yaml").read_text())
    if meta_edit:
        meta_edit(meta)
    (dst / "dataset.yaml").write_text(yaml.safe_dump(meta, sort_keys=False))
    with (src / "frames.csv").open(newline="") as fh:
        header, *rows = list(csv.reader(fh))
    if edit_rows:
        edit_rows(header, rows)
    with (dst / "frames.csv").open("w", newline="") as fh:
        csv.writer(fh).writerows([header, *rows])
    return dst


# -- case 1: tiny images never reach the AprilTag library -------------------------------------


@pytest.mark.parametrize("shape", [(1, 1), (2, 2), (1, 640)], ids=["1x1", "2x2", "640x1"])
def test_case1_detect_on_a_tiny_image_is_an_error_not_a_crash(tmp_path, shape):
    image = tmp_path / "tiny.png"
    cv2.imwrite(str(image), np.zeros(shape, np.uint8))
    code = "import sys; from voke_align.cli import main; sys.exit(main(sys.argv[1:]))"
    result = subprocess.run(
        [sys.executable, "-c", code, "detect", str(image)],
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=120,
    )
    assert result.returncode == 2, (result.returncode, result.stderr)  # a crash gives -11
    line = one_line_error(result.stderr, "voke-align")
    assert str(image) in line and "too small" in line


def test_case1_the_guard_covers_every_path_to_the_detector(tmp_path):
    """save, check and the app reach the library through detect_board_tags -> detect_tags; a
    rig whose camera delivers tiny images gets the error, not a crash."""
    code = (
        "import numpy as np\n"
        "from voke.config import load_board\n"
        "from voke.geometry import Intrinsics\n"
        "from voke_align.pose import detect_board_tags\n"
        f"board = load_board({BOARD!r})\n"
        "intr = Intrinsics(fx=2.0, fy=2.0, cx=1.0, cy=0.5, width=2, height=1)\n"
        "try:\n"
        "    detect_board_tags(np.zeros((1, 2, 3), np.uint8), board, intr, 'cam0 (live frame 0)')\n"
        "except ValueError as err:\n"
        "    print(err)\n"
    )
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, timeout=120
    )
    assert result.returncode == 0, (result.returncode, result.stderr)
    assert result.stdout.startswith("cam0 (live frame 0): the image is 2x1 pixels, too small")


# -- case 2: unreadable checkpoints, unresolvable hosts, read-only folders, bad ports --------


def _corrupt(run: Path, kind: str) -> None:
    """Make best.pt and last.pt of ``run`` truncated, empty or garbage."""
    for name in ("best.pt", "last.pt"):
        path = run / name
        data = path.read_bytes()
        path.write_bytes(
            {"truncated": data[: len(data) // 2], "empty": b"", "garbage": b"x" * 99}[kind]
        )


@pytest.mark.parametrize("kind", ["truncated", "empty", "garbage"])
def test_case2_bad_checkpoints_are_one_line_errors_naming_the_file(tiny, tmp_path, capsys, kind):
    run = tmp_path / "run"
    shutil.copytree(tiny, run)
    _corrupt(run, kind)
    commands = {
        "evaluate": ["evaluate", "--run", str(run), "--cache-dir", str(tmp_path / "cache")],
        "live": ["live", "--run", str(run), "--source", "sim", "--frames", "1", "--quiet"],
        "resume": ["train", "--out", str(run), "--resume", "--no-progress",
                   "--cache-dir", str(tmp_path / "cache")],
    }  # fmt: skip
    for name, argv in commands.items():
        assert voke(argv) == 2, name
        line = one_line_error(capsys.readouterr().err, "voke")
        which = "last.pt" if name == "resume" else "best.pt"
        assert f"{run / which}: cannot load the checkpoint" in line, line
        assert "weights_only" not in line
    assert sorted(p.name for p in run.iterdir()) == sorted(p.name for p in tiny.iterdir())


def test_case2_serve_with_a_bad_checkpoint_stops_cleanly(tiny, tmp_path, capsys):
    run = tmp_path / "run"
    shutil.copytree(tiny, run)
    _corrupt(run, "truncated")
    argv = ["serve", "--rig", RIG, "--board", BOARD, "--run", str(run), "--live", "--port", "0",
            "--reference", str(tmp_path / "reference.yaml")]  # fmt: skip
    assert voke_align(argv) == 2
    err = capsys.readouterr().err
    assert f"{run / 'best.pt'}: cannot load the checkpoint" in err
    assert "Traceback" not in err
    # the app was stopped: none of its threads outlives the command
    alive = [
        t.name
        for t in threading.enumerate()
        if t.name.startswith(("voke-app", "voke-align", "voke-tags", "voke-capture"))
    ]
    assert alive == []


class _NotATensor:
    """Pickled into a checkpoint: weights_only loading must refuse it."""


def test_case2_checkpoints_are_loaded_weights_only(tiny, tmp_path, capsys):
    run = tmp_path / "run"
    shutil.copytree(tiny, run)
    state = torch.load(run / "best.pt", weights_only=True)
    torch.save({**state, "extra": _NotATensor()}, run / "best.pt")
    assert voke(["evaluate", "--run", str(run), "--cache-dir", str(tmp_path / "cache")]) == 2
    line = one_line_error(capsys.readouterr().err, "voke")
    assert f"{run / 'best.pt'}: cannot load the checkpoint" in line
    assert "never loaded" in line and "weights_only=False" not in line


def test_case2_a_sink_host_that_does_not_resolve(tiny, capsys):
    argv = ["live", "--run", str(tiny), "--source", "sim", "--frames", "1", "--quiet",
            "--sink", "udp://256.1.1.1:9"]  # fmt: skip
    assert voke(argv) == 2
    assert "cannot resolve '256.1.1.1'" in one_line_error(capsys.readouterr().err, "voke")


def test_case2_save_into_a_read_only_folder(still_images, read_only_dir, capsys):
    out = read_only_dir / "r.yaml"
    argv = ["save", "--rig", RIG, "--board", BOARD, "--out", str(out), *_image_args(still_images)]
    assert voke_align(argv) == 2
    line = one_line_error(capsys.readouterr().err, "voke-align")
    assert str(read_only_dir) in line
    assert list(read_only_dir.iterdir()) == []


def test_case2_csv_sink_in_a_read_only_folder(tiny, read_only_dir, capsys):
    argv = ["live", "--run", str(tiny), "--source", "sim", "--frames", "1", "--quiet",
            "--sink", f"csv:{read_only_dir / 'out.csv'}"]  # fmt: skip
    assert voke(argv) == 2
    assert str(read_only_dir) in one_line_error(capsys.readouterr().err, "voke")
    assert list(read_only_dir.iterdir()) == []


def test_case2_serve_refuses_a_port_out_of_range(capsys):
    with pytest.raises(SystemExit) as exit_info:
        voke_align(["serve", "--rig", RIG, "--board", BOARD, "--robot", ROBOT, "--port", "70000"])
    assert exit_info.value.code == 2
    assert "expected a port number 0..65535, got 70000" in capsys.readouterr().err


# -- case 3: a reference file carries a checksum ------------------------------------------------


@pytest.fixture(scope="module")
def saved_reference(tmp_path_factory, still_images):
    """(reference file written by `voke-align save`, its text)."""
    path = tmp_path_factory.mktemp("hardening-ref") / "reference.yaml"
    argv = ["save", "--rig", RIG, "--board", BOARD, "--out", str(path), *_image_args(still_images)]
    assert voke_align(argv) == 0
    return path, path.read_text()


def _edits(text: str) -> dict[str, str]:
    """Hand edits that keep the file well-formed: name -> edited text."""
    data = yaml.safe_load(text)
    cam = data["cameras"][0]
    x = cam["T_base_cam"][0][3]
    rms = cam["reprojection_rms_px"]
    corner = cam["tag_corners"][0]["corners_px"][0][0]
    edits = {
        "translation+1mm": (repr(x), repr(x + 0.001)),
        "rms": (f"reprojection_rms_px: {rms}", f"reprojection_rms_px: {rms + 0.1:.4f}"),
        "corner": (repr(corner), repr(round(corner + 0.5, 4))),
        "rig": (f"rig: {data['rig']}", "rig: another-rig"),
    }
    out = {}
    for name, (old, new) in edits.items():
        assert old in text, (name, old)
        out[name] = text.replace(old, new, 1)
    return out


@pytest.mark.parametrize("edit", ["translation+1mm", "rms", "corner", "rig"])
def test_case3_an_edited_reference_is_rejected(
    saved_reference, still_images, tmp_path, capsys, edit
):
    path, text = saved_reference
    edited = tmp_path / "edited.yaml"
    edited.write_text(_edits(text)[edit])
    argv = ["check", "--rig", RIG, "--board", BOARD, "--reference", str(edited),
            *_image_args(still_images)]  # fmt: skip
    assert voke_align(argv) == 2
    line = one_line_error(capsys.readouterr().err, "voke-align")
    assert line.startswith(f"voke-align: error: {edited}: ") and "checksum" in line


def test_case3_the_saved_reference_passes_its_check(saved_reference, still_images, capsys):
    path, text = saved_reference
    assert text.splitlines()[-1].startswith("# sha256: ")
    argv = ["check", "--rig", RIG, "--board", BOARD, "--reference", str(path),
            *_image_args(still_images)]  # fmt: skip
    assert voke_align(argv) == 0, capsys.readouterr().err


# -- case 4: paths that escape ------------------------------------------------------------------


def test_case4_a_dataset_name_that_is_a_path_is_rejected(tiny, sim_dataset, tmp_path, capsys):
    """The name built the report folder RUN/eval-NAME-SPLIT: '/../../../escape' wrote above the
    run."""
    run = tmp_path / "a" / "b" / "run"
    # without the reports other tests may have written into the shared tiny run
    shutil.copytree(tiny, run, ignore=shutil.ignore_patterns("eval-*", "robustness"))
    dataset = _copy_dataset(
        sim_dataset, tmp_path / "ds", meta_edit=lambda m: m.update(name="/../../../escape")
    )
    argv = ["evaluate", "--run", str(run), "--dataset", str(dataset),
            "--cache-dir", str(tmp_path / "cache")]  # fmt: skip
    assert voke(argv) == 2
    line = one_line_error(capsys.readouterr().err, "voke")
    assert f"{dataset / 'dataset.yaml'}: " in line and "name: expected a plain name" in line
    assert not list(tmp_path.rglob("report.md"))


def _escaping_rows(sim_dataset: Path, dataset_dir: Path, kind: str):
    """edit_rows for _copy_dataset: cam0's images of frames 3 and 4 named by a path that leaves
    the dataset (to the original, existing image)."""

    def edit(header, rows):
        col = header.index("cam0")
        for row in rows[3:5]:
            original = sim_dataset / row[col]
            if kind == "absolute":
                row[col] = str(original)
            else:
                row[col] = os.path.relpath(original, dataset_dir)
                assert row[col].startswith("..")

    return edit


@pytest.mark.parametrize("kind", ["dotdot", "absolute"])
def test_case4_image_paths_must_stay_inside_the_dataset(sim_dataset, tmp_path, capsys, kind):
    dataset_dir = tmp_path / "ds"
    dataset = _copy_dataset(
        sim_dataset, dataset_dir, edit_rows=_escaping_rows(sim_dataset, dataset_dir, kind)
    )
    assert voke(["dataset", "validate", str(dataset), "--no-images"]) == 1
    out = capsys.readouterr().out
    assert "line 5 (frame 3): cam0: image path" in out and "line 6 (frame 4): cam0" in out
    config = tmp_path / "tiny.yaml"
    dump_config(dataclasses.replace(TINY, max_epochs=1), config)
    argv = ["train", "--dataset", str(dataset), "--config", str(config), "--out",
            str(tmp_path / "run"), "--no-progress", "--cache-dir", str(tmp_path / "cache")]  # fmt: skip
    assert voke(argv) == 2
    assert "line 5: cam0: image path" in one_line_error(capsys.readouterr().err, "voke")
    assert voke(["dataset", "merge", str(dataset), str(sim_dataset), "--out",
                 str(tmp_path / "merged")]) == 2  # fmt: skip
    assert "line 5: cam0: image path" in one_line_error(capsys.readouterr().err, "voke")
    assert not (tmp_path / "merged").exists() and not (tmp_path / "run").exists()


# -- case 5: no silent fixes ---------------------------------------------------------------------


def test_case5_a_udp_port_out_of_range(tiny, capsys):
    argv = ["live", "--run", str(tiny), "--source", "sim", "--frames", "1", "--quiet",
            "--sink", "udp://127.0.0.1:99999"]  # fmt: skip
    assert voke(argv) == 2
    assert "the port must be 1..65535" in one_line_error(capsys.readouterr().err, "voke")


def test_case5_a_csv_sink_never_creates_folders(tiny, tmp_path, capsys):
    target = tmp_path / "no" / "such" / "out.csv"
    argv = ["live", "--run", str(tiny), "--source", "sim", "--frames", "1", "--quiet",
            "--sink", f"csv:{target}"]  # fmt: skip
    assert voke(argv) == 2
    assert f"the folder {target.parent} does not exist" in one_line_error(
        capsys.readouterr().err, "voke"
    )
    assert not (tmp_path / "no").exists()


def test_case5_serve_refuses_a_taken_port(tmp_path, capsys):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        argv = ["serve", "--rig", RIG, "--board", BOARD, "--robot", ROBOT, "--port", str(port),
                "--reference", str(tmp_path / "reference.yaml")]  # fmt: skip
        assert voke_align(argv) == 2
    line = one_line_error(capsys.readouterr().err, "voke-align")
    assert f"port {port} on 127.0.0.1 is taken" in line


# -- case 6: Save reference in the app reports a failure to the browser --------------------------


def test_case6_save_reference_into_a_read_only_folder_tells_the_browser(
    robot, rig, board, read_only_dir
):
    from voke.sources import SimSource
    from voke_align.app.app import AppOptions, VokeApp

    source = SimSource(robot, rig, board, rate_hz=10.0, realtime=True)
    app = VokeApp(
        rig, board, robot, source, read_only_dir / "reference.yaml", sim=source.sim,
        options=AppOptions(port=0, save_frames=1),
    ).start()  # fmt: skip
    shown = []
    app._notify = lambda client, title, body, color: shown.append((title, body, color))
    try:
        app._ui_action(app.save_reference)(None)  # what the Save button runs
    finally:
        app.stop()
    assert len(shown) == 1
    title, body, color = shown[0]
    assert (title, color) == ("Not done", "red")
    assert str(read_only_dir) in body and "\n" not in body
    assert list(read_only_dir.iterdir()) == []


# -- case 7: messages ------------------------------------------------------------------------------


def test_case7_non_utf8_config_and_reference_name_the_file(still_images, tmp_path, capsys):
    binary = tmp_path / "latin1.yaml"
    binary.write_bytes("name: caf\xe9\n".encode("latin-1"))
    assert voke_align(["board", "--board", str(binary), "--out", str(tmp_path / "b.pdf")]) == 2
    line = one_line_error(capsys.readouterr().err, "voke-align")
    assert f"{binary}: cannot read config: not UTF-8" in line
    argv = ["check", "--rig", RIG, "--board", BOARD, "--reference", str(binary),
            *_image_args(still_images)]  # fmt: skip
    assert voke_align(argv) == 2
    line = one_line_error(capsys.readouterr().err, "voke-align")
    assert f"{binary}: cannot read the reference: not UTF-8" in line


def test_case7_a_run_killed_before_its_first_checkpoint_says_how_to_recover(
    tiny, sim_dataset, tmp_path, capsys
):
    run = tmp_path / "run"
    shutil.copytree(tiny, run)
    for name in ("last.pt", "best.pt", "metrics.csv"):  # what a kill in epoch 1 leaves out
        (run / name).unlink(missing_ok=True)
    config = tmp_path / "tiny.yaml"
    dump_config(TINY, config)
    fresh = ["train", "--dataset", str(sim_dataset), "--config", str(config), "--out", str(run),
             "--no-progress", "--cache-dir", str(tmp_path / "cache")]  # fmt: skip
    for argv in (fresh, ["train", "--out", str(run), "--resume", "--no-progress"]):
        assert voke(argv) == 2
        line = one_line_error(capsys.readouterr().err, "voke")
        assert f"rm -r {run}" in line and "before its first epoch ended" in line


def test_case7_frames_without_ground_truth_are_counted(sim_dataset, tmp_path, capsys):
    def drop_truth(header, rows):
        x = header.index("p3_x")
        for row in rows[10:15]:
            row[x] = ""
        rows[20][x] = "inf"

    dataset = _copy_dataset(sim_dataset, tmp_path / "ds", edit_rows=drop_truth)
    config = tmp_path / "tiny.yaml"
    dump_config(dataclasses.replace(TINY, max_epochs=1), config)
    argv = ["train", "--dataset", str(dataset), "--config", str(config), "--out",
            str(tmp_path / "run"), "--no-progress",
            "--cache-dir", str(tmp_path / "cache")]  # fmt: skip
    assert voke(argv) == 0
    assert "note: 6 of 240 frames" in capsys.readouterr().out


def test_case7_a_cut_last_row_does_not_validate(sim_dataset, tmp_path, capsys):
    dataset = _copy_dataset(sim_dataset, tmp_path / "ds")
    csv_path = dataset / "frames.csv"
    csv_path.write_bytes(csv_path.read_bytes()[:-3])  # the line end and two digits
    assert voke(["dataset", "validate", str(dataset), "--no-images"]) == 1
    assert "line 241: the last row has no line end" in capsys.readouterr().out
    assert voke(["dataset", "info", str(dataset)]) == 2
    assert "line 241: the last row has no line end" in one_line_error(
        capsys.readouterr().err, "voke"
    )


def test_case7_empty_file_and_no_tag_messages(tmp_path, capsys):
    empty = tmp_path / "empty.yaml"
    empty.write_text("")
    assert voke_align(["board", "--board", str(empty), "--out", str(tmp_path / "b.pdf")]) == 2
    line = one_line_error(capsys.readouterr().err, "voke-align")
    assert (
        line == f"voke-align: error: {empty}: expected a mapping for BoardConfig, got an empty file"
    )
    blank = {cam: tmp_path / f"{cam}-blank.png" for cam in ("cam0", "cam1")}
    for path in blank.values():
        cv2.imwrite(str(path), np.full((480, 640, 3), 128, np.uint8))
    argv = ["save", "--rig", RIG, "--board", BOARD, "--out", str(tmp_path / "r.yaml"),
            *_image_args(blank)]  # fmt: skip
    assert voke_align(argv) == 2
    line = one_line_error(capsys.readouterr().err, "voke-align")
    assert f"cam0 ({blank['cam0']}): no tag36h11 tag visible" in line
    assert not (tmp_path / "r.yaml").exists()


def test_case7_help_shows_percent_signs_once(capsys):
    with pytest.raises(SystemExit):
        voke(["bench-accuracy", "--help"])
    out = " ".join(capsys.readouterr().out.split())
    assert "at most 0.5 % and the maximum below 3 % of" in out and "%%" not in out


def test_case7_the_live_defaults_file_holds_the_defaults():
    path = REPO / "configs/live/default.yaml"
    listed = set(yaml.safe_load(path.read_text()))
    fields = {f.name for f in dataclasses.fields(LiveConfig)}
    assert listed == fields, f"{path} must list every LiveConfig field: {sorted(fields ^ listed)}"
    assert load_config(path, LiveConfig) == LiveConfig()
