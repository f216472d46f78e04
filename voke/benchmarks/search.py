"""A documented recipe search (``voke bench-accuracy --search VARIANTS``).

Every variant is the base recipe with a few fields changed, trained on the same dataset with
the same crops for the same number of epochs (the budget is a fixed amount of work, so the
machine's load changes the wall time, never the result), then scored on the test split. One
row per variant goes to ``results.csv`` as soon as it is known, so an interrupted search keeps
what it finished and skips it on the next start; ``results.md`` is the table and
``curves.png`` the validation tip error of every variant against the epoch.

A variants file (YAML)::

    base: vgg-s-bn-cpu-old   # optional: a path or a built-in name; else --config
    variants:
      - {name: old, lr_schedule: step, dropout: 0.5, precision: fp32}
      - {name: cosine, lr_schedule: cosine, warmup_epochs: 1}
"""

from __future__ import annotations

import csv
import dataclasses
import io
import os
import shutil
import time
from pathlib import Path

import yaml

from voke.config import ConfigError, RigConfig, TrainConfig, load_config
from voke.io import atomic_write_text

RESULT_COLUMNS = (
    "name",
    "changes",
    "epochs",
    "best_epoch",
    "train_min",
    "precision",
    "test_tip_mean_mm",
    "test_tip_mean_pct",
    "test_tip_max_mm",
    "test_tip_max_pct",
    "train_tip_mean_mm",
)


def read_variants(path: str | os.PathLike) -> tuple[str | None, list[dict]]:
    """(base config path or None, variants) of a variants file; each variant has a ``name``."""
    path = Path(path)
    data = yaml.safe_load(path.read_text())
    if not isinstance(data, dict) or not isinstance(data.get("variants"), list):
        raise ConfigError(f"{path}: expected a mapping with a 'variants' list")
    names = set()
    for i, variant in enumerate(data["variants"]):
        if not isinstance(variant, dict) or not isinstance(variant.get("name"), str):
            raise ConfigError(f"{path}: variants[{i}]: expected a mapping with a 'name'")
        if variant["name"] in names:
            raise ConfigError(f"{path}: variants[{i}]: the name {variant['name']!r} repeats")
        names.add(variant["name"])
    return data.get("base"), data["variants"]


def variant_config(base: TrainConfig, variant: dict, epochs: int) -> TrainConfig:
    """The base recipe with the variant's changes, trained for exactly ``epochs`` epochs."""
    changes = {k: v for k, v in variant.items() if k != "name"}
    unknown = sorted(set(changes) - {f.name for f in dataclasses.fields(TrainConfig)})
    if unknown:
        raise ConfigError(f"variant {variant['name']!r}: unknown TrainConfig fields {unknown}")
    return dataclasses.replace(
        base, **changes, max_epochs=epochs, time_budget_min=None, early_stopping_patience=0
    )


def _read_results(path: Path) -> list[dict]:
    if not path.is_file():
        return []
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def _write_results(path: Path, rows: list[dict]) -> None:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=RESULT_COLUMNS, lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    atomic_write_text(path, buf.getvalue())


def results_markdown(rows: list[dict], dataset: str, epochs: int) -> str:
    """The results as a Markdown table, best mean test tip error first."""
    lines = [
        f"Recipe search on `{dataset}`, {epochs} epochs each, test split:",
        "",
        "| variant | changes | precision | train min | best epoch | test tip mean mm (%) | "
        "max mm (%) | train tip mean mm |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in sorted(rows, key=lambda r: float(r["test_tip_mean_mm"])):
        lines.append(
            f"| {r['name']} | {r['changes']} | {r['precision']} | {float(r['train_min']):.1f} "
            f"| {r['best_epoch']} | {float(r['test_tip_mean_mm']):.2f} "
            f"({float(r['test_tip_mean_pct']):.2f}) | {float(r['test_tip_max_mm']):.2f} "
            f"({float(r['test_tip_max_pct']):.2f}) | {float(r['train_tip_mean_mm']):.2f} |"
        )
    return "\n".join(lines) + "\n"


def plot_curves(run_dirs: dict[str, Path], path: Path) -> None:
    """Validation tip error against the epoch, one line per variant."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from voke.evaluate import read_metrics
    from voke.io import save_figure

    fig, ax = plt.subplots(figsize=(7, 4))
    for name, run_dir in run_dirs.items():
        m = read_metrics(run_dir / "metrics.csv")
        ax.semilogy(m["epoch"], m["val_tip_error_mm"], label=name)
    ax.set_xlabel("epoch")
    ax.set_ylabel("validation tip error, mean (mm)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path)


def recipe_search(
    dataset: str | os.PathLike,
    rig_path: str | os.PathLike,
    base: TrainConfig,
    variants: list[dict],
    epochs: int,
    out: str | os.PathLike,
    progress: bool = True,
) -> list[dict]:
    """Train and score every variant not yet in ``out/results.csv``; return all rows.

    Args:
        dataset: the dataset every variant trains on.
        rig_path: the rig with the crop boxes.
        base: the recipe the variants change.
        variants: dicts with ``name`` and TrainConfig fields to change.
        epochs: epochs of every variant.
        out: the search folder (``runs/<name>/``, ``results.csv``, ``results.md``,
            ``curves.png``).
        progress: progress bars.
    """
    from voke.evaluate import evaluate_run
    from voke.training.loop import train
    from voke.training.run import read_run_meta

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    results_path = out / "results.csv"
    rows = _read_results(results_path)
    done = {r["name"] for r in rows}
    rig = load_config(rig_path, RigConfig)
    configs = {v["name"]: variant_config(base, v, epochs) for v in variants}
    for variant in variants:
        name = variant["name"]
        if name in done:
            continue
        run_dir = out / "runs" / name
        resume = (run_dir / "last.pt").is_file()
        if run_dir.exists() and not resume:  # stopped before its first epoch ended
            print(f"recipe search: {name}: starting again ({run_dir} has no finished epoch)")
            shutil.rmtree(run_dir)
        print(f"recipe search: {name} ({epochs} epochs)", flush=True)
        start = time.perf_counter()
        result = train(dataset, configs[name], run_dir, rig=rig, resume=resume, progress=progress)
        report = evaluate_run(run_dir, split="test", progress=progress)
        tip, train_tip = report.tip_stats(), report.tip_stats(train=True)
        changes = ", ".join(f"{k}={v}" for k, v in variant.items() if k != "name")
        rows.append(
            {
                "name": name,
                "changes": changes or "(base)",
                "epochs": result.epochs,
                "best_epoch": result.best_epoch,
                "train_min": f"{result.elapsed_s / 60:.2f}",
                "precision": read_run_meta(run_dir).get("precision", "fp32"),
                "test_tip_mean_mm": f"{tip.mean_mm:.3f}",
                "test_tip_mean_pct": f"{tip.mean_pct:.3f}",
                "test_tip_max_mm": f"{tip.max_mm:.3f}",
                "test_tip_max_pct": f"{tip.max_pct:.3f}",
                "train_tip_mean_mm": f"{train_tip.mean_mm:.3f}",
            }
        )
        _write_results(results_path, rows)
        print(
            f"recipe search: {name}: test tip {tip.mean_mm:.2f} mm mean, {tip.max_mm:.2f} mm "
            f"max ({(time.perf_counter() - start) / 60:.1f} min)",
            flush=True,
        )
    atomic_write_text(out / "results.md", results_markdown(rows, str(dataset), epochs))
    finished = {r["name"]: out / "runs" / r["name"] for r in rows}
    plot_curves(finished, out / "curves.png")
    return rows
