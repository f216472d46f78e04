"""The novelty flag: mask thumbnails and their distances, the separating threshold, the model's
answer for refined and unrefined estimates, novelty.json (current and older), the calibration's
refits, and the live engine handing the masks and the fit to it."""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest

from voke.coverage import MaskIndex, mask_thumbnails, random_kxy, separating_threshold
from voke.refine import MAX_BEND_RATIO, rig_cameras
from voke.training.novelty import (
    NOVELTY_FILE,
    RANDOM_STARTS,
    NoveltyModel,
    calibrate,
    load_novelty,
    write_novelty,
    write_training_poses,
)


def _blob_masks(x: int, size: int = 64) -> np.ndarray:
    """(2, size, size) bool: a 16-pixel square at column ``x`` in both cameras."""
    masks = np.zeros((2, size, size), bool)
    masks[:, 20:36, x : x + 16] = True
    return masks


def test_thumbnails_are_the_share_of_pixels_on_per_cell():
    masks = np.zeros((2, 64, 64), bool)
    masks[0, :4, :2] = True  # half of the first 4 x 4 cell of camera 0
    thumb = mask_thumbnails(masks)
    assert thumb.shape == (2 * 16 * 16,) and thumb.dtype == np.float32
    assert thumb[0] == pytest.approx(0.5) and thumb[1:].sum() == 0
    assert mask_thumbnails(masks[None]).shape == (1, 512)
    odd = mask_thumbnails(np.ones((1, 2, 70, 70), bool))  # 4-pixel cells, 6 rows left out
    assert odd.shape == (1, 512) and np.all(odd == 1.0)
    with pytest.raises(ValueError, match="smaller than"):
        mask_thumbnails(np.ones((2, 8, 8), bool))


def test_mask_distance_grows_as_the_masks_leave_the_training_ones():
    train = mask_thumbnails(np.stack([_blob_masks(x) for x in range(0, 20, 2)]))
    index = MaskIndex(train, neighbours=1)
    seen, near, far = (mask_thumbnails(_blob_masks(x)[None]) for x in (4, 5, 44))
    assert index.distance(seen)[0] == pytest.approx(0.0, abs=1e-6)
    assert 0 < index.distance(near)[0] < index.distance(far)[0]
    averaged = MaskIndex(train, neighbours=3).distance(seen)[0]
    assert averaged > 0  # the second and third nearest lie 2 px away
    with pytest.raises(ValueError, match="another mask size"):
        index.distance(np.zeros((1, 10)))


def test_separating_threshold_lies_in_the_gap_or_where_the_groups_overlap_least():
    error = np.array([1.0, 2.0, 1.5, 20.0, 30.0, 25.0])
    score = np.array([0.5, 0.7, 0.6, 1.5, 3.0, 2.0])
    assert separating_threshold(score, error, 10.0, 3.0) == pytest.approx((0.7 + 1.5) / 2)
    # one small-error frame scores above one large-error frame: the best cut misses one
    overlap = np.array([0.5, 2.5, 0.6, 1.5, 3.0, 2.0])
    found = separating_threshold(overlap, error, 10.0, 3.0)
    flagged = overlap > found
    assert flagged[error > 10].mean() - flagged[error < 3].mean() == pytest.approx(2 / 3)
    assert separating_threshold(score[:3], error[:3], 10.0, 3.0) is None


def _train_poses() -> np.ndarray:
    train = np.zeros((4, 2, 3))
    train[:, :, 2] = [[0.1, 0.2]] * 4
    train[:, 1, 0] = [0.0, 0.01, 0.02, 0.03]
    return train


def test_the_model_flags_a_refined_estimate_by_its_bend_and_the_network_by_its_masks():
    train = _train_poses()
    thumbs = mask_thumbnails(np.stack([_blob_masks(x) for x in range(0, 20, 2)]))
    model = NoveltyModel(train, 1, thumbs, mask_threshold=5.0, bend_threshold=1.3)
    estimate = train[1].copy()
    estimate[1, 0] += 0.002
    ran_off = model.assess(estimate, _blob_masks(4), SimpleNamespace(bend_ratio=2.4))
    assert ran_off.novel and ran_off.measure == "bend_ratio" and ran_off.score == 2.4
    assert ran_off.novelty_mm == pytest.approx(1.0)  # the distance is still reported
    assert not model.assess(estimate, _blob_masks(44), SimpleNamespace(bend_ratio=0.9)).novel
    seen, new = model.assess(estimate, _blob_masks(4)), model.assess(estimate, _blob_masks(44))
    assert not seen.novel and new.novel and new.measure == "mask_distance"
    assert not model.assess(estimate).novel  # no masks, no flag
    assert model.flags(bend_ratio=np.array([1.0, 1.5])).tolist() == [False, True]
    both = np.stack([_blob_masks(4), _blob_masks(44)])
    assert model.flags(masks=both).tolist() == [False, True]
    plain = NoveltyModel(train, 1)  # no thresholds: the refinement's own limit, no mask flag
    assert plain.bend_threshold == MAX_BEND_RATIO and not plain.flags(masks=both).any()


def test_novelty_files_round_trip_and_an_older_file_keeps_only_the_distances(tmp_path):
    thumbs = mask_thumbnails(np.stack([_blob_masks(x) for x in range(0, 20, 2)]))
    write_training_poses(tmp_path, _train_poses(), np.arange(4), thumbs)
    assert load_novelty(tmp_path, tip=1) is None  # no novelty.json yet
    write_novelty(
        tmp_path,
        {"version": 2, "network": {"threshold": 0.05}, "refined": {"threshold": 1.25}},
    )
    model = load_novelty(tmp_path, tip=1)
    assert model.mask_threshold == pytest.approx(0.05) and model.bend_threshold == 1.25
    assert model.assess(_train_poses()[0], _blob_masks(44)).novel
    (tmp_path / NOVELTY_FILE).write_text(json.dumps({"threshold_mm": 20.0}))  # last session's
    older = load_novelty(tmp_path, tip=1)
    assert older.mask_threshold is None and older.bend_threshold == MAX_BEND_RATIO
    (tmp_path / NOVELTY_FILE).write_text(json.dumps({"version": 2, "network": {"x": 1}}))
    with pytest.raises(ValueError, match="not a novelty file"):
        load_novelty(tmp_path, tip=1)


def test_calibration_places_both_thresholds_from_the_validation_frames(robot, rig):
    from voke.coverage import keypoints_of_kxy
    from voke.training.synthetic import _dilate, model_masks

    cameras = rig_cameras(rig, rig.camera_names)
    kxy = random_kxy(robot, 10, seed=4) * 0.6
    truth = keypoints_of_kxy(kxy, robot)
    masks = np.stack(
        [np.stack([_dilate(m, 2) for m in model_masks(k, robot, cameras, 256)]) for k in kxy]
    )
    train = mask_thumbnails(masks[:5])
    predicted = truth + 0.004  # the network 7 mm off
    data = calibrate(train, masks, predicted, truth, robot, cameras)
    assert data["version"] == 2 and data["large_mm"] == pytest.approx(0.03 * 335)
    assert data["network"]["measure"] == "mask_distance" and data["network"]["n_frames"] == 10
    refined = data["refined"]
    assert refined["measure"] == "bend_ratio" and refined["n_fits"] == 10 * (1 + RANDOM_STARTS)
    assert refined["n_small"] >= 10  # at least every fit from the network's estimate converged
    if refined["threshold"] is not None:  # random starts that ran off: the cut between them
        assert 1.0 <= refined["threshold"] < 50  # never below what the arm can bend
    assert calibrate(train, masks, predicted, truth, robot, None)["refined"] is None


def test_the_live_engine_hands_the_masks_and_the_fit_to_the_novelty(sim_dataset):
    from voke.config import PreprocessConfig
    from voke.live.pipeline import Pipeline
    from voke.preprocess import preprocess_pair
    from voke.sources import DatasetSource
    from voke.training.novelty import Novelty

    def preprocess(frame):
        images = [frame.images["cam0"], frame.images["cam1"]]
        return preprocess_pair(images, [None, None], PreprocessConfig())

    class Refiner:  # stands in for SilhouetteRefiner: moves the estimate, says how it bent
        def __call__(self, masks, keypoints, pcc):
            return SimpleNamespace(keypoints=keypoints + 1.0, pcc=None, bend_ratio=3.0)

        def doubtful(self, refinement):
            return False

    seen = []

    def novelty(keypoints, masks, refinement):
        seen.append((keypoints.copy(), masks.shape, refinement))
        return Novelty(1.5, refinement.bend_ratio > 2.0, refinement.bend_ratio, "bend_ratio")

    received = []

    class Collect:
        name = "collect"

        def send(self, estimate):
            received.append(estimate)

        def close(self):
            pass

    pipe = Pipeline(
        DatasetSource(sim_dataset),
        preprocess,
        lambda masks: (np.zeros((3, 3)), None),
        refine=Refiner(),
        sinks=[Collect()],
        lossless=True,
        max_estimates=2,
        novelty=novelty,
    )
    pipe.start()
    assert pipe.wait(60)
    pipe.stop()
    assert len(seen) >= 2 and not pipe.errors
    keypoints, shape, refinement = seen[0]
    assert np.all(keypoints == 1.0)  # the refined estimate, which the live output gives
    assert shape == (2, 256, 256) and refinement.bend_ratio == 3.0
    assert received and received[0].novel and received[0].novelty_mm == 1.5
