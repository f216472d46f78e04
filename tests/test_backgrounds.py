"""Images of the empty scene for the background mask method: ``voke preprocess background``
(voke.training.backgrounds), the mask cache's key, a run that keeps its copies (and of the
calibration files), and bad input.

The datasets are small simulated cluttered scenes (320 x 240 px, a few frames), the masks 64 px.
"""

from __future__ import annotations

import contextlib

with contextlib.suppress(ImportError):
    # triton crashes the process when first loaded after MuJoCo's Mesa EGL context exists
    import triton  # noqa: F401

import dataclasses
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from voke.cli import main
from voke.config import PreprocessConfig, TrainConfig, dump_config, load_rig
from voke.data.dataset import read_dataset
from voke.geometry import rig_intrinsics
from voke.preprocess import preprocess_pair, rig_backgrounds
from voke.training import load_run, train
from voke.training.masks import cache_path

SCENE = ["--background", "textured", "--clutter", "6"]
BACKGROUND_PREPROCESS = PreprocessConfig(
    output_size=64,
    median_ksize=3,
    morph_ksize=3,
    erode_iterations=1,
    dilate_iterations=1,
    threshold_method="background",
    largest_component=True,
)


def _sim_dataset(repo_root: Path, out: Path, frames: int, *flags: str) -> Path:
    configs = repo_root / "configs"
    args = ["sim", "dataset", "--robot", str(configs / "robots/waxcast-stripes.yaml")]
    args += ["--rig", str(repo_root / "tests/fixtures/mocap/sim-small-rig.yaml")]
    args += ["--board", str(configs / "boards/base.yaml"), "--rate", "3"]
    assert main([*args, *SCENE, *flags, "--frames", str(frames), "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def empty_dataset(tmp_path_factory, repo_root) -> Path:
    """Three noisy frames of the cluttered scene without the robot."""
    out = tmp_path_factory.mktemp("empty") / "empty"
    return _sim_dataset(repo_root, out, 3, "--empty-scene", "--noise", "3")


@pytest.fixture(scope="module")
def robot_dataset(tmp_path_factory, repo_root) -> Path:
    """24 frames of the white robot in the same scene, 8 s of its motion."""
    return _sim_dataset(repo_root, tmp_path_factory.mktemp("robot") / "robot", 24)


@pytest.fixture(scope="module")
def background_dir(tmp_path_factory, empty_dataset) -> Path:
    out = tmp_path_factory.mktemp("backgrounds") / "empty-scene"
    assert main(["preprocess", "background", str(empty_dataset), "--out", str(out)]) == 0
    return out


def test_background_command_writes_the_median_and_a_rig(empty_dataset, background_dir):
    dataset = read_dataset(empty_dataset)
    assert sorted(p.name for p in background_dir.iterdir()) == ["cam0.png", "cam1.png", "rig.yaml"]
    for cam in dataset.meta.cameras:
        frames = np.stack([dataset.load_image(cam, i) for i in range(3)])
        assert len({f.tobytes() for f in frames}) == 3, "the noise differs between frames"
        median = np.median(frames, axis=0).round().astype(np.uint8)
        written = cv2.cvtColor(cv2.imread(str(background_dir / f"{cam}.png")), cv2.COLOR_BGR2RGB)
        np.testing.assert_array_equal(written, median)
    rig = load_rig(background_dir / "rig.yaml")
    assert Path(rig.camera("cam1").background_file) == background_dir / "cam1.png"
    assert rig.camera("cam0").sim_pose == dataset.meta.rig.camera("cam0").sim_pose


def test_background_command_refuses_bad_input_in_one_line(
    empty_dataset, background_dir, tmp_path, capsys
):
    def fails(*args: str) -> str:
        assert main(["preprocess", "background", *args]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "Traceback" not in err
        return err

    before = {p.name: p.read_bytes() for p in background_dir.iterdir()}
    err = fails(str(empty_dataset), "--out", str(background_dir))
    assert "cam0.png: already exists" in err and "--force" in err
    assert {p.name: p.read_bytes() for p in background_dir.iterdir()} == before
    assert "not found" in fails(str(tmp_path / "nothing"), "--out", str(tmp_path / "out"))
    out = tmp_path / "out"
    err = fails(str(empty_dataset), "--rig", "sim", "--out", str(out))
    assert "the frames are 320x240, rig 'sim' says 640x480" in err
    assert not out.exists(), "nothing written"
    args = [str(empty_dataset), "--out", str(background_dir), "--force", "--no-progress"]
    assert main(["preprocess", "background", *args]) == 0
    assert {p.name: p.read_bytes() for p in background_dir.iterdir()} == before, "the same"


def test_mask_cache_key_follows_the_background_pixels(robot_dataset, background_dir, tmp_path):
    dataset = read_dataset(robot_dataset)
    cameras = dataset.meta.cameras
    backgrounds = rig_backgrounds(load_rig(background_dir / "rig.yaml"), cameras)
    crops = [None, None]

    def key(cfg=BACKGROUND_PREPROCESS, images=backgrounds):
        return cache_path(dataset, cfg, crops, tmp_path, images)

    assert key() == key(images=[b.copy() for b in backgrounds]), "the pixels decide"
    changed = backgrounds[1].copy()
    changed[100, 100, 2] ^= 1
    assert key(images=[backgrounds[0], changed]) != key()
    assert key(images=None) == key(images=[None, None]) != key()
    assert key(dataclasses.replace(BACKGROUND_PREPROCESS, background_threshold=20.0)) != key()


def _with_calibration_file(rig, camera: str, folder: Path):
    """``rig`` with ``camera``'s intrinsics in an OpenCV calibration file in ``folder``."""
    cam = rig.camera(camera)
    path = folder / f"{camera}-calibration.yml"
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", cam.image_size[0])
    fs.write("image_height", cam.image_size[1])
    k = cam.intrinsics
    fs.write("camera_matrix", np.array([[k.fx, 0, k.cx], [0, k.fy, k.cy], [0, 0, 1]], float))
    fs.write("distortion_coefficients", np.zeros((1, 5)))
    fs.release()
    moved = dataclasses.replace(cam, intrinsics=None, calibration_file=str(path))
    cameras = tuple(moved if c.name == camera else c for c in rig.cameras)
    return dataclasses.replace(rig, cameras=cameras)


def test_a_run_keeps_its_background_images_and_calibration_files(
    robot_dataset, background_dir, tmp_path, monkeypatch
):
    cfg = TrainConfig(batch_size=8, max_epochs=1, preprocess=BACKGROUND_PREPROCESS)
    source = tmp_path / "source"
    shutil.copytree(background_dir, source)
    rig = _with_calibration_file(load_rig(source / "rig.yaml"), "cam1", source)
    backgrounds = rig_backgrounds(rig, rig.camera_names)
    intrinsics = rig_intrinsics(rig)
    cache = tmp_path / "cache"
    train(robot_dataset, cfg, tmp_path / "run", rig=rig, cache_dir=cache, progress=False)
    run_rig = yaml.safe_load((tmp_path / "run" / "rig.yaml").read_text())
    for cam in run_rig["cameras"]:
        assert cam["background_file"] == f"backgrounds/{cam['name']}.png"
        copy = tmp_path / "run" / cam["background_file"]
        assert copy.read_bytes() == (source / f"{cam['name']}.png").read_bytes()
    assert run_rig["cameras"][1]["calibration_file"] == "calibration/cam1.yml"
    copy = tmp_path / "run" / "calibration" / "cam1.yml"
    assert copy.read_bytes() == (source / "cam1-calibration.yml").read_bytes()

    shutil.rmtree(source)  # the run needs neither the files it was given ...
    moved = tmp_path / "moved"
    (tmp_path / "run").rename(moved)  # ... nor its own place
    run = load_run(moved)
    for loaded, original in zip(run.backgrounds, backgrounds):
        np.testing.assert_array_equal(loaded, original)
    assert rig_intrinsics(run.rig) == intrinsics
    dataset = read_dataset(robot_dataset)
    images = [dataset.load_image(c, 5) for c in run.cameras]
    masks = run.masks(images)
    assert masks.any()
    np.testing.assert_array_equal(
        masks, preprocess_pair(images, run.crops, cfg.preprocess, backgrounds)
    )

    def no_recompute(*args, **kwargs):
        raise AssertionError("resuming with the run's copies should reuse the cached masks")

    monkeypatch.setattr("voke.training.masks.compute_masks", no_recompute)
    longer = dataclasses.replace(cfg, max_epochs=2)
    result = train(robot_dataset, longer, moved, resume=True, cache_dir=cache, progress=False)
    assert result.epochs == 2


def test_bad_backgrounds_stop_a_command_in_one_line(
    robot_dataset, background_dir, tmp_path, capsys
):
    config = tmp_path / "train.yaml"
    dump_config(TrainConfig(preprocess=BACKGROUND_PREPROCESS), config)
    rig_text = (background_dir / "rig.yaml").read_text()
    cv2.imwrite(str(tmp_path / "small.png"), np.zeros((120, 160, 3), np.uint8))
    rigs = {
        "missing.png": "cannot read the background_file of camera 'cam0'",
        "small.png": "of camera 'cam0' is 160x120, its images are 320x240",
    }
    for name, message in rigs.items():
        rig = tmp_path / f"rig-{name}.yaml"
        rig.write_text(rig_text.replace("background_file: cam0.png", f"background_file: {name}"))
        args = ["preprocess", "preview", str(robot_dataset), "--config", str(config)]
        assert main([*args, "--rig", str(rig), "--out", str(tmp_path / "p.png")]) == 2
        err = capsys.readouterr().err
        assert message in err and err.count("\n") == 1, err
    args = ["preprocess", "preview", str(robot_dataset), "--config", str(config)]
    assert main([*args, "--out", str(tmp_path / "p.png")]) == 2  # the dataset's rig has none
    assert "needs each camera's image of the empty scene" in capsys.readouterr().err
    good = [*args, "--rig", str(background_dir / "rig.yaml"), "--out", str(tmp_path / "p.png")]
    assert main(good) == 0
    assert cv2.imread(str(tmp_path / "p.png")).shape[0] == 2 * 64, "a row per camera"
