"""Intrinsic calibration: OpenCV's published chessboard calibration, a synthetic ChArUco
calibration, the output format, and bad input."""

from __future__ import annotations

import sys

import cv2
import numpy as np
import pytest

from voke.geometry import read_opencv_calibration
from voke_align.calibrate import CharucoTarget, calibrate, collect_views
from voke_align.cli import main

#: Keys OpenCV's calibration sample writes (samples/cpp/calibration.cpp).
SAMPLE_KEYS = (
    "calibration_time",
    "nframes",
    "image_width",
    "image_height",
    "board_width",
    "board_height",
    "square_size",
    "aspectRatio",
    "flags",
    "camera_matrix",
    "distortion_coefficients",
    "avg_reprojection_error",
    "per_view_reprojection_errors",
    "extrinsic_parameters",
)


def _published(folder):
    fs = cv2.FileStorage(str(folder / "left_intrinsics.yml"), cv2.FILE_STORAGE_READ)
    K = fs.getNode("camera_matrix").mat()
    rms = fs.getNode("avg_reprojection_error").real()
    fs.release()
    return K, rms


@pytest.mark.parametrize("extra", [[], ["--fix-aspect-ratio"]], ids=["free", "fixed-aspect"])
def test_chessboard_reproduces_opencvs_published_calibration(shared_data, tmp_path, capsys, extra):
    folder = shared_data / "opencv-chessboard-left"
    images = sorted(str(p) for p in folder.glob("left*.jpg"))
    assert len(images) == 13
    out = tmp_path / "left.yaml"
    argv = ["calibrate", "--chessboard", "9x6", "--square", "0.025", *images, "--out", str(out)]
    assert main(argv + extra) == 0
    captured = capsys.readouterr()
    K_pub, _ = _published(folder)
    intr = read_opencv_calibration(out, expected_size=(640, 480))
    assert intr.fx == pytest.approx(K_pub[0, 0], rel=0.005)
    assert intr.fy == pytest.approx(K_pub[1, 1], rel=0.005)
    assert abs(intr.cx - K_pub[0, 2]) <= 2 and abs(intr.cy - K_pub[1, 2]) <= 2
    fs = cv2.FileStorage(str(out), cv2.FILE_STORAGE_READ)
    keys = set(fs.root().keys())
    rms = fs.getNode("avg_reprojection_error").real()
    per_view = fs.getNode("per_view_reprojection_errors").mat().ravel()
    assert fs.getNode("extrinsic_parameters").mat().shape == (13, 6)
    fs.release()
    expected_keys = set(SAMPLE_KEYS) - (set() if extra else {"aspectRatio"})
    assert expected_keys <= keys
    assert rms <= 0.45
    assert len(per_view) == 13
    # left02 is the sample's worst view (1.18 px published): it must be flagged.
    assert "left02.jpg: reprojection error" in captured.err
    assert "left01.jpg: reprojection error" not in captured.err
    # Nothing is overwritten silently.
    before = out.read_bytes()
    assert main(argv) == 2
    assert "exists" in capsys.readouterr().err
    assert out.read_bytes() == before


def _charuco_views(target: CharucoTarget, K: np.ndarray, dist: np.ndarray, folder, n=6):
    """Images of a ChArUco board printed flat, seen from n poses through a lens."""
    board = target.board()
    ppm = 4000  # board pixels per metre
    w_m, h_m = target.columns * target.square_m, target.rows * target.square_m
    sheet = board.generateImage((int(w_m * ppm), int(h_m * ppm)), marginSize=0, borderBits=1)
    rng = np.random.default_rng(4)
    files = []
    u, v = np.meshgrid(np.arange(640, dtype=np.float64), np.arange(480, dtype=np.float64))
    pix = np.stack([u.ravel(), v.ravel()], axis=1).reshape(-1, 1, 2)
    rays = cv2.undistortPoints(pix, K, dist).reshape(-1, 2)
    rays = np.column_stack([rays, np.ones(len(rays))])
    blurred = cv2.GaussianBlur(sheet.astype(np.float32), (0, 0), 2.0)
    for k in range(n):
        # Board x right, y down, z away from the camera (OpenCV's board frame), tilted.
        rvec = rng.uniform(-0.45, 0.45, 3) * [1, 1, 0.3]
        R = cv2.Rodrigues(rvec)[0]
        t = np.array([-w_m / 2, -h_m / 2, 0]) @ R.T + [0, 0, rng.uniform(0.3, 0.42)]
        t[:2] += rng.uniform(-0.04, 0.04, 2)
        n_ = R[:, 2]
        s = (n_ @ t) / (rays @ n_)
        p = (rays * s[:, None] - t) @ R  # board plane coordinates, metres (x right, y down)
        map_x = (p[:, 0] * ppm - 0.5).reshape(480, 640).astype(np.float32)
        map_y = (p[:, 1] * ppm - 0.5).reshape(480, 640).astype(np.float32)
        img = cv2.remap(blurred, map_x, map_y, cv2.INTER_LINEAR, borderValue=255.0)
        path = folder / f"view{k}.png"
        cv2.imwrite(str(path), np.clip(img, 0, 255).astype(np.uint8))
        files.append(str(path))
    return files


def test_charuco_calibration_recovers_the_lens(tmp_path, capsys):
    K = np.array([[520.0, 0, 325.0], [0, 520.0, 236.0], [0, 0, 1]])
    dist = np.array([-0.2, 0.06, 0.0, 0.0, 0.0])
    target = CharucoTarget(7, 5, 0.03, 0.022, "DICT_5X5_100")
    files = _charuco_views(target, K, dist, tmp_path)
    views, skipped, size = collect_views(files, target)
    assert size == (640, 480)
    assert len(views) >= 5, f"board found in {len(views)} views, skipped {skipped}"
    result = calibrate(views, size, skipped=skipped)
    i = result.intrinsics
    assert i.fx == pytest.approx(520, rel=0.01) and i.fy == pytest.approx(520, rel=0.01)
    assert abs(i.cx - 325) < 3 and abs(i.cy - 236) < 3
    assert i.dist[0] == pytest.approx(-0.2, abs=0.03)
    assert result.rms_px < 0.3
    # The same through the command line.
    out = tmp_path / "charuco.yaml"
    argv = ["calibrate", "--charuco", "7x5", "--square", "0.03", "--marker", "0.022", *files]
    assert main([*argv, "--out", str(out)]) == 0
    assert read_opencv_calibration(out).fx == pytest.approx(i.fx, rel=1e-6)


def test_bad_calibration_input(tmp_path, capsys, shared_data):
    folder = shared_data / "opencv-chessboard-left"
    out = tmp_path / "c.yaml"
    two = [str(folder / "left01.jpg"), str(folder / "left03.jpg")]
    cases = [
        (["--chessboard", "9x6", "--square", "0.025", *two], "at least 3"),
        (["--chessboard", "9x6", "--square", "0.025", str(tmp_path / "nope.jpg")], "not found"),
        (["--chessboard", "9x6", *two], "--square"),
        (["--square", "0.025", *two], "exactly one of --chessboard"),
        (["--charuco", "5x7", "--square", "0.04", *two], "--marker"),
    ]
    for args, message in cases:
        assert main(["calibrate", *args, "--out", str(out)]) == 2
        assert message in capsys.readouterr().err
    assert not out.exists()
    blank = tmp_path / "small.png"
    cv2.imwrite(str(blank), np.full((240, 320), 128, np.uint8))
    argv = ["calibrate", "--chessboard", "9x6", "--square", "0.025", *two, str(blank)]
    assert main([*argv, "--out", str(out)]) == 2
    assert "320x240, the first was 640x480" in capsys.readouterr().err


def test_realsense_needs_the_extra(tmp_path, capsys):
    try:
        import pyrealsense2  # noqa: F401

        pytest.skip("pyrealsense2 is installed; this test checks the message without it")
    except ImportError:
        pass
    out = tmp_path / "rs.yaml"
    assert main(["calibrate", "--realsense", "--out", str(out)]) == 2
    assert "pip install 'voke[realsense]'" in capsys.readouterr().err
    assert not out.exists()


class _FakeRealSense:
    """A stand-in for pyrealsense2 (hardware that cannot exist here): one D435 colour stream."""

    class stream:  # noqa: N801 - mirrors the module's names
        color = "color"

    class format:  # noqa: N801
        rgb8 = "rgb8"

    class camera_info:  # noqa: N801
        serial_number = "serial"

    class intrinsics:  # noqa: N801
        width, height, fx, fy, ppx, ppy = 640, 480, 615.2, 615.9, 322.4, 241.7
        coeffs = [0.01, -0.02, 0.0, 0.0, 0.003]

    def __init__(self) -> None:
        self.started, self.stopped, self.enabled = [], [], []

    def config(self):
        fake = self

        class Config:
            def enable_device(self, serial):
                fake.enabled.append(serial)

            def enable_stream(self, *args):
                fake.started.append(args)

        return Config()

    def pipeline(self):
        fake = self

        class Profile:
            def get_device(self):
                return type("Device", (), {"get_info": lambda self, key: "123456"})()

            def get_stream(self, kind):
                video = type("Video", (), {"get_intrinsics": lambda self: fake.intrinsics})()
                return type("Stream", (), {"as_video_stream_profile": lambda self: video})()

        class Pipeline:
            def start(self, config):
                return Profile()

            def stop(self):
                fake.stopped.append(True)

        return Pipeline()


def test_realsense_factory_intrinsics_are_written(tmp_path, capsys, monkeypatch):
    fake = _FakeRealSense()
    monkeypatch.setitem(sys.modules, "pyrealsense2", fake)
    out = tmp_path / "rs.yaml"
    assert main(["calibrate", "--realsense", "123456", "--size", "640x480", "--out", str(out)]) == 0
    assert "realsense:123456" in capsys.readouterr().out
    assert fake.enabled == ["123456"] and fake.stopped == [True]
    assert fake.started == [("color", 640, 480, "rgb8", 30)]
    intr = read_opencv_calibration(out, expected_size=(640, 480))
    assert (intr.fx, intr.fy, intr.cx, intr.cy) == (615.2, 615.9, 322.4, 241.7)
    assert intr.dist == pytest.approx((0.01, -0.02, 0.0, 0.0, 0.003))
