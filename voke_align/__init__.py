"""voke_align: AprilTag-based camera realignment for VOKE rigs.

From your own code:

- :func:`check_alignment` (``voke-align check`` on images you give) and its
  :class:`AlignmentResult` (:mod:`voke_align.api`);
- the realignment flow step by step (:mod:`voke_align.realign`): :func:`read_image_files`,
  :func:`open_rig_source` and :func:`read_live_frames` give :class:`RigFrames`;
  :func:`measure_rig` and :func:`save_rig_reference` save a reference; :func:`load_rig_reference`,
  :func:`check_rig` and :func:`watch_rig` compare the cameras with it;
- the reference file (:mod:`voke.reference`): :func:`load_reference`,
  :func:`save_reference`, :func:`default_reference_path`, :class:`Reference`;
- :class:`Tolerances` and :class:`CameraCheck` (:mod:`voke_align.compare`), :class:`PoseOptions`
  and :class:`PoseError` (:mod:`voke_align.pose`).

Each name is imported on first use, so ``import voke_align`` stays light (no OpenCV, torch or
viser until a name is used).
"""

from typing import TYPE_CHECKING

from voke.lazy import lazy_exports

if TYPE_CHECKING:  # the names type checkers see (explicit re-exports); at run time they are
    # imported on first use
    from voke.reference import Reference as Reference
    from voke.reference import default_reference_path as default_reference_path
    from voke.reference import load_reference as load_reference
    from voke.reference import save_reference as save_reference
    from voke_align.api import AlignmentResult as AlignmentResult
    from voke_align.api import check_alignment as check_alignment
    from voke_align.compare import CameraCheck as CameraCheck
    from voke_align.compare import Tolerances as Tolerances
    from voke_align.pose import PoseError as PoseError
    from voke_align.pose import PoseOptions as PoseOptions
    from voke_align.realign import RealignError as RealignError
    from voke_align.realign import RigFrames as RigFrames
    from voke_align.realign import SavedReference as SavedReference
    from voke_align.realign import WatchUpdate as WatchUpdate
    from voke_align.realign import check_rig as check_rig
    from voke_align.realign import detect_frames as detect_frames
    from voke_align.realign import load_rig_reference as load_rig_reference
    from voke_align.realign import measure_rig as measure_rig
    from voke_align.realign import open_rig_source as open_rig_source
    from voke_align.realign import read_image_files as read_image_files
    from voke_align.realign import read_live_frames as read_live_frames
    from voke_align.realign import save_rig_reference as save_rig_reference
    from voke_align.realign import watch_rig as watch_rig

#: The names this package exports, and the module each comes from.
_EXPORTS = {
    "AlignmentResult": "voke_align.api",
    "check_alignment": "voke_align.api",
    "CameraCheck": "voke_align.compare",
    "Tolerances": "voke_align.compare",
    "PoseError": "voke_align.pose",
    "PoseOptions": "voke_align.pose",
    "RealignError": "voke_align.realign",
    "RigFrames": "voke_align.realign",
    "SavedReference": "voke_align.realign",
    "WatchUpdate": "voke_align.realign",
    "check_rig": "voke_align.realign",
    "detect_frames": "voke_align.realign",
    "load_rig_reference": "voke_align.realign",
    "measure_rig": "voke_align.realign",
    "open_rig_source": "voke_align.realign",
    "read_image_files": "voke_align.realign",
    "read_live_frames": "voke_align.realign",
    "save_rig_reference": "voke_align.realign",
    "watch_rig": "voke_align.realign",
    "Reference": "voke.reference",
    "default_reference_path": "voke.reference",
    "load_reference": "voke.reference",
    "save_reference": "voke.reference",
}


__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, globals())

__all__ = list(_EXPORTS)
