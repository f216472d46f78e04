"""The simulated rig: a MuJoCo scene of a soft robot on an AprilTag board, seen by two cameras.

The world frame of the MuJoCo scene is the robot's base frame. The robot body is a tube of short
cylinders (with spheres at the joints) along the backbone, placed every frame as mocap bodies;
the board is a textured plane at z = 0; cameras are posed from the rig config and can be moved.
Rendering is offscreen (``MUJOCO_GL=egl`` unless already set) with shadows and multisampling
off unless asked for.

Every rendered frame carries its exact ground truth: key points, PCC parameters (fitted to the
simulated backbone's section ends when it is not exactly PCC), camera poses and each tag's
projected corners.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from voke.board import board_corners_base, board_image
from voke.config import BoardConfig, RigConfig, RobotConfig
from voke.geometry import Intrinsics, invert_T, look_at, make_T, project_world_points
from voke.shapes.pcc import fit_pcc_frames, pcc_from_kxy
from voke.sim.motion import BackboneOptions, backbone_frames, motion_kxy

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
        seed: seed of the motion and of the noise.
    """

    backbone: BackboneOptions = field(default_factory=BackboneOptions)
    light_intensity: float = 0.8
    light_jitter: float = 0.0
    noise_sigma: float = 0.0
    shadows: bool = False
    multisampling: bool = False
    seed: int = 0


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
    """

    time_s: float
    images: dict[str, np.ndarray]
    keypoints: np.ndarray
    kappa: np.ndarray
    phi: np.ndarray
    T_base_cam: dict[str, np.ndarray]
    tag_corners_px: dict[str, dict[int, np.ndarray]]
    silhouettes: dict[str, np.ndarray] | None = None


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
    rgb = " ".join(f"{c:.3f}" for c in robot.color_rgb)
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
    li = options.light_intensity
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
  </asset>
  <worldbody>
    <light name="key" pos="0.3 -0.2 1.2" dir="-0.25 0.15 -1" directional="true"
           diffuse="{li} {li} {li}" specular="0.1 0.1 0.1" castshadow="{str(options.shadows).lower()}"/>
    <light name="fill" pos="-0.4 0.4 0.8" dir="0.4 -0.4 -0.8" directional="true"
           diffuse="0.25 0.25 0.25" specular="0 0 0" castshadow="false"/>
    <geom name="board" type="plane" size="{bw / 2} {bh / 2} 0.01" material="board"
          contype="0" conaffinity="0"/>
    <geom name="mount" type="cylinder" pos="0 0 0.002" size="{r * 1.15} 0.002"
          rgba="0.2 0.2 0.2 1" contype="0" conaffinity="0"/>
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
        os.environ.setdefault("MUJOCO_GL", "egl")
        import mujoco  # heavy: imported only when a rig is built

        self._mujoco = mujoco
        self.robot, self.rig, self.board = robot, rig, board
        self.options = options or SimOptions()
        for cam in rig.cameras:
            if cam.sim_pose is None:
                raise ValueError(f"rig {rig.name!r}: camera {cam.name!r} has no sim_pose")
        self.intrinsics = {cam.name: Intrinsics.from_config(cam) for cam in rig.cameras}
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
        self.model = mujoco.MjModel.from_xml_string(xml, assets={"board.png": png.tobytes()})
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

    def _pose_robot(self, kxy: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Place the tube; returns key points (K, 3), kappa (n,), phi (n,)."""
        robot = self.robot
        lengths = np.asarray(robot.sections_m)
        ends = np.cumsum(lengths)
        s_all = np.concatenate([self._breaks, ends, np.asarray(robot.keypoint_s_m)])
        frames = backbone_frames(kxy, lengths, s_all, self.options.backbone)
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
        if self.options.backbone.is_pcc:
            kappa, phi = pcc_from_kxy(kxy)
        else:
            kappa, phi = fit_pcc_frames(end_frames, lengths)
        return keypoints, kappa, phi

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
        kxy = self.state_at(t_s) if kxy is None else np.asarray(kxy, dtype=float)
        keypoints, kappa, phi = self._pose_robot(kxy)
        if self.options.light_jitter:
            scale = 1 + self.options.light_jitter * self._rng.uniform(-1, 1)
            self.model.light_diffuse[self._light_id] = self.options.light_intensity * scale
        images, masks, corners = {}, {}, {}
        for name in self.camera_names:
            renderer = self._renderer(name)
            renderer.update_scene(self.data, camera=name)
            img = renderer.render()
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
        )

    def project_tag_corners(self, name: str) -> dict[int, np.ndarray]:
        """Ground-truth pixel corners ``{id: (4, 2)}`` of the tags fully inside camera ``name``'s
        image and in front of it."""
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
