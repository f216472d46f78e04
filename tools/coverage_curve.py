"""The recording-length curve: test tip error against recorded frames, with and without pretraining.

Reads each run's ``coverage-analysis.json`` (written by scoring the run on its test block, raw
and refined, with the lookup baseline) and writes a Markdown table and a plot::

    .venv/bin/python tools/coverage_curve.py --out curve.png RUN_500_NOPRE RUN_500_PRE ...

A run with ``pretrain.json`` counts as pretrained; the frames come from its dataset.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import yaml


def read_row(run: Path) -> dict:
    """One run's figures: frames, pretrained or not, test tip errors (mm)."""
    analysis = json.loads((run / "coverage-analysis.json").read_text())
    meta = yaml.safe_load((run / "run.yaml").read_text())
    frames = len((Path(meta["dataset"]) / "frames.csv").read_text().splitlines()) - 1
    return {
        "run": run.name,
        "frames": frames,
        "pretrained": (run / "pretrain.json").is_file(),
        **analysis,
    }


def main() -> None:
    """Print the table and write the plot."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument("--out", type=Path, required=True, help="the plot (PNG)")
    args = parser.parse_args()
    rows = sorted((read_row(r) for r in args.runs), key=lambda r: (r["pretrained"], r["frames"]))
    print("| frames | pretraining | test tip mean mm (%) | refined mm (%) | lookup mm | train mm |")
    print("| ---: | --- | ---: | ---: | ---: | ---: |")
    for r in rows:
        pct = 100 / r["length_mm"]
        refined = r.get("refined_tip_mean_mm", float("nan"))
        print(
            f"| {r['frames']} | {'synthetic' if r['pretrained'] else 'none'} | "
            f"{r['net_tip_mean_mm']:.2f} ({r['net_tip_mean_mm'] * pct:.2f}) | "
            f"{refined:.2f} ({refined * pct:.2f}) | {r['lookup_tip_mean_mm']:.2f} | "
            f"{r['train_tip_mean_mm']:.2f} |"
        )
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for pretrained, label in ((False, "network, no pretraining"), (True, "network, pretrained")):
        part = [r for r in rows if r["pretrained"] == pretrained]
        ax.plot(
            [r["frames"] for r in part], [r["net_tip_mean_mm"] for r in part], "o-", label=label
        )
    lookup = [r for r in rows if not r["pretrained"]]
    ax.plot(
        [r["frames"] for r in lookup],
        [r["lookup_tip_mean_mm"] for r in lookup],
        "k--",
        label="nearest-training-pose lookup",
    )
    ax.set_xlabel("recorded frames (25 Hz, block split: the last 10 % tested)")
    ax.set_ylabel("test tip error, mean (mm)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(args.out, dpi=120)


if __name__ == "__main__":
    main()
