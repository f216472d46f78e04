"""How far a camera is from its saved pose, and what the operator should do about it.

The difference between the saved (reference) and the current camera pose is
``T_camref_camcur = inv(T_base_camref) @ T_base_camcur``: the current camera in the reference
camera's frame (OpenCV axes: x right, y down, z forward). It is reported as a translation (total
and along the reference camera's right, down and forward axes), a rotation (the relative
rotation's angle, and pan/tilt/roll) and the mean pixel shift of the board's corners between the
two poses.

Pan, tilt and roll are the intrinsic y-x-z Euler angles of the relative rotation: pan about the
camera's down axis (positive: the camera turned to its right), tilt about its right axis
(positive: turned up), roll about its forward axis (positive: clockwise as seen from behind the
camera).

Guidance tells the operator how to undo the difference, one sentence per axis that is off,
ordered by how much each correction alone moves the image of the board (largest first):
``"Move 3.1 mm right, then tilt 0.40 degrees down."``. Directions are the current camera's
own (right, down, forward as it looks at the board).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from voke.board import board_corners_base
from voke.config import BoardConfig
from voke.geometry import Intrinsics, invert_T, make_T, project_world_points
from voke_align.pose import (
    CameraPoseMeasurement,
    PoseError,
    PoseOptions,
    detections_from_corners,
    estimate_board_pose,
    measure_camera_pose,
)
from voke_align.tags import TagDetection

#: Euler sequence of pan (about y), tilt (about x), roll (about z), intrinsic.
PAN_TILT_ROLL_SEQUENCE = "YXZ"


@dataclass(frozen=True)
class Tolerances:
    """When a camera counts as aligned.

    Attributes:
        translation_m: largest distance from the saved camera position, metres.
        rotation_rad: largest angle of the rotation from the saved orientation, radians.
        hysteresis: once aligned, a camera stays aligned until it is off by more than
            ``(1 + hysteresis)`` times a tolerance (so the state does not flicker with noise).
    """

    translation_m: float = 0.0005
    rotation_rad: float = math.radians(0.05)
    hysteresis: float = 0.25

    def __post_init__(self) -> None:
        if self.translation_m <= 0 or self.rotation_rad <= 0 or self.hysteresis < 0:
            raise ValueError(
                "tolerances must be > 0 and hysteresis >= 0, got "
                f"{self.translation_m} m, {self.rotation_rad} rad, {self.hysteresis}"
            )


#: Tolerances when neither the command line nor a run's camera-offset sweep gives one.
DEFAULT_TOLERANCE_MM = 0.5
DEFAULT_TOLERANCE_DEG = 0.05


def resolve_tolerances(
    tolerance_mm: float | None, tolerance_deg: float | None, run_dir: str | None = None
) -> tuple[float, float, str]:
    """The alignment tolerances to use, and where they came from.

    A value given on the command line wins; otherwise a run's camera-offset sweep
    (``voke robustness --camera-offset``: the offset at which its mean tip error grows by 10 %);
    otherwise :data:`DEFAULT_TOLERANCE_MM` and :data:`DEFAULT_TOLERANCE_DEG`.

    Args:
        tolerance_mm: ``--tolerance-mm``, or None.
        tolerance_deg: ``--tolerance-deg``, or None.
        run_dir: the trained run (``--run``), or None.

    Returns:
        (millimetres, degrees, a sentence naming the source of each).
    """
    from voke.offset_sensitivity import read_offset_tolerance

    swept = read_offset_tolerance(run_dir) if run_dir else None

    def pick(given: float | None, flag: str, swept_value: float | None, default: float):
        if given is not None:
            return given, flag
        if swept_value is not None:
            return swept_value, f"the camera-offset sweep {swept[2]}"
        return default, "the default"

    mm, src_mm = pick(
        tolerance_mm, "--tolerance-mm", swept[0] if swept else None, DEFAULT_TOLERANCE_MM
    )
    deg, src_deg = pick(
        tolerance_deg, "--tolerance-deg", swept[1] if swept else None, DEFAULT_TOLERANCE_DEG
    )
    if src_mm == src_deg:
        sources = [f"tolerance {mm:.3g} mm / {deg:.3g} degrees from {src_mm}"]
    else:
        sources = [f"tolerance {mm:.3g} mm from {src_mm}, {deg:.3g} degrees from {src_deg}"]
    if swept is None and run_dir and (tolerance_mm is None or tolerance_deg is None):
        sources.append(
            f"(run 'voke robustness --run {run_dir} --camera-offset' to derive them from the "
            f"network's sensitivity)"
        )
    return mm, deg, " ".join(sources)


def alignment_tolerances(
    tolerance_mm: float | None,
    tolerance_deg: float | None,
    run_dir: str | None = None,
    *,
    hysteresis: float = Tolerances.hysteresis,
) -> tuple[Tolerances, str]:
    """:func:`resolve_tolerances` as :class:`Tolerances`, and the sentence naming their source.

    Args:
        tolerance_mm: ``--tolerance-mm``, or None.
        tolerance_deg: ``--tolerance-deg``, or None.
        run_dir: the trained run (``--run``), or None.
        hysteresis: see :class:`Tolerances`.
    """
    mm, deg, source = resolve_tolerances(tolerance_mm, tolerance_deg, run_dir)
    tolerances = Tolerances(
        translation_m=mm / 1000, rotation_rad=math.radians(deg), hysteresis=hysteresis
    )
    return tolerances, source


@dataclass(frozen=True)
class PoseDelta:
    """The difference between a camera's saved and current pose.

    Attributes:
        T_camref_camcur: (4, 4) the current camera in the reference camera's frame, metres.
        translation_m: distance between the two camera centres, metres.
        translation_cam_m: (3,) the current centre along the reference camera's right, down,
            forward axes, metres.
        rotation_rad: angle of the relative rotation, radians.
        pan_tilt_roll_rad: (3,) pan, tilt, roll of the relative rotation, radians (module doc).
        pixel_shift_px: mean distance between the board corners' images in the two poses,
            pixels.
    """

    T_camref_camcur: np.ndarray
    translation_m: float
    translation_cam_m: np.ndarray
    rotation_rad: float
    pan_tilt_roll_rad: np.ndarray
    pixel_shift_px: float

    def offset_text(self, *, axes: bool = False, degrees: str = "°") -> str:
        """The offset in words, the one way every face writes it: ``2.20 mm, 0.150°``.

        Args:
            axes: break each part down along the reference camera's axes: ``2.20 mm (right
                +1.00, down -0.50, forward +1.90), 0.150° (pan +0.100, tilt -0.050, roll
                +0.020)``.
            degrees: the unit written after an angle (``" degrees"`` on a terminal).
        """
        translation = f"{self.translation_m * 1000:.2f} mm"
        rotation = f"{math.degrees(self.rotation_rad):.3f}{degrees}"
        if not axes:
            return f"{translation}, {rotation}"
        right, down, forward = (v * 1000 for v in self.translation_cam_m)
        pan, tilt, roll = (math.degrees(v) for v in self.pan_tilt_roll_rad)
        return (
            f"{translation} (right {right:+.2f}, down {down:+.2f}, forward {forward:+.2f}), "
            f"{rotation} (pan {pan:+.3f}, tilt {tilt:+.3f}, roll {roll:+.3f})"
        )


def mean_pixel_shift_px(
    T_base_cam_a: np.ndarray, T_base_cam_b: np.ndarray, points_base: np.ndarray, intr: Intrinsics
) -> float:
    """Mean distance (pixels) between the images of points (N, 3) seen from two camera poses.

    Points behind either camera are left out; 0 when none is in front of both.
    """
    uv_a = project_world_points(points_base, T_base_cam_a, intr)
    uv_b = project_world_points(points_base, T_base_cam_b, intr)
    d = np.linalg.norm(uv_a - uv_b, axis=1)
    d = d[np.isfinite(d)]
    return float(d.mean()) if len(d) else 0.0


def pan_tilt_roll_rad(R: np.ndarray) -> np.ndarray:
    """Pan, tilt, roll (3,) radians of a rotation (3, 3) of an OpenCV camera (module doc)."""
    return Rotation.from_matrix(R).as_euler(PAN_TILT_ROLL_SEQUENCE)


def rotation_from_pan_tilt_roll(angles_rad: np.ndarray) -> np.ndarray:
    """The rotation (3, 3) with the given pan, tilt, roll (3,) radians."""
    return Rotation.from_euler(PAN_TILT_ROLL_SEQUENCE, angles_rad).as_matrix()


def pose_delta(
    T_base_camref: np.ndarray,
    T_base_camcur: np.ndarray,
    intr: Intrinsics,
    points_base: np.ndarray,
) -> PoseDelta:
    """The difference between a saved and a current camera pose.

    Args:
        T_base_camref: (4, 4) saved pose.
        T_base_camcur: (4, 4) current pose.
        intr: the camera's intrinsics (for the pixel shift).
        points_base: (N, 3) board points whose image shift is reported (the tag corners).
    """
    T = invert_T(T_base_camref) @ T_base_camcur
    return PoseDelta(
        T_camref_camcur=T,
        translation_m=float(np.linalg.norm(T[:3, 3])),
        translation_cam_m=T[:3, 3].copy(),
        rotation_rad=float(Rotation.from_matrix(T[:3, :3]).magnitude()),
        pan_tilt_roll_rad=pan_tilt_roll_rad(T[:3, :3]),
        pixel_shift_px=mean_pixel_shift_px(T_base_camref, T_base_camcur, points_base, intr),
    )


def within(delta: PoseDelta, tolerances: Tolerances, scale: float = 1.0) -> bool:
    """Both the translation and the rotation are within ``scale`` times the tolerances."""
    return (
        delta.translation_m <= scale * tolerances.translation_m
        and delta.rotation_rad <= scale * tolerances.rotation_rad
    )


@dataclass
class AlignmentState:
    """The aligned state of one camera over successive measurements, with hysteresis.

    A camera becomes aligned when it is within the tolerances and stays aligned until it is off
    by more than ``1 + hysteresis`` times a tolerance.
    """

    tolerances: Tolerances = field(default_factory=Tolerances)
    aligned: bool = False

    def update(self, delta: PoseDelta) -> bool:
        """Feed a new measurement; returns the (new) aligned state."""
        scale = 1.0 + self.tolerances.hysteresis if self.aligned else 1.0
        self.aligned = within(delta, self.tolerances, scale)
        return self.aligned


@dataclass(frozen=True)
class GuidanceStep:
    """One correction the operator should make.

    Attributes:
        axis: ``right``, ``down``, ``forward`` (translations) or ``pan``, ``tilt``, ``roll``.
        amount: signed amount along the axis: metres or radians, in the current camera's frame.
        pixel_effect_px: mean image shift of the board that this correction alone causes.
        text: the instruction, e.g. ``move 3.1 mm right``.
    """

    axis: str
    amount: float
    pixel_effect_px: float
    text: str


_TRANSLATION_AXES = (
    ("right", "right", "left"),
    ("down", "down", "up"),
    ("forward", "forward", "back"),
)
_ROTATION_AXES = (
    ("pan", "right", "left"),
    ("tilt", "up", "down"),
    ("roll", "clockwise", "counter-clockwise"),
)


def _format_mm(value_m: float) -> str:
    mm = abs(value_m) * 1000
    return f"{mm:.1f} mm" if mm >= 1 else f"{mm:.2f} mm"


def _format_deg(value_rad: float) -> str:
    deg = math.degrees(abs(value_rad))
    return f"{deg:.2f} degrees" if deg >= 0.1 else f"{deg:.3f} degrees"


def guidance_steps(
    delta: PoseDelta,
    T_base_camcur: np.ndarray,
    intr: Intrinsics,
    points_base: np.ndarray,
    *,
    tolerances: Tolerances,
) -> list[GuidanceStep]:
    """The corrections that bring the camera back to its saved pose, most important first.

    Each axis of the correction ``T_camcur_camref`` (a move of the camera centre along the
    current camera's axes, then a pan, tilt and roll about it) is a step when it is at least
    half a tolerance (smaller ones cannot add up to a tolerance); the steps are ordered by the
    image shift each causes alone.

    Args:
        delta: the measured difference.
        T_base_camcur: (4, 4) current pose.
        intr: the camera's intrinsics.
        points_base: (N, 3) board points used to rank the steps by image shift.
        tolerances: the aligned tolerances.

    Returns:
        The steps; empty when the camera is within the tolerances.
    """
    if within(delta, tolerances):
        return []
    back = invert_T(delta.T_camref_camcur)  # T_camcur_camref
    move = back[:3, 3]
    angles = pan_tilt_roll_rad(back[:3, :3])
    steps = []
    for i, (axis, positive, negative) in enumerate(_TRANSLATION_AXES):
        if abs(move[i]) < tolerances.translation_m / 2:
            continue
        step = np.zeros(3)
        step[i] = move[i]
        T_after = T_base_camcur @ make_T(np.eye(3), step)
        text = f"move {_format_mm(move[i])} {positive if move[i] > 0 else negative}"
        shift = mean_pixel_shift_px(T_base_camcur, T_after, points_base, intr)
        steps.append(GuidanceStep(axis, float(move[i]), shift, text))
    for i, (axis, positive, negative) in enumerate(_ROTATION_AXES):
        # pan_tilt_roll_rad gives (about y, about x, about z): index 0 pan, 1 tilt, 2 roll.
        if abs(angles[i]) < tolerances.rotation_rad / 2:
            continue
        one = np.zeros(3)
        one[i] = angles[i]
        T_after = T_base_camcur @ make_T(rotation_from_pan_tilt_roll(one), np.zeros(3))
        text = f"{axis} {_format_deg(angles[i])} {positive if angles[i] > 0 else negative}"
        shift = mean_pixel_shift_px(T_base_camcur, T_after, points_base, intr)
        steps.append(GuidanceStep(axis, float(angles[i]), shift, text))
    return sorted(steps, key=lambda s: -s.pixel_effect_px)


def guidance_sentences(steps: list[GuidanceStep], tolerances: Tolerances) -> list[str]:
    """The steps as plain sentences.

    For example ``["Move 3.1 mm right.", "Then tilt 0.40 degrees down."]``; an aligned camera gets
    one sentence saying so.
    """
    if not steps:
        return [
            f"Aligned within {tolerances.translation_m * 1000:.2f} mm and "
            f"{math.degrees(tolerances.rotation_rad):.3g} degrees: leave the camera as it is."
        ]
    out = []
    for i, step in enumerate(steps):
        text = step.text if i == 0 else f"then {step.text}"
        out.append(text[0].upper() + text[1:] + ".")
    return out


def guidance_text(steps: list[GuidanceStep], tolerances: Tolerances) -> str:
    """All steps in one sentence: ``"Move 3.1 mm right, then tilt 0.40 degrees down."``."""
    if not steps:
        return guidance_sentences(steps, tolerances)[0]
    text = ", then ".join(step.text for step in steps)
    return text[0].upper() + text[1:] + "."


@dataclass(frozen=True)
class CameraCheck:
    """One camera compared with its saved pose.

    Attributes:
        camera: camera name.
        delta: the difference between the saved and the current pose.
        aligned: within the tolerances (no hysteresis; see :class:`AlignmentState`).
        steps: the corrections, most important first (empty when aligned).
        guidance: the corrections as sentences.
        measurement: the current measurement (on the tags used for the comparison).
        tags_compared: the tags both poses were measured from.
        notes: sentences about the measurement (warnings, tags left out).
    """

    camera: str
    delta: PoseDelta
    aligned: bool
    steps: tuple[GuidanceStep, ...]
    guidance: tuple[str, ...]
    measurement: CameraPoseMeasurement
    tags_compared: tuple[int, ...]
    notes: tuple[str, ...]

    def to_json(self) -> dict:
        """The camera's entry of ``voke-align check --json``."""
        d = self.delta
        return {
            "aligned": self.aligned,
            "translation_mm": round(d.translation_m * 1000, 4),
            "rotation_deg": round(math.degrees(d.rotation_rad), 5),
            "translation_cam_mm": [round(v * 1000, 4) for v in d.translation_cam_m],
            "pan_tilt_roll_deg": [round(math.degrees(v), 5) for v in d.pan_tilt_roll_rad],
            "pixel_shift_px": round(d.pixel_shift_px, 3),
            "reprojection_rms_px": round(self.measurement.rms_px, 4),
            "tags_used": list(self.tags_compared),
            "guidance": list(self.guidance),
        }


def check_camera(
    camera: str,
    T_base_camref: np.ndarray,
    reference_corners_px: Mapping[int, np.ndarray],
    frames: Sequence[Sequence[TagDetection]],
    *,
    board: BoardConfig,
    intr: Intrinsics,
    tolerances: Tolerances | None = None,
    options: PoseOptions | None = None,
) -> CameraCheck:
    """Measure a camera's current pose from its frames and compare it with the saved pose.

    Both poses must rest on the same tags: each tag's position on the board and its image carry
    small errors of their own, and a tag that is seen in one pose only would move the result by
    its error (tenths of a millimetre). When the tags differ (a tag is now hidden, or newly
    visible), the saved pose is solved again from the saved corners of the shared tags, and the
    current one from the same tags.

    Args:
        camera: camera name (for messages).
        T_base_camref: (4, 4) the saved pose.
        reference_corners_px: ``{id: (4, 2)}`` the saved median corners (OpenCV pixels).
        frames: per frame, the tags detected (and refined) in the current images.
        board: the tag board.
        intr: the camera's intrinsics.
        tolerances: the aligned tolerances.
        options: pose thresholds.

    Raises:
        PoseError: no usable measurement, or no tag both in the reference and now.
    """
    tolerances = tolerances or Tolerances()
    current = measure_camera_pose(frames, board, intr, options=options)
    saved, now = set(reference_corners_px), set(current.tag_ids)
    notes = list(current.warnings)
    common = tuple(sorted(saved & now))
    if not common:
        raise PoseError(
            f"{camera}: the reference was measured on tags {sorted(saved)} but now only tags "
            f"{sorted(now)} are seen: no tag to compare on"
        )
    T_ref = T_base_camref
    if saved != now:
        shared = {i: reference_corners_px[i] for i in common}
        T_ref = estimate_board_pose(
            detections_from_corners(shared, board.family), board, intr, options
        ).T_base_cam
        current = measure_camera_pose(frames, board, intr, options=options, only_tags=common)
        notes.append(
            f"compared on tags {list(common)}, seen both in the reference {sorted(saved)} and now "
            f"{sorted(now)}"
        )
    points = np.concatenate(list(board_corners_base(board).values()))
    delta = pose_delta(T_ref, current.T_base_cam, intr, points)
    steps = guidance_steps(delta, current.T_base_cam, intr, points, tolerances=tolerances)
    return CameraCheck(
        camera=camera,
        delta=delta,
        aligned=within(delta, tolerances),
        steps=tuple(steps),
        guidance=tuple(guidance_sentences(steps, tolerances)),
        measurement=current,
        tags_compared=common,
        notes=tuple(notes),
    )
