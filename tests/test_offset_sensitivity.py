"""Camera-offset sensitivity: re-rendered frames with a moved camera, and the tolerance."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from test_train import tiny_run

from voke.offset_sensitivity import (
    OffsetRow,
    camera_motion,
    camera_offset_sweep,
    read_offset_tolerance,
    tolerance_from_curve,
    tolerances,
)


def test_tolerance_is_where_the_growth_crosses_ten_percent():
    # 0 % at 0, 4 % at 1 mm, 16 % at 2 mm: +10 % is crossed halfway between 1 and 2
    assert tolerance_from_curve([1.0, 2.0, 5.0], [0.04, 0.16, 0.5]) == pytest.approx(1.5)
    assert tolerance_from_curve([1.0], [0.2]) == pytest.approx(0.5)  # from the baseline
    assert tolerance_from_curve([1.0, 2.0], [0.01, 0.02]) == math.inf
    rows = [OffsetRow("none", "-", 0, 10, 12, 0)]
    rows += [OffsetRow("translation", a, m, 0, 0, g) for a, g in (("x", 20), ("y", 5)) for m in [1]]
    rows += [OffsetRow("rotation", "z", 0.1, 0, 0, 40)]
    limits = tolerances(rows)
    assert limits["translation_mm"] == pytest.approx(0.5)  # the worst axis, x
    assert limits["axes"]["translation"]["y"] == math.inf
    assert limits["rotation_deg"] == pytest.approx(0.025)


def test_camera_motion_is_along_or_about_one_camera_axis():
    t, r = camera_motion("translation", "y", 2.0)
    assert np.allclose(t, [0, 0.002, 0]) and not r.any()
    t, r = camera_motion("rotation", "z", 0.5)
    assert np.allclose(r, [0, 0, math.radians(0.5)]) and not t.any()


def test_sweep_rerenders_with_the_camera_moved(tmp_path_factory, sim_dataset, board, tmp_path):
    run = tiny_run(tmp_path_factory, sim_dataset)
    rows, limits, out = camera_offset_sweep(
        run,
        board,
        camera="cam1",
        frames=2,
        translations_mm=(30.0,),
        rotations_deg=(5.0,),
        out_dir=tmp_path / "offsets",
        progress=False,
    )
    assert len(rows) == 1 + 3 * 2 and rows[0].kind == "none" and rows[0].growth_pct == 0
    baseline = rows[0].tip_mean_mm
    assert baseline > 0
    # a 30 mm move or a 5 degree turn changes what the network sees, so its estimate
    moved = [r for r in rows if r.magnitude in (30.0, 5.0)]
    assert all(r.tip_mean_mm != pytest.approx(baseline, abs=1e-9) for r in moved)
    for r in rows[1:]:
        assert r.growth_pct == pytest.approx(100 * (r.tip_mean_mm / baseline - 1))
    saved = json.loads((out / "camera-offset.json").read_text())
    assert saved["camera"] == "cam1" and saved["n_frames"] == 2
    assert saved["tolerance_mm"] == limits["translation_mm"]
    assert (out / "camera-offset.png").stat().st_size > 10_000
    assert "| translation | x | 30 mm |" in (out / "camera-offset.md").read_text()
    with pytest.raises(ValueError, match="unknown camera"):
        camera_offset_sweep(run, board, camera="cam7", frames=1, out_dir=tmp_path / "x")


def test_read_offset_tolerance(tmp_path):
    assert read_offset_tolerance(tmp_path) is None
    (tmp_path / "robustness").mkdir()
    path = tmp_path / "robustness" / "camera-offset.json"
    path.write_text(json.dumps({"tolerance_mm": 1.25, "tolerance_deg": 0.08}))
    assert read_offset_tolerance(tmp_path) == (1.25, 0.08, path)
    path.write_text(json.dumps({"tolerance_mm": "Infinity", "tolerance_deg": 0.08}))
    assert read_offset_tolerance(tmp_path) is None
    path.write_text("{}")
    with pytest.raises(ValueError, match="camera-offset.json: not a camera-offset result"):
        read_offset_tolerance(tmp_path)
