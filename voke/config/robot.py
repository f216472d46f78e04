"""The robot's config: sections along a backbone, key points, look, motion and shape model.

``configs/robots/*.yaml`` maps onto :class:`RobotConfig`; :func:`load_robot` loads one.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Literal

from voke.config.loading import load_config
from voke.config.ranges import LENGTH_M, NON_NEGATIVE, UNIT_INTERVAL, within
from voke.errors import ConfigError


@dataclass(frozen=True)
class KeypointConfig:
    """A key point on the backbone.

    Attributes:
        name: column prefix in frames.csv (``p1`` gives ``p1_x, p1_y, p1_z``).
        s_m: arc length from the base to the key point, metres.
    """

    name: str
    s_m: float = field(metadata=within(0, 100))


@dataclass(frozen=True)
class StripesConfig:
    """Black stripes painted perpendicular to the backbone.

    Attributes:
        pitch_m: distance between the starts of two neighbouring stripes, metres.
        width_m: width of each black stripe along the backbone, metres.
    """

    pitch_m: float = field(metadata=LENGTH_M)
    width_m: float = field(metadata=LENGTH_M)


@dataclass(frozen=True)
class MotionConfig:
    """How the simulated robot moves.

    Attributes:
        kind: ``circles`` (WaxCast: each section's bending plane turns with its own period),
            ``random`` (SoPrA: smooth random actuation) or ``strokes`` (fish tail: planar
            oscillation).
        periods_s: one period per section (circles: turn period; strokes: stroke period;
            random: correlation time of the random actuation), seconds.
        max_curvature: largest curvature per section, 1/m.
    """

    kind: Literal["circles", "random", "strokes"]
    periods_s: tuple[float, ...] = field(metadata=within(0, 1e6, low_open=True))
    max_curvature: tuple[float, ...] = field(metadata=within(0, 1e4))


@dataclass(frozen=True)
class ShapeModelConfig:
    """The shape model the refinement fits (``voke.refine.models``; README, "Refinement").

    Attributes:
        kind: ``pcc`` (constant curvature per section), ``linear`` or ``quadratic``
            (curvature varying along each section in arc length).
        segments: constant-curvature sub-segments per section that carry a varying curvature
            (ignored for ``pcc``).
        variation_prior: prior weight of the curvature variation along a section (px^2 m^2):
            keeps the fit near PCC where the masks do not say otherwise.
        stretch: ``[lower, upper]`` bounds of each section's length relative to
            ``sections_m`` (e.g. ``[0.97, 1.12]``): the lengths become parameters; none: fixed.
        stretch_prior: prior weight of a section's relative stretch, px^2.
        tip_end_weight: how many outline points the tube's end counts in each camera (0: the
            silhouette's end does not constrain the tip).
        lengthening: instead of ``stretch``: how much longer a section is when bent to its
            ``motion.max_curvature``, in proportion below it (0.1: 10 %), no free parameter.
        gravity_sag: the arm's own sag under gravity: bending towards base -z of this many
            1/m per metre of arm beyond each point (0: none), added to the parameters'
            bending, so that they (and the lengthening they drive) are the actuated bending;
            no parameter of its own.
    """

    kind: Literal["pcc", "linear", "quadratic"] = "pcc"
    segments: int = field(default=4, metadata=within(1, 64))
    variation_prior: float = field(default=0.0, metadata=NON_NEGATIVE)
    stretch: tuple[float, float] | None = field(default=None, metadata=within(0, 10, low_open=True))
    stretch_prior: float = field(default=0.0, metadata=NON_NEGATIVE)
    tip_end_weight: float = field(default=0.0, metadata=NON_NEGATIVE)
    lengthening: float = field(default=0.0, metadata=within(0, 1, high_open=True))
    gravity_sag: float = field(default=0.0, metadata=NON_NEGATIVE)

    def __post_init__(self) -> None:
        if self.lengthening and self.stretch is not None:
            raise ConfigError("shape_model: give either stretch bounds or lengthening, not both")
        if self.stretch is not None and not self.stretch[0] <= 1.0 <= self.stretch[1]:
            raise ConfigError(
                f"shape_model.stretch must satisfy lower <= 1 <= upper, got {list(self.stretch)}"
            )
        fewest = {"pcc": 1, "linear": 2, "quadratic": 3}[self.kind]
        if self.segments < fewest:
            raise ConfigError(
                f"shape_model: a {self.kind} model needs segments >= {fewest}, got {self.segments}"
            )


@dataclass(frozen=True)
class RobotConfig:
    """A soft robot: sections along a backbone, key points, look and motion.

    The base frame has z along the backbone at rest; section 1 starts at the base origin.

    Attributes:
        name: short name (``waxcast``).
        sections_m: length of each constant-curvature section, metres, base to tip.
        length_m: total length used for percent-of-length reports (may exceed the sum of the
            sections by a rigid tip cap), metres.
        diameter_m: outer diameter of the body, metres.
        keypoints: key points in output order.
        color_rgb: body colour, each channel 0..1.
        stripes: optional black stripes.
        motion: the simulated motion.
        shape_model: the shape model the refinement fits (PCC by default).
    """

    name: str
    sections_m: tuple[float, ...] = field(metadata=LENGTH_M)
    length_m: float = field(metadata=LENGTH_M)
    diameter_m: float = field(metadata=LENGTH_M)
    keypoints: tuple[KeypointConfig, ...]
    motion: MotionConfig
    color_rgb: tuple[float, float, float] = field(
        default=(0.92, 0.92, 0.88), metadata=UNIT_INTERVAL
    )
    stripes: StripesConfig | None = None
    shape_model: ShapeModelConfig = ShapeModelConfig()

    def __post_init__(self) -> None:
        if not self.sections_m:
            raise ConfigError(f"robot {self.name!r}: needs at least one section")
        if any(length <= 0 for length in self.sections_m):
            raise ConfigError(f"robot {self.name!r}: section lengths must be > 0")
        names = self.keypoint_names
        duplicates = sorted({name for name in names if names.count(name) > 1})
        if duplicates:
            raise ConfigError(
                f"robot {self.name!r}: key point names must be unique, got {duplicates[0]!r} twice"
            )
        if self.length_m + 1e-9 < sum(self.sections_m):
            raise ConfigError(
                f"robot {self.name!r}: length_m {self.length_m} is shorter than the sections' "
                f"sum {sum(self.sections_m)}"
            )
        for kp in self.keypoints:
            if not 0 <= kp.s_m <= sum(self.sections_m) + 1e-9:
                raise ConfigError(
                    f"robot {self.name!r}: key point {kp.name!r} at s={kp.s_m} m lies outside "
                    f"the backbone (0..{sum(self.sections_m)} m)"
                )
        n = len(self.sections_m)
        for key in ("periods_s", "max_curvature"):
            if len(getattr(self.motion, key)) != n:
                raise ConfigError(
                    f"robot {self.name!r}: motion.{key} needs {n} entries (one per section), "
                    f"got {len(getattr(self.motion, key))}"
                )

    @property
    def n_sections(self) -> int:
        return len(self.sections_m)

    @property
    def keypoint_names(self) -> tuple[str, ...]:
        return tuple(kp.name for kp in self.keypoints)

    @property
    def keypoint_s_m(self) -> tuple[float, ...]:
        return tuple(kp.s_m for kp in self.keypoints)


def load_robot(path: str | os.PathLike) -> RobotConfig:
    """Load ``configs/robots/*.yaml``, or a built-in robot by name."""
    return load_config(path, RobotConfig)
