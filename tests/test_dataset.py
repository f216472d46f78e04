"""Dataset format v1: writing, reading, validation (every problem, naming the row), and the
``voke sim dataset`` / ``voke dataset validate`` commands."""

from __future__ import annotations

import csv
import shutil

import numpy as np
import pytest

from voke.cli import main
from voke.data.dataset import (
    DatasetError,
    DatasetMeta,
    DatasetWriter,
    read_dataset,
    read_meta,
    validate_dataset,
)
from voke.shapes.points import keypoints_from_pcc


def test_sim_dataset_is_valid_and_consistent(sim_dataset, robot):
    assert validate_dataset(sim_dataset) == []
    ds = read_dataset(sim_dataset)
    assert len(ds) == 240 and ds.meta.cameras == ("cam0", "cam1")
    assert ds.meta.format == "voke-dataset/1" and ds.meta.rate_hz == 30.0
    assert ds.meta.robot == robot and ds.meta.rig is not None
    assert np.allclose(np.diff(ds.time_s), 1 / 30)
    assert ds.keypoints.shape == (240, 3, 3) and np.isfinite(ds.keypoints).all()
    assert ds.pcc.shape == (240, 3, 2)
    i = 123
    kp = keypoints_from_pcc(robot, ds.pcc[i, :, 0], ds.pcc[i, :, 1])
    assert np.allclose(kp, ds.keypoints[i], atol=1e-9)
    assert ds.load_image("cam1", i).shape == (480, 640, 3)
    with (sim_dataset / "frames.csv").open() as fh:
        header = next(csv.reader(fh))
    assert header[:7] == ["frame", "time_s", "cam0", "cam1", "p1_x", "p1_y", "p1_z"]
    assert header[-6:] == ["s1_kappa", "s1_phi", "s2_kappa", "s2_phi", "s3_kappa", "s3_phi"]


def _copy(sim_dataset, tmp_path, n_rows=20):
    """A small copy of the session dataset that a test may damage."""
    out = tmp_path / "copy"
    out.mkdir()
    shutil.copy(sim_dataset / "dataset.yaml", out / "dataset.yaml")
    with (sim_dataset / "frames.csv").open() as fh:
        rows = list(csv.reader(fh))[: n_rows + 1]
    with (out / "frames.csv").open("w", newline="") as fh:
        csv.writer(fh).writerows(rows)
    for row in rows[1:]:
        for rel in row[2:4]:
            (out / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy(sim_dataset / rel, out / rel)
    return out, rows


def test_validation_reports_every_problem_with_its_row(sim_dataset, tmp_path):
    out, rows = _copy(sim_dataset, tmp_path)
    assert validate_dataset(out) == []
    (out / rows[3][3]).unlink()  # frame 2's cam1 image
    rows[6][6] = "nan"  # frame 5: p1_z not finite
    rows[9][5] = "abc"  # frame 8: p1_y not a number
    rows[12] = rows[12][:-2]  # frame 11: short row
    (out / rows[15][2]).write_bytes(b"not a png")  # frame 14: undecodable image
    with (out / "frames.csv").open("w", newline="") as fh:
        csv.writer(fh).writerows(rows)
    problems = validate_dataset(out)
    text = "\n".join(problems)
    assert len(problems) == 5, text
    assert "line 4 (frame 2): cam1: image 'images/cam1/000002.png' not found" in text
    assert "line 7 (frame 5): p1_z: expected a finite number" in text
    assert "line 10 (frame 8): p1_y" in text
    assert "line 13: expected 19 fields, got 17" in text
    assert "line 16 (frame 14): cam0" in text and "cannot be decoded" in text
    with pytest.raises(DatasetError, match="line 13"):
        read_dataset(out)


def test_missing_ground_truth_is_empty_not_zero(tmp_path, robot):
    meta = DatasetMeta("tiny", robot, ("cam0", "cam1"), (64, 48), robot.keypoint_names, 10.0)
    img = np.zeros((48, 64, 3), dtype=np.uint8)
    kp = np.array([[0.0, 0.0, 0.11], [np.nan, np.nan, np.nan], [0.01, 0.0, 0.33]])
    with DatasetWriter(
        tmp_path / "tiny", meta, pcc_sections=3, with_split=True, extra_columns=["note"]
    ) as w:
        w.add({"cam0": img, "cam1": img}, 0.0, kp, split="train", extra={"note": "first"})
        w.add({"cam0": img, "cam1": img}, 0.1, None, split="test")
    text = (tmp_path / "tiny" / "frames.csv").read_text().splitlines()
    assert text[1].split(",")[7:10] == ["", "", ""], "occluded marker -> empty cells"
    ds = read_dataset(tmp_path / "tiny")
    assert np.isnan(ds.keypoints[0, 1]).all() and ds.keypoints[0, 0, 2] == 0.11
    assert np.isnan(ds.pcc).all() and list(ds.split) == ["train", "test"]
    assert ds.extra == {"note": ["first", ""]}
    assert validate_dataset(tmp_path / "tiny") == []
    assert read_meta(tmp_path / "tiny") == meta
    with pytest.raises(DatasetError, match="not empty"):
        DatasetWriter(tmp_path / "tiny", meta)
    with (
        pytest.raises(DatasetError, match="expected a 64x48 image"),
        DatasetWriter(tmp_path / "other", meta) as w,
    ):
        w.add({"cam0": img, "cam1": img[:10]}, 0.0)


def test_bad_dataset_yaml_is_reported(sim_dataset, tmp_path):
    out, _ = _copy(sim_dataset, tmp_path, n_rows=2)
    text = (out / "dataset.yaml").read_text().replace("rate_hz:", "rate:")
    (out / "dataset.yaml").write_text(text)
    problems = validate_dataset(out)
    assert len(problems) == 1 and "dataset.yaml" in problems[0] and "rate" in problems[0]


def test_sim_dataset_command(tmp_path, capsys, repo_root):
    out = tmp_path / "cli-ds"
    args = ["sim", "dataset", "--robot", str(repo_root / "configs/robots/sopra.yaml")]
    args += ["--rig", str(repo_root / "configs/rigs/sim.yaml")]
    args += ["--board", str(repo_root / "configs/boards/base.yaml")]
    assert main([*args, "--frames", "6", "--seed", "4", "--out", str(out)]) == 0
    assert "wrote 6 frame pairs" in capsys.readouterr().out
    assert main(["dataset", "validate", str(out)]) == 0
    assert "valid" in capsys.readouterr().out
    # refuses to overwrite; bad input is exit status 2 with a message
    assert main([*args, "--frames", "6", "--out", str(out)]) == 2
    assert "not empty" in capsys.readouterr().err
    assert (
        main(
            [
                "sim",
                "dataset",
                "--robot",
                str(tmp_path / "none.yaml"),
                "--frames",
                "2",
                "--out",
                str(tmp_path / "x"),
            ]
        )
        == 2
    )
    assert "cannot read config" in capsys.readouterr().err
    (out / read_dataset(out).images["cam0"][3]).unlink()
    assert main(["dataset", "validate", str(out)]) == 1
    assert "not found" in capsys.readouterr().out


def test_help_explains(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["sim", "dataset", "--help"])
    assert exit_info.value.code == 0
    assert "format v1" in capsys.readouterr().out
