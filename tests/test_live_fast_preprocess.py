"""The live path's mask preprocessing equals the reference pipeline bit for bit."""

from __future__ import annotations

import dataclasses
import itertools

import cv2
import numpy as np
import pytest

from voke.config import CropConfig, PreprocessConfig
from voke.live.fast_preprocess import (
    SORT7,
    FastMasker,
    Median7,
    PairMasker,
    thresholded_median,
)
from voke.live.kernels import AreaResize, area_taps
from voke.preprocess import preprocess_image, preprocess_pair


def test_sort7_sorts_every_binary_input():
    # 0-1 principle: a comparator network that sorts every 0/1 input sorts every input.
    for bits in itertools.product((0, 1), repeat=7):
        wires = list(bits)
        for i, j in SORT7:
            if wires[i] > wires[j]:
                wires[i], wires[j] = wires[j], wires[i]
        assert wires == sorted(bits)


@pytest.mark.parametrize("shape", [(256, 256), (37, 53), (7, 9), (1, 1), (128, 128)])
@pytest.mark.parametrize("strip_rows", [1, 5, 16, 300])
def test_median7_equals_opencv(shape, strip_rows):
    rng = np.random.default_rng(sum(shape))
    median = Median7(*shape, strip_rows=strip_rows)
    images = [
        rng.integers(0, 256, shape, dtype=np.uint8),
        (rng.integers(0, 3, shape) * 127).astype(np.uint8),  # many ties
        np.full(shape, 200, np.uint8),
        np.tile(np.arange(shape[1], dtype=np.uint8), (shape[0], 1)),  # a ramp: border effects
    ]
    for image in images:
        np.testing.assert_array_equal(median(image), cv2.medianBlur(image, 7))


@pytest.mark.parametrize("src_size", [480, 400, 333, 257, 300, 700])
def test_area_resize_equals_opencv(src_size):
    rng = np.random.default_rng(src_size)
    resize = AreaResize(src_size, 256)
    noise = rng.integers(0, 256, (src_size, src_size), dtype=np.uint8)
    images = [
        noise,  # every rounding case many times over
        cv2.GaussianBlur(noise, (0, 0), 3),
        np.full((src_size, src_size), 255, np.uint8),  # saturation
        np.tile(np.arange(src_size) % 256, (src_size, 1)).astype(np.uint8),
    ]
    for image in images:
        expected = cv2.resize(image, (256, 256), interpolation=cv2.INTER_AREA)
        np.testing.assert_array_equal(resize(image), expected)


@pytest.mark.parametrize("ksize", [1, 3, 7, 17])
def test_thresholded_median_equals_median_then_threshold(ksize):
    rng = np.random.default_rng(ksize)
    for shape, level in (((64, 64), 30.0), ((37, 90), 30.5), ((256, 256), 127), ((20, 20), 0)):
        # grey levels near the threshold, in blobs and noise, so that windows are close calls
        noise = rng.integers(-4, 5, shape)
        blobs = cv2.resize(rng.integers(0, 2, (6, 6)).astype(np.uint8), shape[::-1]).astype(int) * 8
        image = np.clip(int(level) - 4 + blobs + noise, 0, 255).astype(np.uint8)
        median = cv2.medianBlur(image, ksize) if ksize > 1 else image
        expected = cv2.threshold(median, level, 255, cv2.THRESH_BINARY_INV)[1]
        got = thresholded_median(image, ksize, level)
        assert got.dtype == np.uint8 and got.shape == shape
        np.testing.assert_array_equal(got, expected)
        assert 0 < np.count_nonzero(expected) < expected.size or level == 0


def test_area_taps_sum_to_one_and_reject_other_cases():
    index, weight = area_taps(480, 256)
    assert index.shape == weight.shape == (256, 3)
    np.testing.assert_allclose(weight.sum(axis=1), 1.0, atol=1e-6)
    assert index.min() == 0 and index.max() == 479
    with pytest.raises(ValueError, match="shrinks"):
        area_taps(200, 256)
    with pytest.raises(ValueError, match="integer shrink"):
        AreaResize(512, 256)
    with pytest.raises(ValueError, match=r"expected a \(480, 480\) uint8 image"):
        AreaResize(480, 256)(np.zeros((480, 481), np.uint8))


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
CROPS = [
    None,
    CropConfig(x=150, y=40, size=400),
    CropConfig(x=0, y=0, size=256),
    CropConfig(x=64, y=0, size=128),  # an enlargement for the 256 px configs
]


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
    for parallel in (True, False):
        masker = PairMasker(crops, cfg, parallel=parallel)
        for i in (3, 120):
            images = [ds.load_image(c, i) for c in ds.meta.cameras]
            masks = masker(images)
            assert masks.shape == (2, 256, 256) and masks.dtype == bool
            np.testing.assert_array_equal(masks, preprocess_pair(images, crops, cfg))
            assert masks.any()  # the robot is in view: a real test of the pipeline
        masker.close()
    with pytest.raises(ValueError, match="expected 2 images"):
        PairMasker(crops, cfg)([images[0]])
