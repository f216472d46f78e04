"""The live path's mask preprocessing equals the reference pipeline bit for bit."""

from __future__ import annotations

import dataclasses
import itertools

import cv2
import numpy as np
import pytest

from voke.config import CropConfig, PreprocessConfig
from voke.live.fast_preprocess import SORT7, FastMasker, Median7, PairMasker, SplitMedian7
from voke.preprocess import preprocess_image, preprocess_pair


def test_sort7_sorts_every_binary_input():
    # 0-1 principle: a comparator network that sorts every 0/1 input sorts every input.
    for bits in itertools.product((0, 1), repeat=7):
        wires = list(bits)
        for i, j in SORT7:
            if wires[i] > wires[j]:
                wires[i], wires[j] = wires[j], wires[i]
        assert wires == sorted(bits)


@pytest.mark.parametrize("shape", [(256, 256), (37, 53), (7, 9), (128, 128)])
def test_median7_equals_opencv(shape):
    rng = np.random.default_rng(sum(shape))
    median = Median7(*shape)
    images = [
        rng.integers(0, 256, shape, dtype=np.uint8),
        (rng.integers(0, 3, shape) * 127).astype(np.uint8),  # many ties
        np.full(shape, 200, np.uint8),
        np.tile(np.arange(shape[1], dtype=np.uint8), (shape[0], 1)),  # a ramp: border effects
    ]
    for image in images:
        np.testing.assert_array_equal(median(image), cv2.medianBlur(image, 7))


def test_median7_of_several_images_at_once_and_split_in_two_parts():
    rng = np.random.default_rng(7)
    images = [rng.integers(0, 256, (64, 48), dtype=np.uint8) for _ in range(2)]
    expected = [cv2.medianBlur(image, 7) for image in images]
    np.testing.assert_array_equal(Median7(64, 48, count=2)(images), np.stack(expected))
    for top_rows in (1, 20, 60):
        split = SplitMedian7(64, 48, top_rows)
        top = split.top(images)
        for i, image in enumerate(images):
            np.testing.assert_array_equal(np.vstack([top[i], split.bottom(image)]), expected[i])
    with pytest.raises(ValueError, match="top_rows must lie in 1..60"):
        SplitMedian7(64, 48, 61)


def test_median7_rejects_other_shapes():
    with pytest.raises(ValueError, match=r"expected a \(8, 8\) uint8 image"):
        Median7(8, 8)(np.zeros((8, 9), np.uint8))


CONFIGS = [
    PreprocessConfig(),
    dataclasses.replace(PreprocessConfig(), invert=False),
    dataclasses.replace(PreprocessConfig(), threshold_method="gaussian", threshold_c=3.0),
    dataclasses.replace(PreprocessConfig(), median_ksize=5, erode_iterations=2),
    dataclasses.replace(PreprocessConfig(), output_size=128, median_ksize=1),
]
CROPS = [None, CropConfig(x=150, y=40, size=400), CropConfig(x=0, y=0, size=256)]


@pytest.mark.parametrize("cfg", CONFIGS, ids=lambda c: f"S{c.output_size}-m{c.median_ksize}")
def test_fast_masks_equal_reference_on_rendered_frames(sim_dataset, cfg):
    from voke.data.dataset import read_dataset

    ds = read_dataset(sim_dataset)
    frames = np.linspace(0, len(ds) - 1, 6).astype(int)
    for crop in CROPS:
        masker = FastMasker(crop, cfg)
        for i in frames:
            for cam in ds.meta.cameras:
                image = ds.load_image(cam, int(i))
                expected = preprocess_image(image, crop, cfg)
                np.testing.assert_array_equal(masker(image), expected)
                gray = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
                np.testing.assert_array_equal(masker(gray), preprocess_image(gray, crop, cfg))


def test_pair_masker_equals_preprocess_pair(sim_dataset):
    from voke.data.dataset import read_dataset

    ds = read_dataset(sim_dataset)
    crops = [CropConfig(x=100, y=20, size=440), None]
    cfg = PreprocessConfig()
    for parallel, fraction in ((True, 0.75), (True, 0.2), (False, 0.75)):
        masker = PairMasker(crops, cfg, parallel=parallel, split_fraction=fraction)
        for i in (3, 120):
            images = [ds.load_image(c, i) for c in ds.meta.cameras]
            masks = masker(images)
            assert masks.shape == (2, 256, 256) and masks.dtype == bool
            np.testing.assert_array_equal(masks, preprocess_pair(images, crops, cfg))
            assert masks.any()  # the robot is in view: a real test of the pipeline
        masker.close()
    with pytest.raises(ValueError, match="expected 2 images"):
        PairMasker(crops, cfg)([images[0]])
