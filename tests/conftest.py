"""Shared fixtures: configs from configs/, the simulated rig, a small simulated dataset, and the
real reference data in ../shared/data (tests that need it skip with a reason when it is absent)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")

REPO = Path(__file__).resolve().parents[1]
CONFIGS = REPO / "configs"
SHARED_DATA = REPO.parent / "shared" / "data"


@pytest.fixture(scope="session")
def repo_root() -> Path:
    return REPO


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """``../shared/data``; skips the test when the folder is missing."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"reference data folder {SHARED_DATA} is missing")
    return SHARED_DATA


@pytest.fixture(scope="session")
def robot():
    from voke.config import load_robot

    return load_robot(CONFIGS / "robots" / "waxcast-stripes.yaml")


@pytest.fixture(scope="session")
def rig():
    from voke.config import load_rig

    return load_rig(CONFIGS / "rigs" / "sim.yaml")


@pytest.fixture(scope="session")
def board():
    from voke.config import load_board

    return load_board(CONFIGS / "boards" / "base.yaml")


@pytest.fixture(scope="session")
def sim_rig(robot, rig, board):
    """One simulated rig for the whole session (renderers are costly to create).

    Tests that move cameras must put them back (``sim_rig.reset_cameras()``).
    """
    from voke.sim.rig import SimRig

    sim = SimRig(robot, rig, board)
    yield sim
    sim.close()


@pytest.fixture(scope="session")
def sim_dataset(tmp_path_factory, robot, rig, board) -> Path:
    """A 240-frame simulated WaxCast-with-stripes dataset (8 s at 30 Hz), shared by all tests.

    Read it, never write into it.
    """
    from voke.sim.dataset import write_sim_dataset

    out = tmp_path_factory.mktemp("sim") / "waxcast-240"
    return write_sim_dataset(out, robot, rig, board, n_frames=240, progress=False)
