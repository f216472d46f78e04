"""The web app on the server side: scene contents, the monitor, the live sink, the CLI.

The app runs on a real simulated rig (rendered in the app's own capture thread), real AprilTag
detection, board pose and comparison, and a real viser server on a free port of 127.0.0.1; the
scene is read back from the server's handles.
"""

from __future__ import annotations

import contextlib

with contextlib.suppress(ImportError):
    # see test_train.py: triton must be loaded before any fixture renders (`serve` loads it)
    import triton  # noqa: F401

import math
import threading
import time

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from voke.board import board_corners_base
from voke.geometry import Intrinsics, look_at, make_T
from voke.live.pipeline import Estimate
from voke.reference import load_reference
from voke.sources import CameraFrame, GroundTruth, SimSource, SyncedSource
from voke_align.app.app import AppOptions, VokeApp, network_warning, warn_if_public
from voke_align.app.live_view import ViserViewSink, backbone_curve, drift_markdown
from voke_align.app.overlay import CURRENT_RGB, SAVED_RGB, draw_tag_overlay
from voke_align.app.realign_view import MOVE_OPTIONS, TURN_OPTIONS, nudge_motion, status_line
from voke_align.app.scene import fit_view, frustum_points, pose_from_wxyz_position
from voke_align.compare import Tolerances, guidance_steps, pose_delta
from voke_align.monitor import AlignmentMonitor

WAIT_S = 60.0
#: viser ignores a pose assignment within np.allclose of the node's pose (rtol 1e-5, about
#: 4 micrometres here): scene poses equal the measured ones to this tolerance.
POSE_ATOL = 1e-5


def wait_until(predicate, timeout_s: float = WAIT_S, what: str = "condition"):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout_s:.0f} s waiting for {what}")


# -- pure pieces ------------------------------------------------------------------------------


@pytest.mark.parametrize("option", [*MOVE_OPTIONS, *TURN_OPTIONS])
def test_nudge_buttons_are_undone_by_the_button_the_guidance_names(option, board, rig):
    """Nudging a camera with one button makes the guidance name the opposite button."""
    cam = rig.cameras[0]
    intr = Intrinsics.from_config(cam)
    T_ref = look_at(cam.sim_pose.position_m, cam.sim_pose.look_at_m, cam.sim_pose.up)
    translation, rotvec = nudge_motion(option, step_mm=2.0, step_deg=0.2)
    T_cur = T_ref @ make_T(Rotation.from_rotvec(rotvec).as_matrix(), translation)
    points = np.concatenate(list(board_corners_base(board).values()))
    delta = pose_delta(T_ref, T_cur, intr, points)
    steps = guidance_steps(delta, T_cur, intr, points, tolerances=Tolerances())
    assert len(steps) == 1, [s.text for s in steps]
    opposite = {
        "left": "right", "right": "left", "up": "down", "down": "up", "forward": "back",
        "back": "forward", "pan left": "pan right", "pan right": "pan left",
        "tilt up": "tilt down", "tilt down": "tilt up", "roll ccw": "roll cw",
        "roll cw": "roll ccw",
    }  # fmt: skip
    words = {"roll cw": ("roll", "clockwise"), "roll ccw": ("roll", "counter-clockwise")}
    verb, direction = words.get(opposite[option], (None, opposite[option].split()[-1]))
    text = steps[0].text
    assert text.split()[-1] == direction, text
    if verb or " " in opposite[option]:
        assert text.split()[0] == (verb or opposite[option].split()[0]), text
    expected = "2.0 mm" if option in MOVE_OPTIONS else "0.20 degrees"
    assert expected in text


def test_tag_overlay_draws_saved_and_detected_corners_at_their_pixels():
    image = np.zeros((480, 640, 3), np.uint8)
    square = np.array([[100.0, 100.0], [200.0, 100.0], [200.0, 200.0], [100.0, 200.0]])
    out = draw_tag_overlay(image, {3: square + 40}, {3: square}, max_width=320)
    assert out.shape == (240, 320, 3)
    # saved outline: the middle of its top edge, at half scale
    assert tuple(out[50, 75]) == pytest.approx(SAVED_RGB, abs=40)
    # detected outline (not aligned: the current colour), shifted by 40 px (20 at half scale)
    assert tuple(out[70, 95]) == pytest.approx(CURRENT_RGB, abs=40)
    assert out[120, 160].sum() == 0, "nothing drawn away from the outlines"


def test_backbone_curve_is_the_pcc_arc_or_the_polyline_through_the_key_points(robot):
    from voke.shapes.points import keypoints_from_pcc

    kappa, phi = np.array([4.0, 2.0, 3.0]), np.array([0.3, 1.0, -2.0])
    keypoints = keypoints_from_pcc(robot, kappa, phi)
    arc = backbone_curve(robot, keypoints, np.column_stack([kappa, phi]))
    assert np.allclose(arc[0], 0.0)
    assert np.allclose(arc[-1], keypoints[-1], atol=1e-9)
    line = backbone_curve(robot, keypoints, None)
    assert np.allclose(line, np.vstack([np.zeros(3), keypoints]))


def _view_coordinates(points, eye, look, vfov_rad, aspect):
    """Points in a browser camera's view (up = +z): (N, 2), the view's edges at -1 and 1."""
    forward = (look - eye) / np.linalg.norm(look - eye)
    right = np.cross(forward, (0.0, 0.0, 1.0))
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    rel = np.asarray(points) - eye
    depth = rel @ forward
    assert np.all(depth > 0), "a point behind the camera"
    tan_v = math.tan(vfov_rad / 2)
    return np.column_stack([rel @ right / depth / (tan_v * aspect), rel @ up / depth / tan_v])


@pytest.mark.parametrize("aspect", [0.8, 1.0, 1.6])
def test_fit_view_puts_every_point_inside_the_view_and_fills_it(aspect):
    rng = np.random.default_rng(4)
    points = rng.uniform(-1, 1, (40, 3)) * (0.4, 0.3, 0.2) + (0.1, 0.0, 0.2)
    direction = np.array([1.0, 1.0, 0.8])
    vfov = math.radians(75)
    eye, look = fit_view(points, direction, vfov, aspect, margin=1.1)
    unit = direction / np.linalg.norm(direction)
    assert np.allclose((eye - look) / np.linalg.norm(eye - look), unit, atol=1e-9)
    uv = _view_coordinates(points, eye, look, vfov, aspect)
    assert np.abs(uv).max() == pytest.approx(1 / 1.1, abs=1e-6)  # touches the margin
    # centred: the extent reaches equally far to both sides along the tighter axis
    axis = int(np.argmax(np.abs(uv).max(axis=0)))
    assert uv[:, axis].max() == pytest.approx(-uv[:, axis].min(), abs=0.02)


def test_frustum_points_are_the_apex_and_a_far_rectangle_of_the_cameras_shape():
    T = make_T(Rotation.from_euler("z", 30, degrees=True).as_matrix(), [0.5, 0.1, 0.3])
    vfov, aspect = math.radians(45), 4 / 3
    points = frustum_points(T, vfov, aspect, scale=0.1)
    assert np.allclose(points[0], T[:3, 3])
    cam = (points[1:] - T[:3, 3]) @ T[:3, :3]  # back into the camera frame
    assert np.allclose(cam[:, 2], cam[0, 2]) and cam[0, 2] > 0  # one far plane
    width, height = np.ptp(cam[:, 0]), np.ptp(cam[:, 1])
    assert width / height == pytest.approx(aspect)
    assert height / 2 / cam[0, 2] == pytest.approx(math.tan(vfov / 2))


def test_network_warning_only_beyond_this_machine(capsys):
    assert network_warning("127.0.0.1") is None
    assert network_warning("localhost") is None
    warning = network_warning("0.0.0.0")
    assert warning is not None and "camera images" in warning and "network" in warning
    warn_if_public("127.0.0.1")
    assert capsys.readouterr().err == ""
    warn_if_public("0.0.0.0")
    assert capsys.readouterr().err.strip() == warning


# -- the app on the simulated rig -------------------------------------------------------------


@pytest.fixture(scope="module")
def app(robot, rig, board, tmp_path_factory):
    """A running app on its own simulated rig (no run: the realign view only)."""
    source = SimSource(robot, rig, board, rate_hz=10.0, realtime=True)
    reference = tmp_path_factory.mktemp("app-scene") / "reference.yaml"
    app = VokeApp(
        rig, board, robot, source, reference, sim=source.sim,
        options=AppOptions(port=0, save_frames=2),
    ).start()  # fmt: skip
    yield app
    app.stop()


def _current_pose(app, name):
    handle = app.scene.current[name]
    return pose_from_wxyz_position(handle.wxyz, handle.position)


@contextlib.contextmanager
def paused(app):
    """Stop the app's measuring and yield the latest statuses once its UI thread has drawn
    them into the scene; measuring restarts afterwards."""
    app.monitor.stop()
    statuses = app.monitor.statuses()
    wait_until(
        lambda: all(
            np.allclose(_current_pose(app, c), s.T_base_cam, atol=POSE_ATOL)
            for c, s in statuses.items()
        ),
        what="the UI thread to draw the latest poses",
    )
    try:
        yield statuses
    finally:
        app.monitor.start()


def _measured(app, state=None):
    def check():
        statuses = app.monitor.statuses()
        ok = all(s.T_base_cam is not None for s in statuses.values())
        if state is not None:
            ok = ok and all(s.state == state for s in statuses.values())
        return statuses if ok else None

    return check


def test_app_binds_to_localhost_only(app):
    assert app.server.get_host() == "127.0.0.1"
    assert app.url.startswith("http://127.0.0.1:")


def test_scene_frustums_sit_on_the_measured_and_saved_poses(app):
    wait_until(_measured(app, "measured"), what="a first measurement")
    message = app.save_reference()
    assert "Saved the reference" in message
    reference = load_reference(app.reference_path)
    for cam in reference.cameras:
        saved = app.scene.saved[cam.name]
        T_saved = pose_from_wxyz_position(saved.wxyz, saved.position)
        assert np.allclose(T_saved, cam.pose, atol=POSE_ATOL)
        assert saved.visible and saved.image is not None  # the snapshot is on the frustum
    wait_until(_measured(app, "aligned"), what="both cameras aligned")
    with paused(app) as statuses:
        for name, status in statuses.items():
            assert np.allclose(_current_pose(app, name), status.T_base_cam, atol=POSE_ATOL)
            assert (
                tuple(app.scene.current[name].color) == SAVED_RGB
            )  # aligned: the saved frustum's colour
            label = app.scene.label[name].text
            assert label.startswith(f"{name}: 0.") and " mm, " in label


def _aligned(app):
    """Wait until both cameras are aligned (saving a reference first if there is none)."""
    if app.reference is None:
        wait_until(_measured(app), what="a first measurement")
        app.save_reference()
    return wait_until(_measured(app, "aligned"), what="both cameras aligned")


def test_nudged_camera_gets_guidance_and_its_frustum_follows(app):
    _aligned(app)
    app.nudge("cam1", np.array([0.0, -0.003, 0.0]), np.zeros(3))  # 3 mm up
    try:
        wait_until(
            lambda: app.monitor.statuses()["cam1"].state == "not aligned", what="cam1 not aligned"
        )
        with paused(app) as statuses:
            status = statuses["cam1"]
            assert status_line(status) == "cam1: not aligned"
            assert status.guidance[0].startswith("Move 3.")
            assert status.guidance[0].endswith("mm down.")
            assert status.delta.translation_m == pytest.approx(0.003, abs=3e-4)
            assert np.allclose(_current_pose(app, "cam1"), status.T_base_cam, atol=POSE_ATOL)
            assert tuple(app.scene.current["cam1"].color) == CURRENT_RGB
            arrow = np.asarray(app.scene.offset["cam1"].points)[0]
            assert np.allclose(arrow[0], status.T_base_cam[:3, 3], atol=1e-6)
            assert np.allclose(arrow[1], app.monitor.reference_poses["cam1"][:3, 3], atol=1e-6)
            assert app.scene.label["cam1"].text.startswith("cam1: 3.")
            assert not app.realign.all_aligned and app.realign.start_button.disabled
    finally:
        app.nudge("cam1", np.array([0.0, 0.003, 0.0]), np.zeros(3))
    wait_until(_measured(app, "aligned"), what="cam1 aligned again")


def test_saving_again_keeps_the_old_reference_as_a_backup(app):
    _aligned(app)
    backups_before = set(app.reference_path.parent.glob("reference.*.bak.yaml"))
    snapshots_before = set((app.reference_path.parent / "reference.snapshots").glob("*.png"))
    first = app.reference_path.read_text()
    time.sleep(1.1)  # backups and snapshots are named by the second
    message = app.save_reference()
    backups = set(app.reference_path.parent.glob("reference.*.bak.yaml")) - backups_before
    assert len(backups) == 1
    backup = backups.pop()
    assert backup.read_text() == first and str(backup) in message
    snapshots = set((app.reference_path.parent / "reference.snapshots").glob("*.png"))
    assert snapshots_before < snapshots and len(snapshots - snapshots_before) == 2  # none lost


def test_help_text_is_a_packaged_asset():
    from voke_align import assets

    text = assets.read_text("help.md")
    assert "Save reference" in text and "Start live estimation" in text
    with pytest.raises(FileNotFoundError, match="nothing.md"):
        assets.read_text("nothing.md")


def test_reload_reference_reads_the_file_and_refuses_an_edited_one(app):
    from voke.config import ConfigError

    _aligned(app)
    good = app.reference_path.read_text()
    assert "Reloaded" in app.reload_reference()
    saved = load_reference(app.reference_path)
    for cam in saved.cameras:
        assert np.allclose(app.monitor.reference_poses[cam.name], cam.pose)
    edited = good.replace("format: voke-reference/1", "format: voke-reference/9")
    app.reference_path.write_text(edited)
    try:
        with pytest.raises(ConfigError, match="format"):
            app.reload_reference()
        assert app.reference == saved  # still comparing with the last good reference
    finally:
        app.reference_path.write_text(good)


def test_start_live_without_a_run_is_refused_with_a_reason(app):
    with pytest.raises(ValueError, match="--run"):
        app.start_live(override=True)
    assert app.mode == "realign" and app.monitor.running
    _aligned(app)
    wait_until(lambda: "Waiting:" in app.realign.start_note.content, what="the start note")
    assert "--run" in app.realign.start_note.content and app.realign.start_button.disabled


def test_the_opening_view_frames_the_board_robot_and_both_frustums(app):
    """New tabs open on a view (for a square 3D view) that the rig fills."""
    initial = app.server.initial_camera
    eye, look = np.asarray(initial.position), np.asarray(initial.look_at)
    poses = app.framed_camera_poses()
    assert sorted(poses) == ["cam0", "cam1"]
    points = app.scene.framing_points(poses)
    assert len(points) == 4 + 8 + 2 * 5  # board corners, the robot's box, two frustums
    uv = _view_coordinates(points, eye, look, initial.fov, 1.0)
    assert np.abs(uv).max() <= 1.0
    assert np.abs(uv).max() > 0.85  # the rig fills the view, not a fifth of it
    assert np.ptp(uv[:, 0]) > 1.5 or np.ptp(uv[:, 1]) > 1.5


# -- the live view sink -----------------------------------------------------------------------


def test_live_sink_draws_the_estimated_key_points_and_the_ground_truth(app, robot):
    from voke.shapes.points import keypoints_from_pcc

    sink = ViserViewSink(app.scene, app.live, robot, ("cam0", "cam1"), max_rate_hz=1000)
    rng = np.random.default_rng(3)
    for i in range(3):
        kappa, phi = rng.uniform(0, 5, 3), rng.uniform(-3, 3, 3)
        truth = keypoints_from_pcc(robot, kappa, phi)
        estimate = Estimate(
            seq=i,
            t_capture_s=time.time() - 0.02,
            t_estimate_s=time.time(),
            keypoints=truth + rng.normal(0, 0.003, truth.shape),
            truth=GroundTruth(truth, np.column_stack([kappa, phi])),
        )
        sink.send(estimate)
        time.sleep(0.002)
        points = np.asarray(app.scene.estimate_points.points)
        assert points.dtype == np.float32
        assert np.allclose(points, estimate.keypoints, atol=1e-6)
        assert np.allclose(app.scene.truth_points.points, truth, atol=1e-6)
        curve = np.asarray(app.scene.truth_curve.points)
        assert np.allclose(curve[-1], truth[-1], atol=1e-5)  # the PCC arc ends at the tip
    assert sink.received == 3 and sink.drawn == 3
    app.scene.show_live(False)


def test_live_sink_plots_the_tip_error_against_the_ground_truth(app, robot):
    from voke.shapes.points import keypoints_from_pcc

    sink = ViserViewSink(app.scene, app.live, robot, ("cam0", "cam1"), max_rate_hz=1000)
    truth = keypoints_from_pcc(robot, np.array([3.0, 1.0, 2.0]), np.array([0.2, 0.5, -1.0]))
    offsets_mm = [2.0, 3.0, 4.0, 5.0]
    t0 = time.time()
    for i, offset_mm in enumerate(offsets_mm):
        estimate = truth.copy()
        estimate[-1, 0] += offset_mm / 1000  # the tip off by offset_mm along x
        sink.send(
            Estimate(
                seq=i, t_capture_s=t0 + 0.25 * i, t_estimate_s=t0 + 0.25 * i + 0.01,
                keypoints=estimate, truth=GroundTruth(truth, None),
            )
        )  # fmt: skip
        time.sleep(0.21)  # the plots are redrawn at most every 0.2 s
    plot = app.live.error_plot
    assert plot.visible
    t, errors = (np.asarray(series) for series in plot.data)
    assert np.allclose(errors, offsets_mm[: len(errors)], atol=1e-3) and len(errors) == 4
    assert np.allclose(t, [-0.75, -0.5, -0.25, 0.0])
    assert "mean 3.5 mm, max 5.0 mm" in app.live.error.content


def test_drift_check_text_names_the_camera_that_moved():
    from voke_align.compare import PoseDelta
    from voke_align.monitor import CameraStatus

    delta = PoseDelta(
        np.eye(4), 0.0021, np.array([0.0021, 0, 0]), math.radians(0.2), np.zeros(3), 4.0
    )
    text = drift_markdown(
        {
            "cam0": CameraStatus("cam0", "aligned"),
            "cam1": CameraStatus("cam1", "not aligned", delta=delta),
        }
    )
    assert "cam1 has drifted" in text and "2.10 mm" in text and "cam0" not in text


# -- a camera that stops delivering -----------------------------------------------------------


class RecordedCamera:
    """A camera reader that replays recorded images live and can be unplugged (a stand-in for
    camera hardware: a USB camera that stops delivering)."""

    def __init__(self, name: str, images: list[np.ndarray], intrinsics) -> None:
        self.name = name
        self.description = f"recorded {name}"
        self.images = images
        self._intrinsics = intrinsics
        self.unplugged = threading.Event()
        self._i = 0

    @property
    def intrinsics(self):
        return self._intrinsics

    def open(self) -> None:
        self._i = 0

    def read(self) -> CameraFrame | None:
        time.sleep(0.1)
        if self.unplugged.is_set():
            return None
        image = self.images[self._i % len(self.images)]
        self._i += 1
        now = time.time()
        return CameraFrame(image=image, stamp_s=now, t_host_s=now)

    def close(self) -> None:
        pass


def test_a_dropped_camera_shows_as_dropped_and_recovers(sim_rig, board):
    frames = [sim_rig.render(i / 30) for i in range(2)]
    readers = [
        RecordedCamera(c, [f.images[c] for f in frames], sim_rig.intrinsics[c])
        for c in sim_rig.camera_names
    ]
    source = SyncedSource(readers, max_skew_s=0.5, timeout_s=0.6)
    monitor = AlignmentMonitor(source, board, sim_rig.intrinsics)
    monitor.start()
    try:
        wait_until(
            lambda: all(s.state == "measured" for s in monitor.statuses().values()),
            what="both cameras measured",
        )
        readers[1].unplugged.set()
        statuses = wait_until(
            lambda: (s := monitor.statuses())["cam1"].state == "dropped" and s,
            what="cam1 dropped",
        )
        assert "cam1" in statuses["cam1"].message
        assert status_line(statuses["cam1"]) == "cam1: dropped (no frames)"
        readers[1].unplugged.clear()
        wait_until(
            lambda: all(s.state == "measured" for s in monitor.statuses().values()),
            what="cam1 back",
        )
    finally:
        monitor.close()
        source.close()


# -- the command line -------------------------------------------------------------------------


def test_serve_rejects_bad_input_with_exit_status_2(tmp_path, capsys):
    from voke_align.cli import main

    assert main(["serve", "--rig", "configs/rigs/sim.yaml", "--board", "configs/boards/base.yaml",
                 "--robot", "configs/robots/waxcast-stripes.yaml", "--live"]) == 2  # fmt: skip
    assert "--live needs a trained run" in capsys.readouterr().err
    assert main(["serve", "--rig", str(tmp_path / "missing.yaml"), "--board", "x.yaml"]) == 2
    assert "missing.yaml" in capsys.readouterr().err
    bad = tmp_path / "reference.yaml"
    bad.write_text("format: voke-reference/1\ncameras: [\n")
    assert main(["serve", "--rig", "configs/rigs/sim.yaml", "--board", "configs/boards/base.yaml",
                 "--robot", "configs/robots/waxcast-stripes.yaml", "--reference", str(bad),
                 "--port", "0"]) == 2  # fmt: skip
    assert "not a valid reference" in capsys.readouterr().err
    assert bad.read_text() == "format: voke-reference/1\ncameras: [\n"  # untouched


def test_serve_help_describes_the_app(capsys):
    from voke_align.cli import main

    with pytest.raises(SystemExit) as exit_info:
        main(["serve", "--help"])
    assert exit_info.value.code == 0
    out = capsys.readouterr().out
    assert "realign view" in out and "--demo" in out and "127.0.0.1" in out


# -- the monitor runs watch_rig's per-camera step ----------------------------------------------


class _FrameList:
    """A source that delivers the given stereo frames, then ends."""

    def __init__(self, frames) -> None:
        self.camera_names = tuple(frames[0].images)
        self._frames = iter(frames)

    def read(self):
        return next(self._frames, None)


def test_the_monitor_decides_alignment_like_watch_rig(sim_rig, rig, board, tmp_path):
    from voke.sources import StereoFrame
    from voke_align.realign import detect_frames, measure_rig, save_rig_reference, watch_rig

    names, intrinsics = sim_rig.camera_names, sim_rig.intrinsics
    still = sim_rig.render(0.0).images
    frames = detect_frames({c: [still[c]] for c in names}, board, intrinsics, labels={})
    measured = measure_rig(frames, board, intrinsics)
    reference = save_rig_reference(tmp_path / "ref.yaml", rig, board, measured, frames).reference
    # cam1 moved along its x axis, mm (None: its view of the board covered)
    moves_mm = (0.0, 1.5, 3.0, 1.5, 0.0, None, 1.5)
    stereo = []
    try:
        for seq, move_mm in enumerate(moves_mm):
            sim_rig.reset_cameras()
            sim_rig.nudge_camera("cam1", ((move_mm or 0.0) / 1000, 0.0, 0.0))
            images = dict(sim_rig.render(0.0).images)
            if move_mm is None:
                images["cam1"] = np.zeros_like(images["cam1"])
            stereo.append(StereoFrame(seq, images, dict.fromkeys(names, 0.0), 0.0))
    finally:
        sim_rig.reset_cameras()
    # aligned within 1 mm, staying aligned up to 2 mm (hysteresis 1)
    tolerances = Tolerances(translation_m=0.001, rotation_rad=math.radians(0.5), hysteresis=1.0)
    monitor = AlignmentMonitor(
        _FrameList(stereo), board, intrinsics, reference=reference, tolerances=tolerances
    )
    try:
        by_monitor = [monitor.process(frame) for frame in stereo]
    finally:
        monitor.close()
    by_watch = list(
        watch_rig(
            _FrameList(stereo),
            reference,
            board,
            intrinsics,
            n_frames=1,
            tolerances=tolerances,
            updates=len(stereo),
        )
    )
    assert [u.aligned["cam1"] for u in by_watch] == [True, True, False, False, True, False, False]
    assert all(u.aligned["cam0"] for u in by_watch)
    for statuses, update in zip(by_monitor, by_watch):
        assert {c: s.aligned for c, s in statuses.items()} == update.aligned
        for cam, status in statuses.items():
            check = update.checks[cam]
            if status.delta is None:  # the covered view: no tags, like watch_rig's PoseError
                assert status.state == "no tags" and not hasattr(check, "delta")
            else:
                assert status.delta.offset_text() == check.delta.offset_text()
