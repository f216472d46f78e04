"""The AprilTag board's config: tag family, tag size and each tag's pose in the base frame.

``configs/boards/*.yaml`` maps onto :class:`BoardConfig`; :func:`load_board` loads one.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

from voke.config.loading import load_config
from voke.config.ranges import ANGLE_RAD, NON_NEGATIVE, POSITION_M, within
from voke.errors import ConfigError

#: The tag families the board supports and their number of tags (ids 0 .. n - 1).
TAG_FAMILY_SIZES = {"tag16h5": 30, "tag25h9": 35, "tag36h10": 2320, "tag36h11": 587}


@dataclass(frozen=True)
class TagConfig:
    """One tag on the board: its id and the pose of its centre in the base frame.

    The tag frame: origin at the tag centre, x to the right and y up as the tag is printed
    upright, z out of the printed side (towards a camera that sees it). ``rpy_rad`` are extrinsic
    x-y-z Euler angles of the tag frame in the base frame (radians).
    """

    id: int = field(metadata=NON_NEGATIVE)
    center_m: tuple[float, float, float] = field(metadata=POSITION_M)
    rpy_rad: tuple[float, float, float] = field(default=(0.0, 0.0, 0.0), metadata=ANGLE_RAD)


@dataclass(frozen=True)
class BoardConfig:
    """An AprilTag board fixed to the robot base.

    Attributes:
        name: short name.
        family: AprilTag family (``tag36h11``).
        tag_size_m: edge of the black square, metres.
        tags: the tags with their poses.
        board_size_m: (width, height) of the printed sheet area around the base frame origin.
    """

    name: str
    family: str
    tag_size_m: float = field(metadata=within(0, 1, low_open=True))
    tags: tuple[TagConfig, ...]
    board_size_m: tuple[float, float] = field(
        default=(0.3, 0.3), metadata=within(0, 1, low_open=True)
    )

    def __post_init__(self) -> None:
        ids = [t.id for t in self.tags]
        if len(set(ids)) != len(ids):
            raise ConfigError(f"board {self.name!r}: tag ids must be unique, got {ids}")
        if self.tag_size_m <= 0:
            raise ConfigError(f"board {self.name!r}: tag_size_m must be > 0")
        n_tags = TAG_FAMILY_SIZES.get(self.family)
        if n_tags is None:
            raise ConfigError(
                f"board {self.name!r}: family: unknown tag family {self.family!r} (known: "
                f"{sorted(TAG_FAMILY_SIZES)})"
            )
        for i, tag in enumerate(self.tags):
            if not 0 <= tag.id < n_tags:
                raise ConfigError(
                    f"board {self.name!r}: tags[{i}].id: {self.family} has ids 0..{n_tags - 1}, "
                    f"got {tag.id}"
                )

    @property
    def tag_ids(self) -> tuple[int, ...]:
        return tuple(t.id for t in self.tags)


def load_board(path: str | os.PathLike) -> BoardConfig:
    """Load ``configs/boards/*.yaml``, or a built-in board by name."""
    return load_config(path, BoardConfig)
