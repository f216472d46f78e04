"""Recordings survive how commands are stopped, and bad targets are refused before the work
(issue 26, cases 11 and 14).

``voke live`` and ``voke record`` run as real processes that are sent SIGTERM (what systemd,
``docker stop`` and ROS 2 launch send): every recording is then complete, readable and in
place, with no hidden ``.partial`` left. A bad sink target (a folder, a missing folder, two
sinks on one file) is one ``voke: error: --sink ...`` line with exit status 2 before the run is
even loaded, and nothing is written.
"""

from __future__ import annotations

import contextlib

with contextlib.suppress(ImportError):
    # see test_train.py: triton must be loaded before any fixture renders
    import triton  # noqa: F401

import csv
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml
from test_train import tiny_run

from voke.cli import main
from voke.live.sinks.mcap import read_mcap

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def tiny(tmp_path_factory, sim_dataset):
    return tiny_run(tmp_path_factory, sim_dataset)


def _one_error_line(capsys, *parts: str) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("voke: error: "), err
    for part in parts:
        assert part in err, err
    return err


# -- bad targets: one line, exit 2, nothing written, before the run is loaded -----------------


def test_bad_sink_targets_are_refused_before_the_run_is_loaded(tmp_path, capsys):
    no_run = str(tmp_path / "no-such-run")  # the sinks are checked first: the run is never read
    folder = tmp_path / "out"
    folder.mkdir()
    rec = tmp_path / "rec.csv"
    cases = [
        ([f"csv:{folder}", "--overwrite"], [f"--sink csv:{folder}", "is a folder"]),
        ([f"csv:{tmp_path / 'nope' / 'r.csv'}"], ["--sink csv:", "nope does not exist"]),
        ([f"csv:{rec}", "--sink", f"mcap:{rec}"], [f"--sink mcap:{rec}", "the same target"]),
        ([f"mcap:{rec}", "--sink", f"mcap:{rec}"], ["the same target"]),
    ]
    for sinks, parts in cases:
        assert main(["live", "--run", no_run, "--source", "sim", "--sink", *sinks]) == 2
        _one_error_line(capsys, *parts)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"] and not any(folder.iterdir())


def test_record_mcap_names_its_out_flag_and_writes_nothing(tmp_path, capsys):
    folder = tmp_path / "out"
    folder.mkdir()
    base = ["record", "--source", "sim", "--robot", "waxcast-stripes", "--rig", "sim",
            "--frames", "2", "--format", "mcap", "--out"]  # fmt: skip
    assert main([*base, str(folder)]) == 2
    _one_error_line(capsys, f"--out {folder}", "is a folder")
    assert main([*base, str(tmp_path / "nope" / "r.mcap")]) == 2
    _one_error_line(capsys, "--out ", "nope does not exist")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"] and not any(folder.iterdir())


# -- SIGTERM: every recording finished and in place ------------------------------------------


def _start(*argv: str, cwd: Path) -> subprocess.Popen:
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    return subprocess.Popen(
        [sys.executable, "-m", "voke", *argv],
        cwd=cwd,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _wait_until(condition, proc: subprocess.Popen, timeout_s: float = 240.0) -> None:
    """Wait until ``condition()`` holds while ``proc`` runs (a bound on a hang, not a timing)."""
    deadline = time.monotonic() + timeout_s
    while not condition():
        if proc.poll() is not None:
            out, err = proc.communicate()
            pytest.fail(f"the command ended early with status {proc.returncode}: {err[-2000:]}")
        if time.monotonic() > deadline:
            proc.kill()
            pytest.fail(f"no progress within {timeout_s} s: {proc.communicate()[1][-2000:]}")
        time.sleep(0.2)


def _terminate(proc: subprocess.Popen) -> tuple[int, str]:
    proc.send_signal(signal.SIGTERM)
    try:
        _, err = proc.communicate(timeout=120)
    except subprocess.TimeoutExpired:
        proc.kill()
        pytest.fail("the command did not end within 120 s of SIGTERM")
    return proc.returncode, err


def _rows(path: Path) -> int:
    """Data rows of a CSV recording being written (0 before its header)."""
    if not path.exists():
        return 0
    return max(0, len(path.read_text().splitlines()) - 1)


def _complete_mcap(path: Path) -> list:
    """Every message of a finished MCAP file (its summary, written last, must be there)."""
    from mcap.reader import make_reader

    with path.open("rb") as fh:
        assert make_reader(fh).get_summary() is not None, f"{path}: not finished"
    return read_mcap(path)


def test_sigterm_to_voke_live_leaves_finished_mcap_and_csv(tiny, tmp_path):
    out_mcap, out_csv = tmp_path / "live.mcap", tmp_path / "live.csv"
    proc = _start("live", "--run", str(tiny), "--source", "sim", "--backend", "torch",
                  "--sink", f"mcap:{out_mcap}", "--sink", f"csv:{out_csv}", cwd=tmp_path)  # fmt: skip
    _wait_until(lambda: _rows(tmp_path / ".live.csv.partial") >= 3, proc)
    status, err = _terminate(proc)
    assert status == 130 and err.strip().splitlines()[-1] == "voke: interrupted", err[-2000:]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["live.csv", "live.mcap"]  # no partial
    with out_csv.open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    estimates = [m for topic, *_, m in _complete_mcap(out_mcap) if topic == "/voke/estimate"]
    assert len(rows) >= 3
    assert [m["seq"] for m in estimates] == [int(r["seq"]) for r in rows]  # every estimate, both


@pytest.mark.parametrize("fmt", ["mcap", "session"])
def test_sigterm_to_voke_record_finishes_the_recording(tmp_path, fmt):
    out = tmp_path / ("rec.mcap" if fmt == "mcap" else "session")
    proc = _start("record", "--source", "sim", "--robot", "waxcast-stripes", "--rig", "sim",
                  "--format", fmt, "--out", str(out), cwd=tmp_path)  # fmt: skip
    if fmt == "mcap":  # the first chunk of images reached the disk
        partial = tmp_path / ".rec.mcap.partial"
        _wait_until(lambda: partial.exists() and partial.stat().st_size > 0, proc)
    else:
        _wait_until(lambda: _rows(out / "frames.csv") >= 3, proc)
    status, err = _terminate(proc)
    assert status == 0, err[-2000:]  # as after Ctrl-C: the recorder stops and reports
    assert sorted(p.name for p in tmp_path.iterdir()) == [out.name]  # no partial
    if fmt == "mcap":
        messages = _complete_mcap(out)
        images = [m for topic, *_, m in messages if topic == "/cam0/image"]
        assert len(images) >= 1
        assert len(images) == len([m for topic, *_, m in messages if topic == "/cam1/image"])
    else:
        meta = yaml.safe_load((out / "session.yaml").read_text())
        assert meta["complete"] is True and meta["frames"] == _rows(out / "frames.csv") >= 3
