"""The run's training poses and novelty threshold: how unlike its training poses an estimate is.

Training writes two files into the run folder:

- ``training_poses.npz``: ``keypoints`` (N, K, 3) metres and ``frames`` (N,), the true key
  points of the training split;
- ``novelty.json``: the threshold above which an estimate counts as novel, taken from the
  validation split: the network's estimates of the validation frames, each one's novelty (the
  distance from the estimate to the nearest training pose, averaged over the key points) and
  tip error; the threshold is where the error starts to grow
  (:func:`voke.coverage.novelty_threshold`: the first of eight equal-count novelty bins whose
  median tip error exceeds twice that of the lowest quarter).

:class:`NoveltyModel` answers, per estimate, its novelty in mm and whether it is above the
threshold (the live engine's ``novelty_mm`` and ``novel``).
"""

from __future__ import annotations

import io
import json
import os
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from voke.coverage import NoveltyThreshold, PoseIndex, novelty_threshold
from voke.io import atomic_write_bytes, atomic_write_text

TRAINING_POSES_FILE = "training_poses.npz"
NOVELTY_FILE = "novelty.json"
#: how the error's growth is defined (see :func:`voke.coverage.novelty_threshold`)
GROWTH_FACTOR = 2.0
NOVELTY_BINS = 8


def write_training_poses(run_dir: str | os.PathLike, keypoints: np.ndarray, frames) -> None:
    """Write the training split's true key points (N, K, 3), metres, and frame numbers (N,)."""
    buf = io.BytesIO()
    np.savez(buf, keypoints=np.asarray(keypoints, dtype=np.float64), frames=np.asarray(frames))
    atomic_write_bytes(Path(run_dir) / TRAINING_POSES_FILE, buf.getvalue())


def read_training_poses(run_dir: str | os.PathLike) -> np.ndarray:
    """The run's training key points (N, K, 3), metres.

    Raises:
        FileNotFoundError: the run has no ``training_poses.npz`` (trained before it existed).
    """
    path = Path(run_dir) / TRAINING_POSES_FILE
    if not path.is_file():
        raise FileNotFoundError(f"{path}: not found (the run was trained before VOKE wrote it)")
    with np.load(path, allow_pickle=False) as data:
        return np.asarray(data["keypoints"])


def calibrate(
    train_keypoints: np.ndarray, val_predicted: np.ndarray, val_truth: np.ndarray, tip: int
) -> NoveltyThreshold:
    """The novelty threshold from the validation split's estimates and truths (M, K, 3), metres."""
    index = PoseIndex(train_keypoints, tip)
    novelty = index.query(val_predicted).mean_mm
    error = np.linalg.norm(val_predicted[:, tip] - val_truth[:, tip], axis=-1) * 1000.0
    return novelty_threshold(novelty, error, GROWTH_FACTOR, NOVELTY_BINS)


def write_novelty(run_dir: str | os.PathLike, threshold: NoveltyThreshold) -> None:
    """Write ``novelty.json`` with the threshold and how it was found."""
    data = {
        **asdict(threshold),
        "measure": "distance of the estimate from the nearest training pose, mean over the key "
        "points, mm",
        "from": "the validation split: the first of equal-count novelty bins whose median tip "
        "error exceeds factor times that of the lowest quarter",
    }
    atomic_write_text(Path(run_dir) / NOVELTY_FILE, json.dumps(data, indent=2) + "\n")


@dataclass(frozen=True)
class Novelty:
    """One estimate's novelty.

    Attributes:
        novelty_mm: distance from the estimate to the nearest training pose, averaged over the
            key points, mm.
        novel: ``novelty_mm`` above the run's threshold.
    """

    novelty_mm: float
    novel: bool


class NoveltyModel:
    """The run's training poses and threshold, for per-estimate novelty.

    Args:
        train_keypoints: (N, K, 3) the training poses, metres.
        threshold_mm: the novelty above which an estimate is novel, mm.
        tip: index of the tip key point.
    """

    def __init__(self, train_keypoints: np.ndarray, threshold_mm: float, tip: int) -> None:
        self.index = PoseIndex(train_keypoints, tip)
        self.threshold_mm = float(threshold_mm)

    def assess(self, keypoints: np.ndarray) -> Novelty:
        """The novelty of one estimate (K, 3), metres."""
        value = float(self.index.query(keypoints).mean_mm[0])
        return Novelty(value, bool(value > self.threshold_mm))

    def novelty_mm(self, keypoints: np.ndarray) -> np.ndarray:
        """Novelty (M,) mm of estimates (M, K, 3), metres."""
        return self.index.query(keypoints).mean_mm


def load_novelty(run_dir: str | os.PathLike, tip: int) -> NoveltyModel | None:
    """The run's novelty model, or None for a run trained before VOKE wrote the files."""
    run_dir = Path(run_dir)
    path = run_dir / NOVELTY_FILE
    if not path.is_file() or not (run_dir / TRAINING_POSES_FILE).is_file():
        return None
    try:
        threshold = float(json.loads(path.read_text())["threshold_mm"])
    except (ValueError, KeyError, TypeError) as err:
        raise ValueError(f"{path}: not a novelty file ({err})") from err
    return NoveltyModel(read_training_poses(run_dir), threshold, tip)


def write_run_novelty(
    run_dir: str | os.PathLike, keypoints: np.ndarray, frames, packed, splits: dict
) -> NoveltyThreshold | None:
    """Write a finished run's training poses and its novelty threshold from its validation split.

    Args:
        run_dir: the run folder (its ``best.pt`` predicts the validation frames).
        keypoints: (N, K, 3) the dataset's true key points, metres.
        frames: (N,) the dataset's frame numbers.
        packed: (N, C, S, S/8) the dataset's packed masks.
        splits: ``{train, val, test: indices}``.

    Returns:
        The threshold, or None when the validation split is too small to place one (then
        only the training poses are written and estimates are never flagged).
    """
    from voke.training.masks import unpack_masks
    from voke.training.run import load_run
    from voke.training.targets import tip_index

    train = splits["train"]
    write_training_poses(run_dir, keypoints[train], np.asarray(frames)[train])
    val = splits["val"]
    if len(val) < NOVELTY_BINS:
        return None
    run = load_run(run_dir)
    size = run.preprocess.output_size
    predicted = np.concatenate(
        [
            run.predict_keypoints(unpack_masks(packed[val[i : i + 128]], size))
            for i in range(0, len(val), 128)
        ]
    )
    threshold = calibrate(keypoints[train], predicted, keypoints[val], tip_index(run.robot))
    write_novelty(run_dir, threshold)
    return threshold
