"""Synthetic mask pretraining: masks of the robot's model in random poses, drawn per camera.

A recording covers the poses it holds; a network trained on it answers, for a pose unlike
them, with something close to one of them (``voke.coverage``). Pretraining on masks of the
robot's own model in random poses within its limits shows it the whole workspace first. The
masks come from VOKE's model code, not from a renderer, so the method works on a real rig:

1. random shapes within the robot's limits in the robot config's shape model
   (:func:`random_shapes`: PCC, or curvature linear or quadratic along each section, or
   lengthening or stretching sections, :mod:`voke.refine.models`);
2. the robot's outline in each camera (:func:`voke.refine.tube_outline`: the tube around the
   model's backbone seen through the camera's intrinsics, pose and crop box) is filled between
   consecutive cross-sections (:func:`model_masks`); the camera poses are a ``voke-align save``
   reference's where one is given, the simulated rig's ``sim_pose`` otherwise
   (:func:`pretrain_cameras`);
3. the mask pipeline's own look is measured on the recording's training frames
   (:func:`measure_mask_style`): per camera the rim the pipeline's edge lies outside the model's
   (the dilation that best matches its masks), the pixels that are on in nearly every frame
   (the tag board's blob at the base) and the share of speckle away from the robot;
4. every synthetic mask gets that rim, the static blob, speckle at the measured rate and a
   small random camera pose error (:func:`synthetic_masks`);
5. :func:`pretrain` fits the network to them before the recorded frames (``pretrain:
   synthetic`` in the recipe), in the recipe's precision, loss and augmentation.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
import torch
from scipy.spatial.transform import Rotation
from torch import nn

from voke.config import RobotConfig, TrainConfig
from voke.coverage import keypoints_of_kxy, random_kxy
from voke.progress import progress_bar
from voke.refine import CameraGeometry, backbone_points, tube_outline
from voke.refine.models import ShapeModel
from voke.shapes.pcc import pcc_from_kxy
from voke.training import recipe
from voke.training.masks import unpack_masks
from voke.training.targets import TargetCodec, raw_targets

#: cross-sections along the tube for the drawn outline
N_SECTIONS_DRAWN = 96
#: dilations tried when measuring the pipeline's rim, mask pixels
RIM_CANDIDATES_PX = tuple(range(0, 13))
#: standard deviation of a random curvature-variation coefficient, as a share of its section's
#: ``max_curvature`` (smaller where the model's ``variation_prior`` says so)
VARIATION_SHARE = 0.25


def _variation_scale(mean_kxy: np.ndarray, variation: np.ndarray, kmax: float) -> float:
    """The largest ``t`` in [0, 1] with ``|mean + t * variation[i]| <= kmax`` for every row.

    Args:
        mean_kxy: (2,) a section's mean bending components, within ``kmax``, 1/m.
        variation: (m, 2) each sub-segment's bending on top of the mean, 1/m.
        kmax: the section's largest curvature, 1/m.
    """
    a = np.sum(variation**2, axis=1)
    b = variation @ mean_kxy
    c = float(mean_kxy @ mean_kxy) - kmax**2  # <= 0: the mean lies within the limit
    moving = a > 1e-18
    roots = (-b[moving] + np.sqrt(np.maximum(b[moving] ** 2 - a[moving] * c, 0.0))) / a[moving]
    return float(min(1.0, *roots)) if len(roots) else 1.0


def random_shapes(
    robot: RobotConfig, model: ShapeModel, n: int, seed: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """``n`` random shapes of ``model`` within the robot's limits.

    Each section's mean bending is :func:`voke.coverage.random_kxy`'s (uniform over the disc of
    ``motion.max_curvature``; for PCC that is the whole shape, drawn from the same stream). A
    linear or quadratic model adds variation coefficients, normal with a standard deviation of
    :data:`VARIATION_SHARE` of the section's limit (or the model's prior's, ``1 /
    sqrt(variation_prior)``, where smaller), shrunk where a sub-segment would bend beyond the
    limit; a stretching model draws each section's relative stretch uniformly within its
    bounds. A lengthening model has no parameter of its own (its lengths follow the bending).

    Args:
        robot: the robot (sections, ``motion.max_curvature``).
        model: the shape model (:meth:`ShapeModel.of` the robot).
        n: number of shapes.
        seed: the draw's seed.

    Returns:
        mean bending components (n, sections, 2), 1/m; the model's parameters (n, n_theta).
    """
    kxy = random_kxy(robot, n, seed)
    if model == ShapeModel():
        return kxy, kxy.reshape(n, -1)
    rng = np.random.default_rng([seed, 0x5A3E])
    sections, q = robot.n_sections, model.coefficients
    kmax = np.asarray(robot.motion.max_curvature, dtype=float)
    sigma = VARIATION_SHARE * kmax
    if model.variation_prior > 0:
        sigma = np.minimum(sigma, 1.0 / np.sqrt(model.variation_prior))
    basis = model.basis()
    theta = np.empty((n, model.n_params(sections)))
    for i in range(n):
        coeffs = np.zeros((sections, q, 2))
        coeffs[:, 0] = kxy[i]
        if q > 1:
            coeffs[:, 1:] = rng.normal(size=(sections, q - 1, 2)) * sigma[:, None, None]
            if robot.motion.kind == "strokes":  # a planar arm bends in one plane only
                coeffs[:, 1:, 1] = 0.0
            for j in range(sections):
                variation = basis[:, 1:] @ coeffs[j, 1:]
                coeffs[j, 1:] *= _variation_scale(kxy[i, j], variation, kmax[j])
        stretch = []
        if model.stretch is not None:
            stretch = rng.uniform(model.stretch[0] - 1.0, model.stretch[1] - 1.0, sections)
        theta[i] = np.concatenate([coeffs.ravel(), stretch])
    return kxy, theta


def shape_keypoints(theta: np.ndarray, robot: RobotConfig, model: ShapeModel) -> np.ndarray:
    """Key points (N, K, 3), metres, of shapes ``theta`` (N, n_theta) of ``model``."""
    theta = np.asarray(theta, dtype=float)
    if model == ShapeModel():
        return keypoints_of_kxy(theta.reshape(len(theta), -1, 2), robot)
    s = np.asarray(robot.keypoint_s_m, dtype=float)
    return np.stack([backbone_points(t, robot, s, model) for t in theta])


@dataclass(frozen=True)
class MaskStyle:
    """What the mask pipeline adds to the robot's silhouette, per camera.

    Attributes:
        rim_px: (C,) dilation of the model's silhouette that matches the pipeline's masks best
            (its edge lies outside the robot), mask pixels.
        static: (C, S, S) bool, pixels on in nearly every recorded frame (the tag board's
            blob, the base); added to every synthetic mask.
        speckle: (C,) share of the pixels away from the robot and the static blob that the
            pipeline's masks hold.
        jitter_deg: standard deviation of a random turn of each camera, degrees.
        jitter_mm: standard deviation of a random move of each camera, mm.
        iou: (C,) mean intersection over union of the styled model masks with the recorded
            masks of the frames it was measured on.
    """

    rim_px: np.ndarray
    static: np.ndarray
    speckle: np.ndarray
    jitter_deg: float = 0.1
    jitter_mm: float = 1.0
    iou: np.ndarray | None = None


def model_masks(
    params: np.ndarray,
    robot: RobotConfig,
    cameras: Sequence[CameraGeometry],
    size: int,
    model: ShapeModel | None = None,
) -> np.ndarray:
    """The model's silhouette (C, S, S) bool in each camera's mask of one pose.

    Args:
        params: the shape: for PCC (``model`` None) the bending components (sections, 2),
            1/m; else the model's parameter vector (n_theta,).
        robot: the robot (sections, length with the tip cap, diameter).
        cameras: one geometry per mask (intrinsics, ``T_base_cam``, crop box).
        size: the masks' edge S, pixels.
        model: the shape model (None: PCC).
    """
    outline, axis = tube_outline(params, robot, cameras, size, N_SECTIONS_DRAWN, model)
    out = np.zeros((len(cameras), size, size), np.uint8)
    fixed = np.round(outline * 16).astype(np.int32)  # 4 fractional bits for fillConvexPoly
    centres = np.round(axis * 16).astype(np.int32)
    # where the tube turns towards the camera its two outline points close in: a disc of the
    # tube's projected radius at every cross-section covers what the quads between them miss
    radii = np.round(np.linalg.norm(outline - axis[:, :, None], axis=-1).max(axis=-1) * 16)
    for c in range(len(cameras)):
        pts = fixed[c]
        ok = np.isfinite(outline[c]).all(axis=(1, 2)) & np.isfinite(axis[c]).all(axis=1)
        for j in range(len(pts)):
            if ok[j]:
                centre = (int(centres[c, j, 0]), int(centres[c, j, 1]))
                cv2.circle(out[c], centre, int(radii[c, j]), 1, -1, cv2.LINE_8, shift=4)
            if j + 1 < len(pts) and ok[j] and ok[j + 1]:
                quad = np.concatenate([pts[j], pts[j + 1]])
                cv2.fillConvexPoly(out[c], cv2.convexHull(quad), 1, lineType=cv2.LINE_8, shift=4)
    return out.astype(bool)


def _disc(radius_px: int) -> np.ndarray:
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius_px + 1, 2 * radius_px + 1))


def _dilate(mask: np.ndarray, radius_px: int) -> np.ndarray:
    if radius_px <= 0:
        return mask
    return cv2.dilate(mask.astype(np.uint8), _disc(int(radius_px))).astype(bool)


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    union = np.logical_or(a, b).sum()
    return float(np.logical_and(a, b).sum() / union) if union else 1.0


def measure_mask_style(
    masks: np.ndarray,
    kxy: np.ndarray,
    robot: RobotConfig,
    cameras: Sequence[CameraGeometry],
    static_share: float = 0.9,
    jitter_deg: float = 0.1,
    jitter_mm: float = 1.0,
) -> MaskStyle:
    """Measure the mask pipeline's rim, static blob and speckle on recorded frames.

    Args:
        masks: (N, C, S, S) bool, the pipeline's masks of recorded frames (e.g. 50 training
            frames spread over the recording).
        kxy: (N, sections, 2) the frames' true bending components, 1/m.
        robot: the robot.
        cameras: the cameras, in mask order.
        static_share: a pixel on in at least this share of the frames is static.
        jitter_deg: standard deviation of the synthetic masks' camera turn, degrees.
        jitter_mm: standard deviation of their camera move, mm.
    """
    masks = np.asarray(masks, dtype=bool)
    n, n_cams, size, _ = masks.shape
    static = masks.mean(axis=0) >= static_share
    models = np.stack([model_masks(k, robot, cameras, size) for k in kxy])
    rim = np.zeros(n_cams, dtype=int)
    iou = np.zeros(n_cams)
    speckle = np.zeros(n_cams)
    for c in range(n_cams):
        scores = []
        for r in RIM_CANDIDATES_PX:
            styled = [_dilate(models[i, c], r) | static[c] for i in range(n)]
            scores.append(np.mean([_iou(styled[i], masks[i, c]) for i in range(n)]))
        best = int(np.argmax(scores))
        rim[c], iou[c] = RIM_CANDIDATES_PX[best], scores[best]
        away = [~(_dilate(models[i, c], rim[c] + 8) | static[c]) for i in range(n)]
        speckle[c] = float(np.mean([masks[i, c][away[i]].mean() for i in range(n)]))
    return MaskStyle(rim, static, speckle, jitter_deg, jitter_mm, iou)


def jittered(camera: CameraGeometry, rng: np.random.Generator, deg: float, mm: float):
    """``camera`` with its pose turned by about ``deg`` degrees and moved by about ``mm`` mm."""
    T = np.array(camera.T_base_cam, dtype=float)
    turn = Rotation.from_rotvec(np.deg2rad(rng.normal(0.0, deg, 3))).as_matrix()
    T[:3, :3] = T[:3, :3] @ turn
    T[:3, 3] += rng.normal(0.0, mm / 1000.0, 3)
    return dataclasses.replace(camera, T_base_cam=T)


def synthetic_masks(
    params: np.ndarray,
    robot: RobotConfig,
    cameras: Sequence[CameraGeometry],
    size: int,
    style: MaskStyle,
    seed: int = 0,
    progress: bool = False,
    model: ShapeModel | None = None,
) -> np.ndarray:
    """Styled masks of the model in the poses ``params``, packed.

    ``params`` holds one pose per row: for PCC (``model`` None) bending components (N,
    sections, 2), 1/m; else the model's parameters (N, n_theta) (:func:`random_shapes`).

    Each pose is drawn through cameras jittered by the style's pose error, dilated by each
    camera's rim, joined with its static blob and sprinkled with speckle (single pixels grown
    to 3x3 blobs, at the measured share).

    Returns:
        (N, C, S, S/8) uint8, ``np.packbits`` along the last axis (the training cache's form).
    """
    rng = np.random.default_rng([seed, 0x5A17])
    n_cams = len(cameras)
    out = np.empty((len(params), n_cams, size, size // 8), np.uint8)
    grow = np.ones((3, 3), np.uint8)
    for i in progress_bar(range(len(params)), desc="synthetic masks", disable=not progress):
        moved = [jittered(cam, rng, style.jitter_deg, style.jitter_mm) for cam in cameras]
        pair = model_masks(params[i], robot, moved, size, model)
        for c in range(n_cams):
            mask = _dilate(pair[c], int(style.rim_px[c])) | style.static[c]
            seeds = (rng.random((size, size)) < style.speckle[c] / 9.0).astype(np.uint8)
            mask |= cv2.dilate(seeds, grow).astype(bool)
            pair[c] = mask
        out[i] = np.packbits(pair, axis=-1)
    return out


def synthetic_targets(
    params: np.ndarray, robot: RobotConfig, kind: str, model: ShapeModel | None = None
) -> np.ndarray:
    """The unstandardised targets (N, D) of synthetic poses.

    Args:
        params: for PCC (``model`` None) bending components (N, sections, 2), 1/m; else the
            model's parameters (N, n_theta); a PCC run's targets are each section's mean bending.
        robot: the robot.
        kind: the run's target kind (``keypoints`` or ``pcc``).
        model: the shape model (None: PCC).
    """
    model = model or ShapeModel()
    params = np.asarray(params, dtype=float)
    kxy = np.stack([model.mean_kxy(p.ravel()) for p in params]) if len(params) else params
    kappa, phi = pcc_from_kxy(kxy.reshape(-1, 2))
    pcc = np.stack([kappa, phi], axis=-1).reshape(kxy.shape)
    return raw_targets(kind, shape_keypoints(params.reshape(len(params), -1), robot, model), pcc)


@dataclass(frozen=True)
class PretrainResult:
    """What :func:`pretrain` did.

    Attributes:
        n_poses: synthetic poses.
        epochs: epochs over them.
        render_s: seconds spent drawing the masks.
        train_s: seconds spent training on them.
        final_loss: the last epoch's mean training loss (the recipe's loss).
        style: the measured mask style.
    """

    n_poses: int
    epochs: int
    render_s: float
    train_s: float
    final_loss: float
    style: MaskStyle

    def to_dict(self) -> dict:
        style = self.style
        return {
            "n_poses": self.n_poses,
            "epochs": self.epochs,
            "render_s": round(self.render_s, 2),
            "train_s": round(self.train_s, 2),
            "final_loss": self.final_loss,
            "rim_px": [int(r) for r in style.rim_px],
            "speckle": [float(s) for s in style.speckle],
            "static_pixels": [int(s.sum()) for s in style.static],
            "style_iou": [float(v) for v in style.iou] if style.iou is not None else None,
            "jitter_deg": style.jitter_deg,
            "jitter_mm": style.jitter_mm,
        }


def pretrain(
    net: nn.Module,
    cfg: TrainConfig,
    codec: TargetCodec,
    robot: RobotConfig,
    cameras: Sequence[CameraGeometry],
    style: MaskStyle,
    device: torch.device,
    progress: bool = True,
) -> PretrainResult:
    """Train ``net`` in place on ``cfg.pretrain_poses`` synthetic poses for ``cfg.pretrain_epochs``.

    The poses are :func:`random_shapes` of the robot config's shape model. AdamW with the recipe's learning rate and weight decay, a linear warm-up over the first
    epoch and a cosine decay to zero at the end; the recipe's loss, precision and mask-space
    augmentation; targets standardised with the recorded training split's statistics
    (``codec``), so the output layer carries over. Seeded by the recipe's seed.
    """
    start = time.perf_counter()
    model = ShapeModel.of(robot)
    _, params = random_shapes(robot, model, cfg.pretrain_poses, cfg.seed)
    drawn = None if model == ShapeModel() else model
    size = cfg.preprocess.output_size
    packed = synthetic_masks(params, robot, cameras, size, style, cfg.seed, progress, drawn)
    targets = synthetic_targets(params, robot, cfg.target, drawn)
    encoded = codec.encode(targets).astype(np.float32)
    render_s = time.perf_counter() - start

    start = time.perf_counter()
    precision = recipe.resolve_precision(cfg.precision, device)
    layout = recipe.memory_format(precision, device)
    steps_per_epoch = -(-len(params) // cfg.batch_size)
    schedule = dataclasses.replace(
        cfg, lr_schedule="cosine", warmup_epochs=1.0, max_epochs=cfg.pretrain_epochs
    )
    optimizer = torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    scheduler = torch.optim.lr_scheduler.LambdaLR(
        optimizer, recipe.lr_factor(schedule, steps_per_epoch)
    )
    scaler = recipe.grad_scaler(precision, device)
    loss_fn = recipe.make_loss(cfg, torch.from_numpy(codec.std))
    net.train()
    loss_mean = float("nan")
    for epoch in range(1, cfg.pretrain_epochs + 1):
        torch.manual_seed(
            int(np.random.SeedSequence([cfg.seed, epoch, 0x5A17]).generate_state(1)[0])
        )
        order = np.random.default_rng([cfg.seed, epoch, 0x5A17]).permutation(len(params))
        batches = [order[i : i + cfg.batch_size] for i in range(0, len(order), cfg.batch_size)]
        bar = progress_bar(
            batches, desc=f"pretrain {epoch}/{cfg.pretrain_epochs}", disable=not progress
        )
        loss_sum = 0.0
        for idx in bar:
            masks = unpack_masks(packed[np.sort(idx)], size)
            x = torch.from_numpy(masks).to(device=device, dtype=torch.float32)
            if recipe.augments(cfg):
                x = recipe.augment_masks(x, cfg)
            x = x.contiguous(memory_format=layout)
            y = torch.from_numpy(encoded[np.sort(idx)]).to(device)
            loss = recipe.training_step(net, x, y, loss_fn, optimizer, scaler, precision, device)
            scheduler.step()
            loss_sum += loss.item() * len(idx)
        loss_mean = loss_sum / len(params)
    return PretrainResult(
        len(params), cfg.pretrain_epochs, render_s, time.perf_counter() - start, loss_mean, style
    )


def pretrain_cameras(
    rig, cameras: Sequence[str], poses: dict[str, np.ndarray] | None = None
) -> list[CameraGeometry]:
    """The cameras the synthetic masks are drawn through.

    Intrinsics and crop boxes from ``rig``; the poses from ``poses`` (a reference saved by
    ``voke-align save``, :func:`voke.refine.reference_poses`), else, for a simulated rig, its
    cameras' ``sim_pose``.

    Args:
        rig: the cameras with the crop boxes the masks are made with.
        cameras: the camera names, in mask order.
        poses: ``{camera: T_base_cam (4, 4)}``, metres, or None.

    Raises:
        ValueError: no rig, or a camera with neither a pose in ``poses`` nor a ``sim_pose``.
    """
    from voke.refine import rig_cameras, simulated_poses

    if rig is None:
        raise ValueError("pretrain synthetic: no rig with the cameras' intrinsics and crop boxes")
    known = {**simulated_poses(rig), **(poses or {})}
    missing = [name for name in cameras if name not in known]
    if missing:
        raise ValueError(
            f"pretrain synthetic: camera {missing[0]!r} of rig {rig.name!r} has no pose to draw "
            "the synthetic masks with: give --reference, a file saved by 'voke-align save'"
        )
    return rig_cameras(rig, cameras, poses)


def pretrain_for_run(
    net: nn.Module,
    cfg: TrainConfig,
    codec: TargetCodec,
    dataset,
    rig,
    packed: np.ndarray,
    train_idx: np.ndarray,
    device: torch.device,
    progress: bool = True,
    n_style_frames: int = 48,
    poses: dict[str, np.ndarray] | None = None,
) -> PretrainResult:
    """Measure the mask style on the training frames, then :func:`pretrain` (``voke train``).

    Args:
        net: the new run's network (trained in place).
        cfg: the recipe (``pretrain_poses``, ``pretrain_epochs`` and the training settings).
        codec: the recorded training split's target statistics.
        dataset: the recording (:class:`voke.data.dataset.Dataset`: robot, cameras, key points).
        rig: the cameras with the crop boxes the masks are made with (and, for the simulated
            rig, their poses).
        packed: (N, C, S, S/8) the dataset's packed masks.
        train_idx: the training frames.
        device: the training device.
        progress: progress bars.
        n_style_frames: training frames, evenly spread, the style is measured on.
        poses: the cameras' measured poses ``{camera: T_base_cam (4, 4)}`` (a ``voke-align
            save`` reference's), which win over the rig's simulated ones.

    Raises:
        ValueError: a camera has no pose (:func:`pretrain_cameras`).
    """
    from voke.refine import start_from_keypoints

    robot = dataset.meta.robot
    geometry = pretrain_cameras(rig, dataset.meta.cameras, poses)
    spread = np.linspace(0, len(train_idx) - 1, min(n_style_frames, len(train_idx)))
    pick = train_idx[spread.astype(int)]
    masks = unpack_masks(packed[pick], cfg.preprocess.output_size).astype(bool)
    kxy = np.stack([start_from_keypoints(dataset.keypoints[i], robot) for i in pick])
    style = measure_mask_style(masks, kxy, robot, geometry)
    return pretrain(net, cfg, codec, robot, geometry, style, device, progress)
