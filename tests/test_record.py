"""``voke record``: the end-to-end run (simulated rig recorded with its ground truth standing in
for mocap on an offset clock, imported with motion sync), crash safety of a killed recorder,
dropped-frame counting and the Qualisys adapter's packet conversion."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from voke.cli import main
from voke.data.dataset import read_dataset, validate_dataset
from voke.record import count_dropped, read_session, sample_from_qtm_packet

REPO = Path(__file__).resolve().parents[1]
FIXTURES = Path(__file__).parent / "fixtures" / "mocap"
ROBOT = str(FIXTURES / "sopra-brisk.yaml")
RIG = str(FIXTURES / "sim-small-rig.yaml")
OFFSET_S = 0.737  # the simulated mocap clock runs this far ahead of the recorder's


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    root = tmp_path_factory.mktemp("record") / "session"
    args = ["record", "--source", "sim", "--robot", ROBOT, "--rig", RIG, "--frames", "90"]
    assert main([*args, "--sim-mocap-offset", str(OFFSET_S), "--out", str(root)]) == 0
    return root


def test_the_session_folder(session, capsys):
    s = read_session(session)
    assert len(s) == 90 and s.meta.complete and s.meta.frames == 90
    assert s.meta.dropped == 0 and s.meta.mocap == "mocap.csv" and s.meta.markers
    assert np.allclose(np.diff(s.time_s), 1 / 30)
    assert s.meta.mocap_samples == 297  # 100 Hz up to the last frame at 89/30 s
    img = cv2.imread(str(session / s.images["cam1"][5]))
    assert img.shape == (240, 320, 3)


def test_record_then_import_recovers_the_clock_offset_within_a_frame(session, tmp_path):
    from voke.config import load_robot
    from voke.shapes.pcc import pcc_from_kxy
    from voke.shapes.points import keypoint_errors_m, keypoints_from_pcc
    from voke.sim.motion import motion_kxy

    out = tmp_path / "ds"
    assert main(["dataset", "import", "--session", str(session), "--sync", "motion",
                 "--max-offset", "2", "--out", str(out)]) == 0  # fmt: skip
    report = json.loads((out / "import" / "report.json").read_text())
    sync = report["sync"]
    assert sync["method"] == "motion"
    assert abs(sync["offset_s"] - OFFSET_S) < 1 / 30  # within one camera frame
    assert 0 < sync["uncertainty_s"] < 1 / 30
    assert (out / "import" / "sync.png").is_file()
    assert validate_dataset(out) == []
    ds = read_dataset(out)
    assert len(ds) == 90 - report["frames_outside_mocap"] >= 60
    # the key points are the simulator's ground truth at the frame's time
    robot = load_robot(ROBOT)
    truth = np.array(
        [keypoints_from_pcc(robot, *pcc_from_kxy(motion_kxy(robot, t))) for t in ds.time_s]
    )
    err_mm = 1e3 * keypoint_errors_m(ds.keypoints, truth)
    assert np.median(err_mm) < 2.0 and err_mm.max() < 8.0
    assert report["fit"]["residual_max_mm"] < 0.01  # the simulated robot is exactly PCC
    # fitted lengths: the true ones, up to the linear interpolation between mocap samples
    assert np.allclose(ds.pcc[:, :, 2], robot.sections_m, atol=1e-4)


def test_import_by_arrival_timestamps_is_exact(session, tmp_path, capsys):
    out = tmp_path / "ts"
    assert main(["dataset", "import", "--session", str(session), "--out", str(out)]) == 0
    assert "offset +737.0 ms +- 0.0 ms (timestamps)" in capsys.readouterr().out


def test_a_killed_recorder_leaves_every_written_frame_readable(tmp_path):
    root = tmp_path / "killed"
    cmd = [sys.executable, "-m", "voke", "record", "--source", "sim", "--robot", ROBOT,
           "--rig", RIG, "--frames", "100000", "--out", str(root)]  # fmt: skip
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    proc = subprocess.Popen(cmd, cwd=REPO, env=env, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 60
        frames_csv = root / "frames.csv"
        while time.monotonic() < deadline:
            if frames_csv.is_file() and frames_csv.read_text().count("\n") > 12:
                break
            time.sleep(0.1)
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.wait(10)
    s = read_session(root)
    assert not s.meta.complete  # never closed
    assert len(s) >= 12
    for cam in s.meta.cameras:
        for rel in s.images[cam]:
            assert cv2.imread(str(root / rel)) is not None
    out = tmp_path / "ds"
    assert main(["dataset", "import", "--session", str(root), "--out", str(out)]) == 0
    assert validate_dataset(out) == []


def test_an_unfinished_last_row_is_skipped_with_a_note(session, tmp_path):
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(session, copy)
    with (copy / "frames.csv").open("a") as fh:
        fh.write("90,3.0,17")
    s = read_session(copy)
    assert len(s) == 90
    assert s.notes and "frames.csv: line 92: skipped the unfinished last frame" in s.notes[0]


def test_count_dropped():
    t = np.array([0, 1, 2, 4, 5, 8]) / 30
    assert count_dropped(t, 30.0) == 3
    assert count_dropped(t[:3], 30.0) == 0


def test_qtm_packets_convert_to_samples():
    """The qtm-rt packet API (framenumber, timestamp in us, get_3d_markers, get_6d), mm."""
    marker = SimpleNamespace
    packet = SimpleNamespace(
        framenumber=42,
        timestamp=1_500_000,
        get_3d_markers=lambda: (
            None,
            [marker(x=10.0, y=20.0, z=30.0), marker(x=np.nan, y=np.nan, z=np.nan)],
        ),  # fmt: skip
    )
    s = sample_from_qtm_packet(packet, host_time_s=9.5, component="3d", n_markers=2, n_bodies=0)
    assert s.frame == 42 and s.time_s == 1.5 and s.host_time_s == 9.5
    assert s.markers_m[0] == pytest.approx([0.01, 0.02, 0.03]) and np.isnan(s.markers_m[1]).all()
    R = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1.0]])
    body = (SimpleNamespace(x=1.0, y=2.0, z=3.0), SimpleNamespace(matrix=tuple(R.T.ravel())))
    lost = (SimpleNamespace(x=np.nan, y=np.nan, z=np.nan), SimpleNamespace(matrix=(np.nan,) * 9))
    packet6 = SimpleNamespace(framenumber=1, timestamp=0, get_6d=lambda: (None, [body, lost]))
    s6 = sample_from_qtm_packet(packet6, 0.0, "6d", n_markers=0, n_bodies=2)
    assert np.allclose(s6.bodies_T[0, :3, :3], R) and s6.bodies_T[0, :3, 3] == pytest.approx(
        [0.001, 0.002, 0.003]
    )
    assert np.isnan(s6.bodies_T[1]).all()


def test_qtm_without_the_extra_is_a_clear_error(tmp_path, capsys):
    pytest.importorskip("voke.sources")
    try:
        import qtm_rt  # noqa: F401

        pytest.skip("qtm-rt is installed; this checks the message without it")
    except ImportError:
        pass
    args = ["record", "--source", "sim", "--robot", ROBOT, "--rig", RIG, "--frames", "1"]
    assert main([*args, "--qtm", "127.0.0.1", "--out", str(tmp_path / "s")]) == 2
    assert "pip install 'voke[qualisys]'" in capsys.readouterr().err
