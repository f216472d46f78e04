"""Harder simulated scenes (voke.sim.rig's scene options, the empty scene) and the mask methods
for them (voke.preprocess's otsu, color_key, background and largest_component; the live
masker's equality)."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest

from voke.config import ConfigError, PreprocessConfig, load_rig
from voke.live.fast_preprocess import FastMasker, PairMasker
from voke.preprocess import (
    background_difference,
    key_similarity,
    largest_component,
    median_background,
    preprocess_image,
    preprocess_pair,
)
from voke.sim.rig import SimOptions, SimRig, background_texture, exposure_gain, scene_description
from voke.sim.scenes import (
    SCENES,
    empty_scene_backgrounds,
    format_iou_table,
    mask_iou,
    method_config,
    method_ious,
    scene_crops,
    silhouette_mask,
)

ORANGE = (0.95, 0.45, 0.1)
T = 1.3  # seconds: the arm is bent, every part of it in view


@pytest.fixture(scope="module")
def small_rig(repo_root):
    return load_rig(repo_root / "tests/fixtures/mocap/sim-small-rig.yaml")


def _render(robot, rig, board, t=T, kxy=None, **options):
    with SimRig(robot, rig, board, SimOptions(**options)) as sim:
        return sim.render(t, silhouettes=True, kxy=kxy)


@pytest.fixture(scope="module")
def plain_small(robot, small_rig, board):
    return _render(robot, small_rig, board)


def _background(frame, cam="cam0"):
    """The image's pixels away from the robot (silhouette grown by 5 px): (N, 3) float."""
    near_robot = cv2.dilate(frame.silhouettes[cam].astype(np.uint8), np.ones((11, 11), np.uint8))
    return frame.images[cam][near_robot == 0].astype(float)


# -- scene options -----------------------------------------------------------------------------


def test_default_scene_is_the_plain_one(robot, small_rig, board, plain_small):
    assert scene_description(SimOptions()) == "voke sim (seed 0)"
    with SimRig(robot, small_rig, board) as sim:
        names = {sim.model.geom(g).name for g in range(sim.model.ngeom)}
    assert not any(n.startswith(("floor", "wall", "clutter")) for n in names)
    top_rows = plain_small.images["cam0"][:20]  # above the board: the black void
    assert top_rows[~plain_small.silhouettes["cam0"][:20]].max() == 0


def test_textured_background_fills_the_void_deterministically(robot, small_rig, board, plain_small):
    textured = _render(robot, small_rig, board, background="textured")
    again = _render(robot, small_rig, board, background="textured")
    other_seed = _render(robot, small_rig, board, background="textured", seed=5)
    grey = _background(textured).mean(axis=1)
    assert _background(plain_small).mean() < 15 < grey.mean(), "the void is now a room"
    assert grey.std() > 15, "and it is textured"
    assert np.array_equal(textured.images["cam0"], again.images["cam0"])
    assert not np.array_equal(background_texture(0), background_texture(5))
    assert not np.array_equal(textured.images["cam0"], other_seed.images["cam0"])
    assert np.array_equal(textured.silhouettes["cam0"], plain_small.silhouettes["cam0"])


def test_clutter_stands_behind_the_robot(robot, small_rig, board):
    room = _render(robot, small_rig, board, background="textured")
    cluttered = _render(robot, small_rig, board, background="textured", clutter_objects=12)
    for cam in ("cam0", "cam1"):
        assert np.array_equal(cluttered.silhouettes[cam], room.silhouettes[cam]), (
            "nothing stands between the robot and a camera"
        )
        changed = np.abs(_background(cluttered, cam) - _background(room, cam)).max(axis=1) > 30
        assert changed.mean() > 0.02, f"{cam}: the objects are in view"
    desc = scene_description(SimOptions(background="textured", clutter_objects=12, seed=3))
    assert desc == "voke sim (seed 3; background=textured, clutter_objects=12)"


def test_robot_colour_override(robot, small_rig, board, plain_small):
    orange = _render(robot, small_rig, board, robot_color_rgb=ORANGE)
    lit = orange.silhouettes["cam0"] & (orange.images["cam0"].max(axis=2) > 60)  # not stripes
    r, g, b = orange.images["cam0"][lit].astype(float).mean(axis=0)
    assert r > 1.5 * g > 2 * b, (r, g, b)
    r0, _, b0 = plain_small.images["cam0"][lit].astype(float).mean(axis=0)
    assert abs(r0 - b0) < 0.1 * r0, "the config's colour is near white"


def test_coloured_and_orbiting_light(robot, small_rig, board, plain_small):
    warm = _render(robot, small_rig, board, light_color_rgb=(1.0, 0.7, 0.4))
    sil = warm.silhouettes["cam0"]
    r, _, b = warm.images["cam0"][sil].astype(float).mean(axis=0)
    r0, _, b0 = plain_small.images["cam0"][sil].astype(float).mean(axis=0)
    assert r / b > 1.2 * r0 / b0, "the warm light tints the robot"
    kxy = None
    with SimRig(robot, small_rig, board, SimOptions(light_orbit_period_s=4.0)) as sim:
        kxy = sim.state_at(T)
        a, a_again = (sim.render(T, kxy=kxy).images["cam0"] for _ in range(2))
        half_turn = sim.render(T + 2.0, kxy=kxy).images["cam0"]
    assert np.array_equal(a, a_again), "the light's place depends on the time only"
    shading = np.abs(a[sil].astype(float) - half_turn[sil]).mean()
    assert shading > 10, f"half an orbit later the robot is lit from the other side ({shading})"


def test_exposure_jitter_scales_each_frame(robot, small_rig, board, plain_small):
    options = SimOptions(exposure_jitter_stops=1.0)  # seed 0, the motion of plain_small
    gains = [exposure_gain(options, t, cam) for t in (0.0, 0.5, 1.0, 1.5) for cam in (0, 1)]
    assert all(0.5 <= g <= 2.0 for g in gains) and np.ptp(gains) > 0.3
    assert exposure_gain(options, 0.5, 1) == exposure_gain(options, 0.5, 1)
    assert exposure_gain(SimOptions(), 0.5, 1) == 1.0
    exposed = _render(robot, small_rig, board, exposure_jitter_stops=1.0)
    gain = exposure_gain(options, T, 0)
    base = plain_small.images["cam0"].astype(float)
    unclipped = (base > 20) & (base * gain < 250)
    ratio = exposed.images["cam0"][unclipped].sum() / base[unclipped].sum()
    assert ratio == pytest.approx(gain, rel=0.02)


def test_motion_and_defocus_blur(robot, small_rig, board, plain_small):
    def sharpness(image):
        return cv2.Laplacian(cv2.cvtColor(image, cv2.COLOR_RGB2GRAY), cv2.CV_64F).var()

    defocused = _render(robot, small_rig, board, defocus_blur_px=2.0)
    assert sharpness(defocused.images["cam0"]) < 0.5 * sharpness(plain_small.images["cam0"])
    blurred = _render(robot, small_rig, board, motion_blur_s=0.1)
    assert np.array_equal(blurred.silhouettes["cam0"], plain_small.silhouettes["cam0"]), (
        "ground truth at the end of the shutter"
    )
    smeared = np.abs(blurred.images["cam0"].astype(float) - plain_small.images["cam0"]).max(2)
    assert (smeared > 40).sum() > 50, "the moving arm smears"
    still = _render(robot, small_rig, board, motion_blur_s=0.1, kxy=plain_small_kxy(robot))
    with SimRig(robot, small_rig, board) as sim:
        sharp = sim.render(T, kxy=plain_small_kxy(robot)).images["cam0"]
    assert np.array_equal(still.images["cam0"], sharp), "a given bending state does not move"


def plain_small_kxy(robot):
    from voke.sim.motion import motion_kxy

    return motion_kxy(robot, T, 0)


def test_the_empty_scene_is_the_scene_without_the_robot(robot, small_rig, board):
    options = {"background": "textured", "clutter_objects": 12}
    scene = _render(robot, small_rig, board, **options)
    empty = _render(robot, small_rig, board, empty_scene=True, **options)
    for cam in ("cam0", "cam1"):
        robot_px = scene.silhouettes[cam]
        assert not empty.silhouettes[cam].any(), "no robot in view"
        difference = background_difference(scene.images[cam], empty.images[cam])
        assert difference[~robot_px].max() == 0, "everything else renders as before"
        assert (difference[robot_px] > 30).mean() > 0.8, f"{cam}: the robot is gone"
    np.testing.assert_array_equal(empty.keypoints, scene.keypoints)
    desc = scene_description(SimOptions(empty_scene=True))
    assert desc == "voke sim (seed 0; empty_scene=True)"


@pytest.mark.parametrize(
    "changes",
    [
        {"background": "grass"},
        {"clutter_objects": -1},
        {"robot_color_rgb": (1.0, 0.5)},
        {"light_color_rgb": (1.2, 1.0, 1.0)},
        {"defocus_blur_px": -1.0},
    ],
)
def test_impossible_scene_options_are_rejected(changes):
    with pytest.raises(ValueError):
        SimOptions(**changes)


# -- mask methods ------------------------------------------------------------------------------


def test_key_similarity_ignores_brightness_and_darkness():
    orange = np.array([[[240, 115, 25], [120, 57, 12], [20, 10, 2], [128, 128, 128]]], np.uint8)
    sim = key_similarity(orange, ORANGE, 0.06)
    assert sim[0, 0] > 200 and abs(int(sim[0, 0]) - int(sim[0, 1])) <= 3, "half the exposure"
    assert sim[0, 2] == 0, "too dark to have a colour"
    assert sim[0, 3] == 0, "grey is far from orange"
    with pytest.raises(ValueError, match="RGB"):
        key_similarity(orange[..., 0], ORANGE, 0.06)


def test_background_difference_and_median_background():
    background = np.full((4, 5, 3), 100, np.uint8)
    image = background.copy()
    image[1, 2] = (100, 160, 40)  # +60 in green, -60 in blue
    image[3, 4] = (90, 100, 100)
    difference = background_difference(image, background)
    assert difference.dtype == np.uint8 and difference.shape == (4, 5)
    assert difference[1, 2] == 60 and difference[3, 4] == 10 and difference.sum() == 70
    assert background_difference(image[..., 0], background[..., 0])[3, 4] == 10, "gray"
    with pytest.raises(ValueError, match="background image is"):
        background_difference(image, background[:3])
    frames = [background.copy() for _ in range(5)]
    frames[0][0, 0] = frames[3][2, 2] = 255  # the robot passes, in fewer than half the frames
    frames[1][..., 1] = 104  # and a frame a little brighter in green
    np.testing.assert_array_equal(median_background(frames), background)
    with pytest.raises(ValueError, match="frames of one size"):
        median_background([background, background[:3]])


def test_largest_component_keeps_the_biggest_region():
    mask = np.zeros((20, 20), bool)
    mask[1:4, 1:4] = True  # 9 px
    mask[8:18, 8:12] = True  # 40 px
    kept = largest_component(mask)
    assert kept.sum() == 40 and kept[10, 10] and not kept[2, 2]
    assert not largest_component(np.zeros((5, 5), bool)).any()


def test_mask_config_rules():
    with pytest.raises(ConfigError, match="key_color_rgb"):
        PreprocessConfig(threshold_method="color_key")
    with pytest.raises(ConfigError, match="key_tolerance"):
        PreprocessConfig(key_tolerance=0.0)
    with pytest.raises(ConfigError, match="background_threshold"):
        PreprocessConfig(threshold_method="background", background_threshold=-1.0)
    assert PreprocessConfig().threshold_method == "mean", "the paper's threshold stays default"


@pytest.fixture(scope="module")
def cluttered_orange(robot, rig, board):
    """Two full-size frames of the cluttered scene with the orange robot, and their crops."""
    with SimRig(robot, rig, board, SimOptions(**SCENES["cluttered, orange robot"])) as sim:
        frames = [sim.render(t, silhouettes=True) for t in (0.4, 6.1)]
    return frames, scene_crops(frames)


def test_mask_methods_on_a_cluttered_frame(cluttered_orange):
    frames, crops = cluttered_orange
    iou = {
        method: method_ious(frames, crops, method_config(method, ORANGE)).mean()
        for method in ("paper (adaptive mean)", "otsu", "color key + largest")
    }
    assert iou["paper (adaptive mean)"] < 0.25, f"the paper's threshold fails here: {iou}"
    assert iou["color key + largest"] > 0.8, f"floor 0.8: {iou}"
    assert iou["color key + largest"] > iou["otsu"] > iou["paper (adaptive mean)"], iou
    table = format_iou_table({"cluttered": {m: np.array([v]) for m, v in iou.items()}})
    assert table.splitlines()[2].startswith("| cluttered | ")


@pytest.fixture(scope="module")
def cluttered_white(robot, rig, board):
    """Two full-size frames of the cluttered scene with the white robot, their crops, and each
    camera's image of the empty scene (the median of five renders without the robot)."""
    options = SimOptions(**SCENES["cluttered"])
    with SimRig(robot, rig, board, options) as sim:
        frames = [sim.render(t, silhouettes=True) for t in (0.4, 6.1)]
    return frames, scene_crops(frames), empty_scene_backgrounds(robot, rig, board, options)


def test_background_method_finds_the_white_robot_in_clutter(cluttered_white):
    frames, crops, backgrounds = cluttered_white
    white = (0.92, 0.92, 0.88)
    iou = {
        method: method_ious(frames, crops, method_config(method, white), backgrounds)
        for method in ("otsu", "background + largest")
    }
    assert iou["otsu"].mean() < 0.3, f"a global threshold fails here: {iou}"
    assert iou["background + largest"].min() > 0.9, f"every frame above 0.9: {iou}"
    without_largest = dataclasses.replace(
        method_config("background + largest", white), largest_component=False
    )
    assert method_ious(frames, crops, without_largest, backgrounds).mean() > 0.9
    with pytest.raises(ValueError, match="needs each camera's image of the empty scene"):
        method_ious(frames, crops, method_config("background + largest", white))


def test_silhouette_mask_and_iou(cluttered_orange):
    frames, crops = cluttered_orange
    crop = crops["cam0"]
    truth = silhouette_mask(frames[0].silhouettes["cam0"], crop, 256)
    assert truth.shape == (256, 256)
    scale = (256 / crop.size) ** 2
    assert truth.sum() == pytest.approx(frames[0].silhouettes["cam0"].sum() * scale, rel=0.05)
    assert mask_iou(truth, truth) == 1.0 and mask_iou(truth, ~truth) == 0.0


@pytest.mark.parametrize(
    "changes",
    [
        {"threshold_method": "otsu"},
        {"threshold_method": "otsu", "largest_component": True},
        {"threshold_method": "color_key", "key_color_rgb": ORANGE, "largest_component": True},
        {"largest_component": True},
    ],
)
def test_live_masks_equal_the_reference_for_every_method(cluttered_orange, changes):
    frames, crops = cluttered_orange
    cfg = dataclasses.replace(PreprocessConfig(), **changes)
    for frame in frames:
        for cam, crop in crops.items():
            expected = preprocess_image(frame.images[cam], crop, cfg)
            np.testing.assert_array_equal(FastMasker(crop, cfg)(frame.images[cam]), expected)
    pair = PairMasker([crops["cam0"], crops["cam1"]], cfg)
    try:
        images = [frames[0].images["cam0"], frames[0].images["cam1"]]
        np.testing.assert_array_equal(
            pair(images),
            np.stack([preprocess_image(i, crops[c], cfg) for i, c in zip(images, crops)]),
        )
    finally:
        pair.close()


@pytest.mark.parametrize(
    "changes",
    [
        {"largest_component": True},
        {"background_threshold": 12.0, "median_ksize": 5, "invert": False},
    ],
)
def test_live_background_masks_equal_the_reference(cluttered_white, changes):
    frames, crops, backgrounds = cluttered_white
    cfg = dataclasses.replace(PreprocessConfig(threshold_method="background"), **changes)
    for frame in frames:
        for cam in crops:
            for crop in (crops[cam], None):  # None: 480 px to 256 px, the compiled resize
                expected = preprocess_image(frame.images[cam], crop, cfg, backgrounds[cam])
                masker = FastMasker(crop, cfg, backgrounds[cam])
                np.testing.assert_array_equal(masker(frame.images[cam]), expected)
                assert expected.any()
    images = [frames[0].images["cam0"], frames[0].images["cam1"]]
    reference = preprocess_pair(images, list(crops.values()), cfg, list(backgrounds.values()))
    for parallel in (True, False):
        pair = PairMasker(list(crops.values()), cfg, parallel, list(backgrounds.values()))
        try:
            np.testing.assert_array_equal(pair(images), reference)
        finally:
            pair.close()


def test_background_masks_need_a_background_of_the_image_size(cluttered_white):
    frames, crops, backgrounds = cluttered_white
    cfg = PreprocessConfig(threshold_method="background")
    image, crop = frames[0].images["cam0"], crops["cam0"]
    with pytest.raises(ValueError, match="needs each camera's image of the empty scene"):
        FastMasker(crop, cfg)
    with pytest.raises(ValueError, match="needs each camera's image of the empty scene"):
        preprocess_image(image, crop, cfg)
    small = backgrounds["cam0"][:-8, :-8]
    with pytest.raises(ValueError, match="background image is"):
        FastMasker(crop, cfg, small)(image)
    with pytest.raises(ValueError, match="background image is"):
        preprocess_image(image, crop, cfg, small)
    with pytest.raises(ValueError, match="one background per camera"):
        PairMasker([crop, crop], cfg, backgrounds=[backgrounds["cam0"]])
    other = PreprocessConfig()  # other methods ignore a background
    np.testing.assert_array_equal(
        FastMasker(crop, other, small)(image), preprocess_image(image, crop, other)
    )


# -- commands ----------------------------------------------------------------------------------


def test_sim_commands_take_the_scene_flags(tmp_path, repo_root, capsys):
    from voke.cli import main
    from voke.data.dataset import read_dataset

    configs = repo_root / "configs"
    common = ["--robot", str(configs / "robots/waxcast-stripes.yaml")]
    common += ["--rig", str(repo_root / "tests/fixtures/mocap/sim-small-rig.yaml")]
    common += ["--board", str(configs / "boards/base.yaml")]
    scene = ["--background", "textured", "--clutter", "3", "--robot-color", "0.95,0.45,0.1"]
    out = tmp_path / "ds"
    assert main(["sim", "dataset", *common, *scene, "--frames", "2", "--out", str(out)]) == 0
    source = read_dataset(out).meta.source
    assert source == (
        "voke sim (seed 0; background=textured, clutter_objects=3, "
        "robot_color_rgb=(0.95, 0.45, 0.1))"
    )
    picture = tmp_path / "frame.png"
    assert main(["sim", "frame", *common, *scene, "--out", str(picture)]) == 0
    assert cv2.imread(str(picture)).shape == (240, 640, 3)
    with pytest.raises(SystemExit) as exit_info:
        main(["sim", "frame", *common, "--robot-color", "2,0,0", "--out", str(picture)])
    assert exit_info.value.code == 2
    assert "R,G,B" in capsys.readouterr().err


def test_compare_methods_command_prints_the_table(repo_root, capsys):
    from voke.cli import main

    rig = str(repo_root / "tests/fixtures/mocap/sim-small-rig.yaml")
    args = ["preprocess", "compare-methods", "--rig", rig, "--frames", "1"]
    assert main([*args, "--scene", "plain", "--scene", "cluttered, orange robot"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("| scene | paper (adaptive mean) | otsu |")
    assert lines[2].startswith("| plain | ") and lines[3].startswith("| cluttered, orange robot")
    assert main([*args, "--scene", "moon"]) == 2
