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

from voke.lazy import lazy_exports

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
