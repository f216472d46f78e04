"""The training recipe's config (:mod:`voke.training`, ``configs/train/*.yaml``)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from voke.config.preprocess import PreprocessConfig
from voke.config.ranges import UNIT_INTERVAL, within
from voke.errors import ConfigError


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
            would end after it at the last epoch's pace, and the cosine schedule ends with the
            epochs planned to fit (re-planned before and during every epoch).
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
