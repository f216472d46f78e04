"""Preprocessed masks of a whole dataset, computed once and cached next to it, bit-packed.

The cache file ``<cache dir>/masks-<key>.npz`` (default cache dir: ``DATASET/.cache``) holds
``packed``: (N, C, S, S/8) uint8 (``np.packbits`` along the last axis) and ``frame``: (N,). The
key hashes everything the masks depend on: the preprocessing config, the crop boxes, the pixels
of the background images, the camera order and the bytes of frames.csv; so a changed config,
background or dataset gets a new file and an old one is never reused by mistake. Files are
written through a temporary file and a rename.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from voke.config import CropConfig, PreprocessConfig, config_to_dict
from voke.data.dataset import Dataset
from voke.io import atomic_open
from voke.preprocess import preprocess_pair
from voke.progress import progress_bar

CACHE_DIRNAME = ".cache"


def image_digest(image: np.ndarray) -> str:
    """The SHA-256 hex digest of an image's shape, dtype and pixels."""
    h = hashlib.sha256(f"{image.shape} {image.dtype}".encode())
    h.update(np.ascontiguousarray(image).tobytes())
    return h.hexdigest()


def cache_key(
    dataset: Dataset,
    cfg: PreprocessConfig,
    crops: Sequence[CropConfig | None],
    backgrounds: Sequence[np.ndarray | None] | None = None,
) -> str:
    """A 16-hex-digit hash of everything the masks depend on.

    The preprocessing config, the crops, the backgrounds' pixels, the cameras and frames.csv.
    """
    h = hashlib.sha256()
    backgrounds = [None] * len(crops) if backgrounds is None else backgrounds
    description = {
        "preprocess": config_to_dict(cfg),
        "crops": [None if c is None else config_to_dict(c) for c in crops],
        "backgrounds": [None if b is None else image_digest(b) for b in backgrounds],
        "cameras": list(dataset.meta.cameras),
    }
    h.update(json.dumps(description, sort_keys=True).encode())
    h.update((dataset.root / "frames.csv").read_bytes())
    return h.hexdigest()[:16]


def cache_path(
    dataset: Dataset,
    cfg: PreprocessConfig,
    crops: Sequence[CropConfig | None],
    cache_dir: str | os.PathLike | None = None,
    backgrounds: Sequence[np.ndarray | None] | None = None,
) -> Path:
    """Where the masks of ``dataset`` under ``cfg``, ``crops`` and ``backgrounds`` are cached."""
    folder = Path(cache_dir) if cache_dir is not None else dataset.root / CACHE_DIRNAME
    return folder / f"masks-{cache_key(dataset, cfg, crops, backgrounds)}.npz"


def compute_masks(
    dataset: Dataset,
    cfg: PreprocessConfig,
    crops: Sequence[CropConfig | None],
    indices: Sequence[int] | None = None,
    progress: bool = True,
    backgrounds: Sequence[np.ndarray | None] | None = None,
) -> np.ndarray:
    """Preprocess frames of ``dataset``; returns packed masks (M, C, S, S/8) uint8.

    Args:
        dataset: the dataset.
        cfg: the pipeline's parameters.
        crops: one crop box (or None) per dataset camera.
        indices: frames to do (default: all).
        progress: show a progress bar.
        backgrounds: one image of the empty scene (or None) per dataset camera
            (:func:`voke.preprocess.rig_backgrounds`); None: none.
    """
    indices = range(len(dataset)) if indices is None else indices
    cams = dataset.meta.cameras
    out = np.empty((len(indices), len(cams), cfg.output_size, (cfg.output_size + 7) // 8), np.uint8)
    for j, i in enumerate(progress_bar(indices, desc="masks", unit="frame", disable=not progress)):
        pair = preprocess_pair([dataset.load_image(c, i) for c in cams], crops, cfg, backgrounds)
        out[j] = np.packbits(pair, axis=-1)
    return out


def load_or_compute_masks(
    dataset: Dataset,
    cfg: PreprocessConfig,
    crops: Sequence[CropConfig | None],
    cache_dir: str | os.PathLike | None = None,
    progress: bool = True,
    backgrounds: Sequence[np.ndarray | None] | None = None,
) -> np.ndarray:
    """The packed masks (N, C, S, S/8) of every frame, from the cache or computed and cached.

    ``backgrounds``: one image of the empty scene (or None) per dataset camera; None: none.
    """
    path = cache_path(dataset, cfg, crops, cache_dir, backgrounds)
    if path.is_file():
        with np.load(path) as data:
            packed = data["packed"]
            if np.array_equal(data["frame"], dataset.frame):
                return packed
    packed = compute_masks(dataset, cfg, crops, progress=progress, backgrounds=backgrounds)
    with atomic_open(path) as fh:
        np.savez_compressed(fh, packed=packed, frame=dataset.frame)
    return packed


def unpack_masks(packed: np.ndarray, size: int) -> np.ndarray:
    """(..., S, ceil(S/8)) packed -> (..., S, S) uint8 0/1."""
    return np.unpackbits(packed, axis=-1, count=size)
