"""Typed, frozen configuration objects and strict YAML loading.

Every YAML file under ``configs/`` maps onto one of the dataclasses of this package. Loading is
strict: an unknown key, a missing required key or a value of the wrong type raises
:class:`ConfigError` naming the file and the dotted key path. Every number is checked where it
enters, once, by the loader: a float must be finite (no ``.nan``, no ``.inf``), and a field whose
metadata holds a :class:`Range` (``field(metadata=POSITIVE)``) must lie in it, each entry of a
list too (:func:`check_config` applies the same rules to a config built in Python). Lists in YAML
become tuples so that configs stay frozen and hashable. :func:`config_to_dict` and
:func:`dump_config` write a config back; reloading the written file gives an equal object.

The modules, by idea (import the names from here):

- :mod:`voke.config.ranges`: :class:`Range`, :func:`within` and the common ranges declared as
  field metadata; :func:`check_config`.
- :mod:`voke.config.loading`: the strict loader (:func:`load_config`, :func:`config_from_dict`,
  :func:`read_text`) and the writer (:func:`config_to_dict`, :func:`dump_config`).
- :mod:`voke.config.robot`, :mod:`voke.config.rig`, :mod:`voke.config.board`: the robot, the
  rig and its cameras, the tag board, each with its ``load_*`` function.
- :mod:`voke.config.preprocess`, :mod:`voke.config.training`, :mod:`voke.config.live`: the mask
  pipeline, the training recipe and the online pipeline.

Units follow ARCHITECTURE.md, section 4: metres and radians everywhere.
"""

from __future__ import annotations

from voke.config.board import TAG_FAMILY_SIZES, BoardConfig, TagConfig, load_board
from voke.config.live import LiveConfig
from voke.config.loading import (
    config_from_dict,
    config_to_dict,
    dump_config,
    load_config,
    read_text,
)
from voke.config.preprocess import PreprocessConfig
from voke.config.ranges import (
    ANGLE_RAD,
    IMAGE_EDGE_PX,
    LENGTH_M,
    NON_NEGATIVE,
    POSITION_M,
    POSITIVE,
    UNIT_INTERVAL,
    Range,
    check_config,
    within,
)
from voke.config.rig import (
    CameraConfig,
    CropConfig,
    IntrinsicsConfig,
    RigConfig,
    SimPoseConfig,
    load_rig,
)
from voke.config.robot import (
    KeypointConfig,
    MotionConfig,
    RobotConfig,
    ShapeModelConfig,
    StripesConfig,
    load_robot,
)
from voke.config.training import TrainConfig
from voke.errors import ConfigError

__all__ = [
    "ANGLE_RAD",
    "IMAGE_EDGE_PX",
    "LENGTH_M",
    "NON_NEGATIVE",
    "POSITION_M",
    "POSITIVE",
    "TAG_FAMILY_SIZES",
    "UNIT_INTERVAL",
    "BoardConfig",
    "CameraConfig",
    "ConfigError",
    "CropConfig",
    "IntrinsicsConfig",
    "KeypointConfig",
    "LiveConfig",
    "MotionConfig",
    "PreprocessConfig",
    "Range",
    "RigConfig",
    "RobotConfig",
    "ShapeModelConfig",
    "SimPoseConfig",
    "StripesConfig",
    "TagConfig",
    "TrainConfig",
    "check_config",
    "config_from_dict",
    "config_to_dict",
    "dump_config",
    "load_board",
    "load_config",
    "load_rig",
    "load_robot",
    "read_text",
    "within",
]
