"""Mask preprocessing for the live path: both cameras at once, the same masks as
:func:`voke.preprocess.preprocess_image`, faster.

:class:`PairMasker` turns one image per camera into the (C, S, S) network input. The cameras are
preprocessed in parallel threads (OpenCV releases the GIL).
"""

from __future__ import annotations

import threading
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from voke.config import CropConfig, PreprocessConfig
from voke.preprocess import preprocess_image


class PairMasker:
    """One image per camera -> (C, S, S) bool masks, cameras in parallel threads.

    Args:
        crops: one crop box (or None for the centred square) per camera, in camera order.
        cfg: the preprocessing parameters (the run's).
        parallel: preprocess the cameras in parallel threads.
    """

    def __init__(
        self, crops: Sequence[CropConfig | None], cfg: PreprocessConfig, parallel: bool = True
    ) -> None:
        self.crops = list(crops)
        self.cfg = cfg
        self.parallel = parallel and len(self.crops) > 1
        self._pool: ThreadPoolExecutor | None = None
        self._lock = threading.Lock()

    def mask(self, image: np.ndarray, camera_index: int) -> np.ndarray:
        """(H, W, 3) uint8 RGB of camera ``camera_index`` -> (S, S) bool."""
        return preprocess_image(image, self.crops[camera_index], self.cfg)

    def __call__(self, images: Sequence[np.ndarray]) -> np.ndarray:
        if len(images) != len(self.crops):
            raise ValueError(
                f"expected {len(self.crops)} images (one per camera), got {len(images)}"
            )
        size = self.cfg.output_size
        out = np.empty((len(images), size, size), dtype=bool)
        if not self.parallel:
            for i, image in enumerate(images):
                out[i] = self.mask(image, i)
            return out
        with self._lock:
            if self._pool is None:
                self._pool = ThreadPoolExecutor(len(images) - 1, thread_name_prefix="voke-mask")
        futures = [self._pool.submit(self.mask, images[i], i) for i in range(1, len(images))]
        out[0] = self.mask(images[0], 0)
        for i, future in enumerate(futures, start=1):
            out[i] = future.result()
        return out

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None
