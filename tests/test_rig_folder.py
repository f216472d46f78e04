"""A rig file's relative ``calibration_file`` resolves against the rig file's folder, from any
working folder, on every path that builds a camera's intrinsics; so does ``background_file``,
and a bad background image is a config error."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from voke.config import dump_config, load_board, load_rig
from voke.geometry import rig_intrinsics

WIDTH, HEIGHT = 64, 48
#: fx of camera ``cam<i>`` is FX[i] (pixels): tells the two calibration files apart.
FX = (50.0, 70.0)


def _write_calibration(path: Path, fx: float) -> None:
    """An OpenCV calibration YAML, as OpenCV's calibration sample writes it."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", WIDTH)
    fs.write("image_height", HEIGHT)
    fs.write("camera_matrix", np.array([[fx, 0, 31.5], [0, fx, 23.5], [0, 0, 1]], float))
    fs.write("distortion_coefficients", np.zeros((1, 5)))
    fs.release()


@pytest.fixture
def rig_file(tmp_path, monkeypatch) -> Path:
    """``rigs/bench.yaml`` naming ``calib/cam0.yml`` and ``calib/cam1.yml`` relative to itself,
    with image-folder sources; the working folder is elsewhere."""
    rig_dir = tmp_path / "rigs"
    cameras = []
    for i, fx in enumerate(FX):
        _write_calibration(rig_dir / "calib" / f"cam{i}.yml", fx)
        images = tmp_path / f"images{i}"
        images.mkdir()
        cv2.imwrite(str(images / "0000.png"), np.zeros((HEIGHT, WIDTH, 3), np.uint8))
        cameras.append(
            f"  - name: cam{i}\n    source: images:{images}\n"
            f"    image_size: [{WIDTH}, {HEIGHT}]\n    calibration_file: calib/cam{i}.yml\n"
        )
    path = rig_dir / "bench.yaml"
    path.write_text("name: bench\ncameras:\n" + "".join(cameras))
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    return path


def _fx(intrinsics) -> tuple[float, ...]:
    return tuple(intrinsics[f"cam{i}"].fx for i in range(len(FX)))


def test_load_rig_resolves_calibration_files_against_the_rig_folder(rig_file):
    rig = load_rig(rig_file)
    for i, cam in enumerate(rig.cameras):
        assert Path(cam.calibration_file) == rig_file.parent / "calib" / f"cam{i}.yml"
    assert _fx(rig_intrinsics(rig)) == FX


def test_a_written_copy_of_the_rig_keeps_resolving(rig_file, tmp_path):
    """A dataset or a run stores the loaded rig; the copy finds the same calibration files."""
    copy = tmp_path / "run" / "rig.yaml"
    dump_config(load_rig(rig_file), copy)
    assert _fx(rig_intrinsics(load_rig(copy))) == FX


def test_sources_get_the_rig_intrinsics(rig_file, tmp_path, robot):
    from voke.data.dataset import DatasetMeta, DatasetWriter
    from voke.sources import DatasetSource, open_source, source_spec

    rig = load_rig(rig_file)
    with open_source(source_spec(rig), rig=rig) as source:
        assert _fx(source.intrinsics) == FX

    meta = DatasetMeta(
        name="bench",
        robot=robot,
        cameras=rig.camera_names,
        image_size=(WIDTH, HEIGHT),
        keypoints=robot.keypoint_names,
        rate_hz=30.0,
        rig=rig,
    )
    image = np.zeros((HEIGHT, WIDTH, 3), np.uint8)
    with DatasetWriter(tmp_path / "dataset", meta) as writer:
        writer.add(dict.fromkeys(rig.camera_names, image), 0.0)
    with DatasetSource(tmp_path / "dataset") as source:
        assert _fx(source.intrinsics) == FX


def test_the_realign_measure_path_gets_the_rig_intrinsics(rig_file):
    """``voke-align save | check`` and the web app measure with the rig's own source."""
    from voke_align.realign import open_rig_source

    with open_rig_source(load_rig(rig_file), load_board("base")) as source:
        assert _fx(source.intrinsics) == FX


def _with_background_files(rig_file: Path, names: tuple[str, ...]) -> Path:
    """A copy of ``rig_file`` beside it whose cameras name ``names`` as their background_file."""
    text = rig_file.read_text()
    for i, name in enumerate(names):
        line = f"    calibration_file: calib/cam{i}.yml\n"
        text = text.replace(line, f"{line}    background_file: {name}\n")
    path = rig_file.with_name("with-backgrounds.yaml")
    path.write_text(text)
    return path


def test_background_files_resolve_against_the_rig_folder(rig_file, tmp_path):
    from voke.config import RigConfig, load_config
    from voke.preprocess import rig_backgrounds

    images = []
    for i in range(len(FX)):
        bgr = np.zeros((HEIGHT, WIDTH, 3), np.uint8)
        bgr[..., 0], bgr[..., 2] = 10 + i, 200  # blue, red: the channel order shows
        (rig_file.parent / "empty").mkdir(exist_ok=True)
        cv2.imwrite(str(rig_file.parent / "empty" / f"cam{i}.png"), bgr)
        images.append(bgr[..., ::-1])
    path = _with_background_files(rig_file, ("empty/cam0.png", "empty/cam1.png"))
    raw = load_config(path, RigConfig)
    assert raw.camera("cam1").background_file == "empty/cam1.png", "as written in the file"
    copy = tmp_path / "copy.yaml"
    dump_config(raw, copy)
    assert load_config(copy, RigConfig) == raw, "the field round-trips"
    rig = load_rig(path)
    for i, cam in enumerate(rig.cameras):
        assert Path(cam.background_file) == rig_file.parent / "empty" / f"cam{i}.png"
    dump_config(rig, tmp_path / "run" / "rig.yaml")  # a written copy keeps resolving
    for loaded in (rig, load_rig(tmp_path / "run" / "rig.yaml")):
        backgrounds = rig_backgrounds(loaded, ("cam1", "cam0"))
        np.testing.assert_array_equal(backgrounds[0], images[1])
        np.testing.assert_array_equal(backgrounds[1], images[0])
    assert rig_backgrounds(load_rig(rig_file), ("cam0",)) == [None], "no background_file"


def test_a_missing_or_wrong_sized_background_file_is_a_config_error(rig_file):
    from voke.config import ConfigError
    from voke.preprocess import rig_backgrounds

    cv2.imwrite(str(rig_file.parent / "small.png"), np.zeros((HEIGHT // 2, WIDTH, 3), np.uint8))
    rig = load_rig(_with_background_files(rig_file, ("missing.png", "small.png")))
    with pytest.raises(
        ConfigError, match=r"missing\.png: cannot read the background_file of camera 'cam0'"
    ):
        rig_backgrounds(rig, ("cam0",))
    with pytest.raises(ConfigError, match="of camera 'cam1' is 64x24, its images are 64x48"):
        rig_backgrounds(rig, ("cam1",))
