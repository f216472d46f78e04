"""``voke bench``: how fast the live path is on this machine.

Times (median and 90th percentile over many repeats, after a warm-up):

* preprocessing of one 640x480 frame: the live implementation
  (:class:`voke.live.fast_preprocess.FastMasker`) and the reference
  (:func:`voke.preprocess.preprocess_image`), and of a camera pair (cameras in parallel
  threads, the live path's way, and one after the other);
* the network's forward pass at batch 1 for every back-end (:data:`voke.live.backends.BACKENDS`);
* the whole path from two 640x480 RGB frames to 3D key points with the default back-end
  (:meth:`voke.live.pipeline.Estimator.estimate`), and the same path done the straightforward
  way (reference preprocessing, one camera after the other, eager PyTorch) for comparison;
* the silhouette refinement (:mod:`voke.refine`) of a frame pair's masks alone, from the
  true shape moved 10 mm at the tip (rendered frames only), and the whole path with it
  (:class:`voke.live.pipeline.SilhouetteRefiner` after the network);
* with ``archs``: the forward rate of every network of the registry (the paper's Table 2).

Frames are rendered by the simulated rig (real images of the robot), or read from a dataset.
With a trained run the run's network, crops and decoder are used, and ``accuracy`` compares every
back-end's key points with the fp32 eager model's on the run's test split.
"""

from __future__ import annotations

import json
import os
import platform
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from operator import itemgetter

import numpy as np

from voke.config import LiveConfig, PreprocessConfig, RobotConfig, load_robot
from voke.timing import time_interleaved, time_ms

TARGET_END_TO_END_MS = 5.0
#: The robot rendered without a run (a built-in name).
DEFAULT_ROBOT = "waxcast-stripes"


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``), or the platform's processor string."""
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine_info(threads: int) -> dict:
    """What the figures were measured on."""
    import cv2
    import onnxruntime
    import torch

    usable = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return {
        "cpu": cpu_model(),
        "logical_cores": os.cpu_count(),
        "usable_cores": usable,
        "threads": threads,
        "torch_threads": torch.get_num_threads(),
        "opencv_threads": cv2.getNumThreads(),
        "load_average_1min": os.getloadavg()[0] if hasattr(os, "getloadavg") else None,
        "python": platform.python_version(),
        "torch": torch.__version__,
        "onnxruntime": onnxruntime.__version__,
        "opencv": cv2.__version__,
        "numpy": np.__version__,
    }


@dataclass
class BenchSetup:
    """What the benchmark runs on.

    Attributes:
        pairs: frame pairs, each a list of (H, W, 3) uint8 RGB images in camera order.
        net: the network (eval mode).
        arch: its registry name.
        crops: one crop box (or None) per camera.
        preprocess: the preprocessing config.
        backgrounds: one image of the empty scene (or None) per camera: the run's.
        decode: (B, D) outputs -> (B, K, 3) key points.
        run: the loaded run, or None.
        robot: the robot in the frames (for the refinement), or None.
        rig: the rig that rendered them (camera poses for the refinement), or None.
        truth_kxy: per pair the robot's true bending components (n, 2) when rendered, else
            None.
    """

    pairs: list[list[np.ndarray]]
    net: object
    arch: str
    crops: list
    preprocess: PreprocessConfig
    backgrounds: list
    decode: Callable[[np.ndarray], np.ndarray]
    run: object = None
    robot: RobotConfig | None = None
    rig: object = None
    truth_kxy: list[np.ndarray] | None = None


def render_pairs(
    robot: RobotConfig, rig, board, count: int
) -> tuple[list[list[np.ndarray]], list[np.ndarray]]:
    """``count`` frame pairs of the simulated robot and each pair's true bending components (n, 2).

    The pairs are spread over the robot's motion. The arm is the one the robot config describes
    (:func:`voke.sim.motion.robot_backbone`: a soft robot's lengthening and sag; PCC without a
    ``shape_model``); the bending components are the PCC fit to its section ends.
    """
    from voke.shapes.pcc import pcc_to_kxy
    from voke.sim.motion import robot_backbone
    from voke.sim.rig import SimOptions, SimRig

    backbone = robot_backbone(robot)
    options = None if backbone.is_pcc else SimOptions(backbone=backbone)
    pairs, kxy = [], []
    with SimRig(robot, rig, board, options) as sim:
        for t in np.linspace(0.5, 6.0, count):
            frame = sim.render(t)
            pairs.append([frame.images[c] for c in sim.camera_names])
            kxy.append(pcc_to_kxy(frame.kappa, frame.phi))
    return pairs, kxy


def dataset_pairs(root, count: int) -> list[list[np.ndarray]]:
    """``count`` evenly spaced frame pairs of a dataset."""
    from voke.data.dataset import read_dataset

    ds = read_dataset(root)
    rows = np.linspace(0, len(ds) - 1, count).astype(int)
    return [[ds.load_image(c, int(i)) for c in ds.meta.cameras] for i in rows]


def make_setup(
    run_dir=None,
    dataset=None,
    robot: RobotConfig | None = None,
    rig=None,
    board=None,
    frames: int = 4,
) -> BenchSetup:
    """The network and frames: a trained run's, or an untrained VGG-s-bn with 3 key points.

    ``robot`` defaults to the run's, without a run to :data:`DEFAULT_ROBOT`.
    """
    from voke.nets import build_net

    run = None
    if run_dir is not None:
        from voke.training import load_run

        run = load_run(run_dir)
        net, arch = run.net, run.meta["net"]
        crops, cfg, robot = list(run.crops), run.preprocess, robot or run.robot
        backgrounds = list(run.backgrounds)

        def decode(outputs: np.ndarray) -> np.ndarray:
            return run.codec.keypoints(outputs, run.robot)

    else:
        robot = robot or load_robot(DEFAULT_ROBOT)
        arch, cfg = "vgg_s_bn", PreprocessConfig(invert=True)
        net = build_net(arch, 9).eval()
        crops = [None, None] if rig is None else [c.crop for c in rig.cameras]
        backgrounds = [None] * len(crops)  # the paper's threshold uses none

        def decode(outputs: np.ndarray) -> np.ndarray:
            return outputs.reshape(len(outputs), -1, 3).astype(float)

    truth_kxy = None
    if dataset is not None:
        pairs = dataset_pairs(dataset, frames)
    else:
        if robot is None or rig is None or board is None:
            raise ValueError("rendering frames needs a robot, a rig and a board (or a dataset)")
        pairs, truth_kxy = render_pairs(robot, rig, board, frames)
    return BenchSetup(pairs, net, arch, crops, cfg, backgrounds, decode, run, robot, rig, truth_kxy)


def _reference_path(setup: BenchSetup, forward) -> Callable[[int], object]:
    from voke.preprocess import preprocess_pair

    def estimate(i: int):
        images = setup.pairs[i % len(setup.pairs)]
        masks = preprocess_pair(images, setup.crops, setup.preprocess, setup.backgrounds)
        return setup.decode(forward(masks[None].astype(np.float32)))

    return estimate


def bench_archs(names: Sequence[str], repeats: int, threads: int, progress: bool) -> dict:
    """Forward time at batch 1 (eager PyTorch, channels-last) of each registry network."""
    from voke.live.backends import TorchBackend, set_threads
    from voke.nets import build_net, count_parameters, net_info
    from voke.progress import progress_bar

    set_threads(threads)
    x = (np.random.default_rng(0).random((1, 2, 256, 256)) < 0.2).astype(np.float32)
    out = {}
    for name in progress_bar(names, desc="archs", unit="net", disable=not progress):
        net = build_net(name, 6).eval()
        backend = TorchBackend(net)
        start = time.perf_counter()
        backend(x)
        first_s = time.perf_counter() - start
        n = int(np.clip(2.0 / max(first_s, 1e-4), 5, repeats))  # about 2 s per network
        timing = time_ms(lambda i, f=backend: f(x), n, warmup=2)
        out[name] = {
            "label": net_info(name).label,
            "params_m": count_parameters(net) / 1e6,
            "forward_ms": {"median": timing["median"], "p90": timing["p90"]},
            "forward_per_s": 1e3 / timing["median"],
            "repeats": n,
        }
    return out


def accuracy_vs_fp32(
    run, backends: Sequence[str], threads: int, limit: int = 400, cache_dir=None
) -> dict:
    """Key-point distance of each back-end to the fp32 eager model on the run's test split.

    Args:
        run: the loaded run.
        backends: back-end names.
        threads: intra-op threads.
        limit: most test frames (evenly spaced).
        cache_dir: the mask cache folder (default: the dataset's ``.cache``).

    Returns:
        ``{backend: {"max_mm", "mean_mm", "frames"}}``.
    """
    from voke.data.dataset import read_dataset
    from voke.live.backends import compare_backends, make_backend
    from voke.training.masks import load_or_compute_masks, unpack_masks

    ds = read_dataset(run.meta["dataset"])
    test_frames = json.loads((run.path / "splits.json").read_text()).get("test", [])
    rows = np.flatnonzero(np.isin(ds.frame, test_frames))
    if len(rows) == 0:
        raise ValueError(f"{run.path}: splits.json names no test frame of {ds.root}")
    rows = rows[np.linspace(0, len(rows) - 1, min(limit, len(rows))).astype(int)]
    packed = load_or_compute_masks(
        ds, run.preprocess, run.crops, cache_dir, progress=False, backgrounds=run.backgrounds
    )
    masks = unpack_masks(packed[rows], run.preprocess.output_size).astype(np.float32)
    size = run.preprocess.output_size
    shape = (1, len(run.cameras), size, size)
    reference = make_backend("torch", run.net, shape, threads)

    def to_keypoints(outputs: np.ndarray) -> np.ndarray:
        return run.codec.keypoints(outputs, run.robot)

    out = {}
    for name in backends:
        distance = compare_backends(
            reference, make_backend(name, run.net, shape, threads), masks, to_keypoints
        )
        out[name] = {
            "max_mm": float(distance.max() * 1e3),
            "mean_mm": float(distance.mean() * 1e3),
            "frames": int(len(masks)),
        }
    return out


def _step_functions(frames: Sequence[np.ndarray], crop, cfg: PreprocessConfig) -> dict:
    """The preprocessing steps of the live implementation, one by one (and OpenCV's median).

    For a fixed-level method (``background``, ``color_key``) also the median and threshold by
    counting (``median7_threshold_by_count``), which the live path runs instead of the median.
    """
    import cv2

    from voke.live.fast_preprocess import Median7, thresholded_median
    from voke.live.kernels import AreaResize
    from voke.preprocess import fixed_threshold_level, mask_from_median, resolve_crop

    box = resolve_crop(crop, frames[0].shape[1], frames[0].shape[0])
    size = cfg.output_size
    squares = [f[box.y : box.y + box.size, box.x : box.x + box.size] for f in frames]
    grays = [cv2.cvtColor(q, cv2.COLOR_RGB2GRAY) for q in squares]
    small = [cv2.resize(g, (size, size), interpolation=cv2.INTER_AREA) for g in grays]
    median = Median7(size, size)
    medians = [median(s) for s in small]
    n = len(frames)

    def threshold_morphology(i: int):
        return mask_from_median(medians[i % n], cfg)[-1]

    steps = {"gray_of_crop": lambda i: cv2.cvtColor(squares[i % n], cv2.COLOR_RGB2GRAY)}
    if box.size > size and box.size % size:  # the live path's own resize
        resize = AreaResize(box.size, size)
        steps["resize_area_kernel"] = lambda i: resize(grays[i % n])
    steps |= {
        "resize_area_opencv": lambda i: cv2.resize(
            grays[i % n], (size, size), interpolation=cv2.INTER_AREA
        ),
        "median7_sorting_network": lambda i: median(small[i % n]),
        "median7_opencv": lambda i: cv2.medianBlur(small[i % n], 7),
        "threshold_and_morphology": threshold_morphology,
    }
    level = fixed_threshold_level(cfg)
    if level is not None:
        steps["median7_threshold_by_count"] = lambda i: thresholded_median(small[i % n], 7, level)
    return steps


def _paper_threshold_function(frames: Sequence[np.ndarray], crop, cfg: PreprocessConfig) -> dict:
    """``preprocess_paper_threshold_ms``: the live masker with the paper's threshold.

    Only when the run's method is another (for the comparison on the same frames).
    """
    import dataclasses

    from voke.live.fast_preprocess import FastMasker

    if cfg.threshold_method == "mean" and not cfg.largest_component:
        return {}
    paper = dataclasses.replace(cfg, threshold_method="mean", largest_component=False)
    masker = FastMasker(crop, paper)
    return {"preprocess_paper_threshold_ms": lambda i: masker(frames[i % len(frames)])}


def _auto_backend(setup: BenchSetup, masks: list[np.ndarray], threads: int):
    """``backend: auto``'s pick: on the run's test frames, else on the benchmark's frames."""
    from voke.live.backend_choice import pick_backend, run_test_masks

    test = run_test_masks(setup.run, 16) if setup.run is not None else None
    inputs = test if test is not None else np.concatenate(masks) > 0
    return pick_backend(setup.net, inputs, setup.decode, threads)


def _refine_functions(setup: BenchSetup, pair_masker, forward, decode) -> dict:
    """Timed calls of the refinement: ``refine_ms`` and ``end_to_end_refined_ms``.

    ``refine_ms``: a pair's masks, from the true shape moved 10 mm at the tip;
    ``end_to_end_refined_ms``: the whole path, refined from the network's estimate.
    """
    import dataclasses

    from voke.live.pipeline import Estimator, SilhouetteRefiner
    from voke.refine import refine_silhouette, rig_cameras, start_off_by

    cameras = [
        dataclasses.replace(cam, crop=crop)
        for cam, crop in zip(rig_cameras(setup.rig, setup.rig.camera_names), setup.crops)
    ]
    rng = np.random.default_rng(0)
    starts = [start_off_by(kxy, setup.robot, 0.010, rng) for kxy in setup.truth_kxy]
    pair_masks = [pair_masker(pair) for pair in setup.pairs]
    n = len(pair_masks)
    refiner = SilhouetteRefiner(cameras, setup.robot)
    estimator = Estimator(pair_masker, forward, decode, range(len(cameras)), refiner)
    return {
        "refine_ms": lambda i: refine_silhouette(
            pair_masks[i % n], cameras, setup.robot, starts[i % n]
        ),
        "end_to_end_refined_ms": lambda i: estimator.estimate(setup.pairs[i % n]),
    }


def run_bench(
    setup: BenchSetup,
    backends: Sequence[str] | None = None,
    default_backend: str | None = None,
    threads: int | None = None,
    repeats: int = 300,
    archs: Sequence[str] = (),
    accuracy: bool = False,
    progress: bool = True,
    cache_dir=None,
    rounds: int = 5,
) -> dict:
    """Run the benchmark; returns the figures (see the module docstring and ``voke bench``).

    Every figure is timed in ``rounds`` interleaved rounds (each of ``repeats / rounds`` calls;
    the slow reference path gets a fifth of that), so that background load affects them alike.
    """
    from voke.live.backends import (
        BACKENDS,
        CompiledBackend,
        TorchBackend,
        make_backend,
        set_threads,
    )
    from voke.live.fast_preprocess import FastMasker, PairMasker
    from voke.live.pipeline import Estimator
    from voke.preprocess import preprocess_image

    live = LiveConfig()
    threads = threads or live.threads
    default_backend = default_backend or live.backend
    backends = list(backends or BACKENDS)
    set_threads(threads)
    cfg, crops, pairs = setup.preprocess, setup.crops, setup.pairs
    frames = [img for pair in pairs for img in pair]
    nf, npairs = len(frames), len(pairs)
    size = cfg.output_size
    shape = (1, len(crops), size, size)
    result: dict = {"machine": machine_info(threads), "arch": setup.arch}
    result["backend"] = default_backend
    result["frame_size"] = list(frames[0].shape[1::-1])

    masker = FastMasker(crops[0], cfg, setup.backgrounds[0])
    pair_masker = PairMasker(crops, cfg, parallel=True, backgrounds=setup.backgrounds)
    sequential_masker = PairMasker(crops, cfg, parallel=False, backgrounds=setup.backgrounds)
    masks = [pair_masker(pair)[None].astype(np.float32) for pair in pairs]
    if default_backend == "auto":  # what a live session would pick, on the run's test frames
        choice = _auto_backend(setup, masks, threads)
        result["backend_choice"] = choice.summary()
        default_backend = result["backend"] = choice.name
    if default_backend not in backends:
        backends.append(default_backend)
    forwards = {name: make_backend(name, setup.net, shape, threads) for name in backends}

    def decode(outputs: np.ndarray):
        return setup.decode(outputs), None

    estimator = Estimator(pair_masker, forwards[default_backend], decode, range(len(crops)))
    reference_net = TorchBackend(setup.net, channels_last=False)
    outputs = forwards[default_backend](masks[0])
    fns: dict[str, Callable[[int], object]] = {
        "preprocess_ms": lambda i: masker(frames[i % nf]),
        "preprocess_reference_ms": lambda i: preprocess_image(
            frames[i % nf], crops[0], cfg, setup.backgrounds[0]
        ),
        "preprocess_pair_ms": lambda i: pair_masker(pairs[i % npairs]),
        "preprocess_pair_sequential_ms": lambda i: sequential_masker(pairs[i % npairs]),
        # the paper's adaptive threshold on the same frames, for a run with another method
        **_paper_threshold_function(frames, crops[0], cfg),
        "decode_ms": lambda i: setup.decode(outputs),
        "end_to_end_ms": lambda i: estimator.estimate(pairs[i % npairs]),
        "end_to_end_reference_ms": _reference_path(setup, reference_net),
    }
    if setup.truth_kxy is not None:
        fns.update(_refine_functions(setup, pair_masker, forwards[default_backend], decode))
    for name, forward in forwards.items():
        fns[f"forward:{name}"] = lambda i, f=forward: f(masks[i % len(masks)])
    if cfg.median_ksize == 7:
        steps = _step_functions(frames, crops[0], cfg)
        fns.update({f"step:{k}": v for k, v in steps.items()})
    counts = {name: repeats for name in fns}
    counts["end_to_end_reference_ms"] = max(rounds, repeats // 5)
    timed = time_interleaved(fns, counts, rounds, progress=progress)
    pair_masker.close()
    result["forward_ms"] = {
        n[len("forward:") :]: t for n, t in timed.items() if n.startswith("forward:")
    }
    result["preprocess_steps_ms"] = {
        n[len("step:") :]: t for n, t in timed.items() if n.startswith("step:")
    }
    result.update({n: t for n, t in timed.items() if ":" not in n})
    compiled = next((f for f in forwards.values() if isinstance(f, CompiledBackend)), None)
    if compiled is not None:  # what the compiled head's speed depends on
        features = [compiled.middle(compiled.first(m)) for m in masks]
        result["fc1_input_nonzero"] = float(
            np.mean([np.count_nonzero(f) / f.size for f in features])
        )
    result["target_ms"] = TARGET_END_TO_END_MS
    result["meets_target"] = result["end_to_end_ms"]["median"] <= TARGET_END_TO_END_MS
    if archs:
        result["archs"] = bench_archs(archs, max(30, repeats // 5), threads, progress)
    if accuracy:
        if setup.run is None:
            raise ValueError("--accuracy needs --run (a trained run with a test split)")
        result["accuracy_vs_fp32"] = accuracy_vs_fp32(
            setup.run, backends, threads, cache_dir=cache_dir
        )
    return result


def _choice_lines(result: dict) -> list[str]:
    """What ``backend: auto`` picked, and how its forward pass compares with the fastest here."""
    choice = result.get("backend_choice")
    if not choice:
        return []
    timed = ", ".join(
        f"{k} {v:.2f}" for k, v in sorted(choice["forward_ms"].items(), key=itemgetter(1))
    )
    left_out = [k for k, v in choice["agreement_mm"].items() if v > choice["tolerance_mm"]]
    lines = [
        f"back-end auto picked {choice['picked']} (forward ms on {choice['frames']} frames: "
        f"{timed}; over {choice['tolerance_mm']:g} mm from fp32, left out: "
        f"{', '.join(left_out) or 'none'})"
    ]
    forward = {k: t["median"] for k, t in result["forward_ms"].items()}
    agreeing = {k: v for k, v in forward.items() if k not in left_out}
    if choice["picked"] in forward and agreeing:
        fastest = min(agreeing, key=agreeing.get)
        lines.append(
            f"  in this benchmark's timing the pick takes {forward[choice['picked']]:.2f} ms, "
            f"the fastest agreeing back-end ({fastest}) {agreeing[fastest]:.2f} ms "
            f"({forward[choice['picked']] / agreeing[fastest]:.2f}x)"
        )
    return lines


def _paper_threshold_line(result: dict, q: Callable[[dict], str]) -> list[str]:
    if "preprocess_paper_threshold_ms" not in result:
        return []
    timing = q(result["preprocess_paper_threshold_ms"])
    return [f"  the same, live, the paper's threshold   {timing}"]


def format_bench(result: dict) -> str:
    """The human-readable report."""
    from voke.live.backends import CompiledHead

    m = result["machine"]

    def q(t: dict) -> str:
        return f"median {t['median']:6.2f} ms   p90 {t['p90']:6.2f} ms"

    w, h = result["frame_size"]
    lines = [
        f"machine: {m['cpu']}, {m['usable_cores']} of {m['logical_cores']} cores usable, "
        f"{m['threads']} threads (torch {m['torch']}, onnxruntime {m['onnxruntime']}, "
        f"opencv {m['opencv']}; 1-min load average {m['load_average_1min']:.2f})",
        f"network: {result['arch']}, batch 1; default back-end: {result['backend']}",
        *_choice_lines(result),
        "",
        f"preprocess one {w}x{h} frame (live)       {q(result['preprocess_ms'])}",
        f"preprocess one {w}x{h} frame (reference)  {q(result['preprocess_reference_ms'])}",
        *_paper_threshold_line(result, q),
        f"preprocess a pair (cameras in parallel)   {q(result['preprocess_pair_ms'])}",
        f"  the same, one camera after the other    {q(result['preprocess_pair_sequential_ms'])}",
    ]
    for name, t in result.get("preprocess_steps_ms", {}).items():
        lines.append(f"  step {name:<34} {q(t)}")
    for name, t in result["forward_ms"].items():
        lines.append(f"forward {name:<12}                      {q(t)}")
    lines.append(f"decode to key points                      {q(result['decode_ms'])}")
    if "fc1_input_nonzero" in result:
        lines.append(
            f"non-zero fc1 inputs: {result['fc1_input_nonzero']:.0%} (compiled: up to "
            f"{CompiledHead.MAX_DENSITY:.0%} fc1 reads only their weights, else all of them)"
        )
    lines += [
        "",
        f"end to end, two {w}x{h} frames -> key points ({result['backend']}): "
        f"{q(result['end_to_end_ms'])}",
        f"end to end, straightforward (reference preprocessing, eager NCHW): "
        f"{q(result['end_to_end_reference_ms'])}",
        f"target: median <= {result['target_ms']:.1f} ms: "
        + ("met" if result["meets_target"] else "NOT met"),
    ]
    if "refine_ms" in result:
        lines += [
            "",
            f"refinement of a pair's masks (start 10 mm off at the tip) {q(result['refine_ms'])}",
            f"end to end with the refinement (from the network's estimate) "
            f"{q(result['end_to_end_refined_ms'])}",
        ]
    if "archs" in result:
        lines += ["", "forward rate per network (eager PyTorch, channels-last, batch 1):"]
        for a in result["archs"].values():
            lines.append(
                f"  {a['label']:<12} {a['params_m']:7.2f} M params  "
                f"{a['forward_ms']['median']:8.2f} ms  {a['forward_per_s']:7.1f} per s"
            )
    if "accuracy_vs_fp32" in result:
        lines += ["", "key points vs the fp32 eager model on the test split:"]
        for name, a in result["accuracy_vs_fp32"].items():
            lines.append(
                f"  {name:<12} max {a['max_mm']:.4f} mm, mean {a['mean_mm']:.4f} mm "
                f"({a['frames']} frames)"
            )
    return "\n".join(lines)


__all__ = [
    "TARGET_END_TO_END_MS",
    "BenchSetup",
    "accuracy_vs_fp32",
    "bench_archs",
    "cpu_model",
    "format_bench",
    "machine_info",
    "make_setup",
    "run_bench",
    "time_ms",
]
