"""The parts of a training recipe that the loop applies: schedule, loss, weight average, precision.

- Learning-rate schedule (:func:`lr_factor`): the paper's fixed halvings (``step``), or a linear
  warm-up followed by a cosine decay that reaches zero at the last optimisation step of the
  planned epochs (``cosine``), so a short run anneals within the budget it has. Without a time
  budget the plan is ``max_epochs``; with ``time_budget_min`` it is re-planned before every
  epoch from the time left and the measured epoch time (:func:`plan_epochs`) and during every
  epoch from the pace of its steps (:func:`plan_epochs_midway`), the decay going on from where
  it is (:class:`EpochPlan`), so a run cut by its budget has annealed too, even when the machine
  slows down during its last epoch.
- Loss (:func:`make_loss`): L1 or MSE on the standardised targets, or ``keypoint_mm``, the mean
  Euclidean key point error in millimetres, which is what evaluation scores. Standardising
  divides every coordinate by its spread, so the L1 loss counts a millimetre of the tip (which
  moves most) less than a millimetre of a point near the base.
- Exponential moving average of the weights (:class:`WeightAverage`), with a time constant given
  in epochs; validation, ``best.pt`` and so the live engine use the average.
- Precision: the autocast of each precision (:func:`autocast`, :func:`grad_scaler`); which
  precision and memory layout a run trains in is measured at its start
  (:mod:`voke.training.speed`). :func:`resolve_precision` and :func:`memory_format` are the
  rule of thumb that measurement replaced (bf16 wherever the CPU has bf16 hardware, in NCHW),
  for code that trains without timing first.
- Mask-space augmentation (:func:`augment_masks`): small random shifts, rotations and scalings
  of each camera's mask (as a camera moved a little would give; the targets stay, so the network
  learns to ignore such motion at some cost in accuracy) and random erasing (occlusions).
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Callable, Sequence

import torch
from torch import nn
from torch.nn import functional
from torch.optim.swa_utils import AveragedModel

from voke.config import TrainConfig

Precision = str  # "fp32", "bf16" or "amp" (resolved, never "auto")
LossFn = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


class EpochPlan:
    """The epochs a run plans to train, which the cosine schedule's decay ends with.

    The decay's progress runs from 0 at the end of the warm-up to 1 at the last step of the
    planned epochs. When the plan changes (:meth:`replan`), the progress goes on from where it
    is to 1 at the new plan's last step, so the learning rate never jumps; a plan that never
    changes gives the plain cosine of ``epochs``.

    Args:
        epochs: planned epochs in all (``max_epochs`` until :func:`plan_epochs` says otherwise).
        steps_per_epoch: optimisation steps in one epoch.
        warmup_steps: steps of the linear warm-up before the decay.
    """

    def __init__(self, epochs: int, steps_per_epoch: int, warmup_steps: float = 0.0) -> None:
        self.epochs = epochs
        self.steps_per_epoch = max(1, steps_per_epoch)
        self.warmup_steps = warmup_steps
        self._from_step, self._from_progress = warmup_steps, 0.0

    def progress(self, step: int) -> float:
        """The decay's progress at optimisation ``step`` (after the warm-up), 0 to 1."""
        total = self.epochs * self.steps_per_epoch
        done = (step - self._from_step) / max(1.0, total - self._from_step)
        return min(1.0, self._from_progress + (1.0 - self._from_progress) * done)

    def replan(self, epochs: int, step: int) -> None:
        """Plan ``epochs`` in all from optimisation ``step`` on, going on from the progress there."""
        if epochs == self.epochs:
            return
        if step > self.warmup_steps:
            self._from_step, self._from_progress = step, self.progress(step)
        self.epochs = epochs

    def state_dict(self) -> dict:
        """What :meth:`load_state_dict` restores (kept in a checkpoint for ``--resume``)."""
        return {"epochs": self.epochs, "from_step": self._from_step, "from": self._from_progress}

    def load_state_dict(self, state: dict) -> None:
        """Continue a plan saved by :meth:`state_dict`."""
        self.epochs = int(state["epochs"])
        self._from_step, self._from_progress = float(state["from_step"]), float(state["from"])


def plan_epochs(
    cfg: TrainConfig, done: int, elapsed_s: float, epoch_times_s: Sequence[float]
) -> int:
    """How many epochs in all fit the recipe's time budget, planned before epoch ``done + 1``.

    The next epochs are expected to take as long as the last one (the pace
    :func:`plan_epochs_midway` then follows within each epoch, so a slowdown shortens the plan
    while it happens), so an epoch is planned only when it is expected to end within
    ``time_budget_min``; at most ``max_epochs``. This is also the budget's stopping rule: the
    run stops when the plan is ``done``.

    Args:
        cfg: the recipe (``max_epochs``, ``time_budget_min``).
        done: epochs finished.
        elapsed_s: training time so far, seconds.
        epoch_times_s: the finished epochs' durations, seconds.

    Returns:
        Planned epochs in all, between ``done`` and ``max_epochs`` (``max_epochs`` without a
        budget or before the first epoch's time is known).
    """
    if cfg.time_budget_min is None or not epoch_times_s:
        return cfg.max_epochs
    epoch_s = max(epoch_times_s[-1], 1e-9)
    more = math.floor((cfg.time_budget_min * 60.0 - elapsed_s) / epoch_s)
    return max(done, min(cfg.max_epochs, done + more))


def plan_epochs_midway(
    cfg: TrainConfig,
    epoch: int,
    steps: tuple[int, int],
    elapsed_s: float,
    step_s: float,
    validation_s: float,
) -> int:
    """How many epochs in all fit the budget, re-planned during epoch ``epoch``.

    From the pace of the epoch's steps so far: the epoch is expected to end after its remaining
    steps at that pace and a validation as long as the last one, and further epochs to take as
    long. So when the machine slows down during the last epochs, the plan shrinks at once and
    the cosine schedule still ends with the last epoch that fits.

    Args:
        cfg: the recipe (``max_epochs``, ``time_budget_min``).
        epoch: the epoch in progress (1-based).
        steps: (steps done in this epoch, steps in an epoch).
        elapsed_s: training time so far, seconds.
        step_s: mean duration of this epoch's steps so far, seconds.
        validation_s: the last epoch's validation time, seconds (0 before the first).

    Returns:
        Planned epochs in all, between ``epoch`` and ``max_epochs``.
    """
    done, per_epoch = steps
    epoch_s = max(per_epoch * step_s + validation_s, 1e-9)
    end_s = elapsed_s + (per_epoch - done) * step_s + validation_s
    more = math.floor((cfg.time_budget_min * 60.0 - end_s) / epoch_s)
    return max(epoch, min(cfg.max_epochs, epoch + more))


def lr_factor(
    cfg: TrainConfig, steps_per_epoch: int, plan: EpochPlan | None = None
) -> Callable[[int], float]:
    """The learning rate's multiplier of ``cfg.lr`` as a function of the optimisation step.

    Args:
        cfg: the recipe (``lr_schedule``, ``warmup_epochs``, ``lr_halve_every_epochs``,
            ``max_epochs``).
        steps_per_epoch: optimisation steps in one epoch.
        plan: the planned epochs, read at every call (``cosine`` decays to zero at the last
            step of the plan, :class:`EpochPlan`); None: ``max_epochs``.

    Returns:
        ``factor(step)`` for step = 0, 1, ... (the number of steps taken before this one).
    """
    steps_per_epoch = max(1, steps_per_epoch)
    if cfg.lr_schedule == "step":
        every = cfg.lr_halve_every_epochs * steps_per_epoch
        return lambda step: 0.5 ** (step // every)
    warmup = cfg.warmup_epochs * steps_per_epoch
    plan = plan or EpochPlan(cfg.max_epochs, steps_per_epoch, warmup)

    def cosine(step: int) -> float:
        if step < warmup:
            return (step + 1) / warmup
        return 0.5 * (1.0 + math.cos(math.pi * plan.progress(step)))

    return cosine


def make_loss(cfg: TrainConfig, target_std: torch.Tensor) -> LossFn:
    """The training loss ``loss(outputs, targets)`` on standardised (B, D) tensors.

    Args:
        cfg: the recipe (``loss``).
        target_std: (D,) the targets' training standard deviation (metres for key points).

    Returns:
        A function giving a scalar: the mean L1 or squared error in standardised units, or
        for ``keypoint_mm`` the mean Euclidean error over the key points in millimetres.
    """
    if cfg.loss == "l1":
        return nn.L1Loss()
    if cfg.loss == "mse":
        return nn.MSELoss()
    scale_mm = target_std.to(torch.float32) * 1000.0

    def keypoint_mm(outputs: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
        diff_mm = ((outputs.float() - targets) * scale_mm.to(outputs.device)).view(
            len(outputs), -1, 3
        )
        # the small epsilon keeps the gradient of the norm finite at a perfect prediction
        return torch.sqrt((diff_mm**2).sum(dim=-1) + 1e-6).mean()

    return keypoint_mm


class WeightAverage:
    """An exponential moving average of a network's weights and batch-norm statistics.

    The decay after ``n`` updates is ``min(1 - 1 / (time_constant_epochs * steps_per_epoch),
    (1 + n) / (10 + n))``: the average follows the weights closely at first and settles to the
    given time constant.

    Attributes:
        model: the averaged copy (a torch ``AveragedModel``; ``model.module`` is the network).
    """

    def __init__(self, net: nn.Module, time_constant_epochs: float, steps_per_epoch: int):
        target = 1.0 - 1.0 / max(1.0, time_constant_epochs * max(1, steps_per_epoch))

        def ema(averaged: list[torch.Tensor], current: list[torch.Tensor], n_averaged):
            # called once per dtype group; one fused update per group instead of one Python
            # call per tensor (30 ms -> a few ms per step for VGG-s-bn's 8.3 M weights)
            if not averaged[0].is_floating_point():  # batch norm's step counters
                torch._foreach_copy_(averaged, current)
                return
            n = float(n_averaged)
            decay = min(target, (1.0 + n) / (10.0 + n))
            torch._foreach_lerp_(averaged, current, 1.0 - decay)

        self.model = AveragedModel(net, multi_avg_fn=ema, use_buffers=True)

    def update(self, net: nn.Module) -> None:
        """Fold the network's current weights into the average."""
        self.model.update_parameters(net)

    @property
    def network(self) -> nn.Module:
        """The averaged network (same class as the trained one)."""
        return self.model.module


def cpu_has_bf16() -> bool:
    """Whether this CPU computes bf16 in hardware (AMX tiles or AVX512-BF16)."""
    cpu = torch.cpu
    checks = ("_is_amx_tile_supported", "_is_avx512_bf16_supported")
    return any(getattr(cpu, name, lambda: False)() for name in checks)


def resolve_precision(asked: str, device: torch.device) -> Precision:
    """The precision by the hardware rule of thumb (the training loop measures instead).

    Args:
        asked: ``auto``, ``fp32``, ``bf16`` or ``amp``.
        device: the training device.

    Returns:
        ``fp32``, ``bf16`` (autocast to bfloat16) or ``amp`` (CUDA autocast, bf16 where the
        GPU supports it, else fp16 with gradient scaling).

    Raises:
        ValueError: ``amp`` asked for without a GPU.
    """
    if asked == "auto":
        if device.type == "cuda":
            return "amp"
        return "bf16" if cpu_has_bf16() else "fp32"
    if asked == "amp" and device.type != "cuda":
        raise ValueError("precision 'amp' needs a CUDA GPU; use 'bf16', 'fp32' or 'auto'")
    return asked


def memory_format(precision: Precision, device: torch.device) -> torch.memory_format:
    """The tensor layout by the rule of thumb; also that of runs recorded without a layout.

    Measured for VGG-s-bn on a 2-core Xeon with AMX: bf16 10.6 ms per sample in NCHW, 15.5
    channels-last; fp32 16.3 channels-last, 19.2 NCHW. (On a 2-core AMD EPYC with AVX512-BF16
    bf16 channels-last was the fastest: hence :mod:`voke.training.speed`.)
    """
    if device.type == "cpu" and precision == "bf16":
        return torch.contiguous_format
    return torch.channels_last


def autocast(precision: Precision, device: torch.device) -> contextlib.AbstractContextManager:
    """The autocast context of a precision (a no-op for fp32)."""
    if precision == "fp32":
        return contextlib.nullcontext()
    if precision == "bf16":
        return torch.autocast(device.type, dtype=torch.bfloat16)
    dtype = torch.bfloat16 if torch.cuda.is_bf16_supported() else torch.float16
    return torch.autocast("cuda", dtype=dtype)


def grad_scaler(precision: Precision, device: torch.device) -> torch.amp.GradScaler:
    """Gradient scaling for fp16 on a GPU; disabled (a pass-through) otherwise."""
    enabled = precision == "amp" and device.type == "cuda" and not torch.cuda.is_bf16_supported()
    return torch.amp.GradScaler(device.type, enabled=enabled)


def training_step(
    model: nn.Module,
    x: torch.Tensor,
    y: torch.Tensor,
    loss_fn: Callable[[torch.Tensor, torch.Tensor], torch.Tensor],
    optimizer: torch.optim.Optimizer,
    scaler: torch.amp.GradScaler,
    precision: Precision,
    device: torch.device,
) -> torch.Tensor:
    """One optimiser step on a batch: forward under the precision's autocast, scaled backward.

    The training loop, the synthetic pretraining and the precision timing all step this way.

    Args:
        model: the network (or its DDP wrapper), in training mode.
        x: (B, C, S, S) input masks.
        y: (B, D) standardised targets.
        loss_fn: ``loss_fn(outputs, y)`` -> a 0-d loss.
        optimizer: the optimiser of ``model``'s parameters.
        scaler: from :func:`grad_scaler`.
        precision: the autocast precision.
        device: where ``model`` runs.

    Returns:
        The batch's loss, a 0-d tensor.
    """
    with autocast(precision, device):
        loss = loss_fn(model(x), y)
    optimizer.zero_grad(set_to_none=True)
    scaler.scale(loss).backward()
    scaler.step(optimizer)
    scaler.update()
    return loss


def augments(cfg: TrainConfig) -> bool:
    """Whether the recipe asks for any mask-space augmentation."""
    return any((cfg.augment_shift_px, cfg.augment_rotate_deg, cfg.augment_scale, cfg.augment_erase))


def augment_masks(x: torch.Tensor, cfg: TrainConfig) -> torch.Tensor:
    """Randomly shift, rotate, scale and erase each camera's mask of a batch.

    Draws from torch's default generator (which the training loop seeds per epoch, so runs
    stay deterministic and resumable).

    Args:
        x: (B, C, S, S) float masks (0/1), any memory format.
        cfg: the recipe's ``augment_*`` fields.

    Returns:
        (B, C, S, S) augmented masks (still 0/1: nearest-neighbour sampling), contiguous.
    """
    b, c, size, _ = x.shape
    flat = x.reshape(b * c, 1, size, size)
    n = b * c
    if cfg.augment_shift_px and not (cfg.augment_rotate_deg or cfg.augment_scale):
        flat = _shift_masks(flat, cfg.augment_shift_px)  # whole pixels: slices, not resampling
    elif cfg.augment_shift_px or cfg.augment_rotate_deg or cfg.augment_scale:
        angle = torch.deg2rad((torch.rand(n) * 2 - 1) * cfg.augment_rotate_deg)
        scale = 1 + (torch.rand(n) * 2 - 1) * cfg.augment_scale
        shift = (torch.rand(n, 2) * 2 - 1) * cfg.augment_shift_px * 2 / size  # in [-1, 1] units
        cos, sin = torch.cos(angle) / scale, torch.sin(angle) / scale
        theta = torch.stack(
            [
                torch.stack([cos, -sin, shift[:, 0]], dim=1),
                torch.stack([sin, cos, shift[:, 1]], dim=1),
            ],
            dim=1,
        ).to(x.device, x.dtype)
        grid = functional.affine_grid(theta, [n, 1, size, size], align_corners=False)
        flat = functional.grid_sample(
            flat, grid, mode="nearest", padding_mode="zeros", align_corners=False
        )
    else:
        flat = flat.clone()  # the erasing below works in place: keep the caller's batch
    if cfg.augment_erase:
        erase = torch.rand(n) < cfg.augment_erase
        h = (torch.rand(n) * size / 4).long() + 1
        w = (torch.rand(n) * size / 4).long() + 1
        top = (torch.rand(n) * (size - h + 1)).long()
        left = (torch.rand(n) * (size - w + 1)).long()
        for i in torch.nonzero(erase).flatten().tolist():
            flat[i, :, top[i] : top[i] + h[i], left[i] : left[i] + w[i]] = 0.0
    return flat.reshape(b, c, size, size)


def _shift_masks(flat: torch.Tensor, max_shift_px: float) -> torch.Tensor:
    """Shift every mask by a random whole number of pixels, zeros flowing in.

    The shift along each axis is a uniform draw in ``+-max_shift_px`` rounded to the nearest
    pixel, which is what nearest-neighbour resampling of a shifted grid gives; copying slices
    takes about 1 ms per batch of 32 pairs where ``grid_sample`` takes about 40 ms.

    Args:
        flat: (N, 1, S, S) masks.
        max_shift_px: the largest shift in pixels.

    Returns:
        (N, 1, S, S) shifted masks.
    """
    n, _, size, _ = flat.shape
    shift = torch.round((torch.rand(n, 2) * 2 - 1) * max_shift_px).long().tolist()
    out = torch.zeros_like(flat)
    for i, (dx, dy) in enumerate(shift):
        dx, dy = max(-size, min(size, dx)), max(-size, min(size, dy))
        src_x, dst_x = slice(max(0, -dx), size - max(0, dx)), slice(max(0, dx), size - max(0, -dx))
        src_y, dst_y = slice(max(0, -dy), size - max(0, dy)), slice(max(0, dy), size - max(0, -dy))
        out[i, :, dst_y, dst_x] = flat[i, :, src_y, src_x]
    return out
