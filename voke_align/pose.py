"""Camera pose from the tag board: one PnP over all visible tags' corners, median over frames.

Per frame (:func:`estimate_board_pose`): the detected corners are moved to OpenCV's pixel
convention and undistorted to normalised image coordinates; OpenCV's IPPE solves the planar case
(SQPnP a non-planar one), both IPPE solutions are refined by Levenberg-Marquardt on the original
pixels with the full distortion model, and the pose is called ambiguous when the second solution
explains the corners nearly as well as the first. With two or more tags a last Levenberg-Marquardt
fit adds one parameter, the apparent size of the black squares (ink spread and overexposure make
them look a percent smaller or larger), so that this bias does not pull the pose; a size far
from the board file's is reported as a wrong ``tag_size_m``. Over several frames
(:func:`measure_camera_pose`) every frame uses the same tags (those seen in most frames), frames
whose reprojection RMS exceeds a threshold are rejected, and the median pose of the rest is the
result.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from voke.board import board_corners_base
from voke.config import BoardConfig
from voke.geometry import Intrinsics, T_from_rvec_tvec, invert_T, make_T, rvec_tvec_from_T
from voke_align.tags import (
    APRILTAG_TO_OPENCV_PX,
    DetectorSettings,
    RefineSettings,
    TagDetection,
    detect_tags,
    quad_center,
    refine_corners,
    undistort_corners,
)

_LM_CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 100, 1e-12)


class PoseError(ValueError):
    """No usable pose: no board tag visible, or every frame was rejected."""


@dataclass(frozen=True)
class PoseOptions:
    """Thresholds of the board pose.

    Attributes:
        max_rms_px: frames whose reprojection RMS over all corners exceeds this are rejected,
            pixels.
        ambiguity_ratio: a planar pose is ambiguous when the second IPPE solution's RMS is below
            this many times the first's (or below ``max_rms_px``).
        max_tag_scale_error: frames whose tags look larger or smaller than the board file says
            by more than this fraction are rejected (a wrong ``tag_size_m``).
    """

    max_rms_px: float = 1.0
    ambiguity_ratio: float = 2.0
    max_tag_scale_error: float = 0.05


@dataclass(frozen=True)
class BoardCorrespondences:
    """Detected corners matched to the board's corners.

    Attributes:
        tag_ids: ids of the board tags used, sorted.
        points_base: (4 * n_tags, 3) corners in the base frame, metres.
        pixels: (4 * n_tags, 2) detected corners, OpenCV pixel convention, with distortion.
        foreign_ids: ids that were detected but are not on the board, sorted.
    """

    tag_ids: tuple[int, ...]
    points_base: np.ndarray
    pixels: np.ndarray
    foreign_ids: tuple[int, ...]


@dataclass(frozen=True)
class BoardPose:
    """The camera pose measured from one frame.

    Attributes:
        T_base_cam: (4, 4) camera pose in the base frame (OpenCV camera axes), metres.
        rms_px: reprojection RMS over all used corners, pixels.
        tag_ids: board tags used, sorted.
        ambiguous: the planar pose's two IPPE solutions explain the corners about equally well.
        tag_scale: apparent size of the black squares over the board file's ``tag_size_m``,
            fitted with the pose when two or more tags are seen (1 with one tag). Ink spread on a
            print, or blooming of an overexposed white, makes it differ from 1 by about a percent;
            fitting it keeps such a bias out of the pose.
        warnings: sentences for the operator (one tag only, foreign tags, ambiguity).
    """

    T_base_cam: np.ndarray
    rms_px: float
    tag_ids: tuple[int, ...]
    ambiguous: bool
    tag_scale: float
    warnings: tuple[str, ...]


@dataclass(frozen=True)
class CameraPoseMeasurement:
    """A camera pose measured over several frames.

    Attributes:
        T_base_cam: (4, 4) median pose of the accepted frames, metres.
        rms_px: median reprojection RMS of the accepted frames, pixels.
        tag_ids: board tags used in any accepted frame, sorted.
        n_frames: frames accepted (the warnings say why the others were rejected).
        tag_corners_px: ``{id: (4, 2)}`` median corners of the used tags over the accepted
            frames, OpenCV pixel convention, with distortion (stored in a reference so that a
            later check can re-solve the reference pose on a subset of its tags).
        warnings: sentences for the operator, without repeats.
    """

    T_base_cam: np.ndarray
    rms_px: float
    tag_ids: tuple[int, ...]
    n_frames: int
    tag_corners_px: dict[int, np.ndarray]
    warnings: tuple[str, ...]


def check_image_size(image_shape: Sequence[int], intr: Intrinsics, what: str) -> None:
    """Raise ValueError when an image (H, W[, C]) does not have the intrinsics' size."""
    height, width = int(image_shape[0]), int(image_shape[1])
    if (width, height) != (intr.width, intr.height):
        raise ValueError(
            f"{what}: the image is {width}x{height} pixels but the camera's intrinsics are for "
            f"{intr.width}x{intr.height}"
        )


def detect_board_tags(
    image: np.ndarray,
    board: BoardConfig,
    intr: Intrinsics,
    what: str = "image",
    *,
    settings: DetectorSettings | None = None,
    refine: RefineSettings | None = None,
) -> list[TagDetection]:
    """Detect the board's family in an RGB or grey image and refine the corners for pose.

    Raises:
        ValueError: the image does not have the intrinsics' size, or is too small to hold a
            tag (``what`` names it).
    """
    check_image_size(np.shape(image), intr, what)
    detections = detect_tags(image, board.family, settings=settings, what=what)
    return refine_corners(image, detections, intr, settings=refine)


def match_board(detections: Sequence[TagDetection], board: BoardConfig) -> BoardCorrespondences:
    """Pair each detected board tag's corners with the board's corners.

    A tag id seen more than once is ambiguous and left out (it is reported among the foreign ids
    only if it is not on the board). Detections of another family are ignored.

    Raises:
        PoseError: no tag at all, or none of the board's tags, was detected.
    """
    corners_base = board_corners_base(board)
    same_family = [d for d in detections if d.family == board.family]
    if not same_family:
        raise PoseError(f"no {board.family} tag visible (expected tags {list(board.tag_ids)})")
    ids = [d.tag_id for d in same_family]
    foreign = tuple(sorted({i for i in ids if i not in corners_base}))
    used = sorted(
        (d for d in same_family if d.tag_id in corners_base and ids.count(d.tag_id) == 1),
        key=lambda d: d.tag_id,
    )
    if not used:
        raise PoseError(
            f"saw tag ids {sorted(set(ids))} but none of board {board.name!r}'s ids "
            f"{list(board.tag_ids)}: wrong --board file?"
        )
    return BoardCorrespondences(
        tag_ids=tuple(d.tag_id for d in used),
        points_base=np.concatenate([corners_base[d.tag_id] for d in used]),
        pixels=np.concatenate([d.corners_opencv_px for d in used]),
        foreign_ids=foreign,
    )


def reprojection_rms_px(
    points_base: np.ndarray, pixels: np.ndarray, T_cam_base: np.ndarray, intr: Intrinsics
) -> float:
    """RMS distance (pixels) between pixels (N, 2) and points (N, 3) projected from T_cam_base."""
    rvec = Rotation.from_matrix(T_cam_base[:3, :3]).as_rotvec()
    uv, _ = cv2.projectPoints(points_base, rvec, T_cam_base[:3, 3], intr.K, intr.dist_array)
    return float(np.sqrt(np.mean(np.sum((uv.reshape(-1, 2) - pixels) ** 2, axis=1))))


def _is_planar(points: np.ndarray, tol_m: float = 1e-6) -> bool:
    centred = points - points.mean(axis=0)
    return bool(np.linalg.svd(centred, compute_uv=False)[-1] < tol_m * np.sqrt(len(points)))


def _refine(points_base, pixels, intr, rvec, tvec) -> np.ndarray:
    rvec, tvec = cv2.solvePnPRefineLM(
        points_base,
        pixels,
        intr.K,
        intr.dist_array,
        rvec.copy(),
        tvec.copy(),
        criteria=_LM_CRITERIA,
    )
    return T_from_rvec_tvec(rvec, tvec)


def solve_pose(corr: BoardCorrespondences, intr: Intrinsics) -> tuple[np.ndarray, float, float]:
    """PnP on matched corners with the board's nominal tag size.

    Returns:
        (T_cam_base (4, 4), rms_px, second_rms_px): the best refined pose, its reprojection RMS and
        the RMS of the other IPPE solution after refinement (inf when there is none).
    """
    points = np.ascontiguousarray(corr.points_base, dtype=np.float64)
    pixels = np.ascontiguousarray(corr.pixels, dtype=np.float64)
    normalised = undistort_corners(pixels, intr, normalised=True)
    flag = cv2.SOLVEPNP_IPPE if _is_planar(points) else cv2.SOLVEPNP_SQPNP
    n, rvecs, tvecs, _ = cv2.solvePnPGeneric(points, normalised, np.eye(3), None, flags=flag)
    if n == 0:
        raise PoseError(f"PnP found no pose for tags {list(corr.tag_ids)}")
    candidates = []
    for rvec, tvec in zip(rvecs, tvecs):
        T = _refine(points, pixels, intr, np.asarray(rvec), np.asarray(tvec))
        candidates.append((reprojection_rms_px(points, pixels, T, intr), T))
    candidates.sort(key=lambda c: c[0])
    second = candidates[1][0] if len(candidates) > 1 else float("inf")
    return candidates[0][1], candidates[0][0], second


def _scaled_points(corr: BoardCorrespondences, scale: float) -> np.ndarray:
    """The board corners (N, 3) with every tag's black square scaled about its centre."""
    corners = corr.points_base.reshape(-1, 4, 3)
    centres = corners.mean(axis=1, keepdims=True)
    return (centres + scale * (corners - centres)).reshape(-1, 3)


def refine_pose_and_tag_scale(
    corr: BoardCorrespondences, intr: Intrinsics, T_cam_base: np.ndarray
) -> tuple[np.ndarray, float, float]:
    """Levenberg-Marquardt over the pose and one common scale of the tags' black squares.

    The tag centres fix the board's scale, so with two or more tags the apparent size of the
    squares is observable and is fitted instead of letting its bias pull the pose.

    Returns:
        (T_cam_base (4, 4), tag_scale, rms_px).
    """
    rvec0, tvec0 = rvec_tvec_from_T(T_cam_base)

    def residuals(x: np.ndarray) -> np.ndarray:
        uv, _ = cv2.projectPoints(
            _scaled_points(corr, 1.0 + x[6]), x[:3], x[3:6], intr.K, intr.dist_array
        )
        return (uv.reshape(-1, 2) - corr.pixels).ravel()

    fit = least_squares(residuals, np.concatenate([rvec0, tvec0, [0.0]]), method="lm")
    T = T_from_rvec_tvec(fit.x[:3], fit.x[3:6])
    rms = float(np.sqrt(np.mean(np.sum(fit.fun.reshape(-1, 2) ** 2, axis=1))))
    return T, 1.0 + float(fit.x[6]), rms


def estimate_board_pose(
    detections: Sequence[TagDetection],
    board: BoardConfig,
    intr: Intrinsics,
    options: PoseOptions | None = None,
) -> BoardPose:
    """The camera pose from one frame's detections (all board tags at once).

    Args:
        detections: tags detected in the frame (any ids; foreign ones are ignored with a warning).
        board: the tag board.
        intr: the camera's intrinsics (with distortion).
        options: thresholds.

    Raises:
        PoseError: no board tag visible.
    """
    options = options or PoseOptions()
    corr = match_board(detections, board)
    T_cam_base, rms, second = solve_pose(corr, intr)
    first = rms
    ambiguous = second < options.ambiguity_ratio * first or second <= options.max_rms_px
    tag_scale = 1.0
    if len(corr.tag_ids) >= 2:
        T_cam_base, tag_scale, rms = refine_pose_and_tag_scale(corr, intr, T_cam_base)
    warnings = []
    if corr.foreign_ids:
        warnings.append(
            f"ignored tag ids {list(corr.foreign_ids)} that are not on board {board.name!r}"
        )
    if len(corr.tag_ids) == 1:
        warnings.append(
            f"only one tag (id {corr.tag_ids[0]}) visible: the pose rests on 4 corners and is "
            "much less accurate than with several tags; uncover more of the board"
        )
    if ambiguous:
        warnings.append(
            f"ambiguous pose: the two planar solutions reproject with {first:.2f} px and "
            f"{second:.2f} px, so the pose may be mirrored; make more tags visible"
        )
    return BoardPose(
        T_base_cam=invert_T(T_cam_base),
        rms_px=rms,
        tag_ids=corr.tag_ids,
        ambiguous=bool(ambiguous),
        tag_scale=tag_scale,
        warnings=tuple(warnings),
    )


def frame_problem(pose: BoardPose, board: BoardConfig, options: PoseOptions) -> str | None:
    """Why a frame's pose is rejected (a sentence), or None when it is accepted."""
    if abs(pose.tag_scale - 1.0) > options.max_tag_scale_error:
        seen_mm = pose.tag_scale * board.tag_size_m * 1000
        return (
            f"the tags {list(pose.tag_ids)} look {seen_mm:.1f} mm wide but board {board.name!r} "
            f"says tag_size_m {board.tag_size_m} ({board.tag_size_m * 1000:.1f} mm): wrong tag "
            "size in the board file, or a sheet printed at the wrong scale?"
        )
    if pose.rms_px > options.max_rms_px:
        return (
            f"reprojection RMS {pose.rms_px:.2f} px above {options.max_rms_px:.2f} px with "
            f"tags {list(pose.tag_ids)}: do the board file's layout and the camera's intrinsics "
            "match the real board and camera?"
        )
    return None


def median_pose(T_list: np.ndarray) -> np.ndarray:
    """Median of rigid transforms (N, 4, 4).

    Component-wise median translation, and the rotation at the component-wise median of the rotation
    vectors about the chordal mean rotation.
    """
    T_list = np.asarray(T_list, dtype=float)
    rotations = Rotation.from_matrix(T_list[:, :3, :3])
    centre = rotations.mean()
    offsets = (centre.inv() * rotations).as_rotvec()
    R = (centre * Rotation.from_rotvec(np.median(offsets, axis=0))).as_matrix()
    return make_T(R, np.median(T_list[:, :3, 3], axis=0))


def stable_tags(
    frames: Sequence[Sequence[TagDetection]], board: BoardConfig, only: Collection[int] | None
) -> tuple[int, ...]:
    """Board tags seen (once) in more than half of the frames, sorted; within ``only`` if given."""
    counts: Counter[int] = Counter()
    for detections in frames:
        ids = [d.tag_id for d in detections if d.family == board.family]
        counts.update(i for i in set(ids) if ids.count(i) == 1 and i in board.tag_ids)
    return tuple(
        sorted(i for i, n in counts.items() if 2 * n > len(frames) and (only is None or i in only))
    )


def measure_camera_pose(
    frames: Sequence[Sequence[TagDetection]],
    board: BoardConfig,
    intr: Intrinsics,
    *,
    options: PoseOptions | None = None,
    only_tags: Collection[int] | None = None,
) -> CameraPoseMeasurement:
    """The camera pose over several frames: one tag set, bad frames rejected, median pose.

    Every accepted frame uses the same tags (those seen in more than half of the frames), so that
    a tag that shows in some frames only cannot shift the median with its own small bias.

    Args:
        frames: per frame, the tags detected in it.
        board: the tag board.
        intr: the camera's intrinsics.
        options: thresholds.
        only_tags: use only these board tags (to compare with a reference measured on them).

    Raises:
        PoseError: no frames, no board tag in most frames, or every frame rejected; the message
            gives each reason once.
    """
    options = options or PoseOptions()
    if not frames:
        raise PoseError("no frames to measure")
    tags = stable_tags(frames, board, only_tags)
    if not tags:
        # Let the first frame explain (no tag, only foreign tags ...), else say what is missing.
        match_board(frames[0], board)
        raise PoseError(
            f"no tag of board {board.name!r}"
            + (f" among {sorted(only_tags)}" if only_tags is not None else "")
            + f" was seen in most of the {len(frames)} frame(s)"
        )
    accepted: list[BoardPose] = []
    used_detections: list[list[TagDetection]] = []
    reasons: list[str] = []
    foreign: set[int] = set()
    for detections in frames:
        foreign |= {d.tag_id for d in detections if d.tag_id not in board.tag_ids}
        kept = [d for d in detections if d.family == board.family and d.tag_id in tags]
        missing = sorted(set(tags) - {d.tag_id for d in kept})
        if missing:
            reasons.append(f"tag(s) {missing} not seen")
            continue
        pose = estimate_board_pose(kept, board, intr, options)
        problem = frame_problem(pose, board, options)
        if problem:
            reasons.append(problem)
            continue
        accepted.append(pose)
        used_detections.append(sorted(kept, key=lambda d: d.tag_id))
    unique_reasons = list(dict.fromkeys(reasons))
    if not accepted:
        raise PoseError(f"all {len(frames)} frame(s) rejected: " + "; ".join(unique_reasons))
    warnings = [w for pose in accepted for w in pose.warnings]
    if foreign:
        warnings.insert(
            0, f"ignored tag ids {sorted(foreign)} that are not on board {board.name!r}"
        )
    if reasons:
        warnings.append(
            f"{len(reasons)} of {len(frames)} frame(s) rejected: " + "; ".join(unique_reasons)
        )
    poses = np.stack([p.T_base_cam for p in accepted])
    corners = np.stack([[d.corners_opencv_px for d in dets] for dets in used_detections])
    return CameraPoseMeasurement(
        T_base_cam=median_pose(poses),
        rms_px=float(np.median([p.rms_px for p in accepted])),
        tag_ids=tags,
        n_frames=len(accepted),
        tag_corners_px=dict(zip(tags, np.median(corners, axis=0))),
        warnings=tuple(dict.fromkeys(warnings)),
    )


def detections_from_corners(
    tag_corners_px: Mapping[int, np.ndarray], family: str
) -> list[TagDetection]:
    """Detections rebuilt from stored corners ``{id: (4, 2)}`` in OpenCV's pixel convention."""
    out = []
    for tag_id, corners in sorted(tag_corners_px.items()):
        corners_px = np.asarray(corners, dtype=float).reshape(4, 2) - APRILTAG_TO_OPENCV_PX
        out.append(
            TagDetection(
                family=family,
                tag_id=int(tag_id),
                corners_px=corners_px,
                center_px=quad_center(corners_px),
                decision_margin=float("nan"),
                hamming=0,
                refined=True,
            )
        )
    return out
