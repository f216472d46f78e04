"""``voke bench-accuracy`` and ``voke bench``: the accuracy benchmark and the live path's speed."""

from __future__ import annotations

import argparse
import json

from voke.builtin import config_path
from voke.command import (
    EXIT_OK,
    EXIT_PROBLEMS,
    add_board_argument,
    add_rig_argument,
    add_robot_argument,
    number_in,
    positive_float,
    positive_int,
)
from voke.config import TrainConfig, load_board, load_config, load_rig, load_robot


def _cmd_bench_accuracy(args: argparse.Namespace) -> int:
    from voke.benchmarks.accuracy import bench_accuracy, bench_search, run_suffix

    if args.search:
        if args.epochs is None:
            raise ValueError("--search needs --epochs (every variant trains that many epochs)")
        out = bench_search(
            config_path("train", args.search),
            args.epochs,
            args.workdir,
            args.frames,
            args.config,
            progress=not args.no_progress,
        )
        print((out / "results.md").read_text())
        return EXIT_OK
    result = bench_accuracy(
        args.workdir,
        args.frames,
        args.budget_min,
        args.config,
        progress=not args.no_progress,
        epochs=args.epochs,
        split=args.split,
        scene=args.scene,
    )
    print((result.workdir / f"summary{run_suffix(args.split, args.scene)}.md").read_text())
    return EXIT_OK if result.passed else EXIT_PROBLEMS


def add_bench_accuracy(sub: argparse._SubParsersAction) -> None:
    """Add ``voke bench-accuracy``."""
    p = sub.add_parser(
        "bench-accuracy",
        help="the accuracy benchmark: simulated WaxCast, VGG-s-bn, a fixed training budget",
        description=(
            "Render the simulated WaxCast-with-stripes dataset when missing, propose crop "
            "boxes, train VGG-s-bn for the recipe's fixed number of epochs (chosen to fit an "
            "hour on a quiet 2-core CPU; the wall time is reported beside the result), "
            "evaluate on the test split and write summary.md, the report and the learning "
            "curve. An interrupted benchmark resumes its run. --split shuffled trains a "
            "second run on the paper's shuffled frame split; --scene cluttered another on a "
            "cluttered scene. --search VARIANTS --epochs N "
            "trains every variant of a recipe search file (configs/search/cpu.yaml) "
            "for N epochs on the same data and writes a table and a plot. Exit status 0 when "
            "the mean tip error is at most 0.5 % and the maximum "
            "below 3 % of the robot length, 1 otherwise."
        ),
    )
    p.add_argument(
        "--workdir", default=".cache/bench-accuracy", help="work folder (default: %(default)s)"
    )
    p.add_argument(
        "--frames", type=positive_int, default=6000, help="frame pairs (default: %(default)s)"
    )
    p.add_argument(
        "--budget-min",
        type=positive_float,
        help="also stop training before an epoch that would end after this many minutes "
        "(default: none; the recipe's epochs decide)",
    )
    p.add_argument(
        "--epochs", type=positive_int, help="epochs to train (default: the recipe's max_epochs)"
    )
    p.add_argument(
        "--split",
        choices=("blocks", "shuffled"),
        default="blocks",
        help="blocks of time (default, honest) or the paper's shuffled frames",
    )
    p.add_argument(
        "--scene",
        choices=("plain", "cluttered"),
        default="plain",
        help="plain (default) or cluttered: a textured floor and walls, 12 objects behind the "
        "robot, an orange robot masked by its colour key; the summary compares it with the "
        "plain scene's run of the same recipe (goal: at most 1.5 times its mean tip error)",
    )
    p.add_argument(
        "--search",
        help="a recipe search file (the repository's: configs/search/cpu.yaml)",
    )
    p.add_argument(
        "--config",
        default="vgg-s-bn-cpu",
        help="training config (default: %(default)s)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.set_defaults(handler=_cmd_bench_accuracy)


def _cmd_bench(args: argparse.Namespace) -> int:
    from voke.bench import format_bench, make_setup, run_bench
    from voke.nets import list_nets

    if args.train:
        return _bench_training(args)
    if args.archs == "all":
        archs = list_nets()
    else:
        archs = [a for a in (args.archs or "").split(",") if a]
    setup = make_setup(
        run_dir=args.run,
        dataset=args.dataset,
        robot=load_robot(args.robot) if args.robot else None,
        rig=load_rig(args.rig),
        board=load_board(args.board),
    )
    result = run_bench(
        setup,
        backends=args.backends.split(",") if args.backends else None,
        default_backend=args.backend,
        threads=args.threads,
        repeats=args.repeats,
        archs=archs,
        accuracy=args.accuracy,
        progress=not args.json,
        cache_dir=args.cache_dir,
    )
    print(json.dumps(result, indent=2) if args.json else format_bench(result))
    return EXIT_OK


def _bench_training(args: argparse.Namespace) -> int:
    import torch

    from voke.benchmarks.training_speed import bench_training, format_training_bench

    if args.threads:
        torch.set_num_threads(args.threads)
    cfg = load_config(args.train_config, TrainConfig)
    result = bench_training(
        cfg,
        "cuda" if torch.cuda.is_available() else "cpu",
        steps=args.train_steps,
        progress=not args.json,
    )
    print(json.dumps(result, indent=2) if args.json else format_training_bench(result), end="")
    return EXIT_OK


def add_bench(sub: argparse._SubParsersAction) -> None:
    """Add ``voke bench``."""
    p = sub.add_parser(
        "bench",
        help="time the live path on this machine",
        description=(
            "Median and 90th percentile on this machine of: preprocessing one 640x480 frame "
            "(live and reference implementation), a camera pair, the network's forward pass "
            "per back-end (batch 1), and the whole path from two 640x480 frames to 3D key "
            "points with the default back-end; with --archs all the forward rate of every "
            "network of the paper's Table 2. Prints the machine (CPU, cores, threads). "
            "Frames are rendered by the simulated rig unless --dataset is given."
        ),
    )
    p.add_argument(
        "--run",
        help="trained run (default: an untrained VGG-s-bn; a trained one is faster with the "
        "compiled back-end, whose fc1 skips the weights of zero inputs)",
    )
    p.add_argument("--dataset", help="take the frames from this dataset instead of rendering")
    add_robot_argument(p, use="to render", note="default: the run's, or waxcast-stripes")
    add_rig_argument(p, default="sim", use="to render")
    add_board_argument(p, default="base")
    p.add_argument("--backend", help="default back-end to time end to end (default: live's)")
    p.add_argument("--backends", help="comma-separated back-ends to time (default: all)")
    p.add_argument(
        "--threads",
        type=number_in(1, 1024, integer=True),
        help="threads (default: the live config's)",
    )
    p.add_argument("--repeats", type=positive_int, default=300, help="timed calls per figure")
    p.add_argument("--archs", help="'all' or comma-separated registry names")
    p.add_argument(
        "--accuracy",
        action="store_true",
        help="with --run: each back-end's key points vs fp32 on the test split",
    )
    p.add_argument("--cache-dir", help="mask cache folder for --accuracy (default: DATASET/.cache)")
    p.add_argument(
        "--train",
        action="store_true",
        help="instead: ms per training sample in each precision and layout (fp32/bf16 "
        "autocast, NCHW/channels-last on a CPU; fp32/AMP on a GPU), side by side",
    )
    p.add_argument(
        "--train-config",
        default="vgg-s-bn-cpu",
        help="with --train: the recipe whose network, batch and loss are timed "
        "(default: %(default)s)",
    )
    p.add_argument(
        "--train-steps",
        type=positive_int,
        default=10,
        help="with --train: timed steps per variant (default: %(default)s)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(handler=_cmd_bench)
