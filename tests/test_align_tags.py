"""AprilTag detection: the C library's own test photos, the binding's defects, corner refinement
(with and without lens distortion) and ``voke-align detect``."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import threading

import cv2
import numpy as np
import pytest

from voke.board import tag_image
from voke.geometry import Intrinsics, project_points
from voke_align.cli import main
from voke_align.tags import (
    DetectorSettings,
    _detector,
    detect_tags,
    quad_center,
    refine_corners,
)

UPSTREAM_MAX_CORNER_ERROR_PX = 0.5


def _read_expected(path) -> list[tuple[int, np.ndarray]]:
    out = []
    for line in path.read_text().splitlines():
        if line.strip():
            tag_id, rest = line.split(",", 1)
            values = [float(v) for v in re.findall(r"-?\d+\.?\d*", rest)]
            out.append((int(tag_id), np.array(values).reshape(4, 2)))
    return out


def _match(expected, found) -> tuple[int, float, int]:
    """(matched expected detections, worst corner error of the matches, unmatched detections)."""
    used: set[int] = set()
    worst = 0.0
    for tag_id, corners in expected:
        errors = [
            (np.abs(np.asarray(d["corners_px"]) - corners).max(), k)
            for k, d in enumerate(found)
            if d["id"] == tag_id and k not in used
        ]
        if errors and min(errors)[0] <= UPSTREAM_MAX_CORNER_ERROR_PX:
            error, k = min(errors)
            used.add(k)
            worst = max(worst, error)
    return len(used), worst, len(found) - len(used)


def test_upstream_photos_match_the_c_library(shared_data, capsys):
    """`voke-align detect --json` on the AprilTag library's three test photos finds what its own
    test expects: at least 45 of the 47 detections with every corner within 0.5 px, at most 2
    extra detections."""
    folder = shared_data / "apriltag-upstream"
    photos = sorted(folder.glob("*.jpg"))
    assert len(photos) == 3
    matched = expected_total = extra = 0
    worst = 0.0
    for photo in photos:
        assert main(["detect", str(photo), "--json"]) == 0
        found = json.loads(capsys.readouterr().out)["detections"]
        expected = _read_expected(photo.with_suffix(".txt"))
        n, w, x = _match(expected, found)
        matched, expected_total, extra = matched + n, expected_total + len(expected), extra + x
        worst = max(worst, w)
    assert expected_total == 47
    assert matched >= 45, f"matched {matched} of 47"
    assert extra <= 2
    assert worst <= UPSTREAM_MAX_CORNER_ERROR_PX


def test_text_output_has_the_upstream_layout(shared_data, capsys):
    photo = shared_data / "apriltag-upstream" / "34139872896_defdb2f8d9_c.jpg"
    assert main(["detect", str(photo)]) == 0
    lines = capsys.readouterr().out.splitlines()
    expected = _read_expected(photo.with_suffix(".txt"))
    assert len(lines) >= len(expected) - 1
    first = re.match(r"(\d+), \(([\d.]+) ([\d.]+)\), .*margin ([\d.]+), hamming (\d)", lines[0])
    assert first, lines[0]
    assert int(first.group(1)) == expected[0][0]


def test_detect_without_tags_exits_1_and_bad_file_exits_2(tmp_path, capsys):
    blank = tmp_path / "blank.png"
    cv2.imwrite(str(blank), np.full((120, 160), 255, np.uint8))
    assert main(["detect", str(blank)]) == 1
    assert "0 tag36h11 tag(s)" in capsys.readouterr().err
    assert main(["detect", str(tmp_path / "missing.png")]) == 2
    assert "image not found" in capsys.readouterr().err
    assert main(["detect", str(blank), "--family", "tag99h1"]) == 2
    assert "unknown tag family" in capsys.readouterr().err


def test_decode_sharpening_reaches_the_c_detector():
    """The binding truncates 0.25 to 0; the value must be written into the C struct."""
    det = _detector("tag36h11", DetectorSettings(decode_sharpening=0.25))
    assert det.tag_detector_ptr.contents.decode_sharpening == pytest.approx(0.25)


def _two_family_image() -> np.ndarray:
    """A tag36h11 (id 7) and a tag25h9 (id 3) side by side on white."""
    a = tag_image("tag36h11", 7, 12, white_border_cells=2)
    b = tag_image("tag25h9", 3, 14, white_border_cells=2)
    h = max(a.shape[0], b.shape[0])
    img = np.full((h + 40, a.shape[1] + b.shape[1] + 60), 255, np.uint8)
    img[20 : 20 + a.shape[0], 20 : 20 + a.shape[1]] = a
    img[20 : 20 + b.shape[0], 40 + a.shape[1] : 40 + a.shape[1] + b.shape[1]] = b
    return img


def test_each_family_has_its_own_detector():
    img = _two_family_image()
    assert [d.tag_id for d in detect_tags(img, "tag36h11")] == [7]
    assert [d.tag_id for d in detect_tags(img, "tag25h9")] == [3]
    assert _detector("tag36h11", DetectorSettings()) is _detector("tag36h11", DetectorSettings())


def test_one_long_lived_detector_per_thread():
    img = _two_family_image()
    main_detector = _detector("tag36h11", DetectorSettings())
    seen = {}

    def work(k: int) -> None:
        found = [detect_tags(img, "tag36h11") for _ in range(3)]
        seen[k] = (id(_detector("tag36h11", DetectorSettings())), found)

    threads = [threading.Thread(target=work, args=(k,)) for k in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    ids = {seen[k][0] for k in seen}
    assert len(ids) == 2 and id(main_detector) not in ids
    for _, found in seen.values():
        assert all(np.allclose(f[0].corners_px, found[0][0].corners_px) for f in found)


def test_refined_corners_are_more_repeatable_under_noise(robot, rig, board):
    """On the simulated rig with image noise, the ECC-refined tag centres scatter less than the
    detector's and sit on the ground truth."""
    from voke.sim.rig import SimOptions, SimRig

    with SimRig(robot, rig, board, SimOptions(noise_sigma=3.0, seed=5)) as sim:
        raw, refined, truth = [], [], None
        for _ in range(4):
            frame = sim.render(0.0)
            image, intr = frame.images["cam0"], sim.intrinsics["cam0"]
            truth = frame.tag_corners_px["cam0"]
            dets = [d for d in detect_tags(image) if d.tag_id in truth]
            ref = refine_corners(image, dets, intr)
            assert all(d.refined for d in ref)
            raw.append({d.tag_id: d.corners_opencv_px for d in dets})
            refined.append({d.tag_id: d.corners_opencv_px for d in ref})
    ids = sorted(set.intersection(*(set(r) for r in refined)))
    assert len(ids) >= 4

    def scatter(runs):
        return np.mean([np.std([r[i] for r in runs], axis=0).mean() for i in ids])

    assert scatter(refined) < 0.6 * scatter(raw)
    centre_errors = [
        np.linalg.norm(quad_center(r[i]) - quad_center(truth[i])) for r in refined for i in ids
    ]
    assert max(centre_errors) < 0.1


def _distorted_tag_scene():
    """A tag36h11 tag seen obliquely through a lens with strong barrel distortion."""
    intr = Intrinsics(640, 480, 500.0, 500.0, 322.0, 238.0, (-0.28, 0.09, 0.001, -0.0005, 0.0))
    ppc = 24
    tag = tag_image("tag36h11", 11, ppc)  # 10 x 10 cells with the white border
    size_m = 0.12  # the black square
    cell = size_m / 8
    # Tag plane points of the template's pixel centres: x right, y up, metres.
    T_cam_tag = np.eye(4)
    # Tag x right, y up, z towards the camera; then tilted by about 30 degrees.
    T_cam_tag[:3, :3] = cv2.Rodrigues(np.array([0.45, -0.3, 0.1]))[0] @ np.diag([1.0, -1.0, -1.0])
    T_cam_tag[:3, 3] = [-0.16, 0.1, 0.5]
    # Render: for every distorted pixel, find its ray, intersect the tag plane, sample the tag.
    u, v = np.meshgrid(np.arange(640, dtype=np.float64), np.arange(480, dtype=np.float64))
    pix = np.stack([u.ravel(), v.ravel()], axis=1).reshape(-1, 1, 2)
    rays = cv2.undistortPoints(pix, intr.K, intr.dist_array).reshape(-1, 2)
    rays = np.column_stack([rays, np.ones(len(rays))])
    R, t = T_cam_tag[:3, :3], T_cam_tag[:3, 3]
    n = R[:, 2]
    s = (n @ t) / (rays @ n)
    p_tag = (rays * s[:, None] - t) @ R  # points in the tag frame
    col = (p_tag[:, 0] / cell + 5) * ppc - 0.5
    row = (5 - p_tag[:, 1] / cell) * ppc - 0.5
    map_x = col.reshape(480, 640).astype(np.float32)
    map_y = row.reshape(480, 640).astype(np.float32)
    # Supersample by blurring the template to the pixel footprint first.
    blurred = cv2.GaussianBlur(tag.astype(np.float32), (0, 0), ppc / 6)
    img = cv2.remap(blurred, map_x, map_y, cv2.INTER_LINEAR, borderValue=255.0)
    img = np.clip(img, 0, 255).astype(np.uint8)
    h = size_m / 2
    corners_tag = np.array([[-h, -h, 0], [h, -h, 0], [h, h, 0], [-h, h, 0]])
    truth = project_points(corners_tag @ R.T + t, intr)
    return img, intr, truth


def test_refinement_handles_lens_distortion():
    img, intr, truth = _distorted_tag_scene()
    dets = detect_tags(img)
    assert [d.tag_id for d in dets] == [11]
    refined = refine_corners(img, dets, intr)[0]
    assert refined.refined
    error = np.linalg.norm(refined.corners_opencv_px - truth, axis=1).max()
    assert error < 0.1, f"refined corners off by {error:.3f} px"
    assert error < np.linalg.norm(dets[0].corners_opencv_px - truth, axis=1).max()
    # Without the distortion model a homography cannot fit the bent tag.
    plain = refine_corners(img, dets, None)[0]
    assert np.linalg.norm(plain.corners_opencv_px - truth, axis=1).max() > 3 * error


def test_detectors_are_destroyed_in_a_safe_order():
    """The holder frees the C detector before its family and disarms the binding's __del__
    (which frees them the other way round, a use-after-free); threads that end drop theirs."""
    from voke_align.tags import _OwnedDetector

    holder = _OwnedDetector("tag36h11", DetectorSettings())
    det = holder.detector
    del holder
    assert det.tag_detector_ptr is None and det.tag_families == {}
    script = (
        "import threading, numpy as np\n"
        "from voke_align.tags import detect_tags, DetectorSettings\n"
        "img = np.zeros((120, 120), np.uint8)\n"
        "def work():\n"
        "    detect_tags(img, settings=DetectorSettings(quad_decimate=2.0))\n"
        "for _ in range(50):\n"
        "    t = threading.Thread(target=work); t.start(); t.join()\n"
        "print('ok')\n"
    )
    run = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=120
    )
    assert run.returncode == 0 and run.stdout.strip() == "ok", run.stderr
