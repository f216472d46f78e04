"""Packaging and set-up: the console scripts, the extras, and an idempotent `make setup`."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import tomllib

REPO = Path(__file__).resolve().parents[1]


def test_pyproject_declares_scripts_and_extras():
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    assert project["scripts"] == {"voke": "voke.cli:main", "voke-align": "voke_align.cli:main"}
    extras = project["optional-dependencies"]
    assert any(d.startswith("pyrealsense2") for d in extras["realsense"])
    assert any(d.startswith("qtm-rt") for d in extras["qualisys"])
    assert "dev" in extras
    assert "torch>=2.4" in project["dependencies"], "the package keeps torch's range open"


def test_voke_help_is_fast_to_import():
    # `voke --help` must not import the heavy modules
    code = (
        "import sys, voke.cli; voke.cli.build_parser(); "
        "heavy = {'torch', 'mujoco', 'viser', 'cv2', 'pyrealsense2'} & set(sys.modules); "
        "print(sorted(heavy))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


@pytest.mark.skipif(shutil.which("make") is None, reason="make is not installed")
def test_make_setup_is_idempotent():
    stamp = REPO / ".venv" / ".voke-installed"
    if not stamp.exists():
        pytest.skip("the project was not installed with `make setup`")
    # -q: exit 0 when the install step is up to date, i.e. a second `make setup` installs nothing
    result = subprocess.run(
        ["make", "-q", "-C", str(REPO), ".venv/.voke-installed"], capture_output=True
    )
    assert result.returncode == 0
    dry = subprocess.run(["make", "-n", "-C", str(REPO), "setup"], capture_output=True, text=True)
    assert "pip install" not in dry.stdout
