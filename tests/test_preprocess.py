"""The mask pipeline: closed-form cases, crops, and a rendered frame against the simulator's
silhouette."""

from __future__ import annotations

import contextlib

with contextlib.suppress(ImportError):
    # triton (which torch._dynamo, torchvision and the optimizers import) crashes the process
    # when it is first loaded after MuJoCo created its Mesa EGL context (both bring their own
    # LLVM); loading it at collection, before any fixture renders, avoids that.
    import triton  # noqa: F401

import cv2
import numpy as np
import pytest

from voke.config import ConfigError, CropConfig, PreprocessConfig
from voke.preprocess import (
    crop_and_resize,
    crop_around,
    default_crop,
    moving_foreground,
    preprocess_image,
    preprocess_pair,
    preprocess_steps,
    resolve_crop,
)


def _bar_image(width=640, height=480, x=320, thickness=30, value=220) -> np.ndarray:
    """A bright vertical bar of ``thickness`` px (about a robot's width) on black."""
    img = np.zeros((height, width, 3), np.uint8)
    cv2.line(img, (x, 60), (x, 420), (value, value, value), thickness)
    return img


def test_default_crop_is_centred_square():
    assert default_crop(640, 480) == CropConfig(x=80, y=0, size=480)
    assert default_crop(300, 400) == CropConfig(x=0, y=50, size=300)


def test_crop_outside_image_is_rejected():
    with pytest.raises(ValueError, match="does not fit a 640x480 image"):
        resolve_crop(CropConfig(x=300, y=0, size=400), 640, 480)
    with pytest.raises(ValueError, match="does not fit"):
        resolve_crop(CropConfig(x=0, y=100, size=400), 640, 480)


def test_crop_and_resize_uses_the_box():
    gray = np.zeros((480, 640), np.uint8)
    gray[100:200, 300:400] = 200  # a 100 px square exactly filling the crop's middle half
    out = crop_and_resize(gray, CropConfig(x=250, y=50, size=200), 100)
    assert out.shape == (100, 100)
    assert np.all(out[25:75, 25:75] == 200) and out[:25].max() == 0 and out[:, 75:].max() == 0


def test_bright_bar_gives_the_bar_and_its_rim():
    """Threshold + erosion + dilation give the bar grown by the threshold's dark rim."""
    cfg = PreprocessConfig()
    mask = preprocess_image(_bar_image(), None, cfg)
    assert mask.shape == (256, 256) and mask.dtype == bool
    truth = crop_and_resize(_bar_image()[..., 0], None, 256) > 110
    assert (mask & truth).sum() / truth.sum() > 0.98
    near = cv2.dilate(truth.astype(np.uint8), np.ones((11, 11), np.uint8)) > 0
    assert (mask & near).sum() / (mask | near).sum() > 0.85
    assert not mask[:10].any() and not mask[:, :100].any()  # the dark background stays False


def test_invert_false_keeps_the_complement():
    img = _bar_image()
    on = preprocess_image(img, None, PreprocessConfig())
    off = preprocess_image(img, None, PreprocessConfig(invert=False))
    assert np.array_equal(on, ~off)


def test_steps_match_the_one_call_pipeline():
    img = _bar_image(x=250)
    cfg = PreprocessConfig(threshold_method="gaussian", output_size=128)
    steps = preprocess_steps(img, CropConfig(100, 50, 300), cfg)
    assert np.array_equal(steps.mask, preprocess_image(img, CropConfig(100, 50, 300), cfg))
    assert steps.resized.shape == steps.threshold.shape == (128, 128)
    assert set(np.unique(steps.threshold)) <= {0, 255}


def test_pair_stacks_cameras_in_order():
    a, b = _bar_image(x=200), _bar_image(x=440)
    pair = preprocess_pair([a, b], [None, None], PreprocessConfig())
    assert pair.shape == (2, 256, 256)
    cols = [np.nonzero(pair[i].any(axis=0))[0].mean() for i in range(2)]
    assert cols[0] < 128 < cols[1]
    with pytest.raises(ValueError, match="one crop per image"):
        preprocess_pair([a, b], [None], PreprocessConfig())


@pytest.mark.parametrize(
    "changes",
    [{"median_ksize": 4}, {"threshold_block_size": 1}, {"erode_iterations": -1}],
)
def test_config_rejects_impossible_steps(changes):
    with pytest.raises(ConfigError):
        PreprocessConfig(**changes)


def test_crop_around_contains_the_region_and_stays_inside():
    region = np.zeros((480, 640), bool)
    region[5:300, 500:630] = True
    box = crop_around(region, margin_frac=0.1)
    assert box.x >= 0 and box.y >= 0 and box.x + box.size <= 640 and box.y + box.size <= 480
    assert box.x <= 500 and box.x + box.size >= 630 and box.y <= 5 and box.y + box.size >= 300
    assert box.size == int(np.ceil(295 * 1.2))
    with pytest.raises(ValueError, match="no pixel"):
        crop_around(np.zeros((10, 10), bool), 0.1)


def test_moving_foreground_finds_the_moving_body_with_its_static_base():
    frames = []
    for shift in range(0, 100, 20):
        img = np.zeros((200, 300), np.uint8)
        img[150:190, 140:160] = 200  # static base of the body
        img[60:150, 140 + shift // 4 : 160 + shift // 4] = 200  # its moving upper part
        img[20:40, 10:30] = 255  # a static bright object elsewhere
        frames.append(img)
    union = moving_foreground(frames)
    assert union[170, 150] and union[100, 150 + 20]
    assert not union[30, 20] and not union[5, 290]


def test_rendered_frame_mask_isolates_the_arm(sim_rig):
    """The mask holds the simulator's silhouette and, above the tag board, little else."""
    cfg = PreprocessConfig()
    frame = sim_rig.render(3.0, silhouettes=True)
    for cam in sim_rig.camera_names:
        silhouette = frame.silhouettes[cam]
        box = crop_around(silhouette, 0.15)
        mask = preprocess_image(frame.images[cam], box, cfg)
        truth = crop_and_resize(silhouette.astype(np.uint8) * 255, box, 256) > 127
        assert (mask & truth).sum() / truth.sum() > 0.98
        top_px = min(uv[:, 1].min() for uv in frame.tag_corners_px[cam].values())
        rows = int((top_px - box.y) * 256 / box.size) - 4  # rows of the crop above every tag
        near = cv2.dilate(truth.astype(np.uint8), np.ones((9, 9), np.uint8)) > 0
        m, n = mask[:rows], near[:rows]
        assert (m & n).sum() / (m | n).sum() > 0.85, cam


def test_cli_auto_crop_holds_every_silhouette(sim_dataset, sim_rig, tmp_path, capsys):
    """The proposed box holds the simulator's silhouettes of frames across the dataset."""
    import yaml

    from voke.cli import main
    from voke.config import load_rig

    out = tmp_path / "rig.yaml"
    plot = tmp_path / "crops.png"
    args = ["preprocess", "auto-crop", str(sim_dataset), "--frames", "80", "--out", str(out)]
    args += ["--plot", str(plot)]
    assert main([*args, "--json"]) == 0
    printed = yaml.safe_load(capsys.readouterr().out.split("wrote")[0])
    rig = load_rig(out)
    for t in (0.0, 2.5, 5.0, 7.9):  # dataset frames are at i / 30 s
        frame = sim_rig.render(t, silhouettes=True)
        for cam in rig.cameras:
            ys, xs = np.nonzero(frame.silhouettes[cam.name])
            c = cam.crop
            assert printed[cam.name] == {"x": c.x, "y": c.y, "size": c.size}
            assert c.x <= xs.min() and xs.max() < c.x + c.size, (cam.name, t)
            assert c.y <= ys.min() and ys.max() < c.y + c.size, (cam.name, t)
    assert plot.stat().st_size > 5000
    assert main(args) == 2  # refuses to overwrite
    assert "already exists" in capsys.readouterr().err


def test_cli_preview_writes_a_picture(sim_dataset, tmp_path, capsys):
    from voke.cli import main

    out = tmp_path / "preview.png"
    assert (
        main(["preprocess", "preview", str(sim_dataset), "--frame", "10", "--out", str(out)]) == 0
    )
    picture = cv2.imread(str(out))
    assert picture.shape[0] == 2 * 256 and picture.shape[1] > 5 * 256
    assert (
        main(["preprocess", "preview", str(sim_dataset), "--frame", "999", "--out", str(out)]) == 2
    )
    assert "--frame must be in 0..239" in capsys.readouterr().err
