"""Packaging and set-up: the console scripts, the extras, an idempotent `make setup`, and the
wheel: built, installed into a fresh virtual environment and run from an empty folder."""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
import time
import urllib.request
import zipfile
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
    assert any(d.startswith("rosbags") for d in extras["ros2"])  # ROS 2 bags, not a dependency
    assert not any(d.startswith("rosbags") for d in project["dependencies"])
    assert any(c.startswith("Typing :: Typed") for c in project["classifiers"])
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


# -- the wheel, installed into a fresh virtual environment ---------------------------------------

#: What a wheel is built from (copied, so that the build writes nothing into the checkout).
SOURCE_FOLDERS = ("voke", "voke_align", "configs", "web_assets")
SOURCE_FILES = ("pyproject.toml", "setup.py", "MANIFEST.in", "README.md", "LICENSE")
#: The repository's data folders and where the wheel ships them.
SHIPPED = {"configs": "voke/configs", "web_assets": "voke_align/web_assets"}
DEMO_START_S = 180.0


def _build_wheel(out: Path) -> Path:
    """Build the wheel from a copy of the checkout with setuptools' PEP 517 hook, in this
    environment (no build isolation, so nothing is downloaded)."""
    src = out / "src"
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info")
    for folder in SOURCE_FOLDERS:
        shutil.copytree(REPO / folder, src / folder, ignore=ignore)
    for name in SOURCE_FILES:
        shutil.copy2(REPO / name, src / name)
    hook = "from setuptools import build_meta; print(build_meta.build_wheel(sys.argv[1]))"
    subprocess.run(
        [sys.executable, "-c", f"import sys; {hook}", str(out / "dist")],
        cwd=src, check=True, capture_output=True, text=True,
    )  # fmt: skip
    (wheel,) = (out / "dist").glob("voke-*.whl")
    return wheel


def _make_venv(path: Path) -> Path:
    """A fresh virtual environment that sees this one's installed packages (torch, ...) through
    a .pth file, but not its editable VOKE; returns its bin folder."""
    import sysconfig

    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(path)], check=True)
    python = path / "bin" / "python"
    site = subprocess.run(
        [str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        check=True, capture_output=True, text=True,
    ).stdout.strip()  # fmt: skip
    ours = {sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]}
    Path(site, "voke-test-dependencies.pth").write_text("\n".join(sorted(ours)) + "\n")
    return path / "bin"


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """``(wheel, bin folder, empty folder)``: the wheel installed with pip, no downloads."""
    root = tmp_path_factory.mktemp("wheel")
    wheel = _build_wheel(root)
    bin_dir = _make_venv(root / "venv")
    subprocess.run(
        [sys.executable, "-m", "pip", "--python", str(bin_dir / "python"), "install", "-q",
         "--no-deps", "--no-index", "--no-build-isolation", str(wheel)],
        check=True, capture_output=True, text=True,
    )  # fmt: skip
    empty = root / "empty"
    empty.mkdir()
    return wheel, bin_dir, empty


def _run(bin_dir: Path, cwd: Path, *command: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    return subprocess.run(
        [str(bin_dir / command[0]), *command[1:]],
        cwd=cwd, env=env, check=True, capture_output=True, text=True, timeout=300,
    )  # fmt: skip


def _repo_files(folder: str) -> dict[str, bytes]:
    base = REPO / folder
    return {
        p.relative_to(base).as_posix(): p.read_bytes()
        for p in base.rglob("*")
        if p.is_file() and "__pycache__" not in p.parts
    }


@pytest.mark.slow
def test_the_wheel_ships_the_repository_configs_and_web_assets_unchanged(installed):
    wheel, _, _ = installed
    with zipfile.ZipFile(wheel) as archive:
        names = archive.namelist()
        for folder, shipped in SHIPPED.items():
            packaged = {
                n.removeprefix(f"{shipped}/"): archive.read(n)
                for n in names
                if n.startswith(f"{shipped}/")
            }
            assert packaged == _repo_files(folder), (
                f"{shipped} differs from the repository's {folder}"
            )
    top_level = {n.split("/")[0] for n in names if not n.startswith("voke-")}
    assert top_level == {"voke", "voke_align"}, "no web_assets (or other) top-level package"


@pytest.mark.slow
def test_mypy_finds_no_error_in_the_examples_against_the_installed_wheel(installed, tmp_path):
    pytest.importorskip("mypy")
    wheel, bin_dir, _ = installed
    with zipfile.ZipFile(wheel) as archive:
        assert {"voke/py.typed", "voke_align/py.typed"} <= set(archive.namelist())
    examples = sorted((REPO / "examples").glob("*.py"))
    assert len(examples) >= 2
    for example in examples:  # away from the checkout, so only the installed voke is found
        shutil.copy2(example, tmp_path / example.name)
    checked = subprocess.run(
        [sys.executable, "-m", "mypy", "--strict", "--python-executable", str(bin_dir / "python"),
         "--cache-dir", str(tmp_path / ".mypy_cache"), *(e.name for e in examples)],
        cwd=tmp_path, capture_output=True, text=True, timeout=900,
    )  # fmt: skip
    assert checked.returncode == 0, checked.stdout + checked.stderr
    assert f"no issues found in {len(examples)} source files" in checked.stdout


@pytest.mark.slow
def test_the_installed_wheel_works_from_an_empty_folder(installed):
    _, bin_dir, empty = installed
    where = _run(bin_dir, empty, "python", "-c", "import voke, voke_align; print(voke.__file__)")
    assert Path(where.stdout.strip()).is_relative_to(bin_dir.parent), "not the installed copy"
    assert (
        "wrote frame.png"
        in _run(bin_dir, empty, "voke", "sim", "frame", "--out", "frame.png").stdout
    )
    nets = _run(bin_dir, empty, "voke", "nets", "--output-size", "6").stdout
    assert "vgg_s_bn" in nets and "efficientnet_v2_m" in nets
    board = _run(bin_dir, empty, "voke-align", "board", "--out", "sheet.pdf").stdout
    assert "board 'base'" in board
    assert (empty / "frame.png").stat().st_size > 10_000
    assert (empty / "sheet.pdf").read_bytes().startswith(b"%PDF")
    listing = _run(bin_dir, empty, "voke", "configs", "list").stdout
    assert str(bin_dir.parent) in listing and "waxcast-stripes" in listing


def _wait_for_url(log: Path, server: subprocess.Popen) -> str:
    """The URL that ``voke-align serve`` prints once it serves."""
    deadline = time.monotonic() + DEMO_START_S
    while time.monotonic() < deadline:
        found = re.search(r"VOKE web app on (http://127\.0\.0\.1:\d+)", log.read_text())
        if found:
            return found.group(1)
        assert server.poll() is None, f"serve exited early: {log.read_text()[-2000:]}"
        time.sleep(0.5)
    raise AssertionError(f"serve did not start in {DEMO_START_S} s: {log.read_text()[-2000:]}")


@pytest.mark.slow
def test_the_installed_wheel_serves_the_demo_page_from_an_empty_folder(installed):
    _, bin_dir, empty = installed
    log = empty / "serve.log"
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    with log.open("w") as out:
        server = subprocess.Popen(
            [str(bin_dir / "voke-align"), "serve", "--demo", "--demo-frames", "20",
             "--demo-minutes", "0.001", "--rate", "5", "--image-rate", "2", "--port", "0",
             "--backend", "torch"],
            cwd=empty, env=env, stdout=out, stderr=subprocess.STDOUT,
        )  # fmt: skip
    try:
        url = _wait_for_url(log, server)
        with urllib.request.urlopen(url, timeout=30) as response:
            page = response.read().decode()
        assert response.status == 200 and "<html" in page.lower()
        assert (empty / ".cache" / "demo" / "reference.yaml").is_file()
    finally:
        server.send_signal(signal.SIGINT)
        try:
            server.wait(timeout=30)
        except subprocess.TimeoutExpired:
            server.kill()
            server.wait()
