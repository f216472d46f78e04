"""Reference camera poses: the file ``voke-align save`` writes and ``voke-align check`` reads.

The reference is YAML (ARCHITECTURE.md section 6)::

    format: voke-reference/1
    rig: sim
    board: {name: base, family: tag36h11, tag_size_m: 0.045}
    cameras:
      - name: cam0
        T_base_cam: [[r11, r12, r13, x], [r21, r22, r23, y], [r31, r32, r33, z], [0, 0, 0, 1]]
        reprojection_rms_px: 0.05      # median over the frames, pixels
        tags_used: [0, 1, 4, 5]
        time: '2025-01-31T14:03:12+01:00'
        snapshot: reference.snapshots/cam0-20250131T140312.png   # relative to this file
        image_size: [640, 480]
        n_frames: 10
        tag_corners:                   # median corners, OpenCV pixels, with distortion
          - {id: 0, corners_px: [[x, y], [x, y], [x, y], [x, y]]}

The last line is ``# sha256: <hex>``, the SHA-256 of the UTF-8 bytes of everything above it
(header comments included), written by :func:`save_reference`.

Loading is strict (voke.config): a truncated or hand-edited file (missing or unknown key, wrong
type, a ``T_base_cam`` that is not a rigid transform, ``tags_used`` that disagree with the stored
corners) is rejected with a message naming the file and the key, and any other change (a
translation, the RMS, a corner pixel, ``rig:``) by the checksum. Saving never destroys data: an
existing reference is first copied to a timestamped backup, snapshots get unique names, and every
file is written to a temporary name and renamed into place.
"""

from __future__ import annotations

import datetime as dt
import hashlib
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import yaml

from voke.config import (
    BoardConfig,
    ConfigError,
    RigConfig,
    config_from_dict,
    config_to_dict,
    read_text,
)
from voke.io import atomic_write_bytes, atomic_write_text

FORMAT = "voke-reference/1"
#: Start of a reference file's last line, followed by the SHA-256 (hex) of all lines above it.
CHECKSUM_PREFIX = "# sha256: "

Row4 = tuple[float, float, float, float]
Point2 = tuple[float, float]


@dataclass(frozen=True)
class ReferenceBoard:
    """The board a reference was measured with (a check must use the same)."""

    name: str
    family: str
    tag_size_m: float

    @classmethod
    def of(cls, board: BoardConfig) -> ReferenceBoard:
        return cls(board.name, board.family, board.tag_size_m)


@dataclass(frozen=True)
class ReferenceTag:
    """One tag's median corners (4 x (x, y)), OpenCV pixel convention, with distortion."""

    id: int
    corners_px: tuple[Point2, Point2, Point2, Point2]


@dataclass(frozen=True)
class ReferenceCamera:
    """One camera's saved pose.

    Attributes:
        name: camera name in the rig.
        T_base_cam: the pose as 4 rows of 4 numbers (metres).
        reprojection_rms_px: median board reprojection RMS of the frames, pixels.
        tags_used: the board tags the pose was measured from.
        time: when it was measured (ISO 8601 with the UTC offset).
        snapshot: the camera's image at that time, relative to the reference file.
        image_size: (width, height) of the camera's images, pixels.
        n_frames: frames the pose is the median of.
        tag_corners: the used tags' median corners.
    """

    name: str
    T_base_cam: tuple[Row4, Row4, Row4, Row4]
    reprojection_rms_px: float
    tags_used: tuple[int, ...]
    time: str
    snapshot: str
    image_size: tuple[int, int]
    n_frames: int
    tag_corners: tuple[ReferenceTag, ...]

    def __post_init__(self) -> None:
        T = np.asarray(self.T_base_cam, dtype=float)
        R = T[:3, :3]
        if not np.allclose(T[3], [0, 0, 0, 1], atol=1e-9):
            raise ConfigError(f"T_base_cam: the last row must be [0, 0, 0, 1], got {T[3].tolist()}")
        if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
            raise ConfigError(
                "T_base_cam: the rotation part is not a rotation matrix (file edited by hand?)"
            )
        if not np.all(np.isfinite(T)):
            raise ConfigError("T_base_cam: contains values that are not finite")
        if sorted(t.id for t in self.tag_corners) != sorted(self.tags_used):
            raise ConfigError(
                f"tags_used {list(self.tags_used)} disagree with the tags in tag_corners "
                f"{sorted(t.id for t in self.tag_corners)}"
            )
        if not self.tags_used:
            raise ConfigError("tags_used: needs at least one tag")
        if self.reprojection_rms_px < 0 or not np.isfinite(self.reprojection_rms_px):
            raise ConfigError(f"reprojection_rms_px: expected >= 0, got {self.reprojection_rms_px}")
        if self.n_frames < 1:
            raise ConfigError(f"n_frames: expected >= 1, got {self.n_frames}")
        try:
            dt.datetime.fromisoformat(self.time)
        except ValueError:
            raise ConfigError(f"time: expected an ISO 8601 time, got {self.time!r}") from None

    @property
    def pose(self) -> np.ndarray:
        """T_base_cam as a (4, 4) array."""
        return np.asarray(self.T_base_cam, dtype=float)

    @property
    def corners(self) -> dict[int, np.ndarray]:
        """``{id: (4, 2)}`` the stored median corners."""
        return {t.id: np.asarray(t.corners_px, dtype=float) for t in self.tag_corners}


@dataclass(frozen=True)
class Reference:
    """Saved camera poses of a rig, measured with one board."""

    format: str
    rig: str
    board: ReferenceBoard
    cameras: tuple[ReferenceCamera, ...]

    def __post_init__(self) -> None:
        if self.format != FORMAT:
            raise ConfigError(f"format: expected {FORMAT!r}, got {self.format!r}")
        names = [c.name for c in self.cameras]
        if len(set(names)) != len(names):
            raise ConfigError(f"cameras: names must be unique, got {names}")
        if not names:
            raise ConfigError("cameras: needs at least one camera")

    @property
    def camera_names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.cameras)

    def camera(self, name: str) -> ReferenceCamera:
        """The saved camera ``name``; KeyError naming the saved cameras otherwise."""
        for cam in self.cameras:
            if cam.name == name:
                return cam
        raise KeyError(f"camera {name!r} has no saved pose (saved: {list(self.camera_names)})")


def now_iso() -> str:
    """The local time, ISO 8601 with the UTC offset, to the second."""
    return dt.datetime.now().astimezone().isoformat(timespec="seconds")


def _stamp(iso_time: str) -> str:
    return dt.datetime.fromisoformat(iso_time).strftime("%Y%m%dT%H%M%S")


def make_camera_reference(
    name: str,
    T_base_cam: np.ndarray,
    *,
    rms_px: float,
    tag_corners_px: dict[int, np.ndarray],
    image_size: tuple[int, int],
    n_frames: int,
    time: str,
    snapshot: str,
) -> ReferenceCamera:
    """A :class:`ReferenceCamera` from measured arrays (floats rounded to what matters)."""
    rows = tuple(tuple(float(v) for v in row) for row in np.asarray(T_base_cam, dtype=float))
    tags = tuple(
        ReferenceTag(
            int(i), tuple((round(float(x), 4), round(float(y), 4)) for x, y in np.asarray(c))
        )
        for i, c in sorted(tag_corners_px.items())
    )
    return ReferenceCamera(
        name=name,
        T_base_cam=rows,
        reprojection_rms_px=round(float(rms_px), 4),
        tags_used=tuple(sorted(int(i) for i in tag_corners_px)),
        time=time,
        snapshot=snapshot,
        image_size=(int(image_size[0]), int(image_size[1])),
        n_frames=int(n_frames),
        tag_corners=tags,
    )


def _unique_path(path: Path) -> Path:
    """``path``, or ``path`` with ``-1``, ``-2`` ... before the suffix, whichever is free."""
    candidate, n = path, 0
    while candidate.exists():
        n += 1
        candidate = path.with_name(f"{path.stem}-{n}{path.suffix}")
    return candidate


def snapshot_dir(reference_path: str | os.PathLike) -> Path:
    """Folder of a reference's snapshot images: ``<name>.snapshots`` beside it."""
    path = Path(reference_path)
    return path.with_name(f"{path.stem}.snapshots")


def write_snapshot(
    reference_path: str | os.PathLike, camera: str, image_rgb: np.ndarray, time: str
) -> str:
    """Write a camera's snapshot (RGB or grey uint8) as PNG beside the reference; never overwrites.

    Returns its path relative to the reference file's folder.
    """
    folder = snapshot_dir(reference_path)
    folder.mkdir(parents=True, exist_ok=True)
    path = _unique_path(folder / f"{camera}-{_stamp(time)}.png")
    image = np.asarray(image_rgb)
    bgr = cv2.cvtColor(image, cv2.COLOR_RGB2BGR) if image.ndim == 3 else image
    ok, png = cv2.imencode(".png", bgr)
    if not ok:
        raise ValueError(f"{camera}: the snapshot image could not be encoded as PNG")
    atomic_write_bytes(path, png.tobytes())
    return path.relative_to(Path(reference_path).parent).as_posix()


def read_snapshot(
    reference_path: str | os.PathLike, snapshot: str, *, max_width: int | None = None
) -> np.ndarray | None:
    """A camera's snapshot image (what :func:`write_snapshot` wrote) as RGB uint8.

    Args:
        reference_path: the reference file.
        snapshot: the snapshot's path relative to the reference file's folder
            (:attr:`ReferenceCamera.snapshot`).
        max_width: shrink a wider image to this width, pixels (None: as saved).

    Returns:
        (H, W, 3) RGB, or None when the file is missing or unreadable.
    """
    bgr = cv2.imread(str(Path(reference_path).parent / snapshot), cv2.IMREAD_COLOR)
    if bgr is None:
        return None
    scale = 1.0 if max_width is None else min(1.0, max_width / bgr.shape[1])
    if scale < 1:
        size = (round(bgr.shape[1] * scale), round(bgr.shape[0] * scale))
        bgr = cv2.resize(bgr, size, interpolation=cv2.INTER_AREA)
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def default_reference_path(rig: str | os.PathLike) -> Path:
    """Where a rig's reference goes when no path is given.

    ``RIG-reference.yaml`` beside the rig file ``RIG.yaml``, or in the current folder for a built-in
    rig (never into the package).

    Args:
        rig: the rig config, a file or a built-in name (``sim``).
    """
    from voke.builtin import config_path, is_builtin

    rig_path = config_path("rig", rig)
    name = f"{rig_path.stem}-reference.yaml"
    return Path(name) if is_builtin(rig_path) else rig_path.with_name(name)


def backup_path(path: str | os.PathLike, time: str | None = None) -> Path:
    """A free backup name for an existing reference: ``<stem>.<YYYYmmddTHHMMSS>.bak<suffix>``."""
    path = Path(path)
    stamp = _stamp(time or now_iso())
    return _unique_path(path.with_name(f"{path.stem}.{stamp}.bak{path.suffix}"))


def check_reference_target(path: str | os.PathLike) -> None:
    """Check that a reference may be written to ``path``: new, or a reference already.

    Any other file (a rig, a board, a picture) is never replaced, not even with a backup; a
    reference whose checksum no longer matches may be (saving again is how one is repaired).

    Raises:
        ValueError: ``path`` is a folder, or a file that is not a reference.
    """
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"{path}: is a folder; give the reference file's name")
    if not path.exists():
        return
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, yaml.YAMLError):
        data = None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise ValueError(
            f"{path}: exists and is not a reference (no 'format: {FORMAT}'), so it is not "
            "replaced; choose another --out"
        )


def save_reference(path: str | os.PathLike, reference: Reference) -> Path | None:
    """Write a reference; an existing file is first copied to a timestamped backup.

    Returns:
        The backup's path, or None when there was no previous file.

    Raises:
        ValueError: ``path`` is a folder or a file that is not a reference
            (:func:`check_reference_target`).
    """
    path = Path(path)
    check_reference_target(path)
    backup = None
    if path.exists():
        backup = backup_path(path)
        shutil.copy2(path, backup)
    header = (
        "# VOKE reference camera poses, written by `voke-align save`. Do not edit: a changed\n"
        "# file is rejected (the last line is a checksum of all lines above it). T_base_cam\n"
        "# maps camera coordinates (OpenCV axes) to the base frame, metres; tag corners are\n"
        "# OpenCV pixels (top-left pixel centre at 0, 0).\n"
    )
    body = yaml.safe_dump(config_to_dict(reference), sort_keys=False, default_flow_style=None)
    atomic_write_text(path, with_checksum(header + body))
    return backup


def _sha256(text: str) -> str:
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def with_checksum(text: str) -> str:
    """``text`` (ending in a line end) plus the checksum line of :data:`CHECKSUM_PREFIX`."""
    return f"{text}{CHECKSUM_PREFIX}{_sha256(text)}\n"


def verify_checksum(text: str, path: str | os.PathLike) -> None:
    """Check the last line of a reference's ``text`` against the lines above it.

    Raises:
        ConfigError: no checksum line, or it does not match: the file was changed (or cut)
            after ``save`` wrote it. The message names ``path``.
    """
    lines = text.splitlines(keepends=True)
    if not lines or not lines[-1].startswith(CHECKSUM_PREFIX):
        raise ConfigError(
            f"{path}: the checksum line that 'voke-align save' writes last is missing (the file "
            "is cut short, edited or older than checksums); save the reference again"
        )
    stated = lines[-1][len(CHECKSUM_PREFIX) :].strip()
    if stated != _sha256("".join(lines[:-1])):
        raise ConfigError(
            f"{path}: the content does not match its checksum: the file was changed after "
            "'voke-align save' wrote it; undo the change or save the reference again"
        )


def load_reference(path: str | os.PathLike) -> Reference:
    """Read and validate a reference file.

    The content is checked (strictly, naming the key of a problem) before the checksum, so that
    a broken file says what is wrong with it.

    Raises:
        ConfigError: unreadable, not UTF-8, not YAML, truncated or edited; the message names
            the file (and the key where there is one).
    """
    path = Path(path)
    text = read_text(path, "the reference")
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as err:
        raise ConfigError(f"{path}: not a valid reference (invalid YAML: {err})") from None
    reference = config_from_dict(data, Reference, str(path))
    verify_checksum(text, path)
    return reference


def check_reference_matches(
    reference: Reference, path: str | os.PathLike, rig: RigConfig, board: BoardConfig
) -> None:
    """Raise ConfigError when a reference does not fit the rig and board.

    That is when it was saved with another board, or has a camera that is missing from the rig or a
    different image size.
    """
    saved = reference.board
    if (saved.name, saved.family, saved.tag_size_m) != (
        board.name,
        board.family,
        board.tag_size_m,
    ):
        raise ConfigError(
            f"{path}: board: the reference was saved with board {saved.name!r} ({saved.family}, "
            f"tag_size_m {saved.tag_size_m}), but --board is {board.name!r} ({board.family}, "
            f"tag_size_m {board.tag_size_m})"
        )
    for cam in reference.cameras:
        if cam.name not in rig.camera_names:
            raise ConfigError(
                f"{path}: cameras: {cam.name!r} is not in rig {rig.name!r} "
                f"(cameras: {list(rig.camera_names)})"
            )
        size = tuple(rig.camera(cam.name).image_size)
        if tuple(cam.image_size) != size:
            raise ConfigError(
                f"{path}: cameras: {cam.name!r} was saved with {cam.image_size[0]}x"
                f"{cam.image_size[1]} images, the rig says {size[0]}x{size[1]}"
            )
