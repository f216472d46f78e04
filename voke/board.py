"""The AprilTag board on the robot base: tag geometry and tag bitmaps.

Pure geometry shared by the simulated rig (which paints the board) and ``voke_align`` (which
measures camera poses from it). Corner order everywhere is the detector's (pupil-apriltags): for
a tag printed upright, (-h, -h), (+h, -h), (+h, +h), (-h, +h) in the tag frame's x (right) and
y (up), with h half the black square's edge.
"""

from __future__ import annotations

import functools

import cv2
import numpy as np

from voke.config import BoardConfig
from voke.geometry import T_from_xyz_rpy, transform_points

#: OpenCV's predefined dictionaries for the AprilTag families it knows.
_OPENCV_FAMILIES = {
    "tag16h5": cv2.aruco.DICT_APRILTAG_16h5,
    "tag25h9": cv2.aruco.DICT_APRILTAG_25h9,
    "tag36h10": cv2.aruco.DICT_APRILTAG_36h10,
    "tag36h11": cv2.aruco.DICT_APRILTAG_36h11,
}

#: Corner offsets in units of h (half the black square's edge), detector order.
CORNER_SIGNS = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])


def tag_corners_tag(tag_size_m: float) -> np.ndarray:
    """The four corners (4, 3) of a tag in its own frame, metres, detector order."""
    h = tag_size_m / 2
    return np.column_stack([CORNER_SIGNS * h, np.zeros(4)])


def T_base_tag(board: BoardConfig, tag_id: int) -> np.ndarray:
    """Pose (4, 4) of tag ``tag_id`` in the base frame."""
    for tag in board.tags:
        if tag.id == tag_id:
            return T_from_xyz_rpy(tag.center_m, tag.rpy_rad)
    raise KeyError(f"tag id {tag_id} is not on board {board.name!r} (ids: {board.tag_ids})")


def board_corners_base(board: BoardConfig) -> dict[int, np.ndarray]:
    """Every tag's corners in the base frame: ``{id: (4, 3)}``, metres."""
    corners = tag_corners_tag(board.tag_size_m)
    return {tag.id: transform_points(T_base_tag(board, tag.id), corners) for tag in board.tags}


def is_planar(board: BoardConfig, tol_m: float = 1e-9) -> bool:
    """True if all tags lie flat in the base plane z = 0 (printable on one sheet)."""
    return all(
        abs(t.center_m[2]) < tol_m and abs(t.rpy_rad[0]) < 1e-12 and abs(t.rpy_rad[1]) < 1e-12
        for t in board.tags
    )


@functools.lru_cache(maxsize=256)
def _tag_cells(family: str, tag_id: int) -> np.ndarray:
    if family not in _OPENCV_FAMILIES:
        raise ValueError(f"unknown tag family {family!r}; known: {sorted(_OPENCV_FAMILIES)}")
    dictionary = cv2.aruco.getPredefinedDictionary(_OPENCV_FAMILIES[family])
    bits = int(dictionary.markerSize) + 2  # data bits plus the black border
    marker = dictionary.generateImageMarker(tag_id, bits, borderBits=1)
    # OpenCV's marker image is the AprilTag library's image rotated by 180 degrees.
    return np.ascontiguousarray(np.rot90(marker, 2))


def tag_image(
    family: str, tag_id: int, pixels_per_cell: int, white_border_cells: int = 1
) -> np.ndarray:
    """The tag as printed upright: uint8 (S, S), 0 black / 255 white, S = cells * pixels_per_cell.

    The black square spans the central ``markerSize + 2`` cells; ``white_border_cells`` of white
    surround it (the AprilTag layout has one).
    """
    cells = _tag_cells(family, tag_id)
    cells = np.pad(cells, white_border_cells, constant_values=255)
    return np.kron(cells, np.ones((pixels_per_cell, pixels_per_cell), dtype=np.uint8))


def tag_black_cells(family: str) -> int:
    """Number of cells across a tag's black square (8 for tag36h11)."""
    return _tag_cells(family, 0).shape[0]


def board_image(board: BoardConfig, pixels_per_m: float, background: int = 0) -> np.ndarray:
    """The planar board as seen from +z with base x to the right and base y up: uint8 (H, W).

    The image covers ``board_size_m`` centred on the base origin; pixel (row, col) has its centre at
    base x = (col + 0.5) / pixels_per_m - width / 2, y = height / 2 - (row + 0.5) / pixels_per_m.
    """
    if not is_planar(board):
        raise ValueError(f"board {board.name!r} is not planar (all tags at z = 0, flat)")
    width_m, height_m = board.board_size_m
    W, H = round(width_m * pixels_per_m), round(height_m * pixels_per_m)
    img = np.full((H, W), background, dtype=np.uint8)
    n_black = tag_black_cells(board.family)
    cell_m = board.tag_size_m / n_black
    ppc = 16  # draw each tag finely, then warp it onto the sheet
    for tag in board.tags:
        src = tag_image(board.family, tag.id, ppc)
        half_m = cell_m * (n_black + 2) / 2
        # Tag-plane corners of the padded image: top-left, top-right, bottom-left (tag x right, y up)
        tag_xy = np.array([[-half_m, half_m], [half_m, half_m], [-half_m, -half_m]])
        T = T_from_xyz_rpy(tag.center_m, tag.rpy_rad)
        base_xy = tag_xy @ T[:2, :2].T + T[:2, 3]
        dst = np.column_stack(
            [
                (base_xy[:, 0] + width_m / 2) * pixels_per_m - 0.5,
                (height_m / 2 - base_xy[:, 1]) * pixels_per_m - 0.5,
            ]
        )
        S = src.shape[0]
        src_pts = np.array([[-0.5, -0.5], [S - 0.5, -0.5], [-0.5, S - 0.5]], dtype=np.float32)
        M = cv2.getAffineTransform(src_pts, dst.astype(np.float32))
        warped = cv2.warpAffine(src, M, (W, H), flags=cv2.INTER_AREA, borderValue=0)
        mask = cv2.warpAffine(
            np.full_like(src, 255), M, (W, H), flags=cv2.INTER_AREA, borderValue=0
        )
        alpha = mask.astype(np.float32) / 255.0
        img = (img * (1 - alpha) + warped * alpha).round().astype(np.uint8)
    return img
