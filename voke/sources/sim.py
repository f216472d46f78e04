"""The simulated rig (:class:`voke.sim.rig.SimRig`) as a frame source, with exact ground truth."""

from __future__ import annotations

import time
from typing import TYPE_CHECKING

import numpy as np

from voke.config import BoardConfig, RigConfig, RobotConfig
from voke.geometry import Intrinsics
from voke.sources.frames import GroundTruth, Pacer, SourceBase, StereoFrame

if TYPE_CHECKING:
    from voke.sources.spec import SourceOptions


class SimSource(SourceBase):
    """The simulated rig as a live source, with exact ground truth in every frame.

    With ``realtime`` the robot moves in real time: frames are scheduled at ``rate_hz`` on the
    host clock and each shows the robot at the wall-clock time since the first frame (when
    rendering is slower than the rate, frames come as fast as they render and show the robot
    where it is by then). Without ``realtime`` frame ``i`` shows the robot at ``i / rate_hz``
    and comes as fast as it renders (deterministic, for tests and datasets). The capture stamp
    is the time the rendering finished (like a camera's arrival time): software rendering takes
    tens of milliseconds of this machine's CPU, which a real camera does not.

    MuJoCo's OpenGL context belongs to the thread that renders first: read (and close) the
    source from one thread (the pipeline's capture thread does both).

    Args:
        robot, rig, board: the simulated scene (ignored when ``sim`` is given).
        options: rendering options (``voke.sim.rig.SimOptions``), ignored when ``sim`` is given.
        rate_hz: frame rate, Hz.
        realtime: pace frames on the host clock (see above).
        frames: stop after this many frames (None: never).
        start_time_s: simulated time of the first frame.
        loop_s: repeat the motion from ``start_time_s`` every this many seconds of simulated
            time (None: run on forever), e.g. to show a window of the motion a network was
            tested on.
        sim: an existing :class:`voke.sim.rig.SimRig` to render with (not closed by this
            source); its cameras may be moved between reads with ``source.sim.nudge_camera``.
    """

    def __init__(
        self,
        robot: RobotConfig | None = None,
        rig: RigConfig | None = None,
        board: BoardConfig | None = None,
        options=None,
        rate_hz: float = 30.0,
        realtime: bool = True,
        frames: int | None = None,
        start_time_s: float = 0.0,
        loop_s: float | None = None,
        sim=None,
    ) -> None:
        super().__init__()
        if rate_hz <= 0:
            raise ValueError(f"rate_hz must be > 0, got {rate_hz}")
        if loop_s is not None and not loop_s > 0:
            raise ValueError(f"loop_s must be > 0, got {loop_s}")
        if sim is None:
            if robot is None or rig is None or board is None:
                raise ValueError("SimSource needs robot, rig and board, or an existing sim")
            from voke.sim.rig import SimRig

            sim = SimRig(robot, rig, board, options)
            self._owns_sim = True
        else:
            self._owns_sim = False
        self.sim = sim
        self.camera_names = tuple(sim.camera_names)
        self.rate_hz = float(rate_hz)
        self.realtime = realtime
        self.frames = frames
        self.start_time_s = float(start_time_s)
        self.loop_s = loop_s
        self._pacer = Pacer(rate_hz if realtime else None)
        self._t0: float | None = None

    @property
    def intrinsics(self) -> dict[str, Intrinsics]:
        return dict(self.sim.intrinsics)

    def read(self) -> StereoFrame | None:
        if self.frames is not None and self._seq >= self.frames:
            return None
        self._pacer.wait()
        t_host = time.time()
        if self.realtime:
            if self._t0 is None:
                self._t0 = t_host
            elapsed_s = t_host - self._t0
        else:
            elapsed_s = self._seq / self.rate_hz
        if self.loop_s is not None:
            elapsed_s %= self.loop_s
        t_sim = self.start_time_s + elapsed_s
        rendered = self.sim.render(t_sim)
        t_ready = time.time()  # like a camera's arrival time: the image exists from now on
        truth = GroundTruth(
            keypoints=rendered.keypoints,
            pcc=np.column_stack([rendered.kappa, rendered.phi]),
            T_base_cam=rendered.T_base_cam,
            tag_corners_px=rendered.tag_corners_px,
        )
        return StereoFrame(
            seq=self._next_seq(),
            images=rendered.images,
            stamps_s=dict.fromkeys(self.camera_names, t_ready),
            t_capture_s=t_ready,
            truth=truth,
            time_s=t_sim,
        )

    def close(self) -> None:
        if self._owns_sim and self.sim is not None:
            self.sim.close()
        self._owns_sim = False


def open_sim(spec: str, targets: list[str], options: SourceOptions) -> SimSource:
    """The source table's factory of ``sim`` (:data:`voke.sources.spec.SOURCES`).

    Args:
        spec: the spec, ``sim``.
        targets: none.
        options: the rig, robot and board to simulate (all required), the rate (default
            30 Hz), the frame count, the rendering options, real-time pacing.

    Returns:
        The simulated rig's source.

    Raises:
        ValueError: the rig, the robot or the board is missing.
    """
    if options.rig is None or options.robot is None or options.board is None:
        raise ValueError("source 'sim' needs a rig, a robot and a board")
    return SimSource(
        options.robot,
        options.rig,
        options.board,
        options.sim_options,
        rate_hz=options.rate_hz or 30.0,
        realtime=options.realtime,
        frames=options.frames,
    )
