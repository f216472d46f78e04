"""``voke dataset import | info | split | merge``: the real Qualisys recordings alone, image
folders plus the QTM TSV fixture, bad input, and the dataset tools on the imported dataset."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from voke.cli import main
from voke.data.dataset import read_dataset, validate_dataset

FIXTURES = Path(__file__).parent / "fixtures" / "mocap"
CONFIGS = Path(__file__).parents[1] / "configs"
ROBOT = str(CONFIGS / "robots" / "segment-arm.yaml")
MARKERS = str(CONFIGS / "markers" / "segment-arm.yaml")


def test_qualisys_recordings_fit_and_order_by_pressure(shared_data, tmp_path, capsys):
    files = [shared_data / "qualisys-c3d" / f"segment-{p}mbar.c3d" for p in (200, 300, 400)]
    args = ["dataset", "import", "--mocap-only", "--robot", ROBOT, "--markers", MARKERS]
    for f in files:
        args += ["--mocap", str(f)]
    assert main([*args, "--out", str(tmp_path / "fit")]) == 0
    out = capsys.readouterr().out
    assert "segment-400mbar.c3d: 600 frames at 100 Hz (m), 600 fitted; residual mean" in out
    report = json.loads((tmp_path / "fit" / "report.json").read_text())
    kappa = []
    for entry in report["files"]:
        assert entry["frames_fitted"] == 600 and entry["empty_frames"] == 0
        assert entry["residual_mean_mm"] < 0.5 and entry["residual_max_mm"] < 2.0
        assert entry["ring_rms_max_mm"] < 0.5
        kappa.append(entry["kappa_p95_per_m"][0])
        lo, hi = entry["length_range_m"][0]
        assert 0.103 < lo < hi < 0.108  # the arm extends slightly under pressure
    assert kappa[0] < kappa[1] < kappa[2]  # 200 < 300 < 400 mbar bend more
    assert kappa[0] > 1.0 and kappa[2] < 8.0
    header = (tmp_path / "fit" / "segment-200mbar-fit.csv").read_text().splitlines()[0]
    assert header == "frame,time_s,tip_x,tip_y,tip_z,s1_kappa,s1_phi,s1_length,s1_end_error_m"
    plot = cv2.imread(str(tmp_path / "fit" / "curvature.png"))
    assert plot is not None and plot.shape[1] > 500


def _image_folder(root: Path, cam: str, n: int, seed: int) -> Path:
    """n 80x60 frames of a bright square moving over a dark background."""
    folder = root / cam
    folder.mkdir(parents=True)
    for i in range(n):
        img = np.full((60, 80, 3), 20 + seed, np.uint8)
        img[10 + i : 25 + i, 5 + 3 * i : 20 + 3 * i] = 230
        cv2.imwrite(str(folder / f"img_{i:03d}.png"), img)
    return folder


@pytest.fixture(scope="module")
def imported(tmp_path_factory):
    """The QTM TSV fixture (12 frames at 100 Hz) with two 100 fps image folders, synchronised by
    the fixture's 'sync' event in camera frame 3."""
    root = tmp_path_factory.mktemp("import")
    folders = [_image_folder(root, cam, 12, k) for k, cam in enumerate(("cam0", "cam1"))]
    out = root / "ds"
    code = main(
        [
            "dataset", "import",
            "--images", f"cam0={folders[0]}", "--images", f"cam1={folders[1]}", "--fps", "100",
            "--mocap", str(FIXTURES / "qtm-3d.tsv"),
            "--robot", ROBOT, "--markers", MARKERS,
            "--sync", "event:sync=3",
            "--out", str(out),
        ]
    )  # fmt: skip
    assert code == 0
    return root, out


def test_image_folders_plus_tsv_import_to_a_valid_dataset(imported):
    from voke.config import load_robot
    from voke.data.mocap import read_qtm_tsv
    from voke.data.rings import RingModel, fit_sections, load_markers

    _, out = imported
    assert validate_dataset(out) == []
    ds = read_dataset(out)
    assert len(ds) == 12 and ds.meta.cameras == ("cam0", "cam1")
    assert ds.meta.image_size == (80, 60) and ds.meta.rate_hz == pytest.approx(100)
    rec = read_qtm_tsv(FIXTURES / "qtm-3d.tsv")
    fit = fit_sections(
        RingModel.build(rec, load_markers(MARKERS), "m").frames(rec), load_robot(ROBOT)
    )
    assert np.allclose(ds.keypoints, fit.keypoints, atol=1e-9, equal_nan=True)
    assert np.isnan(ds.keypoints[8]).all() and np.isfinite(ds.keypoints[7]).all()
    assert ds.pcc.shape == (12, 1, 3)
    assert ds.extra["mocap_time_s"][3] == repr(0.03)
    report = json.loads((out / "import" / "report.json").read_text())
    assert report["sync"]["method"] == "event" and report["sync"]["offset_s"] == pytest.approx(0)
    assert report["frames_without_ground_truth"] == 1
    assert "line 22 (frame 9)" in report["notes"][0]
    assert (out / "import" / "curvature.png").is_file()
    assert (out / "import" / "markers.yaml").is_file()


def test_a_given_offset_leaves_frames_outside_the_recording_out(imported, capsys):
    root, _ = imported
    code = main(
        [
            "dataset", "import",
            "--images", f"cam0={root / 'cam0'}", "--images", f"cam1={root / 'cam1'}",
            "--fps", "100", "--mocap", str(FIXTURES / "qtm-3d.csv"),
            "--columns", str(FIXTURES / "qtm-3d-columns.yaml"),
            "--robot", ROBOT, "--markers", MARKERS, "--sync", "offset:0.02",
            "--out", str(root / "shifted"),
        ]
    )  # fmt: skip
    assert code == 0
    out = capsys.readouterr().out
    assert "camera frames outside the mocap recording (left out): 2" in out
    assert "frame(s) with all markers missing" in out and "qtm-3d.csv: line 11 (frame 9)" in out
    ds = read_dataset(root / "shifted")
    assert len(ds) == 10 and float(ds.extra["mocap_time_s"][0]) == pytest.approx(0.02)


@pytest.mark.parametrize(
    "mutate, message",
    [
        (lambda lines: lines[:17] + [lines[17][:50]], r"bad\.tsv: line 18: expected 26 fields"),
        (lambda lines: lines[:16], r"bad\.tsv: line 17: the file ends after 3 of the 12 frames"),
        (
            lambda lines: [line.replace("tip - 4", "tip 4") for line in lines],
            r"bad\.tsv: marker\(s\) \['tip - 4'\] named in .*markers/segment-arm\.yaml are not in",
        ),
        (
            lambda lines: (
                lines[:13] + ["\t".join(r.split("\t")[:2] + [""] * 24) for r in lines[13:]]
            ),
            r"bad\.tsv: every frame has all markers missing",
        ),
    ],
    ids=["cut-row", "missing-rows", "missing-marker", "all-missing"],
)
def test_bad_mocap_input_names_file_and_line(tmp_path, capsys, mutate, message):
    lines = (FIXTURES / "qtm-3d.tsv").read_text().splitlines()
    bad = tmp_path / "bad.tsv"
    bad.write_text("\n".join(mutate(lines)) + "\n")
    args = ["dataset", "import", "--mocap-only", "--mocap", str(bad), "--robot", ROBOT]
    assert main([*args, "--markers", MARKERS, "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("voke: error: ")
    assert __import__("re").search(message, err), err


def test_dataset_info(imported, capsys):
    _, out = imported
    assert main(["dataset", "info", str(out)]) == 0
    text = capsys.readouterr().out
    assert "frames      12" in text and "100.00 Hz measured" in text
    assert "missing     1 frame(s) lack some ground truth (tip 1)" in text
    assert "tip" in text and "pcc         s1: kappa max 4.00 1/m" in text
    assert main(["dataset", "info", str(out), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["keypoint_ranges"]["tip"]["max_m"][2] == pytest.approx(0.104, abs=1e-5)


def test_dataset_split_and_merge(imported, tmp_path, capsys):
    _, out = imported
    copy = tmp_path / "copy"
    shutil.copytree(out, copy)
    assert main(["dataset", "split", str(copy), "--fractions", "0.5", "0.25", "0.25",
                 "--block", "0.03"]) == 0  # fmt: skip
    ds = read_dataset(copy)
    assert validate_dataset(copy) == []
    assert sorted(set(ds.split)) == ["test", "train", "val"]
    blocks = [set(ds.split[i : i + 3]) for i in range(0, 12, 3)]
    assert all(len(b) == 1 for b in blocks)  # whole 30 ms blocks go to one split
    assert "extra" not in ds.extra and "mocap_time_s" in ds.extra
    assert main(["dataset", "split", str(copy)]) == 2
    assert "already has a split column; pass --force" in capsys.readouterr().err
    assert main(["dataset", "merge", str(out), str(copy), "--out", str(tmp_path / "m")]) == 0
    merged = read_dataset(tmp_path / "m")
    assert validate_dataset(tmp_path / "m") == []
    assert len(merged) == 24 and np.all(np.diff(merged.time_s) > 0)
    assert merged.extra["source_frame"][12] == "0"
    assert merged.extra["source_dataset"][12] == str(copy)
    assert list(merged.split[:12]) == [""] * 12 and list(merged.split[12:]) == list(ds.split)
    assert np.allclose(merged.keypoints[12:], ds.keypoints, equal_nan=True)


def test_videos_import_like_image_folders(imported, tmp_path):
    _, folder_ds = imported
    videos = []
    for k, cam in enumerate(("cam0", "cam1")):
        path = tmp_path / f"{cam}.avi"
        writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 100, (80, 60))
        for i in range(12):
            img = np.full((60, 80, 3), 20 + k, np.uint8)
            img[10 + i : 25 + i, 5 + 3 * i : 20 + 3 * i] = 230
            writer.write(img)
        writer.release()
        videos.append(path)
    code = main(
        [
            "dataset", "import", "--images", f"cam0={videos[0]}", "--images", f"cam1={videos[1]}",
            "--mocap", str(FIXTURES / "qtm-3d.tsv"), "--robot", ROBOT, "--markers", MARKERS,
            "--sync", "event:sync=3", "--out", str(tmp_path / "ds"),
        ]
    )  # fmt: skip
    assert code == 0
    ds, ref = read_dataset(tmp_path / "ds"), read_dataset(folder_ds)
    assert np.allclose(ds.time_s, ref.time_s)  # the container's frame times, 10 ms apart
    assert np.allclose(ds.keypoints, ref.keypoints, equal_nan=True)
