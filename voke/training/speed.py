"""The training step's precision and memory layout, chosen by timing them (``precision: auto``).

Which variant is fastest depends on the CPU, not only on whether it has bf16 hardware: on a
2-core Xeon with AMX bf16 autocast in NCHW was fastest, on a 2-core AMD EPYC with AVX512-BF16
bf16 in channels-last. So at the start of training :func:`choose_variant` times a few steps of
every variant the hardware supports (:func:`supported_variants`: fp32 and, on CPUs with bf16
hardware, bf16 autocast, each in NCHW and channels-last; on GPUs mixed precision and fp32) on
the run's own network and batch size, in interleaved rounds so that every variant sees the same
background load, and keeps the fastest. That takes seconds (about 20 steps) and is done once per
process and recipe shape; the run records the pick and the timings in ``run.yaml``, and
``--resume`` keeps the recorded pick, so a resumed run repeats the uninterrupted one.

A training step is what the loop does per batch: forward under the precision's autocast, the
loss, backward, the optimiser step (:func:`training_step`, also what ``voke bench --train``
times).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import torch

from voke.config import TrainConfig
from voke.nets import build_net
from voke.timing import time_interleaved
from voke.training import recipe

#: Interleaved rounds of :func:`choose_variant`, one step per variant and round (after one
#: warm-up step each).
CHOICE_ROUNDS = 4


@dataclass(frozen=True)
class StepVariant:
    """One way to run the training step.

    Attributes:
        name: ``"<precision> <layout>"``, e.g. ``bf16 channels-last``.
        precision: ``fp32``, ``bf16`` (CPU autocast) or ``amp`` (CUDA autocast).
        layout: ``NCHW`` or ``channels-last``.
    """

    name: str
    precision: recipe.Precision
    layout: str

    @property
    def memory_format(self) -> torch.memory_format:
        """The torch memory format of :attr:`layout`."""
        return memory_format_of(self.layout)


@dataclass(frozen=True)
class VariantChoice:
    """The variant a run trains with, and what choosing it measured.

    Attributes:
        variant: the pick.
        ms_per_sample: median milliseconds per training sample of every variant timed
            (empty when only one variant was possible).
        measured: whether the pick was timed (False: the only candidate).
    """

    variant: StepVariant
    ms_per_sample: dict[str, float]
    measured: bool


LAYOUTS = ("NCHW", "channels-last")


def memory_format_of(layout: str) -> torch.memory_format:
    """``NCHW`` -> ``torch.contiguous_format``, ``channels-last`` -> ``torch.channels_last``."""
    if layout not in LAYOUTS:
        raise ValueError(f"unknown layout {layout!r}; expected one of {LAYOUTS}")
    return torch.contiguous_format if layout == "NCHW" else torch.channels_last


def supported_variants(asked: str, device: torch.device) -> list[StepVariant]:
    """The variants a recipe's ``precision`` allows on ``device``, every layout each.

    Args:
        asked: ``auto``, ``fp32``, ``bf16`` or ``amp``.
        device: the training device.

    Returns:
        The candidates, fp32 first.

    Raises:
        ValueError: ``amp`` asked for without a GPU.
    """
    if asked == "amp" and device.type != "cuda":
        raise ValueError("precision 'amp' needs a CUDA GPU; use 'bf16', 'fp32' or 'auto'")
    if asked != "auto":
        precisions = [asked]
    elif device.type == "cuda":
        precisions = ["fp32", "amp"]
    else:
        precisions = ["fp32", "bf16"] if recipe.cpu_has_bf16() else ["fp32"]
    return [StepVariant(f"{p} {layout}", p, layout) for p in precisions for layout in LAYOUTS]


def training_step(
    cfg: TrainConfig,
    precision: recipe.Precision,
    layout: torch.memory_format,
    device: torch.device,
    output_size: int = 9,
    in_channels: int = 2,
    batch_size: int | None = None,
) -> Callable[[int], float]:
    """A function doing one training step of a fresh network on one fixed random batch.

    Args:
        cfg: the recipe (network, batch size, input size, loss, learning rate).
        precision: ``fp32``, ``bf16`` or ``amp``.
        layout: the network's and the input's memory format.
        device: where to train.
        output_size: network outputs (9: three key points).
        in_channels: cameras.
        batch_size: samples per step (default: the recipe's).

    Returns:
        ``step(i)``, which returns the step's loss.
    """
    torch.manual_seed(0)
    size = cfg.preprocess.output_size
    batch = batch_size or cfg.batch_size
    net = build_net(cfg.net, output_size, cfg.dropout, in_channels=in_channels, input_size=size)
    net.to(device, memory_format=layout).train()
    optimizer = torch.optim.AdamW(  # fused, as the training loop's
        net.parameters(),
        lr=cfg.lr,
        weight_decay=cfg.weight_decay,
        fused=device.type in ("cpu", "cuda"),
    )
    loss_fn = recipe.make_loss(cfg, torch.full((output_size,), 0.05))
    scaler = recipe.grad_scaler(precision, device)
    x = (torch.rand(batch, in_channels, size, size, device=device) > 0.5).float()
    x = x.contiguous(memory_format=layout)
    y = torch.randn(batch, output_size, device=device)

    def step(_: int) -> float:
        loss = recipe.training_step(net, x, y, loss_fn, optimizer, scaler, precision, device)
        if device.type == "cuda":
            torch.cuda.synchronize()
        return loss.item()

    return step


def time_variants(
    cfg: TrainConfig,
    variants: Sequence[StepVariant],
    device: torch.device,
    *,
    steps: int,
    rounds: int,
    warmup: int,
    output_size: int = 9,
    in_channels: int = 2,
    batch_size: int | None = None,
    progress: bool = False,
) -> dict[str, dict]:
    """Milliseconds per training sample of each variant, timed in interleaved rounds.

    Returns:
        ``{variant name: {"median", "p90", "min", "repeats"}}``, per sample.
    """
    batch = batch_size or cfg.batch_size
    step_fns = {
        v.name: training_step(
            cfg, v.precision, v.memory_format, device, output_size, in_channels, batch
        )
        for v in variants
    }
    timed = time_interleaved(
        step_fns, {name: steps for name in step_fns}, rounds, warmup=warmup, progress=progress
    )
    return {
        name: {k: (v / batch if k != "repeats" else v) for k, v in t.items()}
        for name, t in timed.items()
    }


#: Picks made in this process, by recipe shape and device (a second run of the same shape,
#: e.g. a test that trains twice, trains the same way).
_CHOSEN: dict[tuple, VariantChoice] = {}


def choose_variant(
    cfg: TrainConfig,
    device: torch.device,
    output_size: int,
    in_channels: int,
    batch_size: int | None = None,
) -> VariantChoice:
    """The fastest training step variant that ``cfg.precision`` allows here.

    Times :data:`CHOICE_ROUNDS` steps of every candidate (one warm-up step each, then one step
    per variant and round) on a fresh copy of the recipe's network; with a single candidate
    nothing is timed. The pick is remembered for the rest of the process.

    Args:
        cfg: the recipe (network, precision, batch size, input size, loss).
        device: the training device.
        output_size: network outputs.
        in_channels: cameras.
        batch_size: samples per step of this process (default: the recipe's).

    Returns:
        The pick with every candidate's median milliseconds per sample.
    """
    key = (
        cfg.net,
        cfg.precision,
        batch_size or cfg.batch_size,
        cfg.preprocess.output_size,
        cfg.dropout,
        cfg.loss,
        output_size,
        in_channels,
        str(device),
        torch.get_num_threads(),
    )
    if key in _CHOSEN:
        return _CHOSEN[key]
    variants = supported_variants(cfg.precision, device)
    if len(variants) == 1:
        choice = VariantChoice(variants[0], {}, measured=False)
    else:
        timed = time_variants(
            cfg,
            variants,
            device,
            steps=CHOICE_ROUNDS,
            rounds=CHOICE_ROUNDS,
            warmup=1,
            output_size=output_size,
            in_channels=in_channels,
            batch_size=batch_size,
        )
        medians = {name: t["median"] for name, t in timed.items()}
        fastest = min(variants, key=lambda v: medians[v.name])
        choice = VariantChoice(fastest, medians, measured=True)
    _CHOSEN[key] = choice
    return choice


def recorded_variant(meta: dict, device: torch.device) -> StepVariant:
    """The variant a run's ``run.yaml`` (``meta``) records, to resume it the same way.

    Runs recorded before layouts were measured (no ``layout``) trained in the layout of
    :func:`voke.training.recipe.memory_format`.
    """
    precision = meta.get("precision", "fp32")
    layout = meta.get("layout")
    if layout is None:
        rule = recipe.memory_format(precision, device)
        layout = "NCHW" if rule == torch.contiguous_format else "channels-last"
    memory_format_of(layout)  # checks the layout
    return StepVariant(f"{precision} {layout}", precision, layout)


__all__ = [
    "CHOICE_ROUNDS",
    "LAYOUTS",
    "StepVariant",
    "VariantChoice",
    "choose_variant",
    "memory_format_of",
    "supported_variants",
    "time_variants",
    "recorded_variant",
    "training_step",
]
