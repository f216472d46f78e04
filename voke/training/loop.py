"""The training loop: one process, or several under torchrun with DistributedDataParallel.

Determinism: the weights come from ``seed``; the batch order of epoch e is a permutation drawn
from ``(seed, e)``, and torch's generator (dropout) is reseeded from ``(seed, e, rank)`` at the
start of every epoch. So a run resumed from its last checkpoint (weights, optimizer and
scheduler state, epoch, early-stopping state) repeats exactly what the uninterrupted run would
have done: the random state at an epoch start is a function of the epoch, not of the history.
On the CPU ``torch.use_deterministic_algorithms(True)`` is on.

Distributed: ``torchrun --nproc-per-node N -m voke train ...`` starts N processes; each takes
every N-th frame of every batch (``batch_size`` is the global batch), gradients are averaged by
DDP, validation sums are all-reduced, and rank 0 writes the run folder. The backend is NCCL on
GPUs and gloo on the CPU.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
import yaml
from torch import nn

from voke.config import (
    RigConfig,
    TrainConfig,
    check_config,
    config_to_dict,
    dump_config,
    load_config,
    load_rig,
)
from voke.data.dataset import Dataset, read_dataset
from voke.io import atomic_torch_save, atomic_write_text
from voke.nets import build_net, count_parameters
from voke.preprocess import rig_backgrounds, rig_crops
from voke.progress import progress_bar
from voke.shapes.points import keypoint_errors_m
from voke.training import novelty, recipe, speed, synthetic
from voke.training.masks import load_or_compute_masks, unpack_masks
from voke.training.run import (
    RUN_FORMAT,
    check_dataset_fits_run,
    load_checkpoint,
    load_weights,
    read_run_meta,
    rig_with_run_files,
    write_json,
)
from voke.training.splits import recipe_split, split_indices
from voke.training.targets import TargetCodec, raw_targets, target_names, tip_index

METRIC_COLUMNS = (
    "epoch",
    "lr",
    "train_loss",
    "val_loss",
    "val_tip_error_mm",
    "val_tip_error_max_mm",
    "epoch_time_s",
    "elapsed_s",
    "planned_epochs",
    "lr_last",
)
#: TrainConfig fields that ``--resume`` may change (to extend or shorten the run).
RESUMABLE_CHANGES = ("max_epochs", "time_budget_min", "early_stopping_patience")


@dataclass(frozen=True)
class TrainResult:
    """What a finished (or stopped) training did.

    Attributes:
        run_dir: the run folder.
        epochs: epochs done in total.
        best_epoch: epoch with the lowest validation loss (1-based; 0 when none).
        best_val_loss: that loss (standardised units), or NaN.
        stop_reason: ``max_epochs``, ``early_stopping`` or ``time_budget``.
        elapsed_s: training time over all sessions, seconds.
        history: one dict per epoch with :data:`METRIC_COLUMNS`.
    """

    run_dir: Path
    epochs: int
    best_epoch: int
    best_val_loss: float
    stop_reason: str
    elapsed_s: float
    history: list[dict]


@dataclass(frozen=True)
class _Dist:
    rank: int
    world: int
    device: torch.device

    @property
    def main(self) -> bool:
        return self.rank == 0


def _setup_distributed() -> _Dist:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1 and not dist.is_initialized():
        dist.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
    rank = dist.get_rank() if world > 1 else 0
    if torch.cuda.is_available():
        local = int(os.environ.get("LOCAL_RANK", "0"))
        torch.cuda.set_device(local)
        device = torch.device("cuda", local)
    else:
        device = torch.device("cpu")
        local_world = int(os.environ.get("LOCAL_WORLD_SIZE", str(world)))
        if local_world > 1:
            torch.set_num_threads(max(1, (os.cpu_count() or 1) // local_world))
    return _Dist(rank, world, device)


def _all_reduce(values: Sequence[float], d: _Dist) -> np.ndarray:
    t = torch.tensor(list(values), dtype=torch.float64, device=d.device)
    if d.world > 1:
        dist.all_reduce(t)
    return t.cpu().numpy()


def _broadcast_int(value: int, d: _Dist) -> int:
    """Rank 0's ``value`` on every rank."""
    t = torch.tensor([float(value)], device=d.device)
    if d.world > 1:
        dist.broadcast(t, src=0)
    return int(t.item())


def _step_variant(cfg: TrainConfig, out: Path, resume: bool, outputs: int, cameras: int, d: _Dist):
    """The training step's precision and layout: the run's recorded ones when resuming.

    Otherwise the fastest of a few timed steps of each variant (:mod:`voke.training.speed`),
    every rank timing its share of the batch and taking rank 0's pick.
    """
    if resume:
        recorded = speed.recorded_variant(read_run_meta(out), d.device)
        return speed.VariantChoice(recorded, {}, measured=False)
    choice = speed.choose_variant(cfg, d.device, outputs, cameras, cfg.batch_size // d.world)
    candidates = speed.supported_variants(cfg.precision, d.device)
    picked = _broadcast_int(candidates.index(choice.variant), d)
    return speed.VariantChoice(candidates[picked], choice.ms_per_sample, choice.measured)


def _barrier(d: _Dist) -> None:
    if d.world > 1:
        dist.barrier()


def _epoch_seed(seed: int, epoch: int, rank: int = 0) -> int:
    return int(np.random.SeedSequence([seed, epoch, rank]).generate_state(1)[0])


def _batches(train_idx: np.ndarray, batch_size: int, seed: int, epoch: int) -> list[np.ndarray]:
    """The epoch's batches (global) of training frame indices, in a seeded random order."""
    order = np.random.default_rng([seed, epoch]).permutation(train_idx)
    return [order[i : i + batch_size] for i in range(0, len(order), batch_size)]


def _to_input(
    packed: np.ndarray,
    size: int,
    device: torch.device,
    layout: torch.memory_format = torch.channels_last,
) -> torch.Tensor:
    """Packed masks (B, C, S, S/8) -> float input (B, C, S, S) in the network's layout."""
    x = torch.from_numpy(unpack_masks(packed, size)).to(device=device, dtype=torch.float32)
    return x.contiguous(memory_format=layout)


def _prepare_run_dir(out: Path, resume: bool) -> None:
    """Check that ``out`` can be started (empty or new) or resumed (has ``last.pt``).

    A run killed before its first epoch ended (run files, no ``last.pt``) is neither, and the
    message says to delete it.
    """
    started = (out / "run.yaml").is_file() and not (out / "last.pt").is_file()
    if started:
        raise ValueError(
            f"{out}: this run was stopped before its first epoch ended (it has no last.pt), so "
            f"it cannot be resumed; delete the folder (rm -r {out}) and train again without "
            "--resume, or choose a new --out"
        )
    if resume:
        if not (out / "last.pt").is_file():
            raise FileNotFoundError(
                f"{out / 'last.pt'}: not found; nothing to resume (start without --resume)"
            )
    elif out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise ValueError(
            f"{out}: already exists and is not empty; choose a new --out or add --resume"
        )


def check_resume_config(saved: TrainConfig, asked: TrainConfig) -> None:
    """Raise ValueError when ``asked`` differs from the run's config.

    Only changes within :data:`RESUMABLE_CHANGES` are allowed.
    """
    a, b = config_to_dict(saved), config_to_dict(asked)
    changed = sorted(k for k in a if a[k] != b[k] and k not in RESUMABLE_CHANGES)
    if changed:
        raise ValueError(
            f"--resume: the config differs from the run's train.yaml in {changed}; only "
            f"{list(RESUMABLE_CHANGES)} may change when resuming"
        )


def _write_metrics(path: Path, history: list[dict]) -> None:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=METRIC_COLUMNS, lineterminator="\n")
    writer.writeheader()
    for row in history:
        writer.writerow({k: row.get(k, "") for k in METRIC_COLUMNS})  # older runs: fewer
    atomic_write_text(path, buf.getvalue())


def _write_run_files(
    out: Path,
    dataset: Dataset,
    cfg: TrainConfig,
    rig: RigConfig | None,
    codec: TargetCodec,
    splits: dict[str, np.ndarray],
    net: nn.Module,
    d: _Dist,
    choice: speed.VariantChoice,
) -> None:
    out.mkdir(parents=True, exist_ok=True)
    meta = {
        "format": RUN_FORMAT,
        "dataset": str(dataset.root.resolve()),
        "dataset_name": dataset.meta.name,
        "cameras": list(dataset.meta.cameras),
        "net": cfg.net,
        "output_size": codec.size,
        "target": cfg.target,
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "torch": str(torch.__version__),
        "world_size": d.world,
        "device": d.device.type,
        "precision": choice.variant.precision,
        "layout": choice.variant.layout,
        "precision_choice": {
            "measured": choice.measured,
            "ms_per_sample": {k: round(v, 3) for k, v in choice.ms_per_sample.items()},
        },
    }
    atomic_write_text(out / "run.yaml", yaml.safe_dump(meta, sort_keys=False))
    dump_config(cfg, out / "train.yaml")
    dump_config(cfg.preprocess, out / "preprocess.yaml")
    dump_config(dataset.meta.robot, out / "robot.yaml")
    if rig is not None:
        dump_config(rig_with_run_files(rig, out), out / "rig.yaml")
    network = {
        "name": cfg.net,
        "output_size": codec.size,
        "dropout": cfg.dropout,
        "in_channels": len(dataset.meta.cameras),
        "parameters": count_parameters(net),
    }
    atomic_write_text(out / "network.yaml", yaml.safe_dump(network, sort_keys=False))
    write_json(
        out / "targets.json",
        {**codec.to_dict(), "names": target_names(cfg.target, dataset.meta.robot)},
    )
    write_json(out / "splits.json", {k: dataset.frame[v].tolist() for k, v in splits.items()})


def _replan(
    plan: recipe.EpochPlan,
    epochs: int,
    optimizer: torch.optim.Optimizer,
    scheduler: torch.optim.lr_scheduler.LambdaLR,
) -> None:
    """Plan ``epochs`` from the scheduler's step on, and set the learning rate the plan gives."""
    plan.replan(epochs, scheduler.last_epoch)
    for group, base, factor in zip(
        optimizer.param_groups, scheduler.base_lrs, scheduler.lr_lambdas
    ):
        group["lr"] = base * factor(scheduler.last_epoch)


def _record_epochs(out: Path, planned: int, done: int) -> None:
    """Keep the planned and the finished epochs in ``run.yaml`` (``epochs_planned``, ``epochs_done``)."""
    meta = yaml.safe_load((out / "run.yaml").read_text())
    meta.update(epochs_planned=planned, epochs_done=done)
    atomic_write_text(out / "run.yaml", yaml.safe_dump(meta, sort_keys=False))


def _usable_splits(
    dataset: Dataset, cfg: TrainConfig, targets: np.ndarray
) -> dict[str, np.ndarray]:
    """Split indices, without frames whose targets are incomplete (missing or not finite).

    The main process prints how many frames that leaves out.
    """
    split = recipe_split(dataset.time_s, dataset.split, cfg)
    complete = np.isfinite(targets).all(axis=1)
    dropped = int((~complete).sum())
    if dropped and int(os.environ.get("RANK", "0")) == 0:
        print(
            f"note: {dropped} of {len(complete)} frames of {dataset.root} have missing or "
            "non-finite ground truth and are left out of training, validation and test",
            flush=True,
        )
    return {k: v[complete[v]] for k, v in split_indices(split).items()}


@torch.no_grad()
def _validate(
    net: nn.Module,
    packed: np.ndarray,
    encoded: np.ndarray,
    truth_kp: np.ndarray,
    val_idx: np.ndarray,
    codec: TargetCodec,
    dataset: Dataset,
    cfg: TrainConfig,
    loss_fn: recipe.LossFn,
    d: _Dist,
) -> tuple[float, float, float]:
    """(validation loss, mean tip error mm, max tip error mm) over all ranks' shards."""
    mine = val_idx[d.rank :: d.world]
    net.eval()
    loss_sum, tip_sum, tip_max, count = 0.0, 0.0, 0.0, 0
    tip = tip_index(dataset.meta.robot)
    size = cfg.preprocess.output_size
    for start in range(0, len(mine), 128):
        idx = mine[start : start + 128]
        out = net(_to_input(packed[idx], size, d.device)).cpu()
        y = torch.from_numpy(encoded[idx])
        loss_sum += loss_fn(out, y).item() * len(idx)
        pred = codec.keypoints(out.numpy(), dataset.meta.robot)
        err = keypoint_errors_m(pred[:, tip], truth_kp[idx, tip]) * 1000
        tip_sum += float(np.nansum(err))
        tip_max = max(tip_max, float(np.nanmax(err, initial=0.0)))
        count += int(np.isfinite(err).sum())
    loss_total, tip_total, n = _all_reduce([loss_sum, tip_sum, count], d)
    if d.world > 1:
        t = torch.tensor([tip_max], dtype=torch.float64, device=d.device)
        dist.all_reduce(t, op=dist.ReduceOp.MAX)
        tip_max = t.item()
    return float(loss_total / len(val_idx)), float(tip_total / max(n, 1)), float(tip_max)


def train(
    dataset_root: str | os.PathLike,
    cfg: TrainConfig,
    out: str | os.PathLike,
    rig: RigConfig | None = None,
    resume: bool = False,
    cache_dir: str | os.PathLike | None = None,
    progress: bool = True,
    on_epoch: Callable[[dict], None] | None = None,
    camera_poses: dict[str, np.ndarray] | None = None,
) -> TrainResult:
    """Train a network on a dataset and write the run folder (see :mod:`voke.training.run`).

    Args:
        dataset_root: a VOKE dataset (format v1).
        cfg: the recipe. With ``resume`` it must equal the run's train.yaml except for
            :data:`RESUMABLE_CHANGES`.
        out: the run folder: new (or empty), or an existing run with ``resume``.
        rig: cameras with crop boxes (default: the dataset's rig; with ``resume``: the run's).
        resume: continue the run in ``out`` from its last finished epoch.
        cache_dir: where masks are cached (default ``DATASET/.cache``).
        progress: show progress bars (rank 0 only).
        on_epoch: called on rank 0 after each finished epoch with its metrics row (the keys
            of :data:`METRIC_COLUMNS`, plus ``max_epochs``), e.g. to report progress in a UI.
        camera_poses: the cameras' measured poses ``{camera: T_base_cam (4, 4)}`` (a
            ``voke-align save`` reference's, :func:`voke.refine.reference_poses`) for the
            synthetic pretraining's masks and the novelty flag's refits; the simulated rig's
            ``sim_pose``s without them.

    Returns:
        What was done; the weights are in ``out/best.pt`` and ``out/last.pt``.
    """
    out = Path(out)
    d = _setup_distributed()
    if d.main:
        _prepare_run_dir(out, resume)
    _barrier(d)
    dataset = read_dataset(dataset_root)
    if resume:
        check_resume_config(load_config(out / "train.yaml", TrainConfig), cfg)
        check_dataset_fits_run(out, dataset)
        rig = load_rig(out / "rig.yaml") if (out / "rig.yaml").is_file() else None
    elif rig is None:
        rig = dataset.meta.rig
    if cfg.batch_size < d.world:
        raise ValueError(f"batch_size {cfg.batch_size} is smaller than the {d.world} processes")
    use_cpu_determinism = d.device.type == "cpu"
    torch.use_deterministic_algorithms(use_cpu_determinism)

    crops = rig_crops(rig, dataset.meta.cameras)
    backgrounds = rig_backgrounds(rig, dataset.meta.cameras)
    if cfg.pretrain == "synthetic" and not resume:  # a camera without a pose stops here
        synthetic.pretrain_cameras(rig, dataset.meta.cameras, camera_poses)
    if d.main:
        packed = load_or_compute_masks(
            dataset, cfg.preprocess, crops, cache_dir, progress, backgrounds=backgrounds
        )
    _barrier(d)
    if not d.main:
        packed = load_or_compute_masks(
            dataset, cfg.preprocess, crops, cache_dir, False, backgrounds=backgrounds
        )

    targets = raw_targets(cfg.target, dataset.keypoints, dataset.pcc)
    splits = _usable_splits(dataset, cfg, targets)
    if len(splits["train"]) == 0:
        raise ValueError(f"{dataset.root}: no training frame with complete ground truth")
    if resume:
        codec = TargetCodec.from_dict(json.loads((out / "targets.json").read_text()))
    else:
        codec = TargetCodec.fit(cfg.target, targets[splits["train"]])
    # frames with incomplete targets are in no split; zeros keep their encoding finite
    encoded = codec.encode(np.nan_to_num(targets, nan=0.0, posinf=0.0, neginf=0.0))

    torch.manual_seed(cfg.seed)
    net = build_net(
        cfg.net,
        codec.size,
        cfg.dropout,
        in_channels=len(dataset.meta.cameras),
        input_size=cfg.preprocess.output_size,
    )
    choice = _step_variant(cfg, out, resume, codec.size, len(dataset.meta.cameras), d)
    precision, layout = choice.variant.precision, choice.variant.memory_format
    net.to(d.device, memory_format=layout)
    pretrained = None
    if cfg.pretrain == "synthetic" and not resume:  # every rank the same (seeded) weights
        pretrained = synthetic.pretrain_for_run(
            net,
            cfg,
            codec,
            dataset,
            rig,
            packed,
            splits["train"],
            d.device,
            progress and d.main,
            poses=camera_poses,
        )
    steps_per_epoch = len(_batches(splits["train"], cfg.batch_size, cfg.seed, 1))
    # the fused AdamW step takes 7 ms per step for VGG-s-bn on 2 CPU cores, the default 25-45 ms
    optimizer = torch.optim.AdamW(
        net.parameters(),
        lr=cfg.lr,
        weight_decay=cfg.weight_decay,
        fused=d.device.type in ("cpu", "cuda"),
    )
    # re-planned before every epoch with a budget
    plan = recipe.EpochPlan(cfg.max_epochs, steps_per_epoch, cfg.warmup_epochs * steps_per_epoch)
    scheduler = torch.optim.lr_scheduler.LambdaLR(
        optimizer, recipe.lr_factor(cfg, steps_per_epoch, plan)
    )
    scaler = recipe.grad_scaler(precision, d.device)
    average = recipe.WeightAverage(net, cfg.ema_epochs, steps_per_epoch) if cfg.ema_epochs else None
    kept = average.network if average else net  # what is validated and saved as best.pt
    state = {"epoch": 0, "best_val_loss": math.inf, "best_epoch": 0, "bad_epochs": 0}
    history: list[dict] = []
    elapsed_before = 0.0
    if resume:
        ckpt = load_checkpoint(out / "last.pt", d.device)
        load_weights(net, ckpt["model"], out / "last.pt", cfg.net)
        optimizer.load_state_dict(ckpt["optimizer"])
        scheduler.load_state_dict(ckpt["scheduler"])
        if ckpt.get("scaler"):
            scaler.load_state_dict(ckpt["scaler"])
        if average is not None:
            average.model.load_state_dict(ckpt["average"])
        state = ckpt["state"]
        if "plan" in state:  # a budget run's re-planned schedule
            plan.load_state_dict(state["plan"])
        history = ckpt["history"]
        elapsed_before = ckpt["elapsed_s"]
    if d.main:
        if resume:
            dump_config(cfg, out / "train.yaml")
        else:
            _write_run_files(out, dataset, cfg, rig, codec, splits, net, d, choice)
        if pretrained is not None:
            write_json(out / "pretrain.json", pretrained.to_dict())
    model = nn.parallel.DistributedDataParallel(net) if d.world > 1 else net

    loss_fn = recipe.make_loss(cfg, torch.from_numpy(codec.std))
    augment = recipe.augments(cfg)
    size = cfg.preprocess.output_size
    start_time = time.perf_counter()
    budgeted = cfg.time_budget_min is not None
    validation_s = 0.0  # the last epoch's validation time (the mid-epoch plan counts it)
    stop_reason = "max_epochs"
    for epoch in range(state["epoch"] + 1, cfg.max_epochs + 1):
        elapsed = elapsed_before + time.perf_counter() - start_time
        # the epochs that fit the budget; the cosine schedule ends with the last of them
        planned = recipe.plan_epochs(cfg, epoch - 1, elapsed, [r["epoch_time_s"] for r in history])
        if budgeted and plan.progress(scheduler.last_epoch) >= 1.0:
            planned = epoch - 1  # the decay ended (planned during the last epoch): stop
        _replan(plan, _broadcast_int(planned, d), optimizer, scheduler)
        if plan.epochs < epoch:
            stop_reason = "time_budget"
            break
        epoch_start = time.perf_counter()
        torch.manual_seed(_epoch_seed(cfg.seed, epoch, d.rank))
        model.train()
        batches = _batches(splits["train"], cfg.batch_size, cfg.seed, epoch)
        shards = [np.array_split(b, d.world)[d.rank] for b in batches]
        shards = [s for s, b in zip(shards, batches) if len(b) >= d.world]
        bar = progress_bar(
            shards,
            desc=f"epoch {epoch}/{plan.epochs}",
            unit="batch",
            disable=not (progress and d.main),
            leave=True,
        )
        loss_sum, loss_count = 0.0, 0
        lr = optimizer.param_groups[0]["lr"]  # at the epoch's first step
        for step, idx in enumerate(bar):
            if budgeted and step:  # a slower machine shortens the plan within the epoch
                now = time.perf_counter()
                planned = recipe.plan_epochs_midway(
                    cfg,
                    epoch,
                    (step, len(shards)),
                    elapsed_before + now - start_time,
                    (now - epoch_start) / step,
                    validation_s,
                )
                _replan(plan, _broadcast_int(planned, d), optimizer, scheduler)
            x = _to_input(packed[idx], size, d.device, layout)
            if augment:
                x = recipe.augment_masks(x, cfg).contiguous(memory_format=layout)
            y = torch.from_numpy(encoded[idx]).to(d.device)
            lr_last = optimizer.param_groups[0]["lr"]
            loss = recipe.training_step(
                model, x, y, loss_fn, optimizer, scaler, precision, d.device
            )
            scheduler.step()
            if average is not None:
                average.update(net)
            loss_sum += loss.item() * len(idx)
            loss_count += len(idx)
            bar.set_postfix(loss=f"{loss_sum / loss_count:.4f}")
        total, count = _all_reduce([loss_sum, loss_count], d)
        train_loss = float(total / max(count, 1))
        validation_start = time.perf_counter()
        if len(splits["val"]):
            val_loss, tip_mm, tip_max_mm = _validate(
                kept,
                packed,
                encoded,
                dataset.keypoints,
                splits["val"],
                codec,
                dataset,
                cfg,
                loss_fn,
                d,
            )
        else:
            val_loss, tip_mm, tip_max_mm = train_loss, math.nan, math.nan
        bar.set_postfix(loss=f"{train_loss:.4f}", val_tip_mm=f"{tip_mm:.2f}")
        bar.close()
        epoch_s = time.perf_counter() - epoch_start
        validation_s = time.perf_counter() - validation_start
        row = {
            "epoch": epoch,
            "lr": float(lr),
            "train_loss": float(train_loss),
            "val_loss": float(val_loss),
            "val_tip_error_mm": float(tip_mm),
            "val_tip_error_max_mm": float(tip_max_mm),
            "epoch_time_s": round(epoch_s, 3),
            "elapsed_s": round(elapsed_before + time.perf_counter() - start_time, 3),
            "planned_epochs": plan.epochs,
            "lr_last": float(lr_last),
        }
        history.append(row)
        improved = val_loss < state["best_val_loss"]
        if improved:
            state.update(best_val_loss=val_loss, best_epoch=epoch, bad_epochs=0)
        else:
            state["bad_epochs"] += 1
        state["epoch"] = epoch
        state["plan"] = plan.state_dict()  # as planned during the epoch, for --resume
        if d.main:
            if improved:
                atomic_torch_save({"model": kept.state_dict(), "epoch": epoch}, out / "best.pt")
            _write_checkpoint(
                out,
                net,
                optimizer,
                scheduler,
                scaler=scaler,
                average=average,
                state=state,
                history=history,
                elapsed_s=row["elapsed_s"],
            )
            _write_metrics(out / "metrics.csv", history)
            if on_epoch is not None:
                on_epoch({**row, "max_epochs": cfg.max_epochs})
            _record_epochs(out, plan.epochs, epoch)
        _barrier(d)
        patience = cfg.early_stopping_patience
        if patience and state["bad_epochs"] >= patience:
            stop_reason = "early_stopping"
            break
    elapsed_total = elapsed_before + time.perf_counter() - start_time
    if d.main and state["best_epoch"]:  # the run's training poses and novelty threshold
        novelty.write_run_novelty(
            out, dataset.keypoints, dataset.frame, packed, splits, camera_poses
        )
    if d.world > 1:
        dist.destroy_process_group()
    return TrainResult(
        out,
        state["epoch"],
        state["best_epoch"],
        state["best_val_loss"],
        stop_reason,
        elapsed_total,
        history,
    )


def _write_checkpoint(
    out: Path,
    net: nn.Module,
    optimizer: torch.optim.Optimizer,
    scheduler: torch.optim.lr_scheduler.LRScheduler,
    *,
    scaler: torch.amp.GradScaler,
    average: recipe.WeightAverage | None,
    state: dict,
    history: list[dict],
    elapsed_s: float,
) -> None:
    atomic_torch_save(
        {
            "model": net.state_dict(),
            "optimizer": optimizer.state_dict(),
            "scheduler": scheduler.state_dict(),
            "scaler": scaler.state_dict(),
            "average": average.model.state_dict() if average is not None else None,
            "state": dict(state),
            "history": list(history),
            "elapsed_s": elapsed_s,
        },
        out / "last.pt",
    )


def train_inputs(
    out: str | os.PathLike,
    *,
    resume: bool = False,
    config: str | os.PathLike | None = None,
    dataset: str | os.PathLike | None = None,
    rig: str | os.PathLike | None = None,
) -> tuple[TrainConfig, str | os.PathLike, RigConfig | None]:
    """The recipe, dataset and rig of ``voke train``, with the defaults of a new or resumed run.

    A new run needs ``dataset``; its recipe is ``config`` (default: :class:`TrainConfig`'s
    defaults). A resumed run keeps its crop boxes (no ``rig``) and defaults to its own
    ``train.yaml`` and dataset (``run.yaml``).

    Args:
        out: the run folder.
        resume: continue the run in ``out``.
        config: a training config file or built-in name.
        dataset: the dataset folder.
        rig: a rig config whose crop boxes replace the dataset's (new runs only).

    Returns:
        (recipe, dataset folder, rig or None).

    Raises:
        ValueError: a missing or contradicting option, or an invalid file.
    """
    if resume:
        if rig:
            raise ValueError("--rig cannot change a run's crop boxes; --resume keeps the run's")
        meta = read_run_meta(out)
        cfg = load_config(config or Path(out) / "train.yaml", TrainConfig)
        return cfg, dataset or meta["dataset"], None
    if not dataset:
        raise ValueError("--dataset is required (except with --resume)")
    cfg = TrainConfig() if config is None else load_config(config, TrainConfig)
    return cfg, dataset, load_rig(rig) if rig else None


def apply_overrides(
    cfg: TrainConfig,
    epochs: int | None = None,
    batch_size: int | None = None,
    time_budget_min: float | None = None,
) -> TrainConfig:
    """``cfg`` with the command line's ``--epochs``, ``--batch-size``, ``--time-budget-min``."""
    changes = {}
    if epochs is not None:
        changes["max_epochs"] = epochs
    if batch_size is not None:
        changes["batch_size"] = batch_size
    if time_budget_min is not None:
        changes["time_budget_min"] = time_budget_min
    changed = dataclasses.replace(cfg, **changes)
    check_config(changed, "the command line")  # the loader's ranges, for the flags' values
    return changed
