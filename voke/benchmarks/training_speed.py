"""``voke bench --train``: the cost of one training step in each precision and layout.

A step is what the training loop does per batch: forward under the precision's autocast, the
loss, backward, the optimiser step (:func:`voke.training.speed.training_step`). Inputs are
random binary masks of the recipe's size. The variants are every one this device supports
(:func:`voke.training.speed.supported_variants`), timed in interleaved rounds
(:func:`voke.timing.time_interleaved`), so they see the same background load, and reported as
milliseconds per training sample. ``precision: auto`` makes the same measurement, shorter, at
the start of training and keeps the fastest (:func:`voke.training.speed.choose_variant`);
``auto`` here names the fastest of this longer measurement, and ``auto_choice`` what
``precision: auto``'s own short timing, made first in the same process, picked and how its pick
compares with that fastest in the longer timing.
"""

from __future__ import annotations

import dataclasses

import torch

from voke.config import TrainConfig
from voke.training.speed import CHOICE_ROUNDS, choose_variant, supported_variants, time_variants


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
        ``{"net", "batch_size", "device", "auto": the fastest variant (by median),
        "auto_choice": {"picked", "ms_per_sample": its own timing of every variant,
        "vs_fastest": the pick's median over the fastest's in this timing},
        "variants": {name: {"ms_per_sample": {median, p90, min, repeats}, "precision",
        "layout"}}}``.
    """
    device = torch.device(device)
    variants = supported_variants("auto", device)
    choice = choose_variant(dataclasses.replace(cfg, precision="auto"), device, 9, 2)
    per_sample = time_variants(
        cfg, variants, device, steps=steps, rounds=rounds, warmup=2, progress=progress
    )
    fastest = min(per_sample, key=lambda name: per_sample[name]["median"])
    picked = choice.variant.name
    return {
        "net": cfg.net,
        "batch_size": cfg.batch_size,
        "input_size": cfg.preprocess.output_size,
        "device": device.type,
        "threads": torch.get_num_threads(),
        "auto": fastest,
        "auto_choice": {
            "picked": picked,
            "ms_per_sample": choice.ms_per_sample,
            "vs_fastest": per_sample[picked]["median"] / per_sample[fastest]["median"],
        },
        "variants": {
            v.name: {
                "ms_per_sample": per_sample[v.name],
                "precision": v.precision,
                "layout": v.layout,
            }
            for v in variants
        },
    }


def format_training_bench(result: dict) -> str:
    """The training benchmark as a Markdown table, with each variant's speed-up over the first."""
    names = list(result["variants"])
    choice = result["auto_choice"]
    first = result["variants"][names[0]]["ms_per_sample"]["median"]
    lines = [
        f"training step of {result['net']}, batch {result['batch_size']}, "
        f"{result['input_size']}x{result['input_size']} masks, {result['device']}, "
        f"{result['threads']} threads; fastest here: {result['auto']}",
        f"precision 'auto' (its own {CHOICE_ROUNDS}-step timing, first) picked "
        f"{choice['picked']}: {choice['vs_fastest']:.2f}x the fastest's time here",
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
