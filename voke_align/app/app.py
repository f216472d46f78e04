"""The VOKE web app: guided realignment of the cameras, then the live 3D view.

:class:`VokeApp` puts the parts together:

- a frame source (the simulated rig or the rig's cameras), lent through :class:`SharedSource`
  to the realignment monitor or to the live pipeline, one at a time;
- :class:`~voke_align.monitor.AlignmentMonitor`: tag detection, board pose and comparison
  in background threads (saving a reference and reading it go through
  :mod:`voke_align.realign`);
- a viser server (bound to 127.0.0.1 unless told otherwise) with :class:`RigScene`,
  :class:`RealignPanel` and :class:`LivePanel`;
- a UI thread that pushes the monitor's latest statuses to the browser at most at
  ``ui_rate_hz`` (camera images at ``image_rate_hz``);
- the hand-over: "Start live estimation" stops the monitor and starts a
  :class:`voke.live.pipeline.Pipeline` with the run's estimator and a :class:`ViserViewSink`;
  "Back to realign" stops the pipeline and restarts the monitor. While live, a drift check
  measures the cameras' poses every ``drift_check_s`` on the latest frame;
- optionally a preparation of the run in the background (the demo's
  :class:`~voke_align.app.demo.DemoPreparation`): the page shows its progress, "Start live
  estimation" waits for it (saying why), and a notification tells when the model is ready.
  Meanwhile the cameras are read at most ``preparing_rate_hz`` times a second, to leave the CPU
  to the preparation.

The GUI is viser's server-wide GUI, so every browser tab shows (and controls) the same app.
"""

from __future__ import annotations

import errno
import math
import socket
import sys
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import viser

from voke.command import BAD_INPUT_ERRORS, error_line
from voke.config import BoardConfig, LiveConfig, RigConfig, RobotConfig
from voke.geometry import Intrinsics, look_at, rig_intrinsics
from voke.reference import Reference, read_snapshot
from voke.sources import FrameSource, SourceBase, StereoFrame
from voke_align import assets
from voke_align.app.live_view import LivePanel, ViserViewSink
from voke_align.app.realign_view import RealignPanel
from voke_align.app.scene import RigScene
from voke_align.compare import Tolerances
from voke_align.monitor import AlignmentMonitor, CameraStatus
from voke_align.pose import PoseOptions
from voke_align.realign import load_rig_reference, measure_rig, save_rig_reference

#: Hosts that only this machine can reach.
LOCAL_HOSTS = ("127.0.0.1", "localhost", "::1")
#: Width of the snapshot image drawn on a saved frustum, pixels.
SNAPSHOT_WIDTH = 320


@dataclass(frozen=True)
class AppOptions:
    """How the app runs.

    Attributes:
        host: address to bind (127.0.0.1: this machine only).
        port: port to serve on (0: any free port); a taken port is an error.
        ui_rate_hz: status updates sent to the browser per second at most.
        image_rate_hz: camera images sent per second at most.
        save_frames: frames per camera whose median pose a saved reference holds.
        drift_check_s: seconds between two pose checks of the cameras while live.
        tolerances: when a camera counts as aligned.
        pose_options: board pose thresholds.
        live: the live pipeline's settings (back-end, threads, queue size).
        start_live: open in the live view (skips the alignment requirement; the drift check
            still warns); with a preparation, as soon as the model is ready.
        preparing_rate_hz: camera frames read per second at most while a preparation runs.
    """

    host: str = "127.0.0.1"
    port: int = 8080
    ui_rate_hz: float = 30.0
    image_rate_hz: float = 10.0
    save_frames: int = 5
    drift_check_s: float = 1.0
    tolerances: Tolerances = field(default_factory=Tolerances)
    pose_options: PoseOptions = field(default_factory=PoseOptions)
    live: LiveConfig = field(default_factory=LiveConfig)
    start_live: bool = False
    preparing_rate_hz: float = 1.0


def network_warning(host: str) -> str | None:
    """The warning printed when the app listens beyond this machine, or None."""
    if host in LOCAL_HOSTS:
        return None
    return (
        f"warning: serving on {host}: the camera images and the controls (save reference, move "
        "simulated cameras) become visible to anyone on the network who can reach this machine"
    )


class SharedSource(SourceBase):
    """The app's frame source, lent to the monitor or to the pipeline.

    Every call into the real source runs in one thread of its own: the simulated rig's OpenGL
    contexts belong to the thread that made them, and moving a simulated camera between two
    renders (:meth:`call`) can never meet a render half-way. ``close()`` by a borrower (the
    pipeline closes its source when it stops) does nothing; the app closes the real source with
    :meth:`close_source`. :attr:`max_rate_hz` (None: no limit) spaces the reads out.
    """

    def __init__(self, source: FrameSource) -> None:
        super().__init__()
        self.source = source
        self.camera_names = tuple(source.camera_names)
        self.max_rate_hz: float | None = None
        self._last_read = -math.inf
        self._thread = ThreadPoolExecutor(1, thread_name_prefix="voke-capture")

    @property
    def intrinsics(self) -> dict[str, Intrinsics] | None:
        return self.source.intrinsics

    def call(self, fn: Callable, *args):
        """Run ``fn(*args)`` in the source's thread, after the read in progress; its result."""
        return self._thread.submit(fn, *args).result()

    def read(self) -> StereoFrame | None:
        if self.max_rate_hz is not None:
            wait_s = self._last_read + 1.0 / self.max_rate_hz - time.monotonic()
            if wait_s > 0:
                time.sleep(wait_s)
        self._last_read = time.monotonic()
        return self.call(self.source.read)

    def close(self) -> None:
        """A borrower is done: the source stays open for the next one."""

    def close_source(self) -> None:
        """Close the real source in its thread, then end the thread."""
        self.call(self.source.close)
        self._thread.shutdown(wait=True)


def exported_model(run_dir: Path, backend: str) -> Path | None:
    """The run's model exported for ``backend`` by ``voke export``, or None.

    With None the back-end exports in memory.
    """
    from voke.live.export import default_export_path

    fmt = {"onnx": "onnx", "onnx-int8": "onnx", "torchscript": "torchscript"}.get(backend)
    if fmt is None:
        return None
    path = default_export_path(run_dir, fmt)
    return path if path.is_file() else None


def _port_taken(host: str, port: int) -> OSError:
    return OSError(
        errno.EADDRINUSE,
        f"port {port} on {host} is taken (another 'voke-align serve'?); choose another --port, "
        "or --port 0 for any free one",
    )


def check_port_free(host: str, port: int) -> None:
    """Refuse a taken port before the web server starts (viser would move to the next one).

    Args:
        host: The address to listen on.
        port: The port; 0 (any free port) is always fine.

    Raises:
        OSError: the port is taken (EADDRINUSE). Other problems with the address (an IPv6
            host, a name that does not resolve) are left to the web server to report.
    """
    if port == 0:
        return
    try:
        socket.create_server((host, port)).close()
    except OSError as err:
        if err.errno == errno.EADDRINUSE:
            raise _port_taken(host, port) from None


class VokeApp:
    """The web app on one rig.

    Args:
        rig: the cameras (their intrinsics are the rig file's, as for ``voke-align save``).
        board: the tag board.
        robot: the robot (rest shape; the run's robot when live).
        source: frame source of the rig's cameras (closed by :meth:`stop`). A simulated rig's
            renders must all happen in the app's capture thread: give a SimRig that has not
            rendered yet (a SimRig loads triton before MuJoCo, ``voke.sim.rig.preload_triton``).
        reference_path: the reference file (read when it exists, written by "Save reference").
        run_dir: a trained run for the live view, or None (no live view).
        sim: the simulated rig behind ``source``, for the practice controls, or None (the
            source closes it, or its owner does).
        options: how the app runs.
        preparation: makes the run in ``run_dir`` in the background, or None (the run exists).
            It needs ``state`` (a :class:`~voke_align.app.demo.PrepState`), ``markdown()``,
            ``start()`` and ``stop()``; the app starts and stops it.
    """

    def __init__(
        self,
        rig: RigConfig,
        board: BoardConfig,
        robot: RobotConfig,
        source: FrameSource,
        reference_path: str | Path,
        *,
        run_dir: str | Path | None = None,
        sim=None,
        options: AppOptions | None = None,
        preparation=None,
    ) -> None:
        self.rig, self.board, self.robot = rig, board, robot
        self.preparation = preparation
        self.options = options or AppOptions()
        self.reference_path = Path(reference_path)
        self.run_dir = None if run_dir is None else Path(run_dir)
        self.sim = sim
        # The rig file's intrinsics, as `voke-align save` and `check` use them.
        self.intrinsics = rig_intrinsics(rig)
        self.source = SharedSource(source)
        self.camera_names = self.source.camera_names
        self.reference: Reference | None = None
        self.mode = "realign"
        self.pipeline = None
        self.sink: ViserViewSink | None = None
        self._estimator = None
        self._estimator_error: BaseException | None = None
        self._estimator_ready = threading.Event()
        self._mode_lock = threading.RLock()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self.drift_statuses: dict[str, CameraStatus] = {}

        saved = self._read_reference() if self.reference_path.exists() else None
        self.monitor = AlignmentMonitor(
            self.source,
            board,
            self.intrinsics,
            tolerances=self.options.tolerances,
            pose_options=self.options.pose_options,
        )
        check_port_free(self.options.host, self.options.port)  # before viser serves anything
        self.server = viser.ViserServer(
            host=self.options.host, port=self.options.port, label="VOKE", verbose=False
        )
        if self.options.port and self.server.get_port() != self.options.port:
            self.server.stop()  # taken meanwhile, and viser moved to the next port: refuse
            raise _port_taken(self.options.host, self.options.port)
        self.server.gui.configure_theme(control_width="large", show_share_button=False)
        self.server.gui.main_panel.dock_right()
        self.server.gui.main_panel.set_width(460)
        self.scene = RigScene(self.server.scene, robot, board, self.intrinsics)
        self.server.on_client_connect(self._frame_client_view)
        self.server.gui.add_markdown(
            "## VOKE\nRealign the cameras to their saved poses, then estimate the robot's shape."
        )
        with self.server.gui.add_folder("Help", expand_by_default=False):
            self.server.gui.add_markdown(assets.read_text("help.md"))
        self.realign = RealignPanel(
            self.server.gui,
            self.camera_names,
            {c.name: tuple(c.image_size) for c in rig.cameras},
            on_save=self._ui_action(self.save_reference),
            on_reload=self._ui_action(self.reload_reference),
            on_start_live=self._ui_action(lambda: self.start_live(self.realign.override.value)),
            on_nudge=self.nudge if sim is not None else None,
            on_reset_camera=self.reset_camera if sim is not None else None,
        )
        self.live = LivePanel(
            self.server.gui, self.camera_names, self._ui_action(self.back_to_realign)
        )
        if saved is not None:
            self._use_reference(saved)
        else:
            self.realign.set_reference_text(
                f"**Reference**: none yet at `{self.reference_path}`: press **Save reference**."
            )
        self._set_initial_camera()
        self._loading_started = False  # the prepared run is being loaded
        self._model_announced = False  # the "model is ready" notification was sent
        self._last_prep_state = None

    # -- set-up ---------------------------------------------------------------------------

    def framed_camera_poses(self) -> dict[str, np.ndarray]:
        """The camera poses the opening view shows: the saved ones, else the simulated rig's."""
        poses = {}
        for cam in self.rig.cameras:
            if self.reference is not None and cam.name in self.reference.camera_names:
                poses[cam.name] = self.reference.camera(cam.name).pose
            elif cam.sim_pose is not None:
                p = cam.sim_pose
                poses[cam.name] = look_at(p.position_m, p.look_at_m, p.up)
        return poses

    def _set_initial_camera(self) -> None:
        """The view a new tab opens with (and returns to on "reset view").

        It is framed on the rig for a square 3D view; :meth:`_frame_client_view` then fits it to the
        tab's shape.
        """
        initial = self.server.initial_camera
        eye, look = self.scene.opening_view(self.framed_camera_poses(), initial.fov, 1.0)
        initial.position = tuple(eye)
        initial.look_at = tuple(look)
        initial.up = (0.0, 0.0, 1.0)

    def _frame_client_view(self, client: viser.ClientHandle) -> None:
        """Frame a new tab's view on the rig for its own 3D view's shape.

        Again when that shape changes (the side panel docking, a resized window) until the operator
        moves the view.
        """
        framed = {"aspect": None, "eye": None}

        def frame(camera: viser.CameraHandle) -> None:
            if camera.image_height <= 0 or camera.aspect == framed["aspect"]:
                return
            moved = framed["eye"] is not None and not np.allclose(
                camera.position, framed["eye"], atol=1e-3
            )
            if moved:  # the operator's view from now on
                return
            eye, look = self.scene.opening_view(
                self.framed_camera_poses(), camera.fov, camera.aspect
            )
            framed.update(aspect=camera.aspect, eye=eye)
            with client.atomic():
                camera.position = eye  # moves the look-at point along
                camera.look_at = look

        client.camera.on_update(frame)

    def _ui_action(
        self, action: Callable[[], object]
    ) -> Callable[[viser.ClientHandle | None], None]:
        """A button callback: run ``action`` and show its outcome (or error) to the client."""

        def callback(client: viser.ClientHandle | None) -> None:
            try:
                message = action()
            except BAD_INPUT_ERRORS as err:  # a read-only folder, an edited reference, ...
                self._notify(client, "Not done", error_line(err), color="red")
                return
            if isinstance(message, str) and message:
                self._notify(client, "Done", message, color="green")

        return callback

    def _notify(self, client, title: str, body: str, color: str) -> None:
        """Show a notification in the tab that asked (if still open), or in every tab."""
        clients = self.server.get_clients()
        targets = [client] if client is not None else list(clients.values())
        for target in targets:
            if target.client_id not in clients:  # the tab closed meanwhile
                continue
            target.add_notification(title, body, color=color, auto_close_seconds=8.0)

    @property
    def url(self) -> str:
        host = self.server.get_host()
        host = "127.0.0.1" if host in ("0.0.0.0", "") else host
        return f"http://{host}:{self.server.get_port()}"

    def start(self) -> VokeApp:
        """Start measuring, the preparation and the UI thread (returns at once)."""
        if self.preparation is not None:
            self.source.max_rate_hz = self.options.preparing_rate_hz
            self.preparation.start()
            self._show_preparation()
        elif self.run_dir is not None:
            self._start_thread("voke-app-load-run", self._load_estimator)
        self.monitor.start()
        self._start_thread("voke-app-ui", self._ui_loop)
        if self.options.start_live and self.preparation is None:
            self.start_live(override=True)
        return self

    def _start_thread(self, name: str, target: Callable[[], None]) -> None:
        thread = threading.Thread(target=target, name=name, daemon=True)
        thread.start()
        self._threads.append(thread)

    def stop(self) -> None:
        """Stop everything and close the source and the server.

        A preparation stops after its frame or epoch in progress, or with the process.
        """
        self._stop.set()
        if self.preparation is not None:
            self.preparation.stop()
        with self._mode_lock:
            if self.pipeline is not None:
                self.pipeline.stop()
                self.pipeline = None
        self.monitor.close()
        for thread in self._threads:
            thread.join(timeout=10.0)
        self.source.close_source()
        self.server.stop()

    def request_stop(self) -> None:
        """Make :meth:`serve_forever` return (and stop the app); safe from a signal handler."""
        self._stop.set()

    def serve_forever(self) -> None:
        """Block until Ctrl-C (or :meth:`request_stop`), then stop."""
        try:
            while not self._stop.wait(1.0):
                pass
        except KeyboardInterrupt:
            pass
        finally:
            self.stop()

    # -- reference ------------------------------------------------------------------------

    def reload_reference(self) -> str:
        """Read the reference file and compare with it from now on.

        Raises:
            ConfigError: unreadable, edited, or saved with another board or rig.
        """
        reference = self._read_reference()
        self._use_reference(reference)
        return f"Reloaded {self.reference_path} ({', '.join(reference.camera_names)})."

    def _read_reference(self) -> Reference:
        return load_rig_reference(self.reference_path, self.rig, self.board)

    def _use_reference(self, reference: Reference) -> None:
        self.reference = reference
        self.monitor.set_reference(reference)
        for name in self.camera_names:
            if name in reference.camera_names:
                cam = reference.camera(name)
                snapshot = read_snapshot(
                    self.reference_path, cam.snapshot, max_width=SNAPSHOT_WIDTH
                )
                self.scene.set_saved(name, cam.pose, snapshot)
            else:
                self.scene.set_saved(name, None, None)
        times = sorted({c.time for c in reference.cameras})
        self.realign.set_reference_text(
            f"**Reference**: `{self.reference_path}`, saved {', '.join(times)}."
        )

    def save_reference(self) -> str:
        """Measure every camera over ``save_frames`` frames and save the poses as the reference.

        An existing file is kept as a timestamped backup.

        Raises:
            PoseError: a camera sees no board tag (nothing is written).
            TimeoutError: the cameras delivered too few frames.
        """
        if self.mode != "realign":
            raise ValueError("go back to the realign view to save a reference")
        n = self.options.save_frames
        frames = self.monitor.collect(n, timeout_s=10.0 + 2.0 * n)
        measurements = measure_rig(
            frames, self.board, self.intrinsics, options=self.options.pose_options
        )
        saved = save_rig_reference(self.reference_path, self.rig, self.board, measurements, frames)
        self._use_reference(saved.reference)
        backup = saved.backup
        kept = f"; the previous one is kept as {backup}" if backup else ""
        return f"Saved the reference to {self.reference_path}{kept}."

    # -- simulated cameras ----------------------------------------------------------------

    def nudge(self, name: str, translation_cam_m: np.ndarray, rotvec_cam_rad: np.ndarray) -> None:
        """Move simulated camera ``name`` by a motion in its own frame (metres, radians)."""
        if self.sim is None:
            raise ValueError("only simulated cameras can be nudged")
        self.source.call(self.sim.nudge_camera, name, translation_cam_m, rotvec_cam_rad)

    def reset_camera(self, name: str) -> None:
        """Put simulated camera ``name`` back at its pose from the rig config."""
        if self.sim is None:
            raise ValueError("only simulated cameras can be put back")
        p = self.rig.camera(name).sim_pose
        self.source.call(self.sim.set_camera_pose, name, look_at(p.position_m, p.look_at_m, p.up))

    # -- hand-over ------------------------------------------------------------------------

    def _load_estimator(self) -> None:
        try:
            from voke.live.pipeline import Estimator
            from voke.training.run import load_run

            run = load_run(self.run_dir)
            run.check_fits(f"rig {self.rig.name!r}", robot=self.robot, rig=self.rig)
            live = self.options.live
            refiner = None
            if live.refine != "none":  # the reference's poses, else the simulated rig's
                from voke.live.session import live_refiner

                saved = self.reference_path if self.reference_path.is_file() else None
                refiner = live_refiner(run, live, self.rig, saved)
            self._estimator = Estimator.from_run(
                run,
                live.backend,
                live.threads,
                model_file=exported_model(self.run_dir, live.backend),
                refiner=refiner,
            )
            self._run_robot = run.robot
            self._run_kind = run.kind
        except Exception as err:  # shown when the operator asks for the live view
            self._estimator_error = err
        finally:
            self._estimator_ready.set()

    def start_live(self, override: bool = False) -> str:
        """Hand over to the live view.

        Args:
            override: start although not every camera is aligned.

        Raises:
            ValueError: no run, the run cannot be loaded, or cameras not aligned without
                ``override``.
        """
        if self.run_dir is None:
            raise ValueError("no trained run: start the app with --run runs/NAME")
        if self.preparation is not None and not self.preparation.state.ready:
            raise ValueError(f"not yet: {self.preparation.state.wait_reason()}")
        statuses = self.monitor.statuses()
        not_aligned = [c for c, s in statuses.items() if s.state != "aligned"]
        if not_aligned and not override:
            raise ValueError(
                f"not aligned: {', '.join(not_aligned)}; align them first or tick the override"
            )
        if not self._estimator_ready.wait(120.0):
            raise ValueError(f"the run {self.run_dir} is still loading; try again")
        if self._estimator_error is not None:
            raise ValueError(f"cannot load run {self.run_dir}: {self._estimator_error}")
        with self._mode_lock:
            if self.mode == "live":
                return ""
            self.monitor.stop()
            self.sink = ViserViewSink(
                self.scene,
                self.live,
                self._run_robot,
                self._estimator.cameras,
                max_rate_hz=self.options.ui_rate_hz,
                image_rate_hz=self.options.image_rate_hz,
            )
            self.pipeline = self._estimator.pipeline(
                self.source,
                sinks=[self.sink],
                keep_images=True,
                queue_size=self.options.live.queue_size,
            )
            self.pipeline.start()
            self.mode = "live"
            self.drift_statuses = {}
            kind = "PCC curve" if self._run_kind == "pcc" else "curve through the key points"
            self.live.set_title(
                f"Run `{self.run_dir}`: estimated key points and {kind} (red); ground truth "
                "(green) when the source knows it."
            )
            self.realign.visible = False
            self.scene.show_realign(False)
            self.live.visible = True
            self._start_thread("voke-app-drift", self._drift_loop)
        warning = f" (cameras not aligned: {', '.join(not_aligned)})" if not_aligned else ""
        return f"Live estimation started{warning}."

    def back_to_realign(self) -> str:
        """Stop the live pipeline and measure the cameras again."""
        with self._mode_lock:
            if self.mode != "live":
                return ""
            self.mode = "realign"
            self.pipeline.stop()
            self.pipeline = None
            self.live.visible = False
            self.scene.show_live(False)
            self.scene.show_realign(True)
            self.realign.visible = True
            self.monitor.start()
        return "Back to realignment."

    # -- the model -----------------------------------------------------------------------

    def model_wait_reason(self) -> str | None:
        """Why "Start live estimation" waits for the model, or None when the model is ready."""
        if self.run_dir is None:
            return "there is no trained run (start the app with --run runs/NAME)"
        if self.preparation is not None and not self.preparation.state.ready:
            return self.preparation.state.wait_reason()
        if not self._estimator_ready.is_set():
            return f"the model in {self.run_dir} is loading"
        if self._estimator_error is not None:
            return f"the run {self.run_dir} cannot be loaded: {self._estimator_error}"
        return None

    def _follow_model(self) -> None:
        """Show the preparation's progress, load the run once it is ready, then announce it."""
        if self.preparation is not None:
            self._show_preparation()
            state = self.preparation.state
            if state.finished:
                self.source.max_rate_hz = None  # the CPU is free again
            if state.ready and not self._loading_started:
                self._loading_started = True
                self._start_thread("voke-app-load-run", self._load_estimator)
        self.realign.set_model_wait(self.model_wait_reason())
        if self._loading_started and self._estimator_ready.is_set() and not self._model_announced:
            self._model_announced = True
            self._announce_model()

    def _show_preparation(self) -> None:
        state = self.preparation.state
        if state != self._last_prep_state:
            self._last_prep_state = state
            self.realign.show_preparation(self.preparation.markdown(), state.percent)

    def _announce_model(self) -> None:
        """Tell every tab that the prepared model is ready (or why it cannot be loaded).

        Go live when asked to (``start_live``).
        """
        if self._estimator_error is not None:
            self._notify(None, "Model not loaded", self.model_wait_reason(), color="red")
            return
        print(f"the model is ready: live estimation can start on {self.url}", flush=True)
        self._notify(
            None,
            "The model is ready",
            "Live estimation can start: press Start live estimation.",
            color="green",
        )
        if self.options.start_live:
            self._ui_action(lambda: self.start_live(override=True))(None)

    # -- background loops -----------------------------------------------------------------

    def _ui_loop(self) -> None:
        period = 1.0 / self.options.ui_rate_hz
        image_period = 1.0 / self.options.image_rate_hz
        last_version, last_image, last_rates = -1, -math.inf, -math.inf
        last_model = -math.inf
        while not self._stop.is_set():
            if time.monotonic() - last_model >= 0.25:
                last_model = time.monotonic()
                self._follow_model()
            if self.mode == "live":
                now = time.monotonic()
                if now - last_rates >= 0.5:
                    last_rates = now
                    self._show_rates()
                self._stop.wait(period)
                continue
            version = self.monitor.wait_for_update(last_version, timeout_s=0.5)
            if version == last_version or self.mode != "realign":
                self._stop.wait(period)  # the monitor may be stopped: never spin
                continue
            last_version = version
            now = time.monotonic()
            send_images = now - last_image >= image_period
            if send_images:
                last_image = now
            with self._mode_lock:  # a hand-over waits, and is never drawn over
                if self.mode == "realign":
                    self.show_statuses(self.monitor.statuses(), images=send_images)
            self._stop.wait(max(0.0, period - (time.monotonic() - now)))

    def show_statuses(self, statuses: dict[str, CameraStatus], images: bool = True) -> None:
        """Draw the monitor's statuses: the panel and the cameras in the scene."""
        with self.server.atomic():
            self.realign.show(statuses, images=images)
            for name, status in statuses.items():
                label = None if status.delta is None else status.delta.offset_text()
                ref = self.monitor.reference_poses.get(name)
                self.scene.set_current(
                    name, status.T_base_cam, status.aligned, T_base_camref=ref, label=label
                )

    def _show_rates(self) -> None:
        pipeline = self.pipeline
        if pipeline is None:
            return
        stats = pipeline.stats()
        self.live.show_rates(
            stats.fps, stats.latency_ms["median"], stats.latency_ms["p90"], stats.dropped_total
        )
        if pipeline.errors:
            stage, err = pipeline.errors[0]
            self.live.set_title(f"⚠ the {stage} stage failed: {err}")

    def _drift_loop(self) -> None:
        """While live: measure the cameras' poses on the latest frame every ``drift_check_s``."""
        last_seq = None
        while not self._stop.wait(self.options.drift_check_s) and self.mode == "live":
            estimate = None if self.sink is None else self.sink.latest
            if estimate is None or estimate.images is None or estimate.seq == last_seq:
                continue
            last_seq = estimate.seq
            frame = StereoFrame(
                seq=estimate.seq,
                images=estimate.images,
                stamps_s=dict.fromkeys(estimate.images, estimate.t_capture_s),
                t_capture_s=estimate.t_capture_s,
            )
            self.drift_statuses = self.monitor.process(frame)
            self.live.show_drift(self.drift_statuses)


def warn_if_public(host: str) -> None:
    """Print :func:`network_warning` to stderr when it applies."""
    warning = network_warning(host)
    if warning:
        print(warning, file=sys.stderr)
