"""Measure the refinement's shape models on synthetic arms that are not PCC.

The truth is a backbone of 0.5 mm constant-curvature steps whose bending grows or falls linearly
along each section by a factor (``FACTOR``, default 4) and whose sections are up to ``STRETCH``
(default 0.1) longer than the config says; the tube is rasterised as in tests/test_refine.py
(OpenCV, 8x supersampled), the tag-board blob and 0.3 % flipped pixels added. Starts 10-30 mm
off at the tip. Each argument is a model: ``KIND[:SEGMENTS[:PRIOR[:STRETCH_UPPER[:TIP_WEIGHT]]]]``.

    .venv/bin/python tools/refine_synthetic.py pcc linear:4:0.01 linear:4:0.01:1.12:8
    N=4 STRETCH=0 .venv/bin/python tools/refine_synthetic.py pcc linear:4:1 linear:4:0.01
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from test_refine import SUPERSAMPLE, cameras_holding, project_to_mask, with_clutter  # noqa: E402

from voke.config import load_rig, load_robot  # noqa: E402
from voke.refine import ShapeModel, refine_silhouette, start_off_by  # noqa: E402
from voke.shapes.pcc import pcc_forward, pcc_from_kxy, pcc_to_kxy  # noqa: E402

ROBOT, RIG = load_robot("waxcast-stripes"), load_rig("sim")


def truth_frames(kxy, variation, stretch, robot, step_m=0.0005):
    """Frames (M, 4, 4) of the arm, then the tip cap; and its section ends (n, 3)."""
    kappas, phis, lengths = [], [], []
    for k, length in enumerate(np.asarray(robot.sections_m) * (1 + stretch)):
        m = int(np.ceil(length / step_m))
        u = 2 * (np.arange(m) + 0.5) / m - 1
        kappa, phi = pcc_from_kxy(kxy[k][None] * (1 + variation[k] * u)[:, None])
        kappas, phis, lengths = [*kappas, *kappa], [*phis, *phi], [*lengths, *[length / m] * m]
    s = np.concatenate([[0], np.cumsum(lengths)])
    frames = pcc_forward(np.array(kappas), np.array(phis), np.array(lengths), s)
    cap = robot.length_m - sum(robot.sections_m)
    caps = []
    for d in np.linspace(0, cap, max(2, int(cap / step_m) + 1))[1:]:
        T = frames[-1].copy()
        T[:3, 3] += d * frames[-1][:3, 2]
        caps.append(T)
    ends = np.searchsorted(s, np.cumsum(np.asarray(robot.sections_m) * (1 + stretch)) - 1e-12)
    return np.concatenate([frames, np.array(caps)]), frames[ends][:, :3, 3]


def mask_of(frames, cam, size=256):
    """(size, size) bool: the tube around ``frames``, as tests/test_refine.py rasterises it."""
    angles = np.linspace(0, 2 * np.pi, 64, endpoint=False)
    ring = np.stack([np.cos(angles), np.sin(angles), 0 * angles], 1) * ROBOT.diameter_m / 2
    rings = np.einsum("mij,rj->mri", frames[:, :3, :3], ring) + frames[:, None, :3, 3]
    fixed = np.round(((project_to_mask(rings, cam, size) + 0.5) * SUPERSAMPLE - 0.5) * 16)
    canvas = np.zeros((size * SUPERSAMPLE, size * SUPERSAMPLE), np.uint8)
    for a, b in zip(fixed[:-1].astype(np.int32), fixed[1:].astype(np.int32)):
        cv2.fillConvexPoly(canvas, cv2.convexHull(np.concatenate([a, b])), 255, shift=4)
    coverage = cv2.resize(canvas / 255.0, (size, size), interpolation=cv2.INTER_AREA)
    return coverage > 0.5


def cases(n, factor, stretch_max, seed=11):
    """``n`` random arms: truth section ends, cameras, masks, start."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        kxy = pcc_to_kxy(rng.uniform(1.0, 4.5, 3), rng.uniform(-np.pi, np.pi, 3))
        variation = (factor - 1) / (factor + 1) * rng.choice([-1, 1], 3)
        frames, truth = truth_frames(kxy, variation, rng.uniform(0, stretch_max, 3), ROBOT)
        cams = cameras_holding(kxy, ROBOT, RIG, margin=0.25)
        masks = np.stack([with_clutter(mask_of(frames, c), c, rng) for c in cams])
        start = start_off_by(kxy, ROBOT, rng.uniform(0.010, 0.030), rng)
        out.append((truth, cams, masks, start))
    return out


def model_of(spec: str) -> ShapeModel:
    """``KIND[:SEGMENTS[:PRIOR[:STRETCH_UPPER[:TIP_WEIGHT]]]]`` as a model."""
    parts = spec.split(":") + [""] * 5
    kind = parts[0]
    segments = int(parts[1]) if parts[1] else (1 if kind == "pcc" else 4)
    stretch = (0.97, float(parts[3])) if parts[3] else None
    return ShapeModel(kind, segments, float(parts[2] or 0), stretch, 0.0, float(parts[4] or 0))


def main() -> None:
    """Refine every arm with every model; print tip error mean, max and latency."""
    factor = float(os.environ.get("FACTOR", 4))
    stretch = float(os.environ.get("STRETCH", 0.1))
    data = cases(int(os.environ.get("N", 6)), factor, stretch)
    print(f"{len(data)} arms, curvature factor {factor}, sections up to {stretch:.0%} longer")
    for spec in sys.argv[1:]:
        model = model_of(spec)
        errors, elapsed = [], []
        for truth, cams, masks, start in data:
            refine_silhouette(masks, cams, ROBOT, start, model=model)  # compiled, warm
            t0 = time.perf_counter()
            refined = refine_silhouette(masks, cams, ROBOT, start, model=model)
            elapsed.append(time.perf_counter() - t0)
            errors.append(np.linalg.norm(refined.keypoints[-1] - truth[-1]) * 1e3)
        errors = np.array(errors)
        print(
            f"{spec:24s} tip error mean {errors.mean():6.2f} mm, max {errors.max():6.2f} mm, "
            f"latency median {np.median(elapsed) * 1e3:.2f} ms (load {os.getloadavg()[0]:.1f})",
            flush=True,
        )


if __name__ == "__main__":
    main()
