"""Typed, frozen configuration objects and strict YAML loading.

Every YAML file under ``configs/`` maps onto one of the dataclasses below. Loading is strict: an
unknown key, a missing required key or a value of the wrong type raises :class:`ConfigError`
naming the file and the dotted key path. Every number is checked where it enters, once, by the
loader: a float must be finite (no ``.nan``, no ``.inf``), and a field whose metadata holds a
:class:`Range` (``field(metadata=POSITIVE)``) must lie in it, each entry of a list too
(:func:`check_config` applies the same rules to a config built in Python). Lists in YAML become
tuples so that configs stay frozen and hashable. :func:`config_to_dict` and :func:`dump_config` write a config back; reloading the
written file gives an equal object.

Units follow ARCHITECTURE.md, section 4: metres and radians everywhere.
"""

from __future__ import annotations

import dataclasses
import math
import os
import reprlib
import types
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, TypeVar, Union, get_args, get_origin, get_type_hints

import yaml

from voke.builtin import config_path, config_path_for_class
from voke.errors import ConfigError
from voke.io import atomic_write_text

T = TypeVar("T")


# --------------------------------------------------------------------------------------------
# Ranges: declared on the fields, checked by the loader
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Range:
    """The values a numeric field (or each entry of a list field) may take.

    Attributes:
        low: the smallest value, or None for no lower bound.
        high: the largest value, or None for no upper bound.
        low_open: ``low`` itself is excluded (``> low`` instead of ``>= low``).
        high_open: ``high`` itself is excluded.
    """

    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False

    def __contains__(self, value: float) -> bool:
        low_ok = self.low is None or (value > self.low if self.low_open else value >= self.low)
        high_ok = self.high is None or (value < self.high if self.high_open else value <= self.high)
        return low_ok and high_ok

    def __str__(self) -> str:
        low, high = _number(self.low), _number(self.high)
        if self.low is not None and self.high is not None:
            opening, closing = "(" if self.low_open else "[", ")" if self.high_open else "]"
            return f"in {opening}{low}, {high}{closing}"
        if self.low is not None:
            return f"{'>' if self.low_open else '>='} {low}"
        if self.high is not None:
            return f"{'<' if self.high_open else '<='} {high}"
        return "any value"


def _number(value: float | None) -> str:
    """A number as a message shows it: an integer exactly, any other in ``%g`` form."""
    return str(value) if isinstance(value, int) else f"{value:g}" if value is not None else ""


def within(low: float | None = None, high: float | None = None, **open_ends: bool) -> dict:
    """Field metadata declaring a :class:`Range`: ``field(metadata=within(0, 1))``."""
    return {"range": Range(low, high, **open_ends)}


#: Common ranges as field metadata.
POSITIVE = within(0, low_open=True)
NON_NEGATIVE = within(0)
UNIT_INTERVAL = within(0, 1)
#: A length in metres: positive and at most 100 m (larger is a unit mistake).
LENGTH_M = within(0, 100, low_open=True)
#: A position in metres: at most 1 km from the origin on each axis.
POSITION_M = within(-1000, 1000)
#: An angle in radians: at most ten turns.
ANGLE_RAD = within(-20 * math.pi, 20 * math.pi)
#: An image edge in pixels, as image libraries handle it.
IMAGE_EDGE_PX = within(8, 16384)

#: The tag families the board supports and their number of tags (ids 0 .. n - 1).
TAG_FAMILY_SIZES = {"tag16h5": 30, "tag25h9": 35, "tag36h10": 2320, "tag36h11": 587}


_SHORT_REPR = reprlib.Repr()
_SHORT_REPR.maxlevel, _SHORT_REPR.maxlist, _SHORT_REPR.maxdict = 1, 4, 4
_SHORT_REPR.maxstring = _SHORT_REPR.maxother = 40


def _shown(value: Any) -> str:
    """A short ``repr(value)``, with nested and long values cut.

    A YAML alias bomb must not fill an error line, or the memory, with its expansion.
    """
    return _SHORT_REPR.repr(value)


def _check_number(value: Any, allowed: Range | None, where: str) -> None:
    """Raise ConfigError naming ``where`` unless ``value`` is finite and in ``allowed``.

    ``value`` may be a number, a tuple of them (each entry is checked) or anything else (left
    alone: None, strings, nested configs).
    """
    if isinstance(value, tuple):
        for i, item in enumerate(value):
            _check_number(item, allowed, f"{where}[{i}]")
        return
    if isinstance(value, bool) or not isinstance(value, int | float):
        return
    if not math.isfinite(value):
        raise ConfigError(f"{where}: expected a finite number, got {value}")
    if allowed is not None and value not in allowed:
        raise ConfigError(f"{where}: expected a number {allowed}, got {_number(value)}")


def check_config(cfg: Any, where: str = "") -> None:
    """Apply the loader's number rules (finite, each field's :class:`Range`) to a config.

    For configs built or changed in Python (``dataclasses.replace`` with a flag's value).

    Args:
        cfg: A config dataclass (nested ones are checked too).
        where: The prefix of the key paths in messages (a file name).

    Raises:
        ConfigError: ``"<where>: <dotted.key>: expected ..."``.
    """
    prefix = f"{where}: " if where else ""
    try:
        _check_fields(cfg, "")
    except ConfigError as err:
        raise ConfigError(f"{prefix}{err}") from None


def _check_fields(cfg: Any, where: str) -> None:
    for f in dataclasses.fields(cfg):
        key = f"{where}.{f.name}" if where else f.name
        value = getattr(cfg, f.name)
        _check_number(value, f.metadata.get("range"), key)
        items = value if isinstance(value, tuple) else (value,)
        for i, item in enumerate(items):
            if dataclasses.is_dataclass(item):
                _check_fields(item, f"{key}[{i}]" if isinstance(value, tuple) else key)


# --------------------------------------------------------------------------------------------
# Robots
# --------------------------------------------------------------------------------------------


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
    """

    kind: Literal["pcc", "linear", "quadratic"] = "pcc"
    segments: int = field(default=4, metadata=within(1, 64))
    variation_prior: float = field(default=0.0, metadata=NON_NEGATIVE)
    stretch: tuple[float, float] | None = field(default=None, metadata=within(0, 10, low_open=True))
    stretch_prior: float = field(default=0.0, metadata=NON_NEGATIVE)
    tip_end_weight: float = field(default=0.0, metadata=NON_NEGATIVE)
    lengthening: float = field(default=0.0, metadata=within(0, 1, high_open=True))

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


# --------------------------------------------------------------------------------------------
# Rigs (cameras)
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class IntrinsicsConfig:
    """Pinhole intrinsics in pixels with OpenCV's distortion vector (k1, k2, p1, p2[, k3...])."""

    fx: float = field(metadata=within(0, 1e6, low_open=True))
    fy: float = field(metadata=within(0, 1e6, low_open=True))
    cx: float = field(metadata=within(-1e5, 1e5))
    cy: float = field(metadata=within(-1e5, 1e5))
    dist: tuple[float, ...] = field(default=(0.0, 0.0, 0.0, 0.0, 0.0), metadata=within(-1e6, 1e6))


@dataclass(frozen=True)
class CropConfig:
    """Square crop box in pixels of the raw image: top-left corner and edge length."""

    x: int = field(metadata=within(0, 16384))
    y: int = field(metadata=within(0, 16384))
    size: int = field(metadata=IMAGE_EDGE_PX)


@dataclass(frozen=True)
class SimPoseConfig:
    """Where a simulated camera sits: its centre and the point it looks at, base frame, metres.

    ``up`` is the base-frame direction that appears upward in the image.
    """

    position_m: tuple[float, float, float] = field(metadata=POSITION_M)
    look_at_m: tuple[float, float, float] = field(metadata=POSITION_M)
    up: tuple[float, float, float] = field(default=(0.0, 0.0, 1.0), metadata=within(-1, 1))

    def __post_init__(self) -> None:
        view = [a - b for a, b in zip(self.look_at_m, self.position_m)]
        if not math.hypot(*view) > 1e-6:
            raise ConfigError("sim_pose: look_at_m must differ from position_m")
        vx, vy, vz = view
        ux, uy, uz = self.up
        across = math.hypot(vy * uz - vz * uy, vz * ux - vx * uz, vx * uy - vy * ux)
        if not across > 1e-9 * math.hypot(*view):
            raise ConfigError("sim_pose: up must not be zero or along the line of sight")


@dataclass(frozen=True)
class CameraConfig:
    """One camera of a rig.

    Attributes:
        name: ``cam0``, ``cam1``, ...
        source: where frames come from: ``sim``, ``uvc:0``, ``realsense:SERIAL``, ``video:PATH``,
            ``images:DIR``.
        image_size: (width, height) in pixels.
        intrinsics: inline intrinsics, or None when ``calibration_file`` is given.
        calibration_file: OpenCV YAML calibration, or None: relative to the rig file's folder
            in the file, absolute once :func:`load_rig` has loaded it.
        crop: square crop for preprocessing, or None for a centred square.
        sim_pose: pose of the camera in the simulated rig; None for real cameras.
        background_file: an image of the empty scene as this camera sees it from its place
            (the whole ``image_size`` image; ``voke preprocess background`` makes one), for
            the ``background`` mask method, or None: relative to the rig file's folder in the
            file, absolute once :func:`load_rig` has loaded it.
    """

    name: str
    source: str
    image_size: tuple[int, int] = field(metadata=IMAGE_EDGE_PX)
    intrinsics: IntrinsicsConfig | None = None
    calibration_file: str | None = None
    crop: CropConfig | None = None
    sim_pose: SimPoseConfig | None = None
    background_file: str | None = None

    def __post_init__(self) -> None:
        if (self.intrinsics is None) == (self.calibration_file is None):
            raise ConfigError(
                f"camera {self.name!r}: give exactly one of 'intrinsics' and 'calibration_file'"
            )


@dataclass(frozen=True)
class RigConfig:
    """A set of cameras (VOKE uses two)."""

    name: str
    cameras: tuple[CameraConfig, ...]

    def __post_init__(self) -> None:
        if not self.cameras:
            raise ConfigError(f"rig {self.name!r}: cameras: needs at least one camera")
        names = [c.name for c in self.cameras]
        if len(set(names)) != len(names):
            raise ConfigError(f"rig {self.name!r}: camera names must be unique, got {names}")

    @property
    def camera_names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.cameras)

    def camera(self, name: str) -> CameraConfig:
        """The camera called ``name``; a KeyError naming the rig's cameras otherwise."""
        for cam in self.cameras:
            if cam.name == name:
                return cam
        raise KeyError(
            f"camera {name!r} is not in rig {self.name!r} (cameras: {self.camera_names})"
        )

    def with_files_in(self, folder: str | os.PathLike) -> RigConfig:
        """This rig with each camera's relative file paths made absolute against ``folder``.

        The paths are ``calibration_file`` and ``background_file``; ``folder`` is the rig
        file's folder; absolute paths and absent files stay as they are.
        """
        folder = Path(folder).absolute()

        def resolved(path: str | None) -> str | None:
            return path if path is None or Path(path).is_absolute() else str(folder / path)

        cameras = tuple(
            dataclasses.replace(
                cam,
                calibration_file=resolved(cam.calibration_file),
                background_file=resolved(cam.background_file),
            )
            for cam in self.cameras
        )
        return dataclasses.replace(self, cameras=cameras)


# --------------------------------------------------------------------------------------------
# Tag boards
# --------------------------------------------------------------------------------------------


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


# --------------------------------------------------------------------------------------------
# Preprocessing, training, live
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PreprocessConfig:
    """The paper's mask pipeline (voke.preprocess); every step can be changed.

    Defaults are the paper's values: 256x256 output, 7x7 median, adaptive threshold, erosion and
    dilation with a 7x7 kernel three times each. For a coloured robot in a textured or cluttered
    scene: ``color_key`` with ``largest_component``; for any robot in front of a busy but fixed
    scene, with each camera's image of the empty scene: ``background`` with
    ``largest_component`` (README, "Harder scenes").

    Attributes:
        output_size: edge of the square mask, pixels.
        median_ksize: median filter size (odd; 1 switches it off).
        threshold_method: adaptive threshold over the local ``mean`` or a ``gaussian``-weighted
            mean (the paper's); ``otsu``: one global threshold per image (Otsu's), bright
            pixels count as the robot; ``color_key``: pixels whose chromaticity lies within
            ``key_tolerance`` of ``key_color_rgb`` count as the robot; ``background``:
            pixels that differ from the camera's image of the empty scene (the rig's
            ``background_file``) by more than ``background_threshold`` count as the robot.
        threshold_block_size: neighbourhood of the adaptive threshold (odd, >= 3), pixels.
        threshold_c: constant subtracted from the local mean, grey levels.
        key_color_rgb: the robot's colour for ``color_key`` (each channel 0..1).
        key_tolerance: largest chromaticity distance from the key colour that counts as the
            robot (chromaticity: RGB over R + G + B, so brightness and exposure drop out).
        background_threshold: for ``background``: the largest per-channel difference from the
            empty scene (after the resize and the median) above which a pixel is the robot's,
            grey levels.
        morph_ksize: edge of the square erosion/dilation kernel, pixels.
        erode_iterations: erosions (first).
        dilate_iterations: dilations (after the erosions).
        invert: the mask is True where the morphology leaves black (the robot, for a bright
            robot on a dark background); False keeps the white pixels.
        largest_component: keep only the mask's largest 8-connected region (drops blobs of
            background that passed the threshold).
    """

    output_size: int = field(default=256, metadata=within(8, 4096))
    median_ksize: int = field(default=7, metadata=within(1, 255))
    threshold_method: Literal["mean", "gaussian", "otsu", "color_key", "background"] = "mean"
    threshold_block_size: int = field(default=11, metadata=within(3, 255))
    threshold_c: float = field(default=2.0, metadata=within(-255, 255))
    key_color_rgb: tuple[float, float, float] | None = field(default=None, metadata=UNIT_INTERVAL)
    key_tolerance: float = field(default=0.06, metadata=within(0, 1, low_open=True, high_open=True))
    background_threshold: float = field(default=30.0, metadata=within(0, 255, high_open=True))
    morph_ksize: int = field(default=7, metadata=within(1, 255))
    erode_iterations: int = field(default=3, metadata=within(0, 100))
    dilate_iterations: int = field(default=3, metadata=within(0, 100))
    invert: bool = True
    largest_component: bool = False

    def __post_init__(self) -> None:
        if self.output_size < 8:
            raise ConfigError(f"output_size must be >= 8 pixels, got {self.output_size}")
        if self.median_ksize < 1 or self.median_ksize % 2 == 0:
            raise ConfigError(f"median_ksize must be odd and >= 1, got {self.median_ksize}")
        if self.threshold_block_size < 3 or self.threshold_block_size % 2 == 0:
            raise ConfigError(
                f"threshold_block_size must be odd and >= 3, got {self.threshold_block_size}"
            )
        if self.threshold_method == "color_key" and self.key_color_rgb is None:
            raise ConfigError("threshold_method color_key needs key_color_rgb")
        if self.key_color_rgb is not None and (
            not all(0 <= c <= 1 for c in self.key_color_rgb) or sum(self.key_color_rgb) == 0
        ):
            raise ConfigError(
                f"key_color_rgb channels must lie in 0..1, not all 0, got {self.key_color_rgb}"
            )
        if not 0 < self.key_tolerance < 1:
            raise ConfigError(f"key_tolerance must lie in (0, 1), got {self.key_tolerance}")
        if not 0 <= self.background_threshold < 255:
            raise ConfigError(
                f"background_threshold must lie in 0..255 grey levels, got "
                f"{self.background_threshold}"
            )
        if self.morph_ksize < 1:
            raise ConfigError(f"morph_ksize must be >= 1, got {self.morph_ksize}")
        if self.erode_iterations < 0 or self.dilate_iterations < 0:
            raise ConfigError(
                f"erode_iterations and dilate_iterations must be >= 0, got "
                f"{self.erode_iterations} and {self.dilate_iterations}"
            )


@dataclass(frozen=True)
class TrainConfig:
    """The training recipe (voke.training); defaults are the paper's.

    Attributes:
        net: network name in the registry (``voke nets``).
        target: regress ``keypoints`` (3 per key point) or ``pcc`` (wrap-free kx, ky per
            section).
        optimizer: ``adamw``.
        lr: initial (peak, with warm-up) learning rate.
        lr_schedule: ``step`` (halve every ``lr_halve_every_epochs``, the paper's) or
            ``cosine`` (linear warm-up over ``warmup_epochs``, then a cosine decay to zero at
            the end of ``max_epochs``).
        lr_halve_every_epochs: the ``step`` schedule halves the learning rate this often.
        warmup_epochs: the ``cosine`` schedule's warm-up, epochs (fractions allowed).
        weight_decay: AdamW weight decay.
        loss: ``l1`` (mean absolute error) or ``mse`` on the standardised targets, or
            ``keypoint_mm`` (mean Euclidean key point error in mm; ``keypoints`` target only).
        batch_size: frames per optimisation step (all processes together under DDP).
        dropout: dropout probability of the network's head.
        ema_epochs: time constant, in epochs, of an exponential moving average of the weights
            used for validation, ``best.pt`` and the live engine (0: no average).
        precision: ``auto`` (bf16 autocast on CPUs with bf16 hardware, mixed precision on
            GPUs, fp32 elsewhere), ``fp32``, ``bf16`` or ``amp`` (GPU only); the resolved
            choice is recorded in run.yaml.
        augment_shift_px: mask-space augmentation of the training batches: each camera's
            mask is shifted by up to this many mask pixels in x and y (0: off).
        augment_rotate_deg: ... and rotated about its centre by up to this many degrees.
        augment_scale: ... and scaled by a factor within ``1 +- augment_scale``.
        augment_erase: probability that a random rectangle (up to a quarter of the mask's
            edge on each side) of each camera's mask is erased (an occlusion).
        max_epochs: most epochs (with ``cosine``, the schedule ends here).
        early_stopping_patience: stop after this many epochs without a lower validation loss
            (0: never stop early).
        split: ``blocks`` (contiguous blocks of time, see ``split_blocks``) or ``shuffled``
            (frames drawn at random with ``seed``, the paper's protocol; neighbouring frames are
            near-duplicates, so it scores lower than the block split).
        train_fraction: share of each time block used for training + validation (rest: test).
        val_fraction: share of the training part kept for validation.
        split_blocks: number of contiguous time blocks the split cuts (1: test is the end).
        seed: seed of the weights, the batch order, dropout and a shuffled split.
        time_budget_min: training time limit in minutes (None: none): no epoch starts that
            would end after it, judging by the slowest of the last three epochs.
        pretrain: ``none``, or ``synthetic``: before the recorded frames, train on masks of
            the robot's model in random poses within its limits drawn through each camera
            (:mod:`voke.training.synthetic`).
        pretrain_poses: synthetic poses (frame pairs) rendered for pretraining.
        pretrain_epochs: epochs over them.
        preprocess: the mask pipeline.
    """

    net: str = "vgg_s_bn"
    target: Literal["keypoints", "pcc"] = "keypoints"
    optimizer: Literal["adamw"] = "adamw"
    lr: float = field(default=1e-4, metadata=within(0, 10, low_open=True))
    lr_schedule: Literal["step", "cosine"] = "step"
    lr_halve_every_epochs: int = field(default=200, metadata=within(1, 10**6))
    warmup_epochs: float = field(default=0.0, metadata=within(0, 10**6))
    weight_decay: float = field(default=1e-2, metadata=within(0, 100))
    loss: Literal["l1", "mse", "keypoint_mm"] = "l1"
    batch_size: int = field(default=64, metadata=within(1, 2**16))
    dropout: float = field(default=0.5, metadata=within(0, 1, high_open=True))
    ema_epochs: float = field(default=0.0, metadata=within(0, 10**6))
    precision: Literal["auto", "fp32", "bf16", "amp"] = "auto"
    augment_shift_px: float = field(default=0.0, metadata=within(0, 4096))
    augment_rotate_deg: float = field(default=0.0, metadata=within(0, 360))
    augment_scale: float = field(default=0.0, metadata=within(0, 1, high_open=True))
    augment_erase: float = field(default=0.0, metadata=UNIT_INTERVAL)
    max_epochs: int = field(default=450, metadata=within(1, 10**6))
    early_stopping_patience: int = field(default=50, metadata=within(0, 10**6))
    split: Literal["blocks", "shuffled"] = "blocks"
    train_fraction: float = field(default=0.9, metadata=within(0, 1, low_open=True))
    val_fraction: float = field(default=0.1, metadata=within(0, 1, high_open=True))
    split_blocks: int = field(default=1, metadata=within(1, 10**6))
    seed: int = field(default=0, metadata=within(0, 2**32 - 1))
    time_budget_min: float | None = field(default=None, metadata=within(0, 10**7, low_open=True))
    pretrain: Literal["none", "synthetic"] = "none"
    pretrain_poses: int = field(default=4000, metadata=within(1, 10**7))
    pretrain_epochs: int = field(default=5, metadata=within(1, 10**6))
    preprocess: PreprocessConfig = field(default_factory=PreprocessConfig)

    def __post_init__(self) -> None:
        for name in ("lr_halve_every_epochs", "batch_size", "max_epochs", "split_blocks"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.lr <= 0 or self.weight_decay < 0:
            raise ConfigError(
                f"expected lr > 0 and weight_decay >= 0, got {self.lr} and {self.weight_decay}"
            )
        if not 0 <= self.dropout < 1:
            raise ConfigError(f"dropout must be in [0, 1), got {self.dropout}")
        if self.early_stopping_patience < 0:
            raise ConfigError(
                f"early_stopping_patience must be >= 0, got {self.early_stopping_patience}"
            )
        if not 0 < self.train_fraction <= 1 or not 0 <= self.val_fraction < 1:
            raise ConfigError(
                f"expected 0 < train_fraction <= 1 and 0 <= val_fraction < 1, got "
                f"{self.train_fraction} and {self.val_fraction}"
            )
        if self.time_budget_min is not None and self.time_budget_min <= 0:
            raise ConfigError(f"time_budget_min must be > 0 or null, got {self.time_budget_min}")
        augment = (self.augment_shift_px, self.augment_rotate_deg, self.augment_scale)
        if min(augment) < 0 or not 0 <= self.augment_erase <= 1 or self.augment_scale >= 1:
            raise ConfigError(
                "expected augment_shift_px, augment_rotate_deg >= 0, 0 <= augment_scale < 1 "
                f"and 0 <= augment_erase <= 1, got {augment} and {self.augment_erase}"
            )
        if self.warmup_epochs < 0 or self.ema_epochs < 0:
            raise ConfigError(
                f"expected warmup_epochs >= 0 and ema_epochs >= 0, got {self.warmup_epochs} "
                f"and {self.ema_epochs}"
            )
        if self.loss == "keypoint_mm" and self.target != "keypoints":
            raise ConfigError(f"loss 'keypoint_mm' needs target 'keypoints', got {self.target!r}")


@dataclass(frozen=True)
class LiveConfig:
    """The online pipeline (``voke live``, ``configs/live/*.yaml``).

    Attributes:
        queue_size: frame pairs each queue between stages holds; a full queue drops its
            oldest pair (so latency cannot grow).
        max_pair_skew_s: largest difference of two cameras' capture stamps in a pair, seconds
            (hardware-synchronised cameras: a few ms; free-running ones: at least half a frame
            period, e.g. 0.017 at 30 Hz).
        camera_timeout_s: a live camera that delivers nothing this long has stopped, seconds.
        reconnect: reopen a stopped camera instead of ending with an error.
        backend: inference back-end (``voke.live.backends``): ``auto`` (the default: every
            back-end timed on the run's own network and test frames at start, the fastest
            whose key points stay within ``backend_tolerance_mm`` of fp32 kept;
            ``voke.live.backend_choice``), ``compiled`` (VGG-s-bn's first block and head as
            compiled kernels, the rest in ONNX Runtime), ``torch`` (eager, channels-last),
            ``torch-int8`` (int8 fully connected layers), ``torchscript``, ``onnx`` (ONNX
            Runtime) or ``onnx-int8``.
        backend_tolerance_mm: ``auto`` picks only back-ends whose key points lie within this
            of fp32 eager PyTorch's on the run's test frames, mm.
        threads: intra-op threads of the back-end.
        refine: ``silhouette`` refines every estimate on its masks with the cameras' measured
            poses (``voke.refine``); ``none`` keeps the network's.
        refine_max_residual_px: a refined estimate whose fit residual in some camera exceeds
            this (image pixels) is marked doubtful.
        refine_min_matched: ... or whose share of outline points that found the mask's edge
            falls below this in some camera.
    """

    queue_size: int = field(default=2, metadata=within(1, 1000))
    max_pair_skew_s: float = field(default=0.010, metadata=within(0, 60))
    camera_timeout_s: float = field(default=2.0, metadata=within(0, 3600, low_open=True))
    reconnect: bool = False
    backend: Literal[
        "auto", "torch", "torch-int8", "torchscript", "onnx", "onnx-int8", "compiled"
    ] = "auto"
    backend_tolerance_mm: float = field(default=0.1, metadata=within(0, 1e3))
    threads: int = field(default=2, metadata=within(1, 1024))
    refine: Literal["none", "silhouette"] = "none"
    refine_max_residual_px: float = field(default=3.0, metadata=within(0, 1e4, low_open=True))
    refine_min_matched: float = field(default=0.6, metadata=UNIT_INTERVAL)

    def __post_init__(self) -> None:
        if self.refine_max_residual_px <= 0 or not 0 <= self.refine_min_matched <= 1:
            raise ConfigError(
                f"expected refine_max_residual_px > 0 and 0 <= refine_min_matched <= 1, got "
                f"{self.refine_max_residual_px} and {self.refine_min_matched}"
            )
        if self.queue_size < 1 or self.threads < 1:
            raise ConfigError(
                f"queue_size and threads must be >= 1, got {self.queue_size} and {self.threads}"
            )
        if self.max_pair_skew_s < 0 or self.camera_timeout_s <= 0:
            raise ConfigError(
                f"expected max_pair_skew_s >= 0 and camera_timeout_s > 0, got "
                f"{self.max_pair_skew_s} and {self.camera_timeout_s}"
            )


# --------------------------------------------------------------------------------------------
# Strict loading
# --------------------------------------------------------------------------------------------


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", None) or str(tp).replace("typing.", "")


def _convert(value: Any, tp: Any, where: str) -> Any:
    """Convert a YAML value to type ``tp``; raise ConfigError mentioning ``where``."""
    origin = get_origin(tp)
    if origin in (Union, types.UnionType):
        args = get_args(tp)
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _convert(value, arg, where)
            except ConfigError as err:
                errors.append(str(err))
        raise ConfigError(errors[0] if len(errors) == 1 else f"{where}: no type matched: {errors}")
    if origin is Literal:
        if value not in get_args(tp):
            raise ConfigError(f"{where}: expected one of {list(get_args(tp))}, got {_shown(value)}")
        return value
    if origin is tuple:
        args = get_args(tp)
        if not isinstance(value, list | tuple):
            raise ConfigError(
                f"{where}: expected a list, got {type(value).__name__} {_shown(value)}"
            )
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(v, args[0], f"{where}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{where}: expected a list of {len(args)} values, got {len(value)}")
        return tuple(_convert(v, a, f"{where}[{i}]") for i, (v, a) in enumerate(zip(value, args)))
    if dataclasses.is_dataclass(tp):
        return _from_dict(value, tp, where)
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(
                f"{where}: expected a number, got {type(value).__name__} {_shown(value)}"
            )
        if not math.isfinite(value):
            raise ConfigError(f"{where}: expected a finite number, got {value}")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(
                f"{where}: expected an integer, got {type(value).__name__} {_shown(value)}"
            )
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true or false, got {_shown(value)}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(
                f"{where}: expected a string, got {type(value).__name__} {_shown(value)}"
            )
        return value
    if tp is Any:
        return value
    raise ConfigError(f"{where}: unsupported field type {_type_name(tp)}")


def _from_dict(data: Any, cls: type[T], where: str) -> T:
    if not isinstance(data, dict):
        got = "an empty file" if data is None and not where else _shown(data)
        problem = f"expected a mapping for {cls.__name__}, got {got}"
        raise ConfigError(f"{where}: {problem}" if where else problem)
    hints = get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    prefix = f"{where}." if where else ""
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(
            f"{prefix}{unknown[0]}: unknown key (allowed keys of {cls.__name__}: {sorted(fields)})"
        )
    kwargs = {}
    for name, f in fields.items():
        key = f"{prefix}{name}"
        if name not in data:
            no_default = (
                f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
            )
            if no_default:
                raise ConfigError(f"{key}: missing required key")
            continue
        kwargs[name] = _convert(data[name], hints[name], key)
        _check_number(kwargs[name], f.metadata.get("range"), key)
    try:
        return cls(**kwargs)
    except ConfigError as err:
        raise ConfigError(f"{where or cls.__name__}: {err}") from None


def config_from_dict(data: Any, cls: type[T], source: str = "<dict>") -> T:
    """Build ``cls`` from a plain dict, strictly.

    Args:
        data: the parsed YAML mapping.
        cls: the config dataclass.
        source: the file name used in error messages.

    Raises:
        ConfigError: ``"<source>: <dotted.key>: <problem>"``.
    """
    try:
        return _from_dict(data, cls, "")
    except ConfigError as err:
        raise ConfigError(f"{source}: {err}") from None


def load_config(path: str | os.PathLike, cls: type[T]) -> T:
    """Load a YAML file into the frozen dataclass ``cls``.

    ``path`` may also be the name of a built-in config of that class (``sim`` for a rig, see
    :mod:`voke.builtin`).

    Raises:
        ConfigError: unreadable file, invalid YAML, unknown/missing key or wrong type, unknown
            built-in name; the message starts with the file name.
    """
    path = config_path_for_class(cls.__name__, path)
    try:
        data = yaml.safe_load(read_text(path))
    except yaml.YAMLError as err:
        raise ConfigError(f"{path}: invalid YAML: {err}") from None
    return config_from_dict(data, cls, str(path))


def read_text(path: str | os.PathLike, what: str = "config") -> str:
    """The text of a UTF-8 file (a config, a reference, dataset.yaml).

    Raises:
        ConfigError: the file cannot be read or is not UTF-8 text; the message names the file.
    """
    try:
        return Path(path).read_text(encoding="utf-8")
    except OSError as err:
        raise ConfigError(f"{path}: cannot read {what} ({err.strerror})") from None
    except UnicodeDecodeError as err:
        raise ConfigError(
            f"{path}: cannot read {what}: not UTF-8 text (byte {err.start} is 0x"
            f"{err.object[err.start]:02x})"
        ) from None


def config_to_dict(cfg: Any) -> Any:
    """A plain-Python (YAML-ready) copy of a config: dataclasses to dicts, tuples to lists."""
    if dataclasses.is_dataclass(cfg):
        return {f.name: config_to_dict(getattr(cfg, f.name)) for f in dataclasses.fields(cfg)}
    if isinstance(cfg, tuple | list):
        return [config_to_dict(v) for v in cfg]
    return cfg


def dump_config(cfg: Any, path: str | os.PathLike) -> None:
    """Write a config as YAML (atomically); :func:`load_config` reads it back equal."""
    atomic_write_text(path, yaml.safe_dump(config_to_dict(cfg), sort_keys=False))


def load_robot(path: str | os.PathLike) -> RobotConfig:
    """Load ``configs/robots/*.yaml``, or a built-in robot by name."""
    return load_config(path, RobotConfig)


def load_rig(path: str | os.PathLike) -> RigConfig:
    """Load ``configs/rigs/*.yaml``, or a built-in rig by name.

    Each camera's relative ``calibration_file`` and ``background_file`` are resolved against
    the rig file's folder (see :meth:`RigConfig.with_files_in`), so the loaded rig gives the
    same intrinsics and backgrounds from any working folder, and so does a copy of it written
    into a dataset (a run copies the background images into itself, :mod:`voke.training.run`).
    """
    path = config_path("rig", path)
    return load_config(path, RigConfig).with_files_in(path.parent)


def load_board(path: str | os.PathLike) -> BoardConfig:
    """Load ``configs/boards/*.yaml``, or a built-in board by name."""
    return load_config(path, BoardConfig)


__all__ = [
    "BoardConfig",
    "CameraConfig",
    "ConfigError",
    "CropConfig",
    "IntrinsicsConfig",
    "KeypointConfig",
    "LiveConfig",
    "MotionConfig",
    "PreprocessConfig",
    "RigConfig",
    "RobotConfig",
    "ShapeModelConfig",
    "SimPoseConfig",
    "StripesConfig",
    "TagConfig",
    "TrainConfig",
    "config_from_dict",
    "config_to_dict",
    "dump_config",
    "load_board",
    "load_config",
    "load_rig",
    "load_robot",
]
