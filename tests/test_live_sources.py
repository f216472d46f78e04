"""Frame sources: pairing by time stamp, stopped cameras, and every source over real files."""

from __future__ import annotations

import math
import sys
import threading
import time
import types
from pathlib import Path

import cv2
import numpy as np
import pytest

from voke.sources import (
    CameraFrame,
    CameraTimeoutError,
    DatasetSource,
    FrameSource,
    ImageFolderReader,
    OpenCVCameraReader,
    PairingError,
    PairMatcher,
    RealSenseReader,
    SimSource,
    SourceError,
    StereoFrame,
    SyncedSource,
    VideoFileReader,
    open_source,
)


def _frame(stamp: float | None, tag: int = 0) -> CameraFrame:
    return CameraFrame(np.full((2, 2, 3), tag, np.uint8), stamp, time.time(), tag)


# -- pairing ---------------------------------------------------------------------------------


def test_matcher_pairs_within_skew_and_drops_frames_without_partner():
    m = PairMatcher(["cam0", "cam1"], max_skew_s=0.010)
    # cam1 lags by 4 ms; cam0 has one extra frame at 0.050 that cam1 never delivered.
    for t in (0.000, 0.033, 0.050, 0.066):
        m.push("cam0", _frame(t, int(t * 1000)))
    for t in (0.004, 0.037, 0.070):
        m.push("cam1", _frame(t, int(t * 1000)))
    pairs = []
    while (pair := m.pop_pair()) is not None:
        pairs.append((pair["cam0"].stamp_s, pair["cam1"].stamp_s))
    assert pairs == [(0.000, 0.004), (0.033, 0.037), (0.066, 0.070)]
    assert m.stats.unmatched == {"cam0": 1, "cam1": 0}
    assert m.stats.pairs == 3


def test_matcher_rejects_skew_beyond_limit():
    m = PairMatcher(["cam0", "cam1"], max_skew_s=0.005)
    m.push("cam0", _frame(1.000))
    m.push("cam1", _frame(1.020))  # 20 ms apart: cam0's frame can never be paired
    assert m.pop_pair() is None
    assert m.stats.unmatched["cam0"] == 1
    m.push("cam0", _frame(1.023))
    pair = m.pop_pair()
    assert pair is not None and pair["cam0"].stamp_s == 1.023 and pair["cam1"].stamp_s == 1.020


def test_matcher_discards_frames_without_time_stamp():
    m = PairMatcher(["cam0", "cam1"], max_skew_s=0.010)
    m.push("cam0", _frame(None))
    m.push("cam0", _frame(math.nan))
    m.push("cam0", _frame(0.5))
    m.push("cam1", _frame(0.501))
    pair = m.pop_pair()
    assert pair["cam0"].stamp_s == 0.5
    assert m.stats.no_stamp == {"cam0": 2, "cam1": 0}
    assert m.stats.dropped == 2


def test_matcher_buffer_drops_oldest():
    m = PairMatcher(["cam0", "cam1"], max_skew_s=0.001, buffer_size=3)
    for i in range(5):
        m.push("cam0", _frame(i * 0.1))
    assert m.waiting("cam0") == 3 and m.stats.overflow["cam0"] == 2
    m.push("cam1", _frame(0.2))
    assert m.pop_pair()["cam0"].stamp_s == 0.2  # 0.0 and 0.1 were dropped by the buffer


# -- files, written for real with OpenCV -------------------------------------------------------


@pytest.fixture(scope="module")
def short_videos(tmp_path_factory, sim_dataset):
    """Two 12-frame MJPG videos (30 Hz) made from the simulated dataset's images."""
    from voke.data.dataset import read_dataset

    ds = read_dataset(sim_dataset)
    out = tmp_path_factory.mktemp("videos")
    paths = {}
    for cam in ds.meta.cameras:
        path = out / f"{cam}.avi"
        writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (640, 480))
        assert writer.isOpened()
        for i in range(12):
            writer.write(cv2.cvtColor(ds.load_image(cam, i), cv2.COLOR_RGB2BGR))
        writer.release()
        paths[cam] = path
    return paths


def test_video_source_pairs_recorded_stamps(short_videos, sim_dataset):
    from voke.data.dataset import read_dataset

    spec = f"video:{short_videos['cam0']},{short_videos['cam1']}"
    with open_source(spec) as source:
        assert isinstance(source, FrameSource)
        frames = list(source)
    assert [f.seq for f in frames] == list(range(12))
    assert [f.index for f in frames] == list(range(12))
    np.testing.assert_allclose([f.stamps_s["cam0"] for f in frames], np.arange(12) / 30, atol=1e-6)
    assert all(f.skew_s == 0 for f in frames)
    reference = read_dataset(sim_dataset).load_image("cam1", 5)
    decoded = frames[5].images["cam1"]
    assert decoded.shape == (480, 640, 3) and decoded.dtype == np.uint8
    assert np.abs(decoded.astype(int) - reference).mean() < 4  # MJPG is lossy, but RGB order kept


def test_image_folder_source(tmp_path, sim_dataset):
    from voke.data.dataset import read_dataset

    ds = read_dataset(sim_dataset)
    folders = []
    for cam in ds.meta.cameras:
        folder = tmp_path / cam
        folder.mkdir()
        for i in range(4):
            bgr = cv2.cvtColor(ds.load_image(cam, i), cv2.COLOR_RGB2BGR)
            cv2.imwrite(str(folder / f"img{i:03d}.png"), bgr)
        folders.append(folder)
    # cam1 lacks its last image: the source ends with the shorter folder
    (folders[1] / "img003.png").unlink()
    with open_source(f"images:{folders[0]},{folders[1]}") as source:
        frames = list(source)
    assert len(frames) == 3
    np.testing.assert_array_equal(frames[2].images["cam0"], ds.load_image("cam0", 2))


def test_image_folder_missing_is_a_clear_error(tmp_path):
    reader = ImageFolderReader("cam0", tmp_path / "nope")
    with pytest.raises(FileNotFoundError, match="image folder .*nope not found"):
        reader.open()
    (tmp_path / "empty").mkdir()
    with pytest.raises(SourceError, match="no images"):
        ImageFolderReader("cam0", tmp_path / "empty").open()


def test_dataset_replay_carries_ground_truth(sim_dataset):
    from voke.data.dataset import read_dataset

    ds = read_dataset(sim_dataset)
    with DatasetSource(sim_dataset, frames=3) as source:
        frames = list(source)
        assert source.intrinsics["cam0"].fx == pytest.approx(554.256)
    assert len(frames) == 3
    np.testing.assert_array_equal(frames[2].truth.keypoints, ds.keypoints[2])
    np.testing.assert_array_equal(frames[2].truth.pcc, ds.pcc[2])
    assert frames[2].time_s == pytest.approx(ds.time_s[2])
    np.testing.assert_array_equal(frames[1].images["cam1"], ds.load_image("cam1", 1))


def test_dataset_replay_at_recorded_rate(sim_dataset):
    with DatasetSource(sim_dataset, rate_hz="recorded", frames=4) as source:
        start = time.perf_counter()
        frames = list(source)
        elapsed = time.perf_counter() - start
    assert len(frames) == 4
    # 4 frames at 30 Hz span 3 periods: the replay cannot be faster than the recording.
    assert elapsed >= 3 / 30 - 1e-3


def test_sim_source_renders_with_truth(sim_rig):
    with SimSource(sim=sim_rig, rate_hz=30, realtime=False, frames=2) as source:
        frames = list(source)
        assert source.intrinsics["cam1"].width == 640
    assert [f.seq for f in frames] == [0, 1]
    assert frames[1].time_s == pytest.approx(1 / 30)
    expected = sim_rig.render(1 / 30)
    np.testing.assert_allclose(frames[1].truth.keypoints, expected.keypoints)
    np.testing.assert_array_equal(frames[1].images["cam0"], expected.images["cam0"])
    assert frames[1].truth.pcc.shape == (sim_rig.robot.n_sections, 2)
    assert set(frames[1].truth.T_base_cam) == {"cam0", "cam1"}


def test_sim_source_realtime_follows_the_clock(sim_rig):
    with SimSource(sim=sim_rig, rate_hz=20, realtime=True, frames=3) as source:
        frames = list(source)
    times = np.array([f.time_s for f in frames])
    host = np.array([f.t_capture_s - frames[0].t_capture_s for f in frames])
    # Simulated time follows the wall clock: frame i shows the robot when its rendering began,
    # which lies between the previous frame's capture and its own.
    assert times[0] == 0.0
    assert np.all(times[1:] > host[:-1] - 1e-6) and np.all(times[1:] < host[1:] + times[1])
    assert times[-1] >= 2 / 20 - 1e-3  # paced at (at most) 20 Hz


def test_sim_source_repeats_a_window_of_the_motion(sim_rig):
    with SimSource(
        sim=sim_rig, rate_hz=10, realtime=False, frames=5, start_time_s=180.0, loop_s=0.2
    ) as source:
        frames = list(source)
    assert [f.time_s for f in frames] == pytest.approx([180.0, 180.1, 180.0, 180.1, 180.0])
    np.testing.assert_allclose(frames[2].truth.keypoints, frames[0].truth.keypoints)
    assert not np.allclose(frames[1].truth.keypoints, frames[0].truth.keypoints)
    with pytest.raises(ValueError, match="loop_s must be > 0"):
        SimSource(sim=sim_rig, loop_s=0.0)


# -- a camera that stops -----------------------------------------------------------------------


class _Paced:
    """Delivers a real reader's frames no faster than ``rate_hz`` (like a camera's frame clock)."""

    def __init__(self, reader, rate_hz: float) -> None:
        self.reader, self.period = reader, 1 / rate_hz
        self.name, self.description = reader.name, reader.description
        self.intrinsics = None
        self.opens = 0

    def open(self) -> None:
        self.opens += 1
        self.reader.open()

    def read(self):
        time.sleep(self.period)
        return self.reader.read()

    def close(self) -> None:
        self.reader.close()


def test_camera_that_stops_raises_after_timeout(short_videos):
    # Both cameras read a real 12-frame video through OpenCV, as a UVC device is read; cam1's
    # "device" then stops delivering.
    cam0 = _Paced(OpenCVCameraReader("cam0", str(short_videos["cam0"])), 100)
    cam1 = _Paced(OpenCVCameraReader("cam1", str(short_videos["cam1"])), 100)
    source = SyncedSource([cam0, cam1], max_skew_s=0.02, timeout_s=0.3)
    frames = []
    with (
        source,
        pytest.raises(CameraTimeoutError, match=r"camera 'cam[01]' \(uvc:.*no frame") as stopped,
    ):
        while True:
            frames.append(source.read())
    assert stopped.value.camera in ("cam0", "cam1") and stopped.value.silent_s > 0.3
    assert 1 <= len(frames) <= 12
    assert all(f.skew_s <= 0.02 for f in frames)
    assert [f.seq for f in frames] == list(range(len(frames)))


def test_camera_that_stops_is_reopened_with_reconnect(short_videos):
    cam0 = _Paced(OpenCVCameraReader("cam0", str(short_videos["cam0"])), 100)
    cam1 = _Paced(OpenCVCameraReader("cam1", str(short_videos["cam1"])), 100)
    source = SyncedSource([cam0, cam1], max_skew_s=0.02, timeout_s=0.2, reconnect=True)
    with source:
        frames = [source.read() for _ in range(20)]  # more than one video holds: needs reopening
        assert source.reconnects["cam0"] >= 1 and source.reconnects["cam1"] >= 1
    assert cam0.opens >= 2 and cam1.opens >= 2
    assert all(isinstance(f, StereoFrame) for f in frames)


def test_live_source_hands_out_the_newest_pair(short_videos):
    # Two recordings read as live cameras: their frames carry the recorded stamps i / 30.
    readers = [VideoFileReader(c, short_videos[c]) for c in ("cam0", "cam1")]
    source = SyncedSource(readers, max_skew_s=0.005, timeout_s=30.0, buffer_size=12)
    with source:
        source.open()
        deadline = time.perf_counter() + 20
        while min(source.matcher.waiting(c) for c in ("cam0", "cam1")) < 12:
            assert time.perf_counter() < deadline, "the camera threads did not read the videos"
            time.sleep(0.01)
        frame = source.read()  # a slow consumer: all 12 pairs are complete by now
        stale = dict(source.matcher.stats.stale)
    assert frame.seq == 0 and frame.index == 11
    assert stale == {"cam0": 11, "cam1": 11}


class _Shifted:
    """A real reader whose capture stamps run ``offset_s`` late (an unsynchronised camera)."""

    def __init__(self, reader, offset_s: float) -> None:
        self.reader, self.offset_s = reader, offset_s
        self.name, self.description, self.intrinsics = reader.name, reader.description, None

    def open(self) -> None:
        self.reader.open()

    def read(self):
        frame = self.reader.read()
        if frame is not None:
            frame.stamp_s += self.offset_s
        return frame

    def close(self) -> None:
        self.reader.close()


def test_cameras_too_far_apart_raise_a_pairing_error(short_videos):
    # Recorded stamps i / 30 on both, the second camera 15 ms late: never within 10 ms. The
    # recordings end after 12 frames, but the end of the run is not reached within the timeout.
    readers = [
        _Paced(VideoFileReader("cam0", short_videos["cam0"]), 30),
        _Shifted(_Paced(VideoFileReader("cam1", short_videos["cam1"]), 30), 0.015),
    ]
    source = SyncedSource(readers, max_skew_s=0.010, timeout_s=0.25)
    with source, pytest.raises(PairingError, match=r"no frames lay within 10 ms.*half a frame"):
        source.read()
    assert source.matcher.stats.pairs == 0 and source.matcher.stats.unmatched["cam0"] > 0


def test_camera_thread_error_reaches_the_caller():
    class Broken:
        name, description, intrinsics = "cam0", "broken test camera", None

        def open(self) -> None: ...

        def read(self):
            raise OSError("device unplugged")

        def close(self) -> None: ...

    class Silent(Broken):
        name, description = "cam1", "silent test camera"

        def read(self):
            time.sleep(0.01)

    source = SyncedSource([Broken(), Silent()], timeout_s=5)
    with source, pytest.raises(SourceError, match="camera 'cam0' failed: OSError.*unplugged"):
        source.read()


def test_uvc_open_failure_is_clear(tmp_path):
    with pytest.raises(SourceError, match="cannot open uvc:"):
        OpenCVCameraReader("cam0", str(tmp_path / "no-such-device")).open()


def test_video_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="video .* not found"):
        VideoFileReader("cam0", tmp_path / "a.avi").open()


# -- specs and RealSense ------------------------------------------------------------------------


def test_open_source_rejects_bad_specs():
    with pytest.raises(ValueError, match="unknown source 'webcam:0'"):
        open_source("webcam:0")
    with pytest.raises(ValueError, match="expected 2 comma-separated video targets"):
        open_source("video:a.avi")
    with pytest.raises(ValueError, match="needs a rig, a robot and a board"):
        open_source("sim")


def test_the_source_table_opens_and_describes_every_kind(monkeypatch):
    import importlib

    from voke.sources import SOURCES, SourceKind, source_help

    assert set(SOURCES) == {"sim", "dataset", "video", "images", "uvc", "realsense"}
    text = source_help()
    for kind in SOURCES.values():
        assert f"{kind.usage} ({kind.help})" in text
        module, _, function = kind.factory.partition(":")
        assert callable(getattr(importlib.import_module(module), function))
    with pytest.raises(ValueError, match="without a target"):
        open_source("sim:extra")
    with pytest.raises(ValueError, match="expected dataset:DIR"):
        open_source("dataset:")
    # a new kind is one line of the table; its factory gets the split targets and the options
    monkeypatch.setitem(SOURCES, "pair", SourceKind("pair:A,B", "a test", f"{__name__}:_pair"))
    assert "pair:A,B (a test)" in source_help()
    assert open_source("pair:x,y", rate_hz=5.0) == ("pair:x,y", ["x", "y"], ("cam0", "cam1"), 5.0)


def _pair(spec, targets, options):
    return spec, targets, options.camera_names, options.rate_hz


def test_realsense_without_pyrealsense_is_a_clear_error(monkeypatch):
    monkeypatch.setitem(sys.modules, "pyrealsense2", None)  # import fails as if not installed
    source = open_source("realsense:123,456")
    with pytest.raises(SourceError, match=r"pip install 'voke\[realsense\]'"):
        source.read()


def _fake_pyrealsense(frames_delivered: list) -> types.ModuleType:
    """A stand-in for the pyrealsense2 API surface the adapter uses (no hardware exists here)."""
    rs = types.ModuleType("pyrealsense2")
    rs.stream = types.SimpleNamespace(color="color")
    rs.format = types.SimpleNamespace(rgb8="rgb8")
    rs.timestamp_domain = types.SimpleNamespace(global_time="global", system_time="system")
    intr = types.SimpleNamespace(
        width=640,
        height=480,
        fx=615.0,
        fy=616.0,
        ppx=318.5,
        ppy=241.25,
        coeffs=[0.1, -0.2, 0.001, 0.002, 0.03],
    )

    class Config:
        def __init__(self):
            self.calls = []

        def enable_device(self, serial):
            self.calls.append(("device", serial))

        def enable_stream(self, *args):
            self.calls.append(("stream", args))

    class Color:
        def __init__(self, i):
            self.i = i

        def __bool__(self):
            return True

        def get_data(self):
            return np.full((480, 640, 3), self.i, np.uint8)

        def get_timestamp(self):
            return 1_700_000_000_000.0 + self.i * 33.3

        def get_frame_timestamp_domain(self):
            return "global"

    class Pipeline:
        def start(self, config):
            frames_delivered.append(config.calls)
            stream = types.SimpleNamespace(
                as_video_stream_profile=lambda: types.SimpleNamespace(get_intrinsics=lambda: intr)
            )
            return types.SimpleNamespace(get_stream=lambda s: stream)

        def try_wait_for_frames(self, timeout_ms):
            i = len(frames_delivered)
            frames_delivered.append(i)
            return True, types.SimpleNamespace(get_color_frame=lambda: Color(i))

        def stop(self):
            frames_delivered.append("stopped")

    rs.config, rs.pipeline = Config, Pipeline
    return rs


def test_realsense_adapter(monkeypatch):
    log: list = []
    monkeypatch.setitem(sys.modules, "pyrealsense2", _fake_pyrealsense(log))
    reader = RealSenseReader("cam0", "0123", (640, 480), 60)
    reader.open()
    assert log[0] == [("device", "0123"), ("stream", ("color", 640, 480, "rgb8", 60))]
    assert reader.intrinsics.fx == 615.0 and reader.intrinsics.cy == 241.25
    assert reader.intrinsics.dist == (0.1, -0.2, 0.001, 0.002, 0.03)
    frame = reader.read()
    assert frame.image.shape == (480, 640, 3)
    assert frame.stamp_s == pytest.approx(1_700_000_000.0 + 1 * 0.0333)
    reader.close()
    assert log[-1] == "stopped"


def test_sources_are_threads_free_after_close(short_videos):
    before = {t.name for t in threading.enumerate()}
    cam0 = _Paced(OpenCVCameraReader("cam0", str(short_videos["cam0"])), 200)
    cam1 = _Paced(OpenCVCameraReader("cam1", str(short_videos["cam1"])), 200)
    with SyncedSource([cam0, cam1], max_skew_s=0.02, timeout_s=1.0) as source:
        assert source.read() is not None
    leftover = {t.name for t in threading.enumerate() if t.is_alive()} - before
    assert not {name for name in leftover if name.startswith("voke-cam")}


def test_stamps_use_the_host_clock_for_cameras(short_videos):
    cam0 = _Paced(OpenCVCameraReader("cam0", str(short_videos["cam0"])), 200)
    cam1 = _Paced(OpenCVCameraReader("cam1", str(short_videos["cam1"])), 200)
    with SyncedSource([cam0, cam1], max_skew_s=0.02, timeout_s=1.0) as source:
        frame = source.read()
    assert abs(frame.t_capture_s - time.time()) < 5
    assert frame.t_capture_s == pytest.approx(min(frame.stamps_s.values()))
    assert Path(cam0.reader.target).is_file()
