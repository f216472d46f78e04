"""The web app's 3D scene, in the robot's base frame (metres): board, robot, cameras, key points.

:class:`RigScene` owns every scene node of both views:

- ``/board``: the tag board as a textured plane at z = 0, and ``/robot_rest``: the robot's rest
  shape (a straight tube along base z);
- per camera ``/cameras/NAME/saved`` (the reference pose, with its snapshot image on the
  frustum), ``/cameras/NAME/current`` (the measured pose; its colour turns to the saved one's
  when the camera is aligned), ``/cameras/NAME/offset`` (an arrow from the current camera centre
  to the saved one) and ``/cameras/NAME/label`` (remaining mm and degrees);
- for the live view ``/live/estimate`` and ``/live/truth``: key points and the backbone curve
  through them.

Viser's frustums use OpenCV camera axes (x right, y down, z forward), like VOKE's ``T_base_cam``,
so a frustum's pose is ``T_base_cam`` itself. Viser scene updates are shared by every connected
browser tab.

The opening view (:func:`fit_view`, :meth:`RigScene.framing_points`) is framed on the rig: the
board, the robot and every camera's frustum fill the browser's 3D view.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import viser
from scipy.spatial.transform import Rotation

from voke.board import board_image
from voke.config import BoardConfig, RobotConfig
from voke.geometry import Intrinsics
from voke_align.app.overlay import ALIGNED_RGB, CURRENT_RGB, ESTIMATE_RGB, SAVED_RGB, TRUTH_RGB

#: Rotation (w, x, y, z) that lays a viser image (x right, y down, normal -z) flat on the base
#: plane, seen from +z with base x to the right and base y up (how voke.board draws the board).
_BOARD_WXYZ = (0.0, 1.0, 0.0, 0.0)
#: Arrows shorter than this are hidden (the camera sits on its saved pose), metres.
_MIN_ARROW_M = 1e-4
#: The opening view looks down on the rig from this elevation, degrees.
VIEW_ELEVATION_DEG = 45.0
#: Room around the rig in the opening view: 1.1 leaves the rig about 90 % of the view.
VIEW_MARGIN = 1.1


def pose_to_wxyz_position(T_base_x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A rigid transform (4, 4) as viser's (w, x, y, z) quaternion (4,) and position (3,)."""
    T_base_x = np.asarray(T_base_x, dtype=float)
    x, y, z, w = Rotation.from_matrix(T_base_x[:3, :3]).as_quat()
    return np.array([w, x, y, z]), T_base_x[:3, 3].copy()


def pose_from_wxyz_position(wxyz: np.ndarray, position: np.ndarray) -> np.ndarray:
    """The rigid transform (4, 4) of a viser node's (w, x, y, z) quaternion and position (3,)."""
    w, x, y, z = np.asarray(wxyz, dtype=float)
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat([x, y, z, w]).as_matrix()
    T[:3, 3] = np.asarray(position, dtype=float)
    return T


def frustum_points(
    T_base_cam: np.ndarray, fov_rad: float, aspect: float, scale: float
) -> np.ndarray:
    """The apex and the four far corners (5, 3) of a frustum as viser draws it, base frame.

    Viser sizes a frustum to a volume set by ``scale``: its far rectangle has half extents
    ``(tan(fov / 2) * aspect, tan(fov / 2))`` at depth 1, all divided by the cube root of a
    third of their product, times ``scale``.
    """
    y = np.tan(fov_rad / 2.0)
    x = y * aspect
    size = scale / np.cbrt(x * y / 3.0)
    corners_cam = np.array([[0, 0, 0], [-x, -y, 1], [x, -y, 1], [x, y, 1], [-x, y, 1]]) * size
    T = np.asarray(T_base_cam, dtype=float)
    return corners_cam @ T[:3, :3].T + T[:3, 3]


def view_direction(
    camera_centres: np.ndarray | None, elevation_deg: float = VIEW_ELEVATION_DEG
) -> np.ndarray:
    """Unit vector (3,) from the rig towards the opening view's eye.

    Above the base plane at ``elevation_deg``, across the robot from the cameras (opposite their
    mean centre; base +x without cameras), so the robot is nearest and no frustum hides it.
    """
    azimuth = np.array([1.0, 0.0])
    if camera_centres is not None and len(camera_centres):
        mean = np.asarray(camera_centres, dtype=float).mean(axis=0)[:2]
        if np.linalg.norm(mean) > 1e-6:
            azimuth = -mean / np.linalg.norm(mean)
    elevation = np.radians(elevation_deg)
    return np.array([*(np.cos(elevation) * azimuth), np.sin(elevation)])


def fit_view(
    points: np.ndarray,
    direction: np.ndarray,
    vfov_rad: float,
    aspect: float,
    *,
    margin: float = VIEW_MARGIN,
) -> tuple[np.ndarray, np.ndarray]:
    """The eye and look-at point (3,) of a camera (up = base +z) that sees every point.

    The camera looks along ``-direction`` from as close as the field of view allows: every
    point lies inside the view shrunk by ``margin``, touching its edges on the tighter axis
    (left and right, or top and bottom) on both sides.

    Each edge of the view is a plane through the eye; a point is inside when it lies on the
    inner side of all four, which is linear in the eye's position. Along one axis the two
    conditions over all points bound the eye's forward coordinate by a wedge whose tip is the
    closest eye position, centred between the extreme points; the tighter axis's tip wins.

    Args:
        points: (N, 3) what has to be seen, metres.
        direction: (3,) from the scene towards the eye (not vertical).
        vfov_rad: the browser camera's vertical field of view.
        aspect: its width over height.
        margin: 1 touches the view's edges; more leaves room.
    """
    points = np.asarray(points, dtype=float)
    forward = -np.asarray(direction, dtype=float) / np.linalg.norm(direction)
    right = np.cross(forward, (0.0, 0.0, 1.0))
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    tan_v = np.tan(vfov_rad / 2.0) / margin
    depth = points @ forward
    offsets, tips = [], []
    for axis, tan_half in ((right, tan_v * aspect), (up, tan_v)):
        side = points @ axis
        # inside: |side - eye_side| <= tan_half * (depth - eye_depth) for every point
        low = np.min(tan_half * depth - side)  # bounds tan_half * eye_depth - eye_side
        high = np.min(tan_half * depth + side)  # bounds tan_half * eye_depth + eye_side
        offsets.append((high - low) / 2)
        tips.append((low + high) / (2 * tan_half))
    eye_depth = min(tips)
    eye = offsets[0] * right + offsets[1] * up + eye_depth * forward
    centre = 0.5 * (points.min(axis=0) + points.max(axis=0))
    look = eye + forward * float((centre - eye) @ forward)
    return eye, look


class RigScene:
    """The scene nodes of both views, created once and updated in place.

    Args:
        scene: the viser server's scene API (``server.scene``).
        robot: the robot (rest shape, key point colours).
        board: the tag board (drawn at z = 0).
        intrinsics: ``{camera: Intrinsics}`` for the frustums' field of view and aspect.
        frustum_scale_m: drawn depth of a frustum, metres.
    """

    def __init__(
        self,
        scene: viser.SceneApi,
        robot: RobotConfig,
        board: BoardConfig,
        intrinsics: Mapping[str, Intrinsics],
        *,
        frustum_scale_m: float = 0.1,
    ) -> None:
        self.scene = scene
        self.robot = robot
        self.board_config = board
        self.intrinsics = dict(intrinsics)
        self.frustum_scale_m = frustum_scale_m
        scene.set_up_direction("+z")
        width_m, height_m = board.board_size_m
        texture = board_image(board, pixels_per_m=2000, background=225)
        self.board = scene.add_image(
            "/board",
            np.repeat(texture[:, :, None], 3, axis=2),
            render_width=width_m,
            render_height=height_m,
            format="png",
            wxyz=_BOARD_WXYZ,
            position=(0.0, 0.0, -1e-4),
        )
        length = float(sum(robot.sections_m))
        self.robot_rest = scene.add_cylinder(
            "/robot_rest",
            radius=robot.diameter_m / 2,
            height=length,
            color=tuple(int(255 * c) for c in robot.color_rgb),
            opacity=0.45,
            position=(0.0, 0.0, length / 2),
        )
        self.saved: dict[str, viser.CameraFrustumHandle] = {}
        self.current: dict[str, viser.CameraFrustumHandle] = {}
        self.offset: dict[str, viser.ArrowsHandle] = {}
        self.label: dict[str, viser.LabelHandle] = {}
        for name, intr in self.intrinsics.items():
            fov, aspect = intr.vfov_rad, intr.width / intr.height
            self.saved[name] = scene.add_camera_frustum(
                f"/cameras/{name}/saved",
                fov=fov,
                aspect=aspect,
                scale=frustum_scale_m,
                thickness=0.002,
                color=SAVED_RGB,
                jpeg_quality=70,
                visible=False,
            )
            self.current[name] = scene.add_camera_frustum(
                f"/cameras/{name}/current",
                fov=fov,
                aspect=aspect,
                scale=frustum_scale_m,
                thickness=0.0015,
                color=CURRENT_RGB,
                visible=False,
            )
            self.offset[name] = scene.add_arrows(
                f"/cameras/{name}/offset",
                points=np.zeros((1, 2, 3)),
                colors=CURRENT_RGB,
                shaft_radius=0.0008,
                head_radius=0.002,
                head_length=0.004,
                visible=False,
            )
            self.label[name] = scene.add_label(
                f"/cameras/{name}/label", name, visible=False, anchor="bottom-left"
            )
        self.estimate_points = scene.add_point_cloud(
            "/live/estimate/points",
            np.zeros((0, 3)),
            colors=ESTIMATE_RGB,
            point_size=0.012,
            point_shape="circle",
            precision="float32",
            visible=False,
        )
        self.estimate_curve = scene.add_spline_catmull_rom(
            "/live/estimate/curve",
            points=np.zeros((2, 3)),
            thickness=0.004,
            color=ESTIMATE_RGB,
            visible=False,
        )
        self.truth_points = scene.add_point_cloud(
            "/live/truth/points",
            np.zeros((0, 3)),
            colors=TRUTH_RGB,
            point_size=0.012,
            point_shape="circle",
            precision="float32",
            visible=False,
        )
        self.truth_curve = scene.add_spline_catmull_rom(
            "/live/truth/curve",
            points=np.zeros((2, 3)),
            thickness=0.003,
            color=TRUTH_RGB,
            visible=False,
        )

    # -- the opening view -----------------------------------------------------------------

    def framing_points(self, T_base_cams: Mapping[str, np.ndarray]) -> np.ndarray:
        """Points (N, 3) the opening view must show.

        The board's corners, the robot's rest shape (a box around the tube) and the frustums at
        ``T_base_cams`` (``{camera: (4, 4)}``).
        """
        width_m, height_m = self.board_config.board_size_m
        board = [(sx * width_m / 2, sy * height_m / 2, 0.0) for sx in (-1, 1) for sy in (-1, 1)]
        radius, length = self.robot.diameter_m / 2, float(sum(self.robot.sections_m))
        robot = [
            (sx * radius, sy * radius, z) for sx in (-1, 1) for sy in (-1, 1) for z in (0, length)
        ]
        parts = [np.array(board), np.array(robot)]
        for name, T_base_cam in T_base_cams.items():
            intr = self.intrinsics[name]
            parts.append(
                frustum_points(
                    T_base_cam, intr.vfov_rad, intr.width / intr.height, self.frustum_scale_m
                )
            )
        return np.vstack(parts)

    def opening_view(
        self, T_base_cams: Mapping[str, np.ndarray], vfov_rad: float, aspect: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """Eye and look-at point (3,) of a browser camera.

        For the camera's vertical field of view and width over height, such that the board, the
        robot and the frustums at ``T_base_cams`` fill it.
        """
        centres = np.array([np.asarray(T)[:3, 3] for T in T_base_cams.values()]).reshape(-1, 3)
        direction = view_direction(centres)
        return fit_view(self.framing_points(T_base_cams), direction, vfov_rad, aspect)

    # -- realign view ---------------------------------------------------------------------

    def set_saved(
        self, name: str, T_base_cam: np.ndarray | None, snapshot_rgb: np.ndarray | None
    ) -> None:
        """Show camera ``name``'s saved pose (4, 4) with its snapshot image; None hides it."""
        saved = self.saved[name]
        saved.image = snapshot_rgb
        if T_base_cam is None:
            saved.visible = False
            return
        saved.wxyz, saved.position = pose_to_wxyz_position(T_base_cam)
        saved.visible = True

    def set_current(
        self,
        name: str,
        T_base_cam: np.ndarray | None,
        aligned: bool = False,
        *,
        T_base_camref: np.ndarray | None = None,
        label: str | None = None,
    ) -> None:
        """Show camera ``name``'s measured pose (4, 4), the arrow to its saved pose and the label.

        Args:
            name: the camera.
            T_base_cam: measured pose, or None to hide the current frustum (no measurement).
            aligned: draw the current frustum in the saved frustum's colour.
            T_base_camref: the saved pose, or None (no arrow).
            label: text beside the camera (remaining mm and degrees), or None (the name only).
        """
        current = self.current[name]
        arrow = self.offset[name]
        tag = self.label[name]
        if T_base_cam is None:
            current.visible = arrow.visible = False
            tag.visible = False
            return
        current.wxyz, current.position = pose_to_wxyz_position(T_base_cam)
        current.color = ALIGNED_RGB if aligned else CURRENT_RGB
        current.visible = True
        centre = np.asarray(T_base_cam, dtype=float)[:3, 3]
        tag.position = centre
        tag.text = f"{name}: {label}" if label else name
        tag.visible = True
        if T_base_camref is None:
            arrow.visible = False
            return
        target = np.asarray(T_base_camref, dtype=float)[:3, 3]
        length = float(np.linalg.norm(target - centre))
        if length < _MIN_ARROW_M:
            arrow.visible = False
            return
        arrow.points = np.array([[centre, target]], dtype=np.float32)
        arrow.head_length = min(0.004, 0.4 * length)
        arrow.colors = np.asarray(ALIGNED_RGB if aligned else CURRENT_RGB, dtype=np.uint8)
        arrow.visible = True

    def show_realign(self, visible: bool) -> None:
        """Show or hide the realign view's extras: the rest shape, offset arrows and labels.

        Frustums stay in both views; hidden arrows and labels return with the next measurement.
        """
        self.robot_rest.visible = visible
        if not visible:
            for name in self.intrinsics:
                self.offset[name].visible = self.label[name].visible = False

    # -- live view ------------------------------------------------------------------------

    def set_estimate(self, keypoints: np.ndarray | None, curve: np.ndarray | None) -> None:
        """Show estimated key points (K, 3) and the backbone curve (M, 3) through them.

        None hides them.
        """
        _show_points(self.estimate_points, self.estimate_curve, keypoints, curve)

    def set_truth(self, keypoints: np.ndarray | None, curve: np.ndarray | None) -> None:
        """Show ground-truth key points (K, 3) and their curve (M, 3).

        None (or NaN, a missing marker) hides them.
        """
        _show_points(self.truth_points, self.truth_curve, keypoints, curve)

    def show_live(self, visible: bool) -> None:
        """Hide the live view's nodes (they show again with the next estimate)."""
        if not visible:
            for handle in (
                self.estimate_points,
                self.estimate_curve,
                self.truth_points,
                self.truth_curve,
            ):
                handle.visible = False


def _show_points(points_handle, curve_handle, points, curve) -> None:
    if points is None or not np.all(np.isfinite(points)):
        points_handle.visible = curve_handle.visible = False
        return
    points_handle.points = np.asarray(points, dtype=np.float32)
    points_handle.visible = True
    if curve is not None and len(curve) >= 2 and np.all(np.isfinite(curve)):
        curve_handle.points = np.asarray(curve, dtype=np.float32)
        curve_handle.visible = True
    else:
        curve_handle.visible = False
