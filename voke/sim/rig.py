"""The simulated rig: a MuJoCo scene of a soft robot on an AprilTag board, seen by two cameras.

The world frame of the MuJoCo scene is the robot's base frame. The robot body is a tube of short
cylinders (with spheres at the joints) along the backbone, placed every frame as mocap bodies;
the board is a textured plane at z = 0; cameras are posed from the rig config and can be moved.
Rendering is offscreen (``MUJOCO_GL=egl`` unless already set) with shadows and multisampling
off unless asked for.

Every rendered frame carries its exact ground truth: key points, PCC parameters (fitted to the
simulated backbone's section ends when it is not exactly PCC), camera poses and each tag's
projected corners.

Harder scenes (:class:`SimOptions`; all off by default, and the default scene is the plain one:
the arm on the board in front of a black void): a textured floor and walls around the board,
clutter objects behind the robot, a coloured and orbiting key light, per-frame exposure changes,
another robot colour, motion blur over a shutter time and defocus blur. Every random choice is
drawn from the seed (scene layout) or from the seed and the frame's time (exposure), so a frame
renders the same whenever it is rendered. ``empty_scene`` renders the same scene without the
robot (the board, the room and the clutter stay): the images of the empty scene that the
``background`` mask method compares with.
"""

from __future__ import annotations

import contextlib
import os
import warnings
from dataclasses import dataclass, field, fields
from typing import Literal

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from voke.board import board_corners_base, board_image
from voke.config import BoardConfig, RigConfig, RobotConfig
from voke.geometry import (
    Intrinsics,
    invert_T,
    look_at,
    make_T,
    project_world_points,
    rig_intrinsics,
)
from voke.shapes.pcc import fit_pcc_frames, pcc_from_kxy
from voke.sim.motion import (
    BackboneOptions,
    backbone_frames,
    motion_kxy,
    stretch_arc_lengths,
    stretched_lengths,
)


def _mujoco_warning(message: str) -> None:
    """MuJoCo's warnings as Python warnings, instead of a MUJOCO_LOG.TXT in the working folder."""
    warnings.warn(f"MuJoCo: {message}", RuntimeWarning, stacklevel=2)


def preload_triton() -> None:
    """Load triton (if installed) before MuJoCo's Mesa EGL context exists.

    torch imports triton lazily (optimizers, torch._dynamo, torchvision); loaded after Mesa's
    llvmpipe in the same process, the two LLVM copies crash the process. Loading triton first
    avoids it, so :class:`SimRig` calls this before it imports MuJoCo: every process that
    renders has triton loaded first, and no command needs to call it.
    """
    with contextlib.suppress(ImportError):
        import triton  # noqa: F401


#: OpenCV camera axes expressed in MuJoCo's camera axes (MuJoCo looks along -z with y up).
CV_FROM_MJ = np.diag([1.0, -1.0, -1.0])

TUBE_STEP_M = 0.005
#: joint spheres sit inside the cylinders, also inside their polygon facets (MuJoCo draws 28
#: slices: facets lie 0.6 % inside the radius), so they never poke through; they
#: only show where the tube bends and the cylinders' outer edges part
JOINT_RADIUS_SCALE = 0.985
#: body-coloured cylinders overlap their neighbours (closing rasterisation cracks where the
#: tessellated cylinders meet at slightly different angles) ...
TUBE_OVERLAP_M = 5e-4
#: ... and stripe cylinders are drawn a hair thicker and exactly as long as the stripe, so they
#: cover the overlaps and the stripe edges stay sharp (no z-fighting between colours)
STRIPE_RADIUS_SCALE = 1.004
TIP_CAP_COLOR = (0.75, 0.75, 0.72)

#: the textured room: floor half-size, distance of the three walls from the robot's axis and
#: wall half-height, metres; texture tile edge (metres) and pixels
ROOM_HALF_SIZE_M = 1.2
ROOM_WALL_DISTANCE_M = 0.7
ROOM_WALL_HALF_HEIGHT_M = 0.6
TEXTURE_TILE_M = 0.5
TEXTURE_PIXELS = 512
#: clutter objects stand on the floor this far from the robot's axis (metres), at azimuths
#: behind the robot as both cameras see it (the cameras sit at +-45 degrees, x > 0)
CLUTTER_RADIUS_M = (0.24, 0.55)
CLUTTER_AZIMUTH_DEG = (105.0, 255.0)
#: the orbiting key light comes from this angle off the vertical
ORBIT_LIGHT_TILT_DEG = 40.0
#: renders averaged over the shutter time for motion blur
MOTION_BLUR_SAMPLES = 5
#: a MuJoCo geom group that renderers leave out by default (groups 0-2 are drawn): the robot's
#: geoms go there to render the empty scene
HIDDEN_GEOM_GROUP = 3
#: separate random streams (added to the seed) of the scene's random choices
_TEXTURE_STREAM, _CLUTTER_STREAM, _EXPOSURE_STREAM = 1, 2, 3


@dataclass(frozen=True)
class SimOptions:
    """Rendering and world options of the simulated rig.

    Attributes:
        backbone: deviations of the simulated robot from PCC.
        light_intensity: diffuse intensity of the main light (0..1).
        light_jitter: per-frame random change of the light intensity (relative, 0..1).
        noise_sigma: standard deviation of Gaussian image noise, grey levels.
        shadows: render shadows (slow on a software renderer).
        multisampling: render with 4x multisampling (slow on a software renderer).
        seed: seed of the motion, the noise and the scene's random choices.
        background: ``plain`` (a black void around the board) or ``textured`` (a floor and
            three walls around the board with a random multi-scale colour texture).
        clutter_objects: random boxes, cylinders, spheres and capsules standing on the floor
            behind the robot (never between it and a camera), some as light as the robot.
        robot_color_rgb: body colour instead of the robot config's (each channel 0..1; the
            stripes stay black).
        light_color_rgb: colour of the key light (each channel 0..1, times its intensity).
        light_orbit_period_s: the key light comes from 40 degrees off the vertical and circles
            the vertical once in this time, seconds (0: the fixed default light).
        exposure_jitter_stops: per-frame, per-camera exposure change, uniform in +-this many
            stops (a gain of 2**stops), drawn from the seed and the frame time.
        motion_blur_s: shutter time, seconds: each image is the mean of renders over
            [t - motion_blur_s, t] (the ground truth and silhouettes are at t).
        defocus_blur_px: radius of the defocus disc, pixels (0: sharp).
        empty_scene: leave the robot out of the images (and its silhouettes empty); the
            ground truth still says where it would be.
    """

    backbone: BackboneOptions = field(default_factory=BackboneOptions)
    light_intensity: float = 0.8
    light_jitter: float = 0.0
    noise_sigma: float = 0.0
    shadows: bool = False
    multisampling: bool = False
    seed: int = 0
    background: Literal["plain", "textured"] = "plain"
    clutter_objects: int = 0
    robot_color_rgb: tuple[float, float, float] | None = None
    light_color_rgb: tuple[float, float, float] = (1.0, 1.0, 1.0)
    light_orbit_period_s: float = 0.0
    exposure_jitter_stops: float = 0.0
    motion_blur_s: float = 0.0
    defocus_blur_px: float = 0.0
    empty_scene: bool = False

    def __post_init__(self) -> None:
        if self.background not in ("plain", "textured"):
            raise ValueError(f"background must be plain or textured, got {self.background!r}")
        for name in (
            "clutter_objects",
            "light_orbit_period_s",
            "exposure_jitter_stops",
            "motion_blur_s",
            "defocus_blur_px",
        ):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        for name in ("robot_color_rgb", "light_color_rgb"):
            rgb = getattr(self, name)
            if rgb is not None and (len(rgb) != 3 or not all(0 <= c <= 1 for c in rgb)):
                raise ValueError(f"{name} needs three channels in 0..1, got {rgb}")


def scene_description(options: SimOptions) -> str:
    """A dataset's ``source`` line: the seed and every option that differs from its default.

    ``voke sim (seed 0)`` for the default scene, e.g. ``voke sim (seed 3; background=textured,
    clutter_objects=12)`` otherwise.
    """
    defaults = SimOptions()
    changed = [
        f"{f.name}={getattr(options, f.name)}"
        for f in fields(SimOptions)
        if f.name != "seed" and getattr(options, f.name) != getattr(defaults, f.name)
    ]
    return f"voke sim (seed {options.seed}{'; ' + ', '.join(changed) if changed else ''})"


def background_texture(seed: int, pixels: int = TEXTURE_PIXELS) -> np.ndarray:
    """A random multi-scale colour texture for the textured room: (pixels, pixels, 3) uint8 RGB.

    Four octaves of smooth value noise (4, 16, 64 and 256 cells across) in muted colours, with a
    few straight dark and light lines (cables, table edges); the same for the same seed. Its
    reflectance spans 0.15..0.6 (grey levels 38..153), like lab benches and walls: darker than
    the white robot (0.92) on average but overlapping its shaded side.
    """
    rng = np.random.default_rng([seed, _TEXTURE_STREAM])
    texture = np.zeros((pixels, pixels, 3))
    for cells, weight in ((4, 0.35), (16, 0.3), (64, 0.2), (256, 0.15)):
        grid = rng.uniform(0, 1, (cells, cells, 3)).astype(np.float32)
        texture += weight * cv2.resize(grid, (pixels, pixels), interpolation=cv2.INTER_CUBIC)
    grey = texture.mean(axis=2, keepdims=True)
    texture = 255 * (0.15 + 0.45 * np.clip(0.5 + 1.6 * (grey - 0.5) + 0.5 * (texture - grey), 0, 1))
    for _ in range(12):
        p0, p1 = rng.integers(0, pixels, (2, 2))
        level = float(rng.choice([20.0, 153.0]))
        cv2.line(texture, tuple(map(int, p0)), tuple(map(int, p1)), (level,) * 3,
                 int(rng.integers(2, 7)))  # fmt: skip
    return texture.round().astype(np.uint8)


def _room_xml() -> str:
    """The textured floor (just below the board) and three walls behind the robot."""
    d, h, size = ROOM_WALL_DISTANCE_M, ROOM_WALL_HALF_HEIGHT_M, ROOM_HALF_SIZE_M
    geoms = [f'<geom name="floor" type="plane" pos="0 0 -0.001" size="{size} {size} 0.01"']
    for name, pos, axis in (
        ("wall_back", f"{-d} 0 {h}", "1 0 0"),
        ("wall_left", f"0 {d} {h}", "0 -1 0"),
        ("wall_right", f"0 {-d} {h}", "0 1 0"),
    ):
        geoms.append(
            f'<geom name="{name}" type="plane" pos="{pos}" zaxis="{axis}" size="{size} {h} 0.01"'
        )
    return "".join(f'{g} material="room" contype="0" conaffinity="0"/>' for g in geoms)


def _clutter_xml(n_objects: int, seed: int) -> str:
    """``n_objects`` random primitives standing on the floor behind the robot."""
    rng = np.random.default_rng([seed, _CLUTTER_STREAM])
    geoms = []
    for k in range(n_objects):
        radius = rng.uniform(*CLUTTER_RADIUS_M)
        azimuth = np.radians(rng.uniform(*CLUTTER_AZIMUTH_DEG))
        x, y = radius * np.cos(azimuth), radius * np.sin(azimuth)
        kind = str(rng.choice(["box", "cylinder", "sphere", "capsule"]))
        width = rng.uniform(0.015, 0.05)
        half_height = rng.uniform(0.02, 0.16)
        if kind == "box":
            size, z = f"{width} {rng.uniform(0.015, 0.05)} {half_height}", half_height
        elif kind == "cylinder":
            size, z = f"{width} {half_height}", half_height
        elif kind == "sphere":
            size, z = f"{width}", width
        else:
            size, z = f"{width} {half_height}", half_height + width
        # a third as light as the robot, the rest random colours
        rgb = rng.uniform(0.85, 0.95, 3) if rng.uniform() < 1 / 3 else rng.uniform(0.05, 0.9, 3)
        yaw = rng.uniform(0, 180)
        geoms.append(
            f'<geom name="clutter{k}" type="{kind}" pos="{x:.4f} {y:.4f} {z:.4f}" '
            f'size="{size}" euler="0 0 {yaw:.1f}" rgba="{rgb[0]:.3f} {rgb[1]:.3f} '
            f'{rgb[2]:.3f} 1" contype="0" conaffinity="0"/>'
        )
    return "".join(geoms)


def _disc_kernel(radius_px: float) -> np.ndarray:
    """A normalised disc of ``radius_px`` pixels: (2R+1, 2R+1) float32, R = ceil(radius_px)."""
    half = int(np.ceil(radius_px))
    yy, xx = np.mgrid[-half : half + 1, -half : half + 1]
    disc = (xx**2 + yy**2 <= radius_px**2).astype(np.float32)
    return disc / disc.sum()


def exposure_gain(options: SimOptions, t_s: float, camera_index: int) -> float:
    """The exposure gain (2**stops) of one camera's frame at time ``t_s``; 1 without jitter."""
    if not options.exposure_jitter_stops:
        return 1.0
    frame_key = round(t_s * 1e6)  # microseconds: the same time gives the same draw
    rng = np.random.default_rng([options.seed, _EXPOSURE_STREAM, frame_key, camera_index])
    return float(2.0 ** (options.exposure_jitter_stops * rng.uniform(-1, 1)))


def key_light_direction(options: SimOptions, t_s: float) -> np.ndarray:
    """The key light's direction (3,) at time ``t_s`` (unit length only when orbiting)."""
    if not options.light_orbit_period_s:
        return np.array([-0.25, 0.15, -1.0])
    tilt = np.radians(ORBIT_LIGHT_TILT_DEG)
    azimuth = 2 * np.pi * t_s / options.light_orbit_period_s
    return np.array([np.sin(tilt) * np.cos(azimuth), np.sin(tilt) * np.sin(azimuth), -np.cos(tilt)])


@dataclass
class SimFrame:
    """One rendered frame pair with its ground truth (base frame, metres, radians).

    Attributes:
        time_s: simulated time.
        images: ``{camera: (H, W, 3) uint8 RGB}``.
        keypoints: (K, 3) key points.
        kappa, phi: (n,) PCC parameters of the sections.
        T_base_cam: ``{camera: (4, 4)}`` camera poses (OpenCV camera frames).
        tag_corners_px: ``{camera: {tag id: (4, 2)}}`` projected corners of the tags in front of
            the camera and inside the image, detector corner order.
        silhouettes: ``{camera: (H, W) bool}`` robot pixels, when asked for.
        section_lengths_m: (n,) the sections' lengths in this frame, metres: the robot
            config's, or longer with ``BackboneOptions.lengthening``.
    """

    time_s: float
    images: dict[str, np.ndarray]
    keypoints: np.ndarray
    kappa: np.ndarray
    phi: np.ndarray
    T_base_cam: dict[str, np.ndarray]
    tag_corners_px: dict[str, dict[int, np.ndarray]]
    silhouettes: dict[str, np.ndarray] | None = None
    section_lengths_m: np.ndarray | None = None


def _tube_breaks(robot: RobotConfig) -> np.ndarray:
    """Arc lengths where tube pieces start and end: a regular grid plus the stripe edges."""
    total = float(sum(robot.sections_m))
    breaks = list(np.linspace(0, total, int(np.ceil(total / TUBE_STEP_M)) + 1))
    if robot.stripes is not None:
        start = robot.stripes.pitch_m / 2
        while start < total:
            breaks += [start, min(start + robot.stripes.width_m, total)]
            start += robot.stripes.pitch_m
    breaks = np.unique(np.round(breaks, 9))
    keep = np.concatenate([[True], np.diff(breaks) > 1e-4])
    return breaks[keep]


def _is_stripe(robot: RobotConfig, s_mid: np.ndarray) -> np.ndarray:
    if robot.stripes is None:
        return np.zeros(len(s_mid), dtype=bool)
    offset = (s_mid - robot.stripes.pitch_m / 2) % robot.stripes.pitch_m
    return (s_mid >= robot.stripes.pitch_m / 2) & (offset < robot.stripes.width_m)


def _scene_xml(robot, rig, board, options, tube_breaks, stripe) -> str:
    r = robot.diameter_m / 2
    body_rgb = robot.color_rgb if options.robot_color_rgb is None else options.robot_color_rgb
    rgb = " ".join(f"{c:.3f}" for c in body_rgb)
    width = max(c.image_size[0] for c in rig.cameras)
    height = max(c.image_size[1] for c in rig.cameras)
    pieces = []
    for j in range(len(tube_breaks) - 1):
        color = "0.03 0.03 0.03" if stripe[j] else rgb
        radius = r * STRIPE_RADIUS_SCALE if stripe[j] else r
        pieces.append(
            f'<body name="piece{j}" mocap="true"><geom name="piece{j}" type="cylinder" '
            f'size="{radius} 0.001" rgba="{color} 1" contype="0" conaffinity="0"/></body>'
        )
    for j in range(1, len(tube_breaks) - 1):
        color = "0.03 0.03 0.03" if stripe[j - 1] and stripe[j] else rgb
        pieces.append(
            f'<body name="joint{j}" mocap="true"><geom name="joint{j}" type="sphere" '
            f'size="{r * JOINT_RADIUS_SCALE}" '
            f'rgba="{color} 1" contype="0" conaffinity="0"/></body>'
        )
    cap = robot.length_m - float(sum(robot.sections_m))
    if cap > 1e-6:
        cap_rgb = " ".join(f"{c:.3f}" for c in TIP_CAP_COLOR)
        pieces.append(
            f'<body name="tipcap" mocap="true"><geom name="tipcap" type="cylinder" '
            f'size="{r} {cap / 2}" rgba="{cap_rgb} 1" contype="0" conaffinity="0"/></body>'
        )
    cams = []
    for cam in rig.cameras:
        intr = Intrinsics.from_config(cam)
        fovy = np.degrees(2 * np.arctan2(intr.height / 2, intr.fy))
        cams.append(f'<camera name="{cam.name}" mode="fixed" fovy="{fovy:.6f}"/>')
    bw, bh = board.board_size_m
    shadow = 4096 if options.shadows else 0
    samples = 4 if options.multisampling else 0
    key_rgb = " ".join(f"{options.light_intensity * c}" for c in options.light_color_rgb)
    key_dir = " ".join(f"{c}" for c in key_light_direction(options, 0.0))
    room, room_asset = "", ""
    if options.background == "textured":
        room = _room_xml()
        repeat = 1 / TEXTURE_TILE_M
        room_asset = (
            '<texture name="room" type="2d" file="room.png"/>'
            f'<material name="room" texture="room" texrepeat="{repeat} {repeat}" '
            'texuniform="true" specular="0" shininess="0" reflectance="0"/>'
        )
    clutter = _clutter_xml(options.clutter_objects, options.seed)
    return f"""
<mujoco model="voke-sim">
  <visual>
    <global offwidth="{width}" offheight="{height}"/>
    <quality shadowsize="{shadow}" offsamples="{samples}"/>
    <headlight ambient="0.15 0.15 0.15" diffuse="0.35 0.35 0.35" specular="0 0 0"/>
    <rgba haze="0 0 0 1"/>
  </visual>
  <asset>
    <texture name="board" type="2d" file="board.png"/>
    <material name="board" texture="board" texrepeat="1 1" texuniform="false" specular="0"
              shininess="0" reflectance="0"/>
    {room_asset}
  </asset>
  <worldbody>
    <light name="key" pos="0.3 -0.2 1.2" dir="{key_dir}" directional="true"
           diffuse="{key_rgb}" specular="0.1 0.1 0.1" castshadow="{str(options.shadows).lower()}"/>
    <light name="fill" pos="-0.4 0.4 0.8" dir="0.4 -0.4 -0.8" directional="true"
           diffuse="0.25 0.25 0.25" specular="0 0 0" castshadow="false"/>
    <geom name="board" type="plane" size="{bw / 2} {bh / 2} 0.01" material="board"
          contype="0" conaffinity="0"/>
    <geom name="mount" type="cylinder" pos="0 0 0.002" size="{r * 1.15} 0.002"
          rgba="0.2 0.2 0.2 1" contype="0" conaffinity="0"/>
    {room}
    {clutter}
    {"".join(cams)}
    {"".join(pieces)}
  </worldbody>
</mujoco>
"""


class SimRig:
    """A rendered two-camera rig around a simulated soft robot.

    Args:
        robot: the robot to simulate.
        rig: the cameras (each needs ``sim_pose`` and inline ``intrinsics``).
        board: the planar tag board on the base.
        options: rendering and world options.
    """

    def __init__(
        self,
        robot: RobotConfig,
        rig: RigConfig,
        board: BoardConfig,
        options: SimOptions | None = None,
    ) -> None:
        preload_triton()
        os.environ.setdefault("MUJOCO_GL", "egl")
        import mujoco  # heavy: imported only when a rig is built

        mujoco.set_mju_user_warning(_mujoco_warning)  # not MuJoCo's MUJOCO_LOG.TXT in the cwd
        self._mujoco = mujoco
        self.robot, self.rig, self.board = robot, rig, board
        self.options = options or SimOptions()
        for cam in rig.cameras:
            if cam.sim_pose is None:
                raise ValueError(f"rig {rig.name!r}: camera {cam.name!r} has no sim_pose")
        self.options.backbone.section_variations(robot.n_sections)  # one per section, or one
        self.intrinsics = rig_intrinsics(rig)
        for name, intr in self.intrinsics.items():
            if (
                abs(intr.fx - intr.fy) > 1e-6
                or any(intr.dist)
                or (
                    abs(intr.cx - (intr.width - 1) / 2) > 1e-6
                    or abs(intr.cy - (intr.height - 1) / 2) > 1e-6
                )
            ):
                raise ValueError(
                    f"camera {name!r}: the simulator renders square pixels, a centred principal "
                    f"point ((W-1)/2, (H-1)/2) and no distortion; got fx={intr.fx}, fy={intr.fy}, "
                    f"cx={intr.cx}, cy={intr.cy}, dist={intr.dist}"
                )
        self._breaks = _tube_breaks(robot)
        stripe = _is_stripe(robot, 0.5 * (self._breaks[:-1] + self._breaks[1:]))
        self._piece_overlap = np.where(stripe, 0.0, TUBE_OVERLAP_M)
        texture = board_image(board, pixels_per_m=4000, background=0)
        ok, png = cv2.imencode(".png", texture)
        assert ok
        xml = _scene_xml(robot, rig, board, self.options, self._breaks, stripe)
        assets = {"board.png": png.tobytes()}
        if self.options.background == "textured":
            room = cv2.cvtColor(background_texture(self.options.seed), cv2.COLOR_RGB2BGR)
            ok, room_png = cv2.imencode(".png", room)
            assert ok
            assets["room.png"] = room_png.tobytes()
        self.model = mujoco.MjModel.from_xml_string(xml, assets=assets)
        self.data = mujoco.MjData(self.model)
        self._n_pieces = len(self._breaks) - 1
        self._has_cap = robot.length_m - float(sum(robot.sections_m)) > 1e-6
        self._robot_geoms = np.array(
            [
                self.model.geom(g).id
                for g in range(self.model.ngeom)
                if self.model.geom(g).name.startswith(("piece", "joint", "tipcap"))
            ]
        )
        if self.options.empty_scene:
            self.model.geom_group[self._robot_geoms] = HIDDEN_GEOM_GROUP
        self._renderers = {}
        self._cam_ids = {cam.name: self.model.camera(cam.name).id for cam in rig.cameras}
        self.T_base_cam: dict[str, np.ndarray] = {}
        for cam in rig.cameras:
            p = cam.sim_pose
            self.set_camera_pose(cam.name, look_at(p.position_m, p.look_at_m, p.up))
        self._light_id = self.model.light("key").id
        self._rng = np.random.default_rng(self.options.seed + 7919)
        self.corners_base = board_corners_base(board)

    # -- cameras ----------------------------------------------------------------------------

    @property
    def camera_names(self) -> tuple[str, ...]:
        return self.rig.camera_names

    def set_camera_pose(self, name: str, T_base_cam: np.ndarray) -> None:
        """Place camera ``name`` at ``T_base_cam`` (4, 4), OpenCV camera frame."""
        cam_id = self._cam_ids[name]
        R_mj = T_base_cam[:3, :3] @ CV_FROM_MJ
        q = Rotation.from_matrix(R_mj).as_quat()  # x, y, z, w
        self.model.cam_pos[cam_id] = T_base_cam[:3, 3]
        self.model.cam_quat[cam_id] = [q[3], q[0], q[1], q[2]]
        self.T_base_cam[name] = np.array(T_base_cam, dtype=float)

    def nudge_camera(
        self,
        name: str,
        translation_cam_m: np.ndarray = (0, 0, 0),
        rotvec_cam_rad: np.ndarray = (0, 0, 0),
    ) -> np.ndarray:
        """Move camera ``name`` by a small motion expressed in its own frame; returns the new pose.

        Args:
            name: the camera to move, one of the rig's.
            translation_cam_m: (3,) along the camera's right, down, forward axes, metres.
            rotvec_cam_rad: (3,) rotation vector about the camera's axes, radians.
        """
        delta = make_T(Rotation.from_rotvec(rotvec_cam_rad).as_matrix(), translation_cam_m)
        T_new = self.T_base_cam[name] @ delta
        self.set_camera_pose(name, T_new)
        return T_new

    def reset_cameras(self) -> None:
        """Put every camera back at its pose from the rig config."""
        for cam in self.rig.cameras:
            p = cam.sim_pose
            self.set_camera_pose(cam.name, look_at(p.position_m, p.look_at_m, p.up))

    # -- robot ------------------------------------------------------------------------------

    def state_at(self, t_s: float) -> np.ndarray:
        """The robot's bending components (n, 2) at time ``t_s`` of its simulated motion."""
        return motion_kxy(self.robot, t_s, self.options.seed)

    def _pose_robot(self, kxy: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Place the tube; returns key points (K, 3), kappa (n,), phi (n,), lengths (n,).

        Tube pieces, stripes, section ends and key points are placed at the robot config's arc
        lengths, stretched with the sections when they lengthen, so the ground truth follows
        the rendered backbone.
        """
        robot = self.robot
        backbone = self.options.backbone
        rest_lengths = np.asarray(robot.sections_m)
        ends = np.cumsum(rest_lengths)
        s_all = np.concatenate([self._breaks, ends, np.asarray(robot.keypoint_s_m)])
        lengths = stretched_lengths(
            kxy, rest_lengths, robot.motion.max_curvature, backbone.lengthening
        )
        if backbone.lengthening:
            s_all = stretch_arc_lengths(s_all, rest_lengths, lengths)
        frames = backbone_frames(kxy, lengths, s_all, backbone)
        nb = len(self._breaks)
        tube = frames[:nb]
        end_frames = frames[nb : nb + len(ends)]
        keypoints = frames[nb + len(ends) :, :3, 3]
        mujoco = self._mujoco
        pos = tube[:, :3, 3]
        a, b = pos[:-1], pos[1:]
        mid = 0.5 * (a + b)
        chord = b - a
        half = 0.5 * np.linalg.norm(chord, axis=1)
        # Cylinder axis along the chord, keeping the backbone frame's x for a twist-free tube.
        z = chord / np.maximum(2 * half[:, None], 1e-12)
        x = tube[:-1, :3, 0] - (tube[:-1, :3, 0] * z).sum(1, keepdims=True) * z
        x /= np.linalg.norm(x, axis=1, keepdims=True)
        y = np.cross(z, x)
        quat = Rotation.from_matrix(np.stack([x, y, z], axis=-1)).as_quat()[:, [3, 0, 1, 2]]
        np_ = self._n_pieces
        self.data.mocap_pos[:np_] = mid
        self.data.mocap_quat[:np_] = quat
        self.model.geom_size[self._robot_geoms[:np_], 1] = half + self._piece_overlap
        self.data.mocap_pos[np_ : np_ + nb - 2] = pos[1:-1]
        if self._has_cap:
            cap = robot.length_m - float(ends[-1])
            tip = tube[-1]
            self.data.mocap_pos[-1] = tip[:3, 3] + tip[:3, 2] * cap / 2
            self.data.mocap_quat[-1] = Rotation.from_matrix(tip[:3, :3]).as_quat()[[3, 0, 1, 2]]
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_camlight(self.model, self.data)
        if backbone.is_pcc:
            kappa, phi = pcc_from_kxy(kxy)
        else:
            kappa, phi = fit_pcc_frames(end_frames, lengths)
        return keypoints, kappa, phi, lengths

    # -- rendering --------------------------------------------------------------------------

    def _renderer(self, name: str):
        if name not in self._renderers:
            intr = self.intrinsics[name]
            self._renderers[name] = self._mujoco.Renderer(self.model, intr.height, intr.width)
        return self._renderers[name]

    def render(
        self, t_s: float, silhouettes: bool = False, kxy: np.ndarray | None = None
    ) -> SimFrame:
        """Render both cameras at time ``t_s`` (or for the given bending state ``kxy`` (n, 2)).

        Args:
            t_s: simulated time, seconds (selects the motion state and the frame's time stamp).
            silhouettes: also render each camera's robot silhouette (an extra pass per camera).
            kxy: explicit bending components instead of the motion's state at ``t_s``.
        """
        moving = kxy is None
        kxy = self.state_at(t_s) if kxy is None else np.asarray(kxy, dtype=float)
        options = self.options
        if options.light_orbit_period_s:
            self.model.light_dir[self._light_id] = key_light_direction(options, t_s)
        if options.light_jitter:
            scale = 1 + options.light_jitter * self._rng.uniform(-1, 1)
            self.model.light_diffuse[self._light_id] = (
                options.light_intensity * scale * np.asarray(options.light_color_rgb)
            )
        shutter = self._shutter_renders(t_s) if moving and options.motion_blur_s else None
        keypoints, kappa, phi, lengths = self._pose_robot(kxy)
        images, masks, corners = {}, {}, {}
        for index, name in enumerate(self.camera_names):
            renderer = self._renderer(name)
            renderer.update_scene(self.data, camera=name)
            img = renderer.render()
            if shutter is not None:
                img = (shutter[name] + img) / MOTION_BLUR_SAMPLES
            img = self._apply_optics(img, exposure_gain(options, t_s, index))
            if self.options.noise_sigma > 0:
                noise = self._rng.normal(0, self.options.noise_sigma, img.shape)
                img = np.clip(img + noise, 0, 255).round().astype(np.uint8)
            images[name] = img
            if silhouettes:
                renderer.enable_segmentation_rendering()
                seg = renderer.render()
                renderer.disable_segmentation_rendering()
                geom_type = int(self._mujoco.mjtObj.mjOBJ_GEOM)
                masks[name] = (seg[..., 1] == geom_type) & np.isin(seg[..., 0], self._robot_geoms)
            corners[name] = self.project_tag_corners(name)
        return SimFrame(
            time_s=float(t_s),
            images=images,
            keypoints=keypoints,
            kappa=kappa,
            phi=phi,
            T_base_cam={k: v.copy() for k, v in self.T_base_cam.items()},
            tag_corners_px=corners,
            silhouettes=masks if silhouettes else None,
            section_lengths_m=lengths,
        )

    def _shutter_renders(self, t_s: float) -> dict[str, np.ndarray]:
        """Sums (H, W, 3) float64 per camera of the renders at the shutter's earlier instants.

        The instants t - motion_blur_s .. t (exclusive), for motion blur; leaves the robot posed
        there.
        """
        sums: dict[str, np.ndarray] = {}
        for k in range(MOTION_BLUR_SAMPLES - 1):
            t_k = t_s - self.options.motion_blur_s * (1 - k / (MOTION_BLUR_SAMPLES - 1))
            self._pose_robot(self.state_at(t_k))
            for name in self.camera_names:
                renderer = self._renderer(name)
                renderer.update_scene(self.data, camera=name)
                sums[name] = sums.get(name, 0.0) + renderer.render().astype(np.float64)
        return sums

    def _apply_optics(self, image: np.ndarray, gain: float) -> np.ndarray:
        """Defocus blur and exposure gain of one camera's image -> (H, W, 3) uint8.

        ``image`` is the rendered uint8 image (returned unchanged when neither applies) or the
        float mean of the motion-blur renders.
        """
        radius = self.options.defocus_blur_px
        if image.dtype == np.uint8 and not radius and gain == 1.0:
            return image
        image = image.astype(np.float32)
        if radius:
            image = cv2.filter2D(image, -1, _disc_kernel(radius), borderType=cv2.BORDER_REFLECT)
        return np.clip(image * gain, 0, 255).round().astype(np.uint8)

    def project_tag_corners(self, name: str) -> dict[int, np.ndarray]:
        """Ground-truth pixel corners ``{id: (4, 2)}`` of the tags seen by camera ``name``.

        Only tags fully inside the camera's image and in front of it.
        """
        intr = self.intrinsics[name]
        T_cam_base = invert_T(self.T_base_cam[name])
        out = {}
        for tag_id, corners in self.corners_base.items():
            if np.any((corners @ T_cam_base[:3, :3].T + T_cam_base[:3, 3])[:, 2] <= 0):
                continue
            uv = project_world_points(corners, self.T_base_cam[name], intr)
            inside = (
                (uv[:, 0] >= 0)
                & (uv[:, 0] <= intr.width - 1)
                & (uv[:, 1] >= 0)
                & (uv[:, 1] <= intr.height - 1)
            )
            if inside.all():
                out[tag_id] = uv
        return out

    def close(self) -> None:
        """Free the offscreen renderers."""
        for renderer in self._renderers.values():
            renderer.close()
        self._renderers.clear()

    def __enter__(self) -> SimRig:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
