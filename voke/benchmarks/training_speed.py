"""``voke bench --train``: the cost of one training step in each precision and layout.

A step is what the training loop does per batch: forward under the precision's autocast, the
loss, backward, the optimiser step. Inputs are random binary masks of the recipe's size. The
variants are timed in interleaved rounds (:func:`voke.bench.time_interleaved`), so they see the
same background load, and reported as milliseconds per training sample.
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from voke.config import TrainConfig
from voke.nets import build_net
from voke.training import recipe

#: (name, precision, layout) of the variants timed on this device.
CPU_VARIANTS = (
    ("fp32 NCHW", "fp32", torch.contiguous_format),
    ("fp32 channels-last", "fp32", torch.channels_last),
    ("bf16 autocast NCHW", "bf16", torch.contiguous_format),
    ("bf16 autocast channels-last", "bf16", torch.channels_last),
)
GPU_VARIANTS = (
    ("fp32 channels-last", "fp32", torch.channels_last),
    ("amp channels-last", "amp", torch.channels_last),
    ("amp NCHW", "amp", torch.contiguous_format),
)


def training_step(
    cfg: TrainConfig,
    precision: recipe.Precision,
    layout: torch.memory_format,
    device: torch.device,
    output_size: int = 9,
) -> Callable[[int], float]:
    """A function doing one training step of a fresh network on one fixed random batch.

    Args:
        cfg: the recipe (network, batch size, input size, loss, learning rate).
        precision: ``fp32``, ``bf16`` or ``amp``.
        layout: the network's and the input's memory format.
        device: where to train.
        output_size: network outputs (9: three key points).

    Returns:
        ``step(i)``, which returns the step's loss.
    """
    torch.manual_seed(0)
    size = cfg.preprocess.output_size
    net = build_net(cfg.net, output_size, cfg.dropout, in_channels=2, input_size=size)
    net.to(device, memory_format=layout).train()
    optimizer = torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    loss_fn = recipe.make_loss(cfg, torch.full((output_size,), 0.05))
    scaler = recipe.grad_scaler(precision, device)
    x = (torch.rand(cfg.batch_size, 2, size, size, device=device) > 0.5).float()
    x = x.contiguous(memory_format=layout)
    y = torch.randn(cfg.batch_size, output_size, device=device)

    def step(_: int) -> float:
        with recipe.autocast(precision, device):
            loss = loss_fn(net(x), y)
        optimizer.zero_grad(set_to_none=True)
        scaler.scale(loss).backward()
        scaler.step(optimizer)
        scaler.update()
        if device.type == "cuda":
            torch.cuda.synchronize()
        return loss.item()

    return step


def bench_training(
    cfg: TrainConfig,
    device: str | torch.device = "cpu",
    steps: int = 10,
    rounds: int = 5,
    progress: bool = False,
) -> dict:
    """Milliseconds per training sample of every variant this device can run.

    Args:
        cfg: the recipe (network, batch size, input size, loss).
        device: ``cpu`` or ``cuda``.
        steps: timed steps per variant (spread over ``rounds`` interleaved rounds).
        rounds: interleaved rounds.
        progress: a progress bar over the rounds.

    Returns:
        ``{"net", "batch_size", "device", "auto": the precision `auto` picks here,
        "variants": {name: {"ms_per_sample": {median, p90, min, repeats}, "precision",
        "layout"}}}``.
    """
    from voke.bench import time_interleaved

    device = torch.device(device)
    variants = GPU_VARIANTS if device.type == "cuda" else CPU_VARIANTS
    steps_fns = {
        name: training_step(cfg, precision, layout, device) for name, precision, layout in variants
    }
    timed = time_interleaved(
        steps_fns, {name: steps for name in steps_fns}, rounds, warmup=2, progress=progress
    )
    per_sample = {
        name: {k: (v / cfg.batch_size if k != "repeats" else v) for k, v in t.items()}
        for name, t in timed.items()
    }
    return {
        "net": cfg.net,
        "batch_size": cfg.batch_size,
        "input_size": cfg.preprocess.output_size,
        "device": device.type,
        "threads": torch.get_num_threads(),
        "auto": recipe.resolve_precision("auto", device),
        "variants": {
            name: {
                "ms_per_sample": per_sample[name],
                "precision": precision,
                "layout": "NCHW" if layout == torch.contiguous_format else "channels-last",
            }
            for name, precision, layout in variants
        },
    }


def format_training_bench(result: dict) -> str:
    """The training benchmark as a Markdown table, with each variant's speed-up over the first."""
    names = list(result["variants"])
    first = result["variants"][names[0]]["ms_per_sample"]["median"]
    lines = [
        f"training step of {result['net']}, batch {result['batch_size']}, "
        f"{result['input_size']}x{result['input_size']} masks, {result['device']}, "
        f"{result['threads']} threads; precision 'auto' picks {result['auto']} here",
        "",
        "| variant | ms per sample, median (p90) | speed-up |",
        "| --- | --- | --- |",
    ]
    for name in names:
        t = result["variants"][name]["ms_per_sample"]
        lines.append(
            f"| {name} | {t['median']:.2f} ({t['p90']:.2f}) | {first / t['median']:.2f}x |"
        )
    return "\n".join(lines) + "\n"
