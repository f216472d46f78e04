"""The run's training poses and novelty flag: whether the live estimate is likely to be off.

The flag predicts the tip error of the estimate the live output gives: the refined estimate
where the live path refines (the default where the cameras' poses are known), else the
network's own. Each has its own score, chosen on the validation split of the 1500-frame
recording (README, "Coverage, novelty and synthetic pretraining"):

- **refined** (``bend_ratio``): the refinement's largest curvature over the arm's
  ``max_curvature`` (:attr:`voke.refine.Refinement.bend_ratio`). A fit that lands on the true
  pose bends no more than the arm can (about 1 at most); one that ran off to a wrong shape
  bends far beyond. The threshold is placed between the two on refits of the validation
  frames, from the network's estimates and from random poses (:func:`refit_validation`,
  :func:`voke.coverage.separating_threshold`), never below 1.
- **network** (``mask_distance``): how unlike every training frame's masks the frame's masks
  are (:class:`voke.coverage.MaskIndex`): a network that behaves like a lookup of its
  training frames is off where its input is new, whatever pose it answers. The threshold is
  where the network's tip error on the validation split starts to grow with that distance
  (:func:`voke.coverage.novelty_threshold`).

Training writes two files into the run folder:

- ``training_poses.npz``: ``keypoints`` (N, K, 3) metres, ``frames`` (N,) and
  ``mask_thumbnails`` (N, D) float16 of the training split;
- ``novelty.json``: both thresholds and how they were found.

:class:`NoveltyModel` answers, per estimate, the distance of its key points from the nearest
training pose (``novelty_mm``, what the live output reports beside the flag: how far from the
recording the pose is) and the flag (``novel``).
"""

from __future__ import annotations

import io
import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from voke.coverage import (
    MaskIndex,
    PoseIndex,
    mask_thumbnails,
    novelty_threshold,
    random_kxy,
    separating_threshold,
)
from voke.io import atomic_write_bytes, atomic_write_text

TRAINING_POSES_FILE = "training_poses.npz"
NOVELTY_FILE = "novelty.json"
#: novelty.json's format
NOVELTY_VERSION = 2
#: how the network's error growth is found (see :func:`voke.coverage.novelty_threshold`)
GROWTH_FACTOR = 2.0
NOVELTY_BINS = 8
#: the flag's errors, shares of the robot's length: above LARGE should be flagged, below
#: SMALL should not
LARGE_SHARE = 0.03
SMALL_SHARE = 0.01
#: refits of each validation frame from random poses (besides the one from the network's
#: estimate), which give the converged and the run-off fits the refined threshold separates
RANDOM_STARTS = 3
#: validation frames refitted at most (evenly spread), so a long recording calibrates in seconds
MAX_REFIT_FRAMES = 150
#: the refined threshold's floor: a fit bent no more than the arm's ``max_curvature`` is never
#: flagged (validation poses that bend little can put the gap's middle below it: 0.99 on the
#: 500-frame prefix of the 1500-frame recording)
MIN_BEND_THRESHOLD = 1.0


def write_training_poses(
    run_dir: str | os.PathLike,
    keypoints: np.ndarray,
    frames,
    thumbnails: np.ndarray | None = None,
) -> None:
    """Write the training split's key points (N, K, 3) metres, frames (N,), thumbnails (N, D)."""
    arrays = {"keypoints": np.asarray(keypoints, dtype=np.float64), "frames": np.asarray(frames)}
    if thumbnails is not None:  # float16 holds the shares k / 256 of 16-pixel cells exactly
        arrays["mask_thumbnails"] = np.asarray(thumbnails, dtype=np.float16)
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    atomic_write_bytes(Path(run_dir) / TRAINING_POSES_FILE, buf.getvalue())


def _training_file(run_dir: str | os.PathLike) -> Path:
    path = Path(run_dir) / TRAINING_POSES_FILE
    if not path.is_file():
        raise FileNotFoundError(f"{path}: not found (the run was trained before VOKE wrote it)")
    return path


def read_training_poses(run_dir: str | os.PathLike) -> np.ndarray:
    """The run's training key points (N, K, 3), metres.

    Raises:
        FileNotFoundError: the run has no ``training_poses.npz`` (trained before it existed).
    """
    with np.load(_training_file(run_dir), allow_pickle=False) as data:
        return np.asarray(data["keypoints"])


def read_training_thumbnails(run_dir: str | os.PathLike) -> np.ndarray | None:
    """The run's training mask thumbnails (N, D) float32, or None (a run trained before them)."""
    with np.load(_training_file(run_dir), allow_pickle=False) as data:
        if "mask_thumbnails" not in data:
            return None
        return np.asarray(data["mask_thumbnails"], dtype=np.float32)


@dataclass(frozen=True)
class Novelty:
    """One estimate's novelty.

    Attributes:
        novelty_mm: distance from the estimate to the nearest training pose, averaged over the
            key points, mm.
        novel: the flag: the estimate's tip error is likely above 3 % of the length
            (``score`` above the run's threshold).
        score: what the flag compared: the refinement's bend ratio for a refined estimate,
            the masks' distance from the training masks for the network's; NaN where the run
            has no threshold for it.
        measure: ``bend_ratio`` or ``mask_distance``.
    """

    novelty_mm: float
    novel: bool
    score: float = float("nan")
    measure: str = ""


class NoveltyModel:
    """The run's training poses, mask thumbnails and flag thresholds.

    Args:
        train_keypoints: (N, K, 3) the training poses, metres.
        tip: index of the tip key point.
        thumbnails: (N, D) the training frames' mask thumbnails, or None.
        mask_threshold: the mask distance above which the network's estimate is flagged, or
            None (never flagged).
        bend_threshold: the bend ratio above which a refined estimate is flagged, or None:
            the refinement's own limit of a fit that ran away
            (:data:`voke.refine.MAX_BEND_RATIO`).
    """

    def __init__(
        self,
        train_keypoints: np.ndarray,
        tip: int,
        thumbnails: np.ndarray | None = None,
        mask_threshold: float | None = None,
        bend_threshold: float | None = None,
    ) -> None:
        from voke.refine import MAX_BEND_RATIO

        self.index = PoseIndex(train_keypoints, tip)
        self.masks = None if thumbnails is None else MaskIndex(thumbnails)
        self.mask_threshold = None if self.masks is None else mask_threshold
        self.bend_threshold = MAX_BEND_RATIO if bend_threshold is None else float(bend_threshold)

    def mask_distance(self, masks: np.ndarray) -> np.ndarray:
        """(M,) distances of masks (M, C, S, S) or (C, S, S) from the training masks.

        Raises:
            ValueError: the run has no mask thumbnails.
        """
        if self.masks is None:
            raise ValueError("the run has no training mask thumbnails (trained before them)")
        return self.masks.distance(mask_thumbnails(masks))

    def assess(self, keypoints: np.ndarray, masks: np.ndarray | None = None, refinement=None):
        """The novelty of one live estimate.

        Args:
            keypoints: (K, 3) the estimate the live output gives, metres.
            masks: (C, S, S) the network's input (for an estimate that was not refined).
            refinement: the :class:`voke.refine.Refinement` that gave ``keypoints``, or None.

        Returns:
            :class:`Novelty`.
        """
        novelty_mm = float(self.index.query(keypoints).mean_mm[0])
        if refinement is not None:
            score = float(refinement.bend_ratio)
            return Novelty(novelty_mm, score > self.bend_threshold, score, "bend_ratio")
        if masks is None or self.mask_threshold is None:
            return Novelty(novelty_mm, False)
        score = float(self.mask_distance(masks)[0])
        return Novelty(novelty_mm, score > self.mask_threshold, score, "mask_distance")

    def novelty_mm(self, keypoints: np.ndarray) -> np.ndarray:
        """Novelty (M,) mm of estimates (M, K, 3), metres."""
        return self.index.query(keypoints).mean_mm

    def flags(self, masks: np.ndarray | None = None, bend_ratio: np.ndarray | None = None):
        """The flags (M,) bool of many estimates.

        Refined ones by their bend ratios (M,), the network's by their masks (M, C, S, S); the
        network's are all False without a threshold.
        """
        if bend_ratio is not None:
            return np.asarray(bend_ratio, dtype=float) > self.bend_threshold
        if masks is None or self.mask_threshold is None:
            return np.zeros(0 if masks is None else len(masks), dtype=bool)
        return self.mask_distance(masks) > self.mask_threshold


def load_novelty(run_dir: str | os.PathLike, tip: int) -> NoveltyModel | None:
    """The run's novelty model, or None for a run trained before VOKE wrote the files.

    A run calibrated before the current flag (a ``novelty.json`` without ``version``) gets its
    distances and the refinement's own limit only (recalibrate it: ``tools/coverage_analysis.py
    RUN --calibrate``).
    """
    run_dir = Path(run_dir)
    path = run_dir / NOVELTY_FILE
    if not path.is_file() or not (run_dir / TRAINING_POSES_FILE).is_file():
        return None
    try:
        data = json.loads(path.read_text())
        current = data.get("version") == NOVELTY_VERSION
        network = data.get("network") if current else None
        refined = data.get("refined") if current else None
        mask_threshold = None if not network else float(network["threshold"])
        bend_threshold = None if not refined else float(refined["threshold"])
    except (ValueError, KeyError, TypeError, AttributeError) as err:
        raise ValueError(f"{path}: not a novelty file ({err})") from err
    thumbnails = read_training_thumbnails(run_dir)
    return NoveltyModel(
        read_training_poses(run_dir), tip, thumbnails, mask_threshold, bend_threshold
    )


# --------------------------------------------------------------------------------------------
# Calibration on the validation split
# --------------------------------------------------------------------------------------------


def tip_error_mm(estimates: np.ndarray, truth: np.ndarray, tip: int) -> np.ndarray:
    """(M,) tip errors, mm, of estimates and truths (M, K, 3), metres."""
    return np.linalg.norm(np.asarray(estimates)[:, tip] - np.asarray(truth)[:, tip], axis=-1) * 1e3


def refit_validation(
    masks: np.ndarray, predicted: np.ndarray, truth: np.ndarray, robot, cameras, seed: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """Refine validation frames from the network's estimates and from random poses.

    The validation frames' own refinements rarely run off (their poses lie next to the
    training ones), so each frame is also refined from :data:`RANDOM_STARTS` random poses
    within the robot's limits (:func:`voke.coverage.random_kxy`): on the same masks some of
    those fits converge and some run off, which places the threshold between them.

    Args:
        masks: (M, C, S, S) bool, the validation frames' masks.
        predicted: (M, K, 3) the network's estimates, metres.
        truth: (M, K, 3) the true key points, metres.
        robot: the run's robot.
        cameras: the cameras' geometry in mask order (:func:`voke.refine.rig_cameras`).
        seed: the random starts' seed.

    Returns:
        bend ratios and tip errors (mm) of the fits, each (M * (1 + RANDOM_STARTS),).
    """
    from voke.refine import refine_silhouette, start_from_keypoints
    from voke.training.targets import tip_index

    starts = random_kxy(robot, RANDOM_STARTS * len(masks), seed).reshape(
        len(masks), RANDOM_STARTS, robot.n_sections, 2
    )
    tip = tip_index(robot)
    bend, error = [], []
    for i in range(len(masks)):
        for start in [start_from_keypoints(predicted[i], robot), *starts[i]]:
            fit = refine_silhouette(masks[i], cameras, robot, start)
            bend.append(fit.bend_ratio)
            error.append(np.linalg.norm(fit.keypoints[tip] - truth[i, tip]) * 1e3)
    return np.array(bend), np.array(error)


def calibrate(
    train_thumbnails: np.ndarray,
    val_masks: np.ndarray,
    val_predicted: np.ndarray,
    val_truth: np.ndarray,
    robot,
    cameras=None,
) -> dict:
    """``novelty.json``'s contents from the validation split.

    Args:
        train_thumbnails: (N, D) the training frames' mask thumbnails.
        val_masks: (M, C, S, S) bool, the validation frames' masks.
        val_predicted: (M, K, 3) the network's estimates of them, metres.
        val_truth: (M, K, 3) their true key points, metres.
        robot: the run's robot (tip, length, limits).
        cameras: the cameras' geometry in mask order, or None where their poses are unknown
            (then the refined threshold is the refinement's own limit).
    """
    from voke.training.targets import tip_index

    length_mm = robot.length_m * 1e3
    large_mm, small_mm = LARGE_SHARE * length_mm, SMALL_SHARE * length_mm
    error = tip_error_mm(val_predicted, val_truth, tip_index(robot))
    data: dict = {
        "version": NOVELTY_VERSION,
        "predicts": "the tip error of the estimate the live output gives: the refined one "
        "where the live path refines, else the network's",
        "large_mm": large_mm,
        "small_mm": small_mm,
        "network": None,
        "refined": None,
    }
    distance = MaskIndex(train_thumbnails).distance(mask_thumbnails(val_masks))
    if len(distance) >= NOVELTY_BINS:
        found = novelty_threshold(distance, error, GROWTH_FACTOR, NOVELTY_BINS)
        data["network"] = {
            "measure": "mask_distance",
            "threshold": found.threshold_mm,
            "base_error_mm": found.base_error_mm,
            "factor": found.factor,
            "n_frames": found.n_frames,
            "from": "the validation frames sorted by the distance of their masks from the "
            "training masks, in equal-count bins: the first bin whose median tip error "
            "exceeds factor times that of the lowest quarter",
        }
    if cameras is not None and len(val_masks):
        pick = np.unique(np.linspace(0, len(val_masks) - 1, MAX_REFIT_FRAMES).astype(int))
        bend, fit_error = refit_validation(
            val_masks[pick], val_predicted[pick], val_truth[pick], robot, cameras
        )
        threshold = separating_threshold(bend, fit_error, large_mm, small_mm)
        if threshold is not None:  # never below what the arm can bend
            threshold = max(threshold, MIN_BEND_THRESHOLD)
        data["refined"] = {
            "measure": "bend_ratio",
            "threshold": threshold,
            "n_fits": int(len(bend)),
            "n_large": int(np.sum(fit_error > large_mm)),
            "n_small": int(np.sum(fit_error < small_mm)),
            "from": f"refits of the validation frames from the network's estimates and from "
            f"{RANDOM_STARTS} random poses each: the bend ratio that best separates the fits "
            "with a tip error above large_mm from those below small_mm, at least "
            f"{MIN_BEND_THRESHOLD} (null: the refinement's own limit)",
        }
    return data


def write_novelty(run_dir: str | os.PathLike, data: dict) -> None:
    """Write ``novelty.json``."""
    atomic_write_text(Path(run_dir) / NOVELTY_FILE, json.dumps(data, indent=2) + "\n")


def run_cameras(run, poses: dict[str, np.ndarray] | None = None):
    """The run's cameras for the refined threshold, or None where a pose is unknown.

    Args:
        run: the loaded run (its rig's intrinsics, crop boxes and simulated poses).
        poses: measured poses ``{camera: T_base_cam (4, 4)}`` (a ``voke-align save``
            reference's), which win over the rig's simulated ones.
    """
    from voke.refine import rig_cameras

    if run.rig is None:
        return None
    try:
        return rig_cameras(run.rig, run.cameras, poses)
    except ValueError:  # a real rig without a reference: no pose to refine with
        return None


def write_run_novelty(
    run_dir: str | os.PathLike,
    keypoints: np.ndarray,
    frames,
    packed,
    splits: dict,
    poses: dict[str, np.ndarray] | None = None,
) -> dict | None:
    """Write a finished run's training poses and its novelty thresholds from its validation split.

    Args:
        run_dir: the run folder (its ``best.pt`` predicts the validation frames).
        keypoints: (N, K, 3) the dataset's true key points, metres.
        frames: (N,) the dataset's frame numbers.
        packed: (N, C, S, S/8) the dataset's packed masks.
        splits: ``{train, val, test: indices}``.
        poses: the cameras' measured poses, where the rig has no simulated ones.

    Returns:
        ``novelty.json``'s contents, or None when the validation split is empty (then only
        the training poses are written and estimates are never flagged).
    """
    from voke.training.masks import unpack_masks
    from voke.training.run import load_run

    run = load_run(run_dir)
    size = run.preprocess.output_size
    train = np.asarray(splits["train"])
    thumbnails = np.concatenate(
        [
            mask_thumbnails(unpack_masks(packed[train[i : i + 256]], size))
            for i in range(0, len(train), 256)
        ]
    )
    write_training_poses(run_dir, keypoints[train], np.asarray(frames)[train], thumbnails)
    val = np.asarray(splits["val"])
    if len(val) == 0:
        return None
    masks = unpack_masks(packed[val], size).astype(bool)
    predicted = np.concatenate(
        [run.predict_keypoints(masks[i : i + 128]) for i in range(0, len(val), 128)]
    )
    data = calibrate(
        thumbnails, masks, predicted, keypoints[val], run.robot, run_cameras(run, poses)
    )
    write_novelty(run_dir, data)
    return data
