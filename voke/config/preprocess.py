"""The mask pipeline's config (:mod:`voke.preprocess`): :class:`PreprocessConfig`."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from voke.config.ranges import UNIT_INTERVAL, within
from voke.errors import ConfigError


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
