"""``voke-align check`` from Python: are the cameras where the reference says?

    from voke_align import check_alignment

    result = check_alignment("sim", "base", "reference.yaml", {"cam0": image0, "cam1": image1})
    result.aligned                          # every camera within the tolerances
    result.cameras["cam0"].delta.translation_m, result.cameras["cam0"].guidance

The result is the command's: :meth:`AlignmentResult.to_json` is the object that
``voke-align check --json`` prints.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from voke_align.compare import CameraCheck, Tolerances


@dataclass(frozen=True)
class AlignmentResult:
    """The check of every camera of a reference.

    Attributes:
        cameras: ``{camera: CameraCheck}`` (offset, guidance, measurement, notes).
    """

    cameras: dict[str, CameraCheck]

    @property
    def aligned(self) -> bool:
        """Whether every camera is within the tolerances."""
        return all(check.aligned for check in self.cameras.values())

    def to_json(self) -> dict:
        """The object ``voke-align check --json`` prints."""
        return {
            "aligned": self.aligned,
            "cameras": {name: check.to_json() for name, check in self.cameras.items()},
        }


def _as_frames(images: np.ndarray | Sequence[np.ndarray]) -> list[np.ndarray]:
    """One image or several still frames of a camera, as a list."""
    return [images] if isinstance(images, np.ndarray) else list(images)


def check_alignment(
    rig: str | os.PathLike,
    board: str | os.PathLike,
    reference: str | os.PathLike,
    images: Mapping[str, np.ndarray | Sequence[np.ndarray]],
    *,
    tolerances: Tolerances | None = None,
) -> AlignmentResult:
    """Compare each camera's pose, measured from its images, with the saved reference.

    Args:
        rig: the rig config (a file or a built-in name such as ``sim``).
        board: the board config (a file or a built-in name such as ``base``).
        reference: a file written by ``voke-align save`` (or the app's **Save reference**).
        images: per camera of the reference, one (H, W, 3) uint8 RGB image or several frames
            (their median pose is compared).
        tolerances: when a camera counts as aligned (default: 0.5 mm and 0.05 degrees).

    Raises:
        ConfigError: an unreadable config, or a reference that is edited or does not match
            the rig and board.
        PoseError: a camera without a usable measurement (no board tag seen).
        ValueError: a camera of the reference has no images.
    """
    from voke.config import load_board, load_rig
    from voke.geometry import rig_intrinsics
    from voke_align.realign import check_rig, detect_frames, load_rig_reference

    rig_cfg, board_cfg = load_rig(rig), load_board(board)
    saved = load_rig_reference(reference, rig_cfg, board_cfg)
    for name in saved.camera_names:
        if name not in images:
            raise ValueError(f"no images of camera {name!r} (given: {sorted(images)})")
    every = rig_intrinsics(rig_cfg)
    intrinsics = {name: every[name] for name in saved.camera_names}
    frames = detect_frames(
        {name: _as_frames(images[name]) for name in saved.camera_names}, board_cfg, intrinsics
    )
    return AlignmentResult(check_rig(saved, frames, board_cfg, intrinsics, tolerances=tolerances))


__all__ = ["AlignmentResult", "check_alignment"]
