"""Virtual ring frames and the per-frame PCC fit: rigid fits, the QTM fixtures (3D, CSV, 6DOF)
against the generator's ground truth, given layouts and a fixed mocap-to-base transform, and the
marker config's errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from voke.config import ConfigError, config_from_dict, load_robot
from voke.data.mocap import MocapError, load_column_map, read_mocap, read_qtm_tsv
from voke.data.rings import MarkerConfig, RingModel, fit_rigid, fit_sections, load_markers
from voke.geometry import T_from_xyz_rpy, invert_T, make_T, transform_points

FIXTURES = Path(__file__).parent / "fixtures" / "mocap"
CONFIGS = Path(__file__).parents[1] / "configs"
ROBOT = load_robot(CONFIGS / "robots" / "segment-arm.yaml")
MARKERS = load_markers(CONFIGS / "markers" / "segment-arm.yaml")
#: The generator's ground truth for the qtm-* fixtures.
T_MOCAP_BASE = T_from_xyz_rpy([0.412, -0.137, 0.288], [0.3, -0.2, 1.1])
KAPPA = np.concatenate([[0, 0, 0], np.linspace(0.5, 4.0, 9)])
PHI = np.radians(-60.0)
LENGTH = 0.104


@settings(max_examples=25, deadline=None)
@given(
    rotvec=st.lists(st.floats(-3, 3), min_size=3, max_size=3),
    shift=st.lists(st.floats(-1, 1), min_size=3, max_size=3),
    hidden=st.integers(0, 4),
)
def test_fit_rigid_recovers_a_transform_with_a_hidden_marker(rotvec, shift, hidden):
    layout = np.array([[0.03, 0, 0], [0, 0.025, 0], [-0.03, 0.002, 0.001], [0.004, -0.02, 0.0]])
    T = make_T(Rotation.from_rotvec(rotvec).as_matrix(), shift)
    observed = transform_points(T, layout)[None].copy()
    if hidden < 4:
        observed[0, hidden] = np.nan
    T_fit, rms = fit_rigid(layout, observed)
    assert np.allclose(T_fit[0], T, atol=1e-9) and rms[0] < 1e-9
    observed[0, (hidden + 1) % 4] = np.nan
    if hidden < 4:  # only two markers left: no frame
        assert np.isnan(fit_rigid(layout, observed)[0]).all()


def _fit(rec, markers=MARKERS):
    model = RingModel.build(rec, markers, "markers/segment-arm.yaml")
    return model, fit_sections(model.frames(rec), ROBOT)


def test_tsv_fixture_fit_matches_the_ground_truth():
    rec = read_qtm_tsv(FIXTURES / "qtm-3d.tsv")
    model, fit = _fit(rec)
    assert model.reference_index == 0
    ok = fit.valid
    assert list(np.flatnonzero(~ok)) == [8]  # the frame with every marker missing
    assert np.allclose(fit.kappa[ok, 0], KAPPA[ok], atol=0.02)
    assert np.allclose(fit.length[ok, 0], LENGTH, atol=2e-5)
    assert fit.end_error_m[ok].max() < 1e-5  # exact PCC data, micrometre rounding
    # the bending plane is fixed (phi constant up to the base ring's own x axis)
    bent = ok & (KAPPA > 0)
    assert np.ptp(fit.phi[bent, 0]) < 0.02
    # the key point is the tip ring's centre: at the PCC end, whatever the base's z rotation
    truth_z = np.sin(KAPPA * LENGTH) / np.where(KAPPA > 0, KAPPA, 1)
    truth_z[KAPPA == 0] = LENGTH
    assert np.allclose(fit.keypoints[ok, 0, 2], truth_z[ok], atol=2e-6)


def test_tsv_and_csv_of_the_same_data_give_the_same_key_points():
    tsv = read_qtm_tsv(FIXTURES / "qtm-3d.tsv")
    csv_ = read_mocap(FIXTURES / "qtm-3d.csv", load_column_map(FIXTURES / "qtm-3d-columns.yaml"))
    _, fit_tsv = _fit(tsv)
    _, fit_csv = _fit(csv_)
    assert np.array_equal(np.isnan(fit_tsv.keypoints), np.isnan(fit_csv.keypoints))
    assert np.allclose(fit_tsv.keypoints, fit_csv.keypoints, atol=1e-12, equal_nan=True)
    # phi is undefined when straight: compare the wrap-free bending components and the lengths
    from voke.shapes.pcc import pcc_to_kxy

    kxy = [pcc_to_kxy(f.kappa, f.phi) for f in (fit_tsv, fit_csv)]
    assert np.allclose(kxy[0], kxy[1], atol=1e-9, equal_nan=True)
    assert np.allclose(fit_tsv.length, fit_csv.length, atol=1e-12, equal_nan=True)


def test_6dof_bodies_give_the_same_shape_as_the_marker_rings():
    rec = read_qtm_tsv(FIXTURES / "qtm-6d.tsv")
    markers = config_from_dict(
        {"name": "bodies", "base": {"body": "base"}, "ends": [{"body": "tip"}]}, MarkerConfig
    )
    model, fit = _fit(rec, markers)
    ok = fit.valid
    assert list(np.flatnonzero(~ok)) == [5, 8]  # tip body lost in frame 6, nothing in frame 9
    assert np.allclose(fit.kappa[ok, 0], KAPPA[ok], atol=0.02)
    bent = ok & (KAPPA > 0)
    # the base body is the true base frame, so here phi is the true bending plane
    assert np.allclose(fit.phi[bent, 0], PHI, atol=0.01)


def test_given_layouts_and_a_fixed_mocap_to_base_transform():
    """With T_base_mocap and the tip ring's layout given, no reference sample is needed and the
    key points are the generator's exactly."""
    ang = np.radians([0, 85, 180, 265])
    tip_layout = np.column_stack([0.018 * np.cos(ang), 0.018 * np.sin(ang), np.zeros(4)])
    markers = config_from_dict(
        {
            "name": "given",
            "T_base_mocap": invert_T(T_MOCAP_BASE).tolist(),
            "ends": [
                {"markers": [f"tip - {i}" for i in range(1, 5)], "layout_m": tip_layout.tolist()}
            ],
        },
        MarkerConfig,
    )
    model, fit = _fit(read_qtm_tsv(FIXTURES / "qtm-3d.tsv"), markers)
    assert model.reference_index is None
    ok = fit.valid
    from voke.shapes.pcc import pcc_forward

    for f in np.flatnonzero(ok):
        tip = pcc_forward([KAPPA[f]], [PHI], [LENGTH])[0, :3, 3]
        assert np.allclose(fit.keypoints[f, 0], tip, atol=3e-6)
        assert fit.kappa[f, 0] == pytest.approx(KAPPA[f], abs=0.01)


def test_marker_config_errors():
    rec = read_qtm_tsv(FIXTURES / "qtm-3d.tsv")
    wrong = config_from_dict(
        {"name": "x", "base": {"markers": ["base - 1", "base - 2", "base - 3"]},
         "ends": [{"markers": ["tip - 1", "tip - 2", "tip - 5"]}]},
        MarkerConfig,
    )  # fmt: skip
    with pytest.raises(
        MocapError, match=r"qtm-3d\.tsv: marker\(s\) \['tip - 5'\] named in m\.yaml"
    ):
        RingModel.build(rec, wrong, "m.yaml")
    with pytest.raises(ConfigError, match="at least 3 markers"):
        config_from_dict({"name": "x", "ends": [{"markers": ["a", "b"]}], "base": {"body": "b"}},
                         MarkerConfig)  # fmt: skip
    with pytest.raises(ConfigError, match="base ring or T_base_mocap"):
        config_from_dict({"name": "x", "ends": [{"body": "t"}]}, MarkerConfig)
    sopra = load_robot(Path(__file__).parents[1] / "configs" / "robots" / "sopra.yaml")
    with pytest.raises(ConfigError, match="has 2 section\\(s\\), the marker config 'segment-arm'"):
        MARKERS.check_robot(sopra, "m.yaml")


def test_no_complete_sample_for_the_layouts(tmp_path):
    lines = (FIXTURES / "qtm-3d.tsv").read_text().splitlines()
    # hide 'base - 2' (columns 6-8) in every frame
    rows = [r.split("\t") for r in lines[13:]]
    for r in rows:
        r[5:8] = ["", "", ""]
    path = tmp_path / "hidden.tsv"
    path.write_text("\n".join(lines[:13] + ["\t".join(r) for r in rows]) + "\n")
    with pytest.raises(MocapError, match=r"hidden\.tsv: no sample shows every marker"):
        RingModel.build(read_qtm_tsv(path), MARKERS, "m.yaml")
