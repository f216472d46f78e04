"""`voke-align save` / `check` end to end on the simulated rig: repeatability under image noise, a
known camera move, the live path with --watch, and every kind of bad input (exit status 2, no
file damaged)."""

from __future__ import annotations

import json
import math
import re
from dataclasses import replace

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from voke.config import dump_config
from voke_align.cli import main

RIG = "configs/rigs/sim.yaml"
BOARD = "configs/boards/base.yaml"
ROBOT = "configs/robots/waxcast-stripes.yaml"
NOISE_SIGMA = 3.0  # grey levels


@pytest.fixture(scope="module")
def noisy_sim(robot, rig, board):
    """A second simulated rig whose images carry Gaussian noise (a few grey levels)."""
    from voke.sim.rig import SimOptions, SimRig

    sim = SimRig(robot, rig, board, SimOptions(noise_sigma=NOISE_SIGMA, seed=11))
    yield sim
    sim.close()


def _write_frames(sim, folder, name: str, n: int, t_s: float = 0.0) -> list[str]:
    """Render n frames, write them as PNG, return the --image arguments."""
    folder.mkdir(parents=True, exist_ok=True)
    args = []
    for i in range(n):
        frame = sim.render(t_s)
        for cam, image in frame.images.items():
            path = folder / f"{name}-{cam}-{i}.png"
            cv2.imwrite(str(path), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
            args += ["--image", f"{cam}={path}"]
    return args


def _check_json(capsys, argv) -> tuple[int, dict]:
    rc = main(argv)
    out = capsys.readouterr().out
    return rc, json.loads(out)


def test_save_check_repeatability_and_a_known_move(noisy_sim, tmp_path, capsys, request):
    """Unmoved cameras repeat within 0.05 mm / 0.005 degrees across re-renders with noise; a
    2 mm / 0.2 degree move of cam0 is reported within 0.2 mm / 0.02 degrees."""
    ref = tmp_path / "ref.yaml"
    images = _write_frames(noisy_sim, tmp_path / "img", "ref", 3)
    assert main(["save", "--rig", RIG, "--board", BOARD, "--out", str(ref), *images]) == 0
    assert "wrote" in capsys.readouterr().out
    check = ["check", "--rig", RIG, "--board", BOARD, "--reference", str(ref), "--json"]

    images = _write_frames(noisy_sim, tmp_path / "img", "same", 3)
    rc, result = _check_json(capsys, [*check, *images])
    assert rc == 0 and result["aligned"] is True
    report = []
    for cam, entry in result["cameras"].items():
        report.append(
            f"{cam} unmoved: {entry['translation_mm']:.4f} mm, {entry['rotation_deg']:.5f} deg"
        )
        assert entry["translation_mm"] < 0.05
        assert entry["rotation_deg"] < 0.005
        assert entry["guidance"][0].startswith("Aligned")
        assert set(entry) == {
            "aligned",
            "translation_mm",
            "rotation_deg",
            "translation_cam_mm",
            "pan_tilt_roll_deg",
            "pixel_shift_px",
            "reprojection_rms_px",
            "tags_used",
            "guidance",
        }
        assert len(entry["tags_used"]) >= 4

    move_m = 0.002 * np.array([0.6, -0.5, 0.6245]) / np.linalg.norm([0.6, -0.5, 0.6245])
    rotvec = np.radians(0.2) * np.array([0.6, 0.64, -0.48])  # 0.2 degrees
    try:
        noisy_sim.nudge_camera("cam0", move_m, rotvec)
        images = _write_frames(noisy_sim, tmp_path / "img", "moved", 3)
    finally:
        noisy_sim.reset_cameras()
    rc, result = _check_json(capsys, [*check, *images])
    assert rc == 1 and result["aligned"] is False
    cam0, cam1 = result["cameras"]["cam0"], result["cameras"]["cam1"]
    assert cam1["aligned"] is True
    measured = np.array(cam0["translation_cam_mm"])
    error_mm = np.linalg.norm(measured - move_m * 1000)
    R_true = Rotation.from_rotvec(rotvec)
    R_meas = Rotation.from_euler("YXZ", np.radians(cam0["pan_tilt_roll_deg"]))
    error_deg = math.degrees((R_true.inv() * R_meas).magnitude())
    report.append(
        f"cam0 moved {np.linalg.norm(move_m) * 1000:.3f} mm / 0.2 deg: measured "
        f"{cam0['translation_mm']:.3f} mm / {cam0['rotation_deg']:.4f} deg, error {error_mm:.4f} mm "
        f"/ {error_deg:.5f} deg"
    )
    assert error_mm < 0.2
    assert abs(cam0["translation_mm"] - np.linalg.norm(move_m) * 1000) < 0.2
    assert error_deg < 0.02
    assert abs(cam0["rotation_deg"] - 0.2) < 0.02
    assert cam0["pixel_shift_px"] > 0.5
    assert len(cam0["guidance"]) >= 2 and cam0["guidance"][1].startswith("Then ")

    # The human-readable report says the same and names the camera to fix.
    assert main([*check[:-1], *images]) == 1
    text = capsys.readouterr().out
    assert "cam0: NOT ALIGNED" in text and "cam1: ALIGNED" in text
    assert "some cameras are not aligned" in text
    if request.config.getoption("capture") == "no":  # pytest -s shows the measured figures
        with capsys.disabled():
            print("\n" + "\n".join(report))


def test_live_save_and_watch(tmp_path, capsys):
    ref = tmp_path / "live.yaml"
    live = ["--rig", RIG, "--board", BOARD, "--robot", ROBOT]
    assert main(["save", *live, "--frames", "2", "--out", str(ref)]) == 0
    capsys.readouterr()
    argv = ["check", *live, "--reference", str(ref), "--watch", "--updates", "2", "--frames", "1"]
    assert main([*argv, "--json"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 2
    for line in lines:
        update = json.loads(line)
        assert update["aligned"] is True
        assert set(update["cameras"]) == {"cam0", "cam1"}
    assert main(argv) == 0
    assert "all cameras aligned" in capsys.readouterr().out
    # A saved reference is never overwritten silently.
    first = ref.read_text()
    assert main(["save", *live, "--frames", "1", "--out", str(ref)]) == 0
    assert "kept the previous reference as" in capsys.readouterr().out
    backups = list(tmp_path.glob("live.*.bak.yaml"))
    assert len(backups) == 1 and backups[0].read_text() == first


@pytest.fixture(scope="module")
def still(sim_rig, tmp_path_factory):
    """One clean frame pair as PNG files, and the frame's ground truth."""
    folder = tmp_path_factory.mktemp("still")
    sim_rig.reset_cameras()
    frame = sim_rig.render(0.0)
    paths = {}
    for cam, image in frame.images.items():
        paths[cam] = folder / f"{cam}.png"
        cv2.imwrite(str(paths[cam]), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
    return folder, paths, frame


def _save(out, images: dict, board=BOARD, rig=RIG) -> int:
    argv = ["save", "--rig", rig, "--board", str(board), "--out", str(out)]
    for cam, path in images.items():
        argv += ["--image", f"{cam}={path}"]
    return main(argv)


def test_bad_input_exits_2_and_damages_nothing(still, board, rig, tmp_path, capsys):
    folder, paths, frame = still
    ref = tmp_path / "ref.yaml"
    assert _save(ref, paths) == 0
    capsys.readouterr()
    saved = ref.read_bytes()

    def image(name, img):
        path = tmp_path / name
        cv2.imwrite(str(path), img)
        return path

    black = image("black.png", np.zeros((480, 640, 3), np.uint8))
    small = image("small.png", cv2.resize(cv2.imread(str(paths["cam0"])), (320, 240)))
    foreign = tmp_path / "foreign.yaml"
    dump_config(replace(board, tags=tuple(replace(t, id=t.id + 10) for t in board.tags)), foreign)
    wrong_size = tmp_path / "wrong-size.yaml"
    dump_config(replace(board, tag_size_m=0.035), wrong_size)
    cases = [
        ({**paths, "cam0": black}, BOARD, f"cam0 ({black}): no tag36h11 tag visible"),
        (
            {**paths, "cam1": small},
            BOARD,
            "the image is 320x240 pixels but the camera's intrinsics are for 640x480",
        ),
        (paths, foreign, "none of board 'base'"),
        (paths, wrong_size, r"look 4\d\.\d mm wide but board 'base' says tag_size_m 0\.035"),
        ({**paths, "cam7": paths["cam0"]}, BOARD, "camera 'cam7' is not in rig 'sim'"),
        ({"cam0": paths["cam0"]}, BOARD, "not for cam1"),
        ({**paths, "cam0": tmp_path / "missing.png"}, BOARD, "missing.png: image not found"),
    ]
    for images, board_file, message in cases:
        assert _save(ref, images, board_file) == 2, message
        err = capsys.readouterr().err
        assert re.search(message, err) if message.startswith("look") else message in err, err
        assert err.startswith("voke-align: error:")
    assert ref.read_bytes() == saved
    assert not list(tmp_path.glob("*.bak.yaml"))

    still_images = ["--image", f"cam0={paths['cam0']}", "--image", f"cam1={paths['cam1']}"]
    check = ["check", "--rig", RIG, "--board", BOARD, *still_images]
    assert main([*check, "--reference", str(ref)]) == 0
    truncated = tmp_path / "truncated.yaml"
    truncated.write_bytes(saved[: len(saved) // 2])
    edited = tmp_path / "edited.yaml"
    edited.write_text(saved.decode().replace("reprojection_rms_px", "reprojection_error", 1))
    capsys.readouterr()
    for path, message in [
        (truncated, f"{truncated}: "),
        (edited, f"{edited}: cameras[0].reprojection_error: unknown key"),
        (tmp_path / "none.yaml", "cannot read the reference"),
    ]:
        assert main([*check, "--reference", str(path)]) == 2
        assert message in capsys.readouterr().err
    argv = ["check", "--rig", RIG, "--board", str(wrong_size), *still_images]
    assert main([*argv, "--reference", str(ref)]) == 2
    assert "saved with board 'base'" in capsys.readouterr().err
    # Live --watch makes no sense with still images; a simulated rig needs a robot.
    assert main([*check, "--reference", str(ref), "--watch"]) == 2
    assert "leave out --image" in capsys.readouterr().err
    assert main(["check", "--rig", RIG, "--board", BOARD, "--reference", str(ref)]) == 2
    assert "give --robot" in capsys.readouterr().err


def test_one_visible_tag_still_works_with_a_warning(still, tmp_path, capsys):
    folder, paths, frame = still
    img = cv2.imread(str(paths["cam0"]))
    keep = 0
    for tag_id, corners in frame.tag_corners_px["cam0"].items():
        if tag_id != keep:
            centre = corners.mean(axis=0)
            cover = centre + 1.6 * (corners - centre)  # the tag and its white border
            cv2.fillPoly(img, [np.round(cover).astype(np.int32)], (0, 0, 0))
    one = tmp_path / "one-tag.png"
    cv2.imwrite(str(one), img)
    ref = tmp_path / "one.yaml"
    assert _save(ref, {**paths, "cam0": one}) == 0
    captured = capsys.readouterr()
    assert "cam0: only one tag (id 0) visible" in captured.err
    assert "cam0: at" in captured.out and "tags [0]" in captured.out


def test_check_compares_on_the_tags_both_saw(still, tmp_path, capsys):
    """A tag hidden now but seen in the reference is left out of both poses (with a note)."""
    folder, paths, frame = still
    ref = tmp_path / "ref.yaml"
    assert _save(ref, paths) == 0
    hidden_id = sorted(frame.tag_corners_px["cam1"])[0]
    img = cv2.imread(str(paths["cam1"]))
    corners = frame.tag_corners_px["cam1"][hidden_id]
    centre = corners.mean(axis=0)
    cv2.fillPoly(img, [np.round(centre + 1.6 * (corners - centre)).astype(np.int32)], (0, 0, 0))
    hidden = tmp_path / "hidden.png"
    cv2.imwrite(str(hidden), img)
    capsys.readouterr()
    argv = ["check", "--rig", RIG, "--board", BOARD, "--reference", str(ref)]
    argv += ["--image", f"cam0={paths['cam0']}", "--image", f"cam1={hidden}"]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "note: compared on tags" in out
    assert main([*argv, "--json"]) == 0
    entry = json.loads(capsys.readouterr().out)["cameras"]["cam1"]
    assert hidden_id not in entry["tags_used"]
    assert entry["translation_mm"] < 0.05 and entry["rotation_deg"] < 0.005


def test_check_takes_its_tolerances_from_the_runs_camera_offset_sweep(still, tmp_path, capsys):
    folder, paths, frame = still
    ref = tmp_path / "ref.yaml"
    assert _save(ref, paths) == 0
    run = tmp_path / "run"
    (run / "robustness").mkdir(parents=True)
    sweep = run / "robustness" / "camera-offset.json"
    # a network so sensitive that even the measurement noise of an unmoved camera is too much
    sweep.write_text(json.dumps({"tolerance_mm": 1e-6, "tolerance_deg": 1e-7}))
    # cam0's image moved by a fifth of a pixel: well within the default tolerances
    img = cv2.imread(str(paths["cam0"]))
    moved = tmp_path / "moved.png"
    shift = np.float32([[1, 0, 0.2], [0, 1, 0]])
    cv2.imwrite(str(moved), cv2.warpAffine(img, shift, (img.shape[1], img.shape[0])))
    argv = ["check", "--rig", RIG, "--board", BOARD, "--reference", str(ref)]
    argv += ["--image", f"cam0={moved}", "--image", f"cam1={paths['cam1']}"]
    capsys.readouterr()
    assert main(argv) == 0
    assert "tolerance 0.5 mm / 0.05 degrees from the default" in capsys.readouterr().out
    assert main([*argv, "--run", str(run)]) == 1
    out = capsys.readouterr().out
    assert f"from the camera-offset sweep {sweep}" in out and "some cameras are not aligned" in out
    assert main([*argv, "--run", str(run), "--tolerance-mm", "1", "--tolerance-deg", "1"]) == 0


def test_serve_refuses_a_tolerance_that_is_not_positive(capsys):
    argv = ["serve", "--rig", RIG, "--board", BOARD, "--robot", "configs/robots/waxcast.yaml"]
    assert main([*argv, "--tolerance-mm", "0"]) == 2
    assert "--tolerance-mm and --tolerance-deg must be > 0" in capsys.readouterr().err
