"""The reference file: round trip, backups and snapshots, and rejection of truncated or edited
files with the file and key named."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import yaml

from voke.config import ConfigError
from voke.geometry import look_at
from voke.reference import (
    FORMAT,
    Reference,
    ReferenceBoard,
    check_reference_matches,
    load_reference,
    make_camera_reference,
    now_iso,
    save_reference,
    snapshot_dir,
    write_snapshot,
)


def _reference(path, board, cameras=("cam0", "cam1")) -> Reference:
    stamp = now_iso()
    cams = []
    for k, name in enumerate(cameras):
        T = look_at(np.array([0.35, (-1) ** k * 0.35, 0.37]), np.zeros(3))
        image = np.full((480, 640, 3), 40 * k, np.uint8)
        snapshot = write_snapshot(path, name, image, stamp)
        corners = {0: np.array([[1.0, 2.0], [3.0, 2.0], [3.0, 4.0], [1.0, 4.0]]) + k}
        cams.append(
            make_camera_reference(
                name,
                T,
                rms_px=0.05,
                tag_corners_px=corners,
                image_size=(640, 480),
                n_frames=10,
                time=stamp,
                snapshot=snapshot,
            )
        )
    return Reference(FORMAT, "sim", ReferenceBoard.of(board), tuple(cams))


def test_round_trip_with_backup_and_snapshots(tmp_path, board, rig):
    path = tmp_path / "ref.yaml"
    ref = _reference(path, board)
    assert save_reference(path, ref) is None
    loaded = load_reference(path)
    assert loaded == ref
    assert np.array_equal(loaded.camera("cam1").pose, np.asarray(ref.cameras[1].T_base_cam))
    assert loaded.camera("cam0").corners[0].shape == (4, 2)
    for cam in loaded.cameras:
        assert (tmp_path / cam.snapshot).is_file()
        assert (tmp_path / cam.snapshot).parent == snapshot_dir(path)
    check_reference_matches(loaded, path, rig, board)
    first_text = path.read_text()
    # Saving again keeps the old file as a backup and gives the new snapshots their own names.
    ref2 = _reference(path, board)
    backup = save_reference(path, ref2)
    assert backup is not None and backup.read_text() == first_text
    assert ".bak" in backup.name
    snapshots = sorted(p.name for p in snapshot_dir(path).iterdir())
    assert len(snapshots) == 4
    with pytest.raises(KeyError, match="camera 'cam9' has no saved pose"):
        loaded.camera("cam9")


def _edit(path, change) -> None:
    data = yaml.safe_load(path.read_text())
    change(data)
    path.write_text(yaml.safe_dump(data, sort_keys=False))


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (
            lambda d: d["cameras"][0].pop("T_base_cam"),
            r"cameras\[0\]\.T_base_cam: missing required key",
        ),
        (lambda d: d["cameras"][1].update(colour="red"), r"cameras\[1\]\.colour: unknown key"),
        (
            lambda d: d["cameras"][0]["T_base_cam"][0].__setitem__(0, 0.9),
            r"cameras\[0\]: T_base_cam: the rotation part is not a rotation",
        ),
        (
            lambda d: d["cameras"][0]["T_base_cam"].pop(),
            r"cameras\[0\]\.T_base_cam: expected a list of 4 values, got 3",
        ),
        (
            lambda d: d["cameras"][0].update(tags_used=[0, 3]),
            r"cameras\[0\]: tags_used \[0, 3\] disagree",
        ),
        (
            lambda d: d["cameras"][0].update(reprojection_rms_px="small"),
            r"reprojection_rms_px: expected a number",
        ),
        (lambda d: d["cameras"][0].update(time="yesterday"), r"time: expected an ISO 8601 time"),
        (lambda d: d.update(format="voke-reference/9"), r"format: expected 'voke-reference/1'"),
        (lambda d: d["board"].pop("tag_size_m"), r"board\.tag_size_m: missing required key"),
    ],
    ids=[
        "missing-pose",
        "unknown-key",
        "not-rigid",
        "short-matrix",
        "tags",
        "type",
        "time",
        "format",
        "board",
    ],
)
def test_edited_files_are_rejected_naming_file_and_key(tmp_path, board, change, message):
    path = tmp_path / "ref.yaml"
    save_reference(path, _reference(path, board))
    _edit(path, change)
    with pytest.raises(ConfigError, match=message) as err:
        load_reference(path)
    assert str(err.value).startswith(str(path))


def test_truncated_and_unreadable_files(tmp_path, board):
    path = tmp_path / "ref.yaml"
    save_reference(path, _reference(path, board))
    text = path.read_text()
    for cut in (len(text) // 3, len(text) // 2, len(text) - 40):
        truncated = tmp_path / f"cut{cut}.yaml"
        truncated.write_text(text[:cut])
        with pytest.raises(ConfigError, match=str(truncated)):
            load_reference(truncated)
    empty = tmp_path / "empty.yaml"
    empty.write_text("")
    with pytest.raises(ConfigError, match="expected a mapping"):
        load_reference(empty)
    with pytest.raises(ConfigError, match="cannot read the reference"):
        load_reference(tmp_path / "missing.yaml")


def test_reference_must_match_rig_and_board(tmp_path, board, rig):
    path = tmp_path / "ref.yaml"
    ref = _reference(path, board)
    with pytest.raises(
        ConfigError,
        match=r"saved with board 'base' \(tag36h11, tag_size_m 0\.045\), but --board is 'base' \(tag36h11, tag_size_m 0\.03\)",
    ):
        check_reference_matches(ref, path, rig, replace(board, tag_size_m=0.03))
    one_cam = replace(rig, cameras=rig.cameras[:1])
    with pytest.raises(ConfigError, match="'cam1' is not in rig"):
        check_reference_matches(ref, path, one_cam, board)
    small = replace(rig, cameras=tuple(replace(c, image_size=(320, 240)) for c in rig.cameras))
    with pytest.raises(ConfigError, match="saved with 640x480 images, the rig says 320x240"):
        check_reference_matches(ref, path, small, board)
