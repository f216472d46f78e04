"""Model-based refinement: fit the robot's PCC model to both cameras' masks.

The network's estimate is a start; this package moves it until the outline of the robot's tube,
projected into each camera with the camera's measured pose, lies on the edge of that camera's
mask. Inputs are the masks the network saw (``S x S`` crops of the camera images), so the
refinement costs no extra image processing. By idea:

- :mod:`voke.refine.cameras`: a camera's geometry and poses, and the compiled projection into
  mask pixels through the crop box;
- :mod:`voke.refine.tube`: the tube around the backbone and its outline in each mask, with the
  outline's Jacobian;
- :mod:`voke.refine.edges`: the search for each outline point's mask edge along its normal,
  and the edge fit's robust residuals;
- :mod:`voke.refine.labels`: the pixel-label loss of the last step, which reads the binary mask
  itself;
- :mod:`voke.refine.solve`: one damped trial-step loop (Levenberg-Marquardt) and the fits built
  on it: the edge fit, the pixel-label fit, the fit to key points.

This module is the public face: :func:`refine_silhouette` and what its callers need. The
kernels are compiled (numba): a frame pair takes about 1.6 ms on the reference machine (README,
"Refinement").

Results (:class:`Refinement`): PCC parameters, key points, and per camera the fit's residual
in image pixels, the share of outline points that found an edge and the fitted edge offset.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from voke.config import RobotConfig
from voke.refine.cameras import (
    CameraGeometry,
    pack_cameras,
    reference_poses,
    rig_cameras,
    simulated_poses,
)
from voke.refine.edges import blurred_masks
from voke.refine.models import ShapeModel
from voke.refine.solve import circle_start, fit_keypoints, fit_silhouette
from voke.refine.tube import outline_samples, project_shape, shape_backbone
from voke.shapes.pcc import pcc_from_kxy, pcc_to_kxy


@dataclass(frozen=True)
class RefineConfig:
    """Settings of :func:`refine_silhouette`.

    Attributes:
        n_samples: cross-sections of the tube along its length.
        search_px: how far an outline point looks for its mask edge along its normal, mask
            pixels (and the start scale of the loss, halved).
        loss_scale_px: the Cauchy loss's final scale, mask pixels: points whose edge lies
            several times farther lose their weight.
        max_iterations: Levenberg-Marquardt iterations at most.
        fit_edge_offset: fit each camera's offset between the mask's edge and the robot's
            outline (True for the mask pipeline's masks, whose edge lies outside the robot).
        step_tol: stop the edge fit when no bending component moves more than this, 1/m
            (the pixel-label step after it needs a start within a fraction of a pixel, not a
            converged one).
        edge_blur_px: standard deviation of the Gaussian blur applied to the masks before
            their edges are searched, mask pixels (0: none). The blurred mask's 0.5 level
            runs through the staircase of a binary edge, which locates it to a fraction of a
            pixel.
        label_iterations: Levenberg-Marquardt iterations on the binary masks' pixel labels
            after the edge fit (0: none). One is enough: five moved the synthetic shapes'
            tips by at most 0.015 mm and did not lower the simulated rig's errors.
        label_scale_px: the pixel-label loss's scale, mask pixels: how far on its side a
            pixel centre must lie to cost next to nothing.
        label_max_wrong: the pixel-label step is skipped when more than this share of its
            pixels lie on the wrong side of the edge fit's outline: the mask is then no
            sampled tube but, say, the mask pipeline's scalloped rim, on which the step raised
            the simulated rig's largest errors. Measured after the edge fit: synthetic masks
            of a tube about 5-6 %; the simulated rig's rendered frames mostly 15-36 %, a few
            between 8 and 10 % (a gate of 10 % let those take the step, and they got worse).
        coarse_to_fine: a richer model than PCC whose fit runs away
            (:attr:`Refinement.ran_away`) starts again: PCC first, then the model from PCC's fit.
        tip_end_offset_factor: where a shape model with a tip-end term expects the mask's end:
            this many edge offsets beyond the tube's end (the mask pipeline's rim is wider
            round the end than along the sides; measured on the simulated rig's PCC arm).
    """

    n_samples: int = 64
    search_px: float = 12.0
    loss_scale_px: float = 1.0
    max_iterations: int = 30
    fit_edge_offset: bool = True
    step_tol: float = 2e-3
    edge_blur_px: float = 1.5
    label_iterations: int = 1
    label_scale_px: float = 0.05
    label_max_wrong: float = 0.08
    tip_end_offset_factor: float = 2.0
    coarse_to_fine: bool = True

    def __post_init__(self) -> None:
        if self.n_samples < 2 or self.max_iterations < 1:
            raise ValueError(
                f"need n_samples >= 2 and max_iterations >= 1, got {self.n_samples} and "
                f"{self.max_iterations}"
            )
        if self.edge_blur_px < 0:
            raise ValueError(f"edge_blur_px must be >= 0, got {self.edge_blur_px}")
        if self.label_iterations < 0 or not self.label_scale_px > 0:
            raise ValueError(
                f"need label_iterations >= 0 and label_scale_px > 0, got "
                f"{self.label_iterations} and {self.label_scale_px}"
            )
        if not 0 < self.loss_scale_px <= self.search_px:
            raise ValueError(
                f"need 0 < loss_scale_px <= search_px, got {self.loss_scale_px} and "
                f"{self.search_px}"
            )


#: A fit whose curvature somewhere exceeds this many times its section's
#: ``motion.max_curvature`` has run away (:attr:`Refinement.ran_away`, part of the live doubtful
#: flag). On the issue-23 soft arm's rendered frames the good fits stay below 1.7, the fits off
#: by more than 10 mm that residual and matched share let through lie at 2.7 to 8.3 (README,
#: "Shape models of the refinement").
MAX_BEND_RATIO = 2.0

#: A fit whose masks let the tip move more than this (mm, :attr:`Refinement.tip_spread_mm`)
#: has an unpinned tip (:attr:`Refinement.unpinned`, part of the live doubtful flag). On the
#: issue-23 soft arm's rendered frames the good fits stay below 2.3 mm; the one frame whose
#: tip points out of cam0's crop and along cam1's viewing ray, fitted 4.5-6 mm off from every
#: start without running away, lies at 2.9-3.8 (README, "Shape models of the refinement").
MAX_TIP_SPREAD_MM = 2.5


@dataclass(frozen=True)
class Refinement:
    """The outcome of :func:`refine_silhouette`.

    Attributes:
        kappa, phi: (n,) refined curvature (1/m) and bending-plane angle (rad) per section.
        keypoints: (K, 3) the robot's key points for the refined parameters, metres, base
            frame.
        residual_px: (C,) per camera the root mean square distance from the outline points
            that found an edge to that edge (after the edge offset), image pixels.
        matched_fraction: (C,) per camera the share of outline points that found an edge
            within ``search_px`` and within 3 loss scales of it.
        edge_offset_px: (C,) per camera the fitted distance of the mask's edge outside the
            robot's outline, image pixels (0 when not fitted).
        iterations: Levenberg-Marquardt iterations run.
        converged: whether the last step was below ``step_tol``.
        params: (n_theta,) the shape model's refined parameters (PCC: ``kxy`` row by row).
        lengths_m: (n,) the refined section lengths, metres (the robot's unless the model
            stretches).
        model: the shape model fitted.
        bend_ratio: the largest curvature along the refined backbone (any sub-segment) over
            its section's ``motion.max_curvature``: a fit bent far beyond what the arm can
            bend has run away (the soft arm's good fits stay below 1.7, measured).
        tip_spread_mm: how far the masks let the tip move, mm: the tip's standard deviation
            along its least pinned direction for one mask pixel of noise on every outline
            point that found an edge (Gauss-Newton, :func:`voke.refine.solve.tip_spread`).

    ``kappa`` and ``phi`` are each section's mean bending (the model's first coefficient).
    """

    kappa: np.ndarray
    phi: np.ndarray
    keypoints: np.ndarray
    residual_px: np.ndarray
    matched_fraction: np.ndarray
    edge_offset_px: np.ndarray
    iterations: int
    converged: bool
    params: np.ndarray | None = None
    lengths_m: np.ndarray | None = None
    model: ShapeModel | None = None
    bend_ratio: float = 0.0
    tip_spread_mm: float = 0.0

    @property
    def kxy(self) -> np.ndarray:
        """(n, 2) refined wrap-free bending components, 1/m."""
        return pcc_to_kxy(self.kappa, self.phi)

    @property
    def pcc(self) -> np.ndarray:
        """(n, 2) kappa, phi per section (the live pipeline's ``pcc`` layout)."""
        return np.stack([self.kappa, self.phi], axis=-1)

    @property
    def ran_away(self) -> bool:
        """Whether the fit bent beyond :data:`MAX_BEND_RATIO` times what the arm can bend."""
        return self.bend_ratio > MAX_BEND_RATIO

    @property
    def unpinned(self) -> bool:
        """Whether the masks let the tip move more than :data:`MAX_TIP_SPREAD_MM`."""
        return self.tip_spread_mm > MAX_TIP_SPREAD_MM

    def worst_residual_px(self) -> float:
        """The larger camera residual, image pixels (what marks an estimate as doubtful)."""
        return float(np.max(self.residual_px))


def _model_params(params: np.ndarray, robot: RobotConfig, model: ShapeModel | None):
    """The model (PCC when None) and its parameter vector: ``params`` is kxy (n, 2) for PCC."""
    model = model or ShapeModel()
    theta = np.ascontiguousarray(params, dtype=float).ravel()
    if len(theta) != model.n_params(robot.n_sections):
        raise ValueError(
            f"shape model {model.kind!r} of {robot.n_sections} sections needs "
            f"{model.n_params(robot.n_sections)} parameters, got {len(theta)}"
        )
    return model, theta


def tube_outline(
    params: np.ndarray,
    robot: RobotConfig,
    cameras: Sequence[CameraGeometry],
    mask_size: int,
    n_samples: int = 64,
    model: ShapeModel | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The robot's projected outline in each camera's mask (for drawing, checks, synthetic masks).

    Args:
        params: the shape: for PCC (``model`` None or ``pcc``) the bending components (n, 2),
            1/m; else the model's parameter vector (:mod:`voke.refine.models`).
        robot: the robot (section lengths, length, diameter).
        cameras: one geometry per mask.
        mask_size: the masks' edge S, pixels.
        n_samples: cross-sections along the tube.
        model: the shape model (None: PCC).

    Returns:
        outline (C, n_samples, 2, 2): per camera, cross-section and side the outline point
        (u, v) in mask pixels; axis (C, n_samples, 2): the projected backbone.
    """
    model, theta = _model_params(params, robot, model)
    C = len(cameras)
    outline = np.empty((C, n_samples, 2, 2))
    axis = np.empty((C, n_samples, 2))
    s = outline_samples(robot, n_samples)
    project_shape(
        model.pack(robot, s),
        theta,
        s,
        robot.diameter_m / 2,
        pack_cameras(cameras, mask_size),
        outline,
        axis,
    )
    return outline, axis


def backbone_points(
    params: np.ndarray, robot: RobotConfig, s: np.ndarray, model: ShapeModel | None = None
) -> np.ndarray:
    """Backbone positions (M, 3), metres, base frame, at arc lengths ``s`` (M,).

    Compiled; for PCC (``model`` None) as :func:`voke.shapes.pcc.pcc_forward` within the
    sections, straight beyond them, ``params`` the bending components (n, 2). For another
    model ``params`` is its parameter vector and ``s`` the robot's nominal arc lengths: a
    stretching model moves the material points there with their sections.
    """
    model, theta = _model_params(params, robot, model)
    s = np.ascontiguousarray(s, dtype=float).ravel()
    centres = np.empty((len(s), 3))
    tangents = np.empty((len(s), 3))
    shape_backbone(model.pack(robot, s), theta, s, centres, tangents)
    return centres


def start_from_keypoints(keypoints: np.ndarray, robot: RobotConfig) -> np.ndarray:
    """A start for :func:`refine_silhouette` from key points.

    The PCC shape whose key points lie closest to them, by least squares as
    :func:`voke.shapes.pcc.fit_pcc_points` at the key points' arc lengths, but compiled and
    stopped after 5 iterations: with noisy key points the least-squares valley is so flat that
    further iterations move the key points by less than a millimetre (tested), far less than
    the network's error that the refinement removes.

    Args:
        keypoints: (K, 3) metres, base frame.
        robot: the robot (section lengths, key point arc lengths).

    Returns:
        (n, 2) bending components, 1/m.
    """
    points = np.ascontiguousarray(keypoints, dtype=float).reshape(-1, 3)
    lengths = np.asarray(robot.sections_m, dtype=float)
    s = np.asarray(robot.keypoint_s_m, dtype=float)
    at_section_ends = len(s) == len(lengths) and np.allclose(s, np.cumsum(lengths))
    start = circle_start(points, lengths) if at_section_ends else np.zeros((len(lengths), 2))
    return fit_keypoints(points, ShapeModel().pack(robot, s), s, start, 5)


def start_off_by(
    kxy: np.ndarray, robot: RobotConfig, tip_offset_m: float, rng: np.random.Generator
) -> np.ndarray:
    """A perturbed start for measurements, (n, 2), 1/m.

    ``kxy`` (n, 2) moved along a random direction of the bending components until the tip
    is ``tip_offset_m`` (metres) away from its true position.
    """
    s = np.asarray(robot.keypoint_s_m)
    tip = backbone_points(kxy, robot, s)[-1]
    while True:  # a direction along which the tip never gets that far is drawn again
        direction = rng.normal(size=np.shape(kxy))
        for scale in np.linspace(0.001, 20.0, 20000):
            start = kxy + scale * direction
            if np.linalg.norm(backbone_points(start, robot, s)[-1] - tip) >= tip_offset_m:
                return start


@functools.lru_cache(maxsize=16)
def _packed_shape(model: ShapeModel, robot: RobotConfig, n_samples: int):
    """The cross-sections' arc lengths (N,) and the kernels' view of ``model`` for ``robot``."""
    s = outline_samples(robot, n_samples)
    return s, model.pack(robot, s)


def _keypoints(shape, theta: np.ndarray, robot: RobotConfig) -> np.ndarray:
    """(K, 3) the robot's key points for the model's parameters ``theta``, metres."""
    s = np.asarray(robot.keypoint_s_m, dtype=float)
    centres, tangents = np.empty((len(s), 3)), np.empty((len(s), 3))
    shape_backbone(shape, theta, s, centres, tangents)
    return centres


def refine_silhouette(
    masks: np.ndarray,
    cameras: Sequence[CameraGeometry],
    robot: RobotConfig,
    kxy0: np.ndarray,
    cfg: RefineConfig | None = None,
    model: ShapeModel | None = None,
) -> Refinement:
    """Fit the robot's shape model to the masks of its cameras.

    Args:
        masks: (C, S, S) bool, True on the robot: each camera's mask of its crop box (the
            network input).
        cameras: C camera geometries (intrinsics, ``T_base_cam``, crop box), in mask order.
        robot: the robot (section lengths, length with tip cap, diameter, key points).
        kxy0: (n, 2) start, bending components ``(kappa cos phi, kappa sin phi)``, 1/m (from a
            PCC run's output, or :func:`start_from_keypoints`): the model's PCC shape.
        cfg: the fit's settings.
        model: the shape model; by default the robot config's (``shape_model:``, PCC without).

    Returns:
        The refined shape, key points and per-camera residuals.

    With ``cfg.coarse_to_fine`` a richer model than PCC whose fit runs away
    (:attr:`Refinement.ran_away`) starts again: PCC from ``kxy0``, then the model from PCC's
    fit (on the soft arm's rendered frames from 30 mm off: 4 of 40 fits ran away, up to 123
    mm, none after; README).
    """
    cfg = cfg or RefineConfig()
    model = model or ShapeModel.of(robot)
    refined = _refine(masks, cameras, robot, kxy0, cfg, model)
    if cfg.coarse_to_fine and refined.ran_away and model != ShapeModel():
        coarse = _refine(masks, cameras, robot, kxy0, cfg, ShapeModel())
        refined = _refine(masks, cameras, robot, coarse.kxy, cfg, model)
    return refined


def _refine(
    masks: np.ndarray,
    cameras: Sequence[CameraGeometry],
    robot: RobotConfig,
    kxy0: np.ndarray,
    cfg: RefineConfig,
    model: ShapeModel,
) -> Refinement:
    """One fit of :func:`refine_silhouette` (same arguments), no restart."""
    masks = np.asarray(masks)
    if masks.ndim != 3 or masks.shape[1] != masks.shape[2]:
        raise ValueError(f"masks must have shape (C, S, S), got {masks.shape}")
    if len(cameras) != len(masks):
        raise ValueError(f"expected one camera per mask, got {len(cameras)} and {len(masks)}")
    kxy0 = np.ascontiguousarray(kxy0, dtype=float).reshape(-1, 2)
    if len(kxy0) != robot.n_sections:
        raise ValueError(f"expected kxy0 of shape ({robot.n_sections}, 2), got {kxy0.shape}")
    size = masks.shape[1]
    cams = pack_cameras(cameras, size)
    s, shape = _packed_shape(model, robot, cfg.n_samples)
    theta, bias, r, w, offsets, _, iterations, converged, spread_m = fit_silhouette(
        blurred_masks(masks, cfg.edge_blur_px),
        np.ascontiguousarray(masks, dtype=np.bool_),
        model.start(kxy0),
        shape,
        s,
        robot.diameter_m / 2,
        cams,
        float(cfg.search_px),
        float(cfg.loss_scale_px),
        int(cfg.max_iterations),
        bool(cfg.fit_edge_offset),
        float(cfg.step_tol),
        int(cfg.label_iterations),
        float(cfg.label_scale_px),
        float(cfg.label_max_wrong),
        float(model.tip_end_weight),
        float(cfg.tip_end_offset_factor),
        float(robot.keypoint_s_m[-1]),
    )
    image_px = 1.0 / cams[:, 29]  # image pixels per mask pixel
    matched = np.isfinite(offsets) & (np.abs(r) < 3 * cfg.loss_scale_px)
    residual = np.array(
        [
            np.sqrt(np.mean(r[c][matched[c]] ** 2)) if matched[c].any() else np.inf
            for c in range(len(cams))
        ]
    )
    kappa, phi = pcc_from_kxy(model.mean_kxy(theta))
    return Refinement(
        kappa=kappa,
        phi=phi,
        keypoints=_keypoints(shape, theta, robot),
        residual_px=residual * image_px,
        matched_fraction=matched.reshape(len(cams), -1).mean(axis=1),
        edge_offset_px=bias * image_px,
        iterations=int(iterations),
        converged=bool(converged),
        params=theta,
        lengths_m=model.section_lengths(theta, robot),
        model=model,
        bend_ratio=model.bend_ratio(theta, robot),
        tip_spread_mm=1e3 * spread_m,
    )


__all__ = [
    "MAX_BEND_RATIO",
    "MAX_TIP_SPREAD_MM",
    "CameraGeometry",
    "RefineConfig",
    "Refinement",
    "ShapeModel",
    "backbone_points",
    "blurred_masks",
    "outline_samples",
    "pack_cameras",
    "reference_poses",
    "refine_silhouette",
    "rig_cameras",
    "simulated_poses",
    "start_from_keypoints",
    "start_off_by",
    "tube_outline",
]
