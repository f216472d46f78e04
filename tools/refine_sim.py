"""Measure the silhouette refinement (voke.refine) on the simulated rig.

Through the real mask pipeline, from perturbed ground-truth starts (no trained network needed):

    MUJOCO_GL=egl .venv/bin/python tools/refine_sim.py                 # accuracy and latency
    MUJOCO_GL=egl .venv/bin/python tools/refine_sim.py --non-pcc       # curvature variation, sag
    MUJOCO_GL=egl .venv/bin/python tools/refine_sim.py --moved-camera  # cam0 moved, re-measured
    MUJOCO_GL=egl .venv/bin/python tools/refine_sim.py --doubtful      # does the flag catch misfits?
    # an arm that is not PCC (issue 23's): curvature 0.4-1.6 along each section, sag, sections
    # up to 10 % longer when bent; the robot's shape model, or another, PCC's beside it
    MUJOCO_GL=egl .venv/bin/python tools/refine_sim.py --variation 1.2 --sag 5 --lengthening 0.1 \
        --model linear --segments 4 --variation-prior 0.01 --model-lengthening 0.1 --model-sag 5 \
        --compare-pcc

Frames: ``--frames`` pairs of WaxCast with stripes evenly over 200 s of its motion; crop boxes
around the union of the robot's silhouettes plus 10 % (as ``voke preprocess auto-crop``). Each
start is the true shape moved along a random direction of the bending components until the tip
is the given distance off. ``--moved-camera`` moves cam0 (2 mm, 5 mm along its x axis; 0.2 and 1
degree about its y axis), measures its new pose from its images with voke-align's tag pipeline
and refines with the stale and with the measured pose. ``--doubtful`` refines from starts 10 to
80 mm off and counts how many fits with a tip error above 5 mm (and below) the live config's
doubtful thresholds flag. ``--variation``, ``--profile``, ``--sag`` and ``--lengthening`` render
an arm that is not PCC (``voke.sim.motion.BackboneOptions``); ``--model`` and its options choose
the shape model fitted (default: the robot config's), ``--compare-pcc`` adds PCC's figures;
``--no-coarse-to-fine`` fits the accuracy figures without the restart from PCC after a runaway.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time

import numpy as np

from voke.config import PreprocessConfig, ShapeModelConfig, load_board, load_rig, load_robot
from voke.live.fast_preprocess import PairMasker
from voke.preprocess import crop_around
from voke.refine import (
    CameraGeometry,
    RefineConfig,
    ShapeModel,
    refine_silhouette,
    rig_cameras,
    start_off_by,
)
from voke.shapes.pcc import pcc_from_kxy, pcc_to_kxy
from voke.sim.motion import BackboneOptions
from voke.sim.rig import SimOptions, SimRig

ROBOT, RIG, BOARD = (
    "configs/robots/waxcast-stripes.yaml",
    "configs/rigs/sim.yaml",
    "configs/boards/base.yaml",
)
MOVES = {
    "2 mm": ((0.002, 0, 0), (0, 0, 0)),
    "5 mm": ((0.005, 0, 0), (0, 0, 0)),
    "0.2 deg": ((0, 0, 0), (0, np.radians(0.2), 0)),
    "1 deg": ((0, 0, 0), (0, np.radians(1.0), 0)),
}


def tip_errors_mm(
    frames, masks, cameras, robot, tip_offset_m, rng, model=None, cfg=None
) -> np.ndarray:
    """Refined tip error (mm) of every frame from a start ``tip_offset_m`` off."""
    errors = []
    for frame, pair in zip(frames, masks):
        kxy = pcc_to_kxy(frame.kappa, frame.phi)
        start = kxy if tip_offset_m == 0 else start_off_by(kxy, robot, tip_offset_m, rng)
        refined = refine_silhouette(pair, cameras, robot, start, cfg, model)
        errors.append(np.linalg.norm(refined.keypoints[-1] - frame.keypoints[-1]) * 1e3)
    return np.array(errors)


def with_model(args, robot):
    """The robot with the shape model the options name (else its config's)."""
    if args.model is None:
        return robot
    stretch = tuple(float(v) for v in args.stretch.split(",")) if args.stretch else None
    model = ShapeModelConfig(
        args.model, args.segments, args.variation_prior, stretch, args.stretch_prior,
        args.tip_end_weight, args.model_lengthening, args.model_sag,
    )  # fmt: skip
    return dataclasses.replace(robot, shape_model=model)


def summary(errors: np.ndarray, length_m: float) -> str:
    """One line of tip error statistics (mm and % of the robot's length ``length_m``, m)."""
    pct = 100 / (length_m * 1e3)
    return (
        f"tip error mean {errors.mean():.2f} mm ({errors.mean() * pct:.3f} %), max "
        f"{errors.max():.2f} mm ({errors.max() * pct:.2f} %), over 5 mm in "
        f"{(errors > 5).sum()}/{len(errors)}"
    )


def main() -> None:
    """Render the frames, refine from every start offset, time it, then the optional parts."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=40)
    parser.add_argument("--offsets-mm", default="0,10,20,30")
    parser.add_argument("--non-pcc", action="store_true", help="curvature variation 0.3, sag 1")
    parser.add_argument("--moved-camera", action="store_true")
    parser.add_argument("--doubtful", action="store_true")
    parser.add_argument("--variation", default="0", help="curvature variation V[,V,V] (1.2: x4)")
    parser.add_argument("--profile", default="linear", choices=("linear", "arch"))
    parser.add_argument("--sag", type=float, default=0.0, help="gravity sag, 1/m per m")
    parser.add_argument("--lengthening", type=float, default=0.0, help="0.1: 10 %% when bent")
    parser.add_argument("--model", choices=("pcc", "linear", "quadratic"), default=None)
    parser.add_argument("--segments", type=int, default=4)
    parser.add_argument("--variation-prior", type=float, default=1.0)
    parser.add_argument("--stretch", default=None, help="LOWER,UPPER relative section lengths")
    parser.add_argument("--stretch-prior", type=float, default=0.0)
    parser.add_argument("--tip-end-weight", type=float, default=0.0)
    parser.add_argument("--model-lengthening", type=float, default=0.0, help="coupled, 0.1")
    parser.add_argument("--model-sag", type=float, default=0.0, help="gravity sag, 1/m per m")
    parser.add_argument("--compare-pcc", action="store_true", help="PCC's figures beside")
    parser.add_argument(
        "--no-coarse-to-fine", action="store_true", help="no restart from PCC after a runaway"
    )
    args = parser.parse_args()
    robot, rig, board = load_robot(ROBOT), load_rig(RIG), load_board(BOARD)
    variation = tuple(float(v) for v in args.variation.split(","))
    backbone = BackboneOptions(
        curvature_variation=variation[0] if len(variation) == 1 else variation,
        gravity_sag=args.sag,
        lengthening=args.lengthening,
        curvature_profile=args.profile,
    )
    if args.non_pcc:
        backbone = BackboneOptions(curvature_variation=0.3, gravity_sag=1.0)
    sim = SimRig(robot, rig, board, None if backbone.is_pcc else SimOptions(backbone=backbone))
    times = np.linspace(0, 200, args.frames)
    frames = [sim.render(t, silhouettes=True) for t in times]
    crops = [
        crop_around(np.any([f.silhouettes[c] for f in frames], axis=0), 0.1)
        for c in rig.camera_names
    ]
    cameras = [
        CameraGeometry(cam.intrinsics, cam.T_base_cam, crop)
        for cam, crop in zip(rig_cameras(rig, rig.camera_names), crops)
    ]
    masker = PairMasker(crops, PreprocessConfig())

    def masks_of(some_frames):
        return [masker([f.images[c] for c in rig.camera_names]) for f in some_frames]

    masks = masks_of(frames)
    print(f"{'PCC' if backbone.is_pcc else backbone} robot, {len(frames)} frames, crops {crops}")
    robot = with_model(args, robot)  # the rendered arm is the same, only the fit changes
    cfg = RefineConfig(coarse_to_fine=not args.no_coarse_to_fine)
    models = {"model": ShapeModel.of(robot)} | ({"PCC": ShapeModel()} if args.compare_pcc else {})
    for name, fitted in models.items():
        print(f"{name}: {fitted}")
        all_errors, rng = [], np.random.default_rng(0)  # the same starts for every model
        for offset_mm in [float(v) for v in args.offsets_mm.split(",")]:
            errors = tip_errors_mm(frames, masks, cameras, robot, offset_mm / 1e3, rng, fitted, cfg)
            all_errors.append(errors)
            print(f"  start {offset_mm:4.0f} mm off: {summary(errors, robot.length_m)}")
        print(f"  all starts: {summary(np.concatenate(all_errors), robot.length_m)}")
    latency(frames, masks, cameras, robot, rng, models)  # rng: after the starts
    if args.moved_camera:
        moved_camera(sim, frames, times, cameras, masks_of, robot, board)
    if args.doubtful:
        doubtful_flags(frames, masks, cameras, robot)


def latency(frames, masks, cameras, robot, rng, models) -> None:
    """Median and 90th percentile time of a refinement from 10 mm off, 5 calls per pair.

    The models' calls alternate, so that background load affects them alike.
    """
    starts = [start_off_by(pcc_to_kxy(f.kappa, f.phi), robot, 0.010, rng) for f in frames]
    elapsed = {name: [] for name in models}
    iterations = {name: [] for name in models}
    for _ in range(5):
        for pair, start in zip(masks, starts):
            for name, model in models.items():
                t0 = time.perf_counter()
                refined = refine_silhouette(pair, cameras, robot, start, model=model)
                elapsed[name].append(time.perf_counter() - t0)
                iterations[name].append(refined.iterations)
    for name, times in elapsed.items():
        print(
            f"{name} latency per frame pair (start 10 mm off): median "
            f"{np.median(times) * 1e3:.2f} ms, p90 {np.percentile(times, 90) * 1e3:.2f} ms over "
            f"{len(times)} calls, {np.median(iterations[name]):.0f} edge-fit iterations median "
            f"(1-min load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs)"
        )


def doubtful_flags(frames, masks, cameras, robot, min_matched=(0.65, 0.7)) -> None:
    """Count how many fits off by more than 5 mm (and how many others) the live flag marks.

    With the live config's thresholds, then with the other ``min_matched`` shares.
    """
    from voke.config import LiveConfig
    from voke.live.pipeline import SilhouetteRefiner

    live = LiveConfig()
    refiners = [
        SilhouetteRefiner(cameras, robot, None, live.refine_max_residual_px, share)
        for share in (live.refine_min_matched, *min_matched)
    ]
    rng = np.random.default_rng(5)
    wrong, right = 0, 0
    flagged_wrong, flagged_right = np.zeros(len(refiners), int), np.zeros(len(refiners), int)
    for offset_m in (0.010, 0.040, 0.060, 0.080):
        for frame, pair in zip(frames, masks):
            start = start_off_by(pcc_to_kxy(frame.kappa, frame.phi), robot, offset_m, rng)
            refined = refiners[0](pair, None, np.stack(pcc_from_kxy(start), axis=-1))
            error_mm = np.linalg.norm(refined.keypoints[-1] - frame.keypoints[-1]) * 1e3
            flags = np.array([refiner.doubtful(refined) for refiner in refiners])
            if error_mm > 5:
                wrong, flagged_wrong = wrong + 1, flagged_wrong + flags
            else:
                right, flagged_right = right + 1, flagged_right + flags
    for refiner, fw, fr in zip(refiners, flagged_wrong, flagged_right):
        print(
            f"doubtful (residual > {refiner.max_residual_px} px or matched < "
            f"{refiner.min_matched}): {fw} of {wrong} fits off by more than 5 mm, {fr} of "
            f"{right} others"
        )


def moved_camera(sim, frames, times, cameras, masks_of, robot, board) -> None:
    """Move cam0, measure its new pose from its images, refine with the stale and new pose."""
    from voke_align.pose import detect_board_tags, measure_camera_pose

    intr = cameras[0].intrinsics
    unmoved = tip_errors_mm(
        frames, masks_of(frames), cameras, robot, 0.010, np.random.default_rng(1)
    )
    print(f"cam0 unmoved: {summary(unmoved, robot.length_m)}")
    for name, (translation, rotation) in MOVES.items():
        sim.reset_cameras()
        sim.nudge_camera("cam0", translation, rotation)
        moved = [sim.render(t) for t in times]
        detections = [detect_board_tags(f.images["cam0"], board, intr) for f in moved[:5]]
        measured = measure_camera_pose(detections, board, intr).T_base_cam
        masks = masks_of(moved)
        for label, pose in (("stale pose", cameras[0].T_base_cam), ("measured pose", measured)):
            cams = [CameraGeometry(intr, pose, cameras[0].crop), cameras[1]]
            errors = tip_errors_mm(moved, masks, cams, robot, 0.010, np.random.default_rng(1))
            change = 100 * (errors.mean() / unmoved.mean() - 1)
            print(
                f"cam0 moved {name}, {label}: {summary(errors, robot.length_m)} ({change:+.0f} %)"
            )
    sim.reset_cameras()


if __name__ == "__main__":
    main()
