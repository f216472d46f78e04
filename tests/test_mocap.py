"""Mocap readers: the real Qualisys C3D files, C3D written here, the QTM TSV fixtures (3D and
6DOF, published layout) and the same data as CSV, and their error messages."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from voke.data.mocap import (
    MocapError,
    load_column_map,
    read_c3d,
    read_mocap,
    read_mocap_csv,
    read_qtm_tsv,
)
from voke.geometry import T_from_xyz_rpy

FIXTURES = Path(__file__).parent / "fixtures" / "mocap"
QUALISYS = ("segment-200mbar.c3d", "segment-300mbar.c3d", "segment-400mbar.c3d")
#: The pose of the base in the fixtures' mocap frame (the generator's ground truth).
T_MOCAP_BASE = T_from_xyz_rpy([0.412, -0.137, 0.288], [0.3, -0.2, 1.1])


def test_real_qualisys_c3d_files(shared_data):
    for name in QUALISYS:
        rec = read_c3d(shared_data / "qualisys-c3d" / name)
        assert rec.marker_names == tuple(f"tip - {i}" for i in range(1, 5)) + tuple(
            f"base - {i}" for i in range(1, 5)
        )
        assert len(rec) == 600 and rec.rate_hz == 100.0 and rec.units == "m"
        assert rec.frame[0] == 1 and rec.time_s[-1] == pytest.approx(5.99)
        assert np.isfinite(rec.markers_m).all()  # these recordings have no occlusion
        # metres: the arm is about 0.1 m long
        span = np.linalg.norm(rec.markers_m[0, :4].mean(0) - rec.markers_m[0, 4:].mean(0))
        assert 0.08 < span < 0.13
        assert "X_SCREEN" in rec.axes


def test_c3d_in_millimetres_with_an_occluded_marker_and_an_event(tmp_path):
    import ezc3d

    c3d = ezc3d.c3d()
    c3d["parameters"]["POINT"]["RATE"]["value"] = [200]
    c3d["parameters"]["POINT"]["LABELS"]["value"] = ("a", "b")
    pts = np.ones((4, 2, 20))
    pts[:3] = np.arange(20)[None, None] * np.array([1.0, 2.0])[None, :, None] + 10.0
    pts[:3, 1, 7] = np.nan
    c3d["data"]["points"] = pts
    c3d.add_parameter("POINT", "UNITS", "mm")
    c3d.add_parameter("EVENT", "LABELS", ["go"])
    c3d.add_parameter("EVENT", "TIMES", np.array([[0.0], [0.025]]))
    c3d.write(str(tmp_path / "t.c3d"))
    rec = read_mocap(tmp_path / "t.c3d")
    assert rec.units == "mm" and rec.rate_hz == 200
    assert rec.markers_m[3, 0] == pytest.approx([0.013] * 3)
    assert np.isnan(rec.markers_m[7, 1]).all() and np.isfinite(rec.markers_m[6, 1]).all()
    assert rec.event("go").time_s == pytest.approx(0.025) and rec.event("go").frame == 6


def test_truncated_c3d_names_the_file_and_the_frame(shared_data, tmp_path):
    data = (shared_data / "qualisys-c3d" / QUALISYS[0]).read_bytes()
    cut = tmp_path / "cut.c3d"
    cut.write_bytes(data[:10000])
    with pytest.raises(MocapError, match=r"cut\.c3d: frame 55: the file ends after 54 of the 600"):
        read_c3d(cut)


def test_qtm_3d_tsv_fixture():
    rec = read_qtm_tsv(FIXTURES / "qtm-3d.tsv")
    assert rec.marker_names[0] == "base - 1" and len(rec.marker_names) == 8
    assert len(rec) == 12 and rec.rate_hz == 100 and rec.units == "mm"
    assert rec.time_s[3] == pytest.approx(0.03) and list(rec.frame[:2]) == [1, 2]
    assert rec.markers_m[0, 0] == pytest.approx([0.42299, -0.1099, 0.294695])
    # 'tip - 3' is written as 0.000 0.000 0.000 in frame 6: occluded, not at the origin
    assert np.isnan(rec.markers_m[5, 6]).all() and np.isfinite(rec.markers_m[5, 5]).all()
    assert list(rec.empty_frames()) == [8]
    assert rec.where(8).endswith("qtm-3d.tsv: line 22 (frame 9)")
    assert rec.event("sync").frame == 4 and rec.event("sync").time_s == pytest.approx(0.03)


def test_the_same_recording_as_csv_reads_the_same():
    tsv = read_qtm_tsv(FIXTURES / "qtm-3d.tsv")
    csv_ = read_mocap(FIXTURES / "qtm-3d.csv", load_column_map(FIXTURES / "qtm-3d-columns.yaml"))
    assert csv_.marker_names == tsv.marker_names
    assert np.array_equal(np.isnan(csv_.markers_m), np.isnan(tsv.markers_m))
    assert np.allclose(csv_.markers_m, tsv.markers_m, atol=1e-12, equal_nan=True)
    assert np.allclose(csv_.time_s, tsv.time_s) and list(csv_.frame) == list(tsv.frame)
    assert csv_.where(8).endswith("qtm-3d.csv: line 11 (frame 9)")


def test_qtm_6dof_tsv_fixture():
    rec = read_qtm_tsv(FIXTURES / "qtm-6d.tsv")
    assert rec.body_names == ("base", "tip") and rec.marker_names == ()
    assert np.allclose(rec.bodies_T[0, 0], T_MOCAP_BASE, atol=2e-6)
    R = rec.bodies_T[3, 1, :3, :3]
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-5)
    assert np.isnan(rec.bodies_T[5, 1]).all() and np.isfinite(rec.bodies_T[5, 0]).all()
    assert list(rec.empty_frames()) == [8]


def test_truncated_tsv_names_the_file_and_line(tmp_path):
    lines = (FIXTURES / "qtm-3d.tsv").read_text().splitlines()
    half = tmp_path / "half.tsv"
    half.write_text("\n".join(lines[:17] + [lines[17][:60]]) + "\n")
    with pytest.raises(MocapError, match=r"half\.tsv: line 18: expected 26 fields, got \d+"):
        read_qtm_tsv(half)
    short = tmp_path / "short.tsv"
    short.write_text("\n".join(lines[:18]) + "\n")
    with pytest.raises(MocapError, match=r"short\.tsv: line 19: the file ends after 5 of the 12"):
        read_qtm_tsv(short)


def test_truncated_csv_names_the_line_or_skips_an_unfinished_last_row(tmp_path):
    lines = (FIXTURES / "qtm-3d.csv").read_text().splitlines()
    cut = tmp_path / "cut.csv"
    cut.write_text("\n".join(lines[:-1] + [lines[-1][:40]]) + "\n")
    columns = load_column_map(FIXTURES / "qtm-3d-columns.yaml")
    with pytest.raises(MocapError, match=r"cut\.csv: line 14: expected 26 fields"):
        read_mocap_csv(cut, columns)
    assert len(read_mocap_csv(cut, columns, skip_partial_last_line=True)) == 11


def test_csv_column_map_errors(tmp_path):
    from voke.config import ConfigError

    bad = tmp_path / "map.yaml"
    bad.write_text("units: m\nheader_line: 2\nmarkers:\n  - {name: a, columns: [x, y, tip1_z]}\n")
    with pytest.raises(
        MocapError, match=r"qtm-3d\.csv: line 2: column\(s\) \['x', 'y', 'time_s'\]"
    ):
        read_mocap_csv(FIXTURES / "qtm-3d.csv", load_column_map(bad))
    bad.write_text("units: inch\nmarkers: []\n")
    with pytest.raises(ConfigError, match="units"):
        load_column_map(bad)


def test_resample_interpolates_and_keeps_gaps_missing():
    rec = read_qtm_tsv(FIXTURES / "qtm-3d.tsv")
    out = rec.resample(np.array([0.015, 0.055, 0.085, 0.2]))
    assert out.markers_m[0] == pytest.approx(0.5 * (rec.markers_m[1] + rec.markers_m[2]))
    assert np.isnan(out.markers_m[1, 6]).all() and np.isfinite(out.markers_m[1, 5]).all()
    assert np.isnan(out.markers_m[2]).all()  # next to the empty frame 9
    assert np.isnan(out.markers_m[3]).all()  # after the end
    six = read_qtm_tsv(FIXTURES / "qtm-6d.tsv").resample(np.array([0.025]))
    assert np.allclose(six.bodies_T[0, 0], T_MOCAP_BASE, atol=2e-6)
