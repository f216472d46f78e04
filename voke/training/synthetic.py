"""Synthetic mask pretraining: masks of the robot's model in random poses, drawn per camera.

A recording covers the poses it holds; a network trained on it answers, for a pose unlike
them, with something close to one of them (``voke.coverage``). Pretraining on masks of the
robot's own model in random poses within its limits shows it the whole workspace first. The
masks come from VOKE's model code, not from a renderer, so the method works on a real rig:

1. the robot's outline in each camera (:func:`voke.refine.tube_outline`: the tube around the
   PCC backbone seen through the camera's intrinsics, measured pose and crop box) is filled
   between consecutive cross-sections (:func:`model_masks`);
2. the mask pipeline's own look is measured on the recording's training frames
   (:func:`measure_mask_style`): per camera the rim the pipeline's edge lies outside the model's
   (the dilation that best matches its masks), the pixels that are on in nearly every frame
   (the tag board's blob at the base) and the share of speckle away from the robot;
3. every synthetic mask gets that rim, the static blob, speckle at the measured rate and a
   small random camera pose error (:func:`synthetic_masks`);
4. :func:`pretrain` fits the network to them before the recorded frames (``pretrain:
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
from voke.refine import CameraGeometry, tube_outline
from voke.shapes.pcc import pcc_from_kxy
from voke.training import recipe
from voke.training.masks import unpack_masks
from voke.training.targets import TargetCodec, raw_targets

#: cross-sections along the tube for the drawn outline
N_SECTIONS_DRAWN = 96
#: dilations tried when measuring the pipeline's rim, mask pixels
RIM_CANDIDATES_PX = tuple(range(0, 13))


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
    kxy: np.ndarray, robot: RobotConfig, cameras: Sequence[CameraGeometry], size: int
) -> np.ndarray:
    """The model's silhouette (C, S, S) bool in each camera's mask of one pose.

    Args:
        kxy: (sections, 2) bending components, 1/m.
        robot: the robot (sections, length with the tip cap, diameter).
        cameras: one geometry per mask (intrinsics, ``T_base_cam``, crop box).
        size: the masks' edge S, pixels.
    """
    outline, axis = tube_outline(kxy, robot, cameras, size, N_SECTIONS_DRAWN)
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
    kxy: np.ndarray,
    robot: RobotConfig,
    cameras: Sequence[CameraGeometry],
    size: int,
    style: MaskStyle,
    seed: int = 0,
    progress: bool = False,
) -> np.ndarray:
    """Styled masks of the model in the poses ``kxy`` (N, sections, 2), packed.

    Each pose is drawn through cameras jittered by the style's pose error, dilated by each
    camera's rim, joined with its static blob and sprinkled with speckle (single pixels grown
    to 3x3 blobs, at the measured share).

    Returns:
        (N, C, S, S/8) uint8, ``np.packbits`` along the last axis (the training cache's form).
    """
    rng = np.random.default_rng([seed, 0x5A17])
    n_cams = len(cameras)
    out = np.empty((len(kxy), n_cams, size, size // 8), np.uint8)
    grow = np.ones((3, 3), np.uint8)
    for i in progress_bar(range(len(kxy)), desc="synthetic masks", disable=not progress):
        moved = [jittered(cam, rng, style.jitter_deg, style.jitter_mm) for cam in cameras]
        pair = model_masks(kxy[i], robot, moved, size)
        for c in range(n_cams):
            mask = _dilate(pair[c], int(style.rim_px[c])) | style.static[c]
            seeds = (rng.random((size, size)) < style.speckle[c] / 9.0).astype(np.uint8)
            mask |= cv2.dilate(seeds, grow).astype(bool)
            pair[c] = mask
        out[i] = np.packbits(pair, axis=-1)
    return out


def synthetic_targets(kxy: np.ndarray, robot: RobotConfig, kind: str) -> np.ndarray:
    """The unstandardised targets (N, D) of synthetic poses (N, sections, 2)."""
    kappa, phi = pcc_from_kxy(kxy.reshape(-1, 2))
    pcc = np.stack([kappa, phi], axis=-1).reshape(kxy.shape)
    return raw_targets(kind, keypoints_of_kxy(kxy, robot), pcc)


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

    AdamW with the recipe's learning rate and weight decay, a linear warm-up over the first
    epoch and a cosine decay to zero at the end; the recipe's loss, precision and mask-space
    augmentation; targets standardised with the recorded training split's statistics
    (``codec``), so the output layer carries over. Seeded by the recipe's seed.
    """
    start = time.perf_counter()
    kxy = random_kxy(robot, cfg.pretrain_poses, cfg.seed)
    size = cfg.preprocess.output_size
    packed = synthetic_masks(kxy, robot, cameras, size, style, cfg.seed, progress)
    encoded = codec.encode(synthetic_targets(kxy, robot, cfg.target)).astype(np.float32)
    render_s = time.perf_counter() - start

    start = time.perf_counter()
    precision = recipe.resolve_precision(cfg.precision, device)
    layout = recipe.memory_format(precision, device)
    steps_per_epoch = -(-len(kxy) // cfg.batch_size)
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
        order = np.random.default_rng([cfg.seed, epoch, 0x5A17]).permutation(len(kxy))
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
        loss_mean = loss_sum / len(kxy)
    return PretrainResult(
        len(kxy), cfg.pretrain_epochs, render_s, time.perf_counter() - start, loss_mean, style
    )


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
) -> PretrainResult:
    """Measure the mask style on the training frames, then :func:`pretrain` (``voke train``).

    Args:
        net: the new run's network (trained in place).
        cfg: the recipe (``pretrain_poses``, ``pretrain_epochs`` and the training settings).
        codec: the recorded training split's target statistics.
        dataset: the recording (:class:`voke.data.dataset.Dataset`: robot, cameras, key points).
        rig: the cameras with the crop boxes the masks are made with, and their poses (the
            simulated rig's, or measured ones).
        packed: (N, C, S, S/8) the dataset's packed masks.
        train_idx: the training frames.
        device: the training device.
        progress: progress bars.
        n_style_frames: training frames, evenly spread, the style is measured on.

    Raises:
        ValueError: a camera has no pose (:func:`voke.refine.rig_cameras`).
    """
    from voke.refine import rig_cameras, start_from_keypoints

    robot = dataset.meta.robot
    geometry = rig_cameras(rig, dataset.meta.cameras)
    spread = np.linspace(0, len(train_idx) - 1, min(n_style_frames, len(train_idx)))
    pick = train_idx[spread.astype(int)]
    masks = unpack_masks(packed[pick], cfg.preprocess.output_size).astype(bool)
    kxy = np.stack([start_from_keypoints(dataset.keypoints[i], robot) for i in pick])
    style = measure_mask_style(masks, kxy, robot, geometry)
    return pretrain(net, cfg, codec, robot, geometry, style, device, progress)
