"""Mask preprocessing for the live path.

The same masks as :func:`voke.preprocess.preprocess_image`, bit for bit, in less time.

:func:`voke.preprocess.preprocess_image` stays the definition of the masks (and the reference in
``tests/test_live_fast_preprocess.py``, which compares both on rendered frames for several
configs). What differs here:

1. Grayscale conversion (or the colour key's similarity, or the difference from the empty
   scene) of the crop box only (all are per pixel, so converting the crop equals cropping the
   converted image). The difference from the empty scene's channel maximum is OpenCV's
   (:func:`max_abs_difference`: split and ``max``, 0.1 ms of a 480 px crop where NumPy's
   maximum over strided channel views took 0.3-0.4 ms).
2. The INTER_AREA resize of a non-integer shrink (480 -> 256 px) by a compiled kernel with
   OpenCV's arithmetic (:class:`voke.live.kernels.AreaResize`); integer shrinks and
   enlargements stay with OpenCV, whose paths for them are fast.
3. The 7 x 7 median (OpenCV's ``medianBlur`` takes a slow histogram path for kernels above 5:
   2.7 ms of the 4.3 ms per frame) as a sorting network of whole-image min/max operations
   (:class:`Median7`): the rows of each 7-pixel column are sorted once for the whole image (16
   comparators), three neighbouring sorted columns are merged (odd-even merges, shared by every
   output pixel through horizontal shifts), two such 21-element runs are merged, and the 25th
   smallest of that 42-element run and the seventh column is selected with
   ``min_i max(a_i, b_(25-i))``. Only the comparisons that feed the median are kept: 238
   operations instead of a sort per pixel, run by a compiled kernel strip by strip. Borders are
   replicated as in OpenCV. Min and max of integers are exact, so the result equals
   ``cv2.medianBlur(image, 7)`` exactly.
4. For the methods with one fixed threshold level (``background``, ``color_key``), steps 4 and 5
   together by counting instead of sorting (:func:`thresholded_median`): a window's median is
   at most the level exactly when at least half of its pixels (25 of 49) are, so the threshold
   of the median is a box count of the thresholded pixels (0.09 ms where the sorting network
   and the threshold took 0.51 ms, a 256 px frame, medians on the AMD EPYC at load 7).
   Exactly the reference's threshold image, borders replicated as in OpenCV's median.
5. ``largest_component`` from the mask's runs of pixels (:class:`voke.live.kernels.LargestComponent`,
   0.03-0.06 ms where OpenCV's ``connectedComponentsWithStats`` takes 0.4-0.6 ms at 256 px),
   with OpenCV's choice among equally large regions. So the ``background`` method costs what
   the paper's adaptive threshold costs.
6. The cameras run in parallel threads (:class:`PairMasker`; the kernels and OpenCV release the
   GIL).

Every other step calls the same OpenCV function with the same arguments as the reference, or
the reference's own function (the threshold of the other methods:
:func:`voke.preprocess.threshold_image`; the morphology:
:func:`voke.preprocess.mask_from_threshold`).
"""

from __future__ import annotations

import dataclasses
import threading
from collections.abc import Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor

import cv2
import numpy as np

from voke.config import CropConfig, PreprocessConfig
from voke.live.kernels import AreaResize, LargestComponent, run_min_max_network
from voke.preprocess import (
    check_background_given,
    check_background_shape,
    check_threshold_method,
    fixed_threshold_level,
    mask_from_threshold,
    median_filter,
    resolve_crop,
    threshold_image,
    to_channel,
)


def max_abs_difference(image: np.ndarray, background: np.ndarray) -> np.ndarray:
    """:func:`voke.preprocess.background_difference` of two crops, exactly, by OpenCV alone.

    Args:
        image: (H, W, 3) uint8 RGB (a crop of a camera image, any strides), or (H, W) gray.
        background: the same crop of the camera's image of the empty scene.

    Returns:
        (H, W) uint8, ``max_c |image_c - background_c|``.
    """
    check_background_shape(image, background)
    difference = cv2.absdiff(image, background)
    if difference.ndim == 2:
        return difference
    red, green, blue = cv2.split(difference)
    return cv2.max(cv2.max(red, green), blue)


def thresholded_median(image: np.ndarray, ksize: int, level: float) -> np.ndarray:
    """``cv2.threshold(median_filter(image, ksize), level, 255, THRESH_BINARY_INV)``, exactly.

    The median of a window is at most ``level`` exactly when at least ``(ksize**2 + 1) / 2`` of
    its pixels are, so the result is 255 where a box count (borders replicated, as in OpenCV's
    median) of the pixels at most ``level`` reaches that, else 0. No sorting: a threshold, a
    box filter and a comparison.

    Args:
        image: (S, S) uint8, the resized channel.
        ksize: the median's odd kernel size (1: no median).
        level: the threshold level (OpenCV's rule for uint8: pixels above ``floor(level)`` go
            to 0).

    Returns:
        (S, S) uint8, 0 or 255.
    """
    at_most = cv2.threshold(image, level, 1, cv2.THRESH_BINARY_INV)[1]
    depth = cv2.CV_8U if ksize * ksize <= 255 else cv2.CV_16U
    counts = cv2.boxFilter(
        at_most, depth, (ksize, ksize), normalize=False, borderType=cv2.BORDER_REPLICATE
    )
    return cv2.threshold(counts, ksize * ksize // 2, 255, cv2.THRESH_BINARY)[1].astype(np.uint8)


#: An optimal 16-comparator sorting network for 7 inputs (checked by the 0-1 principle in the
#: tests).
SORT7 = (
    (0, 6), (2, 3), (4, 5), (0, 2), (1, 4), (3, 6), (0, 1), (2, 5),
    (3, 4), (1, 2), (4, 6), (2, 3), (4, 5), (1, 2), (3, 4), (5, 6),
)  # fmt: skip

_INF = None  # a wire holding +infinity (padding of a merge); comparisons with it are free

#: A reference to a whole-image signal: (node index, or -1 - k for the k-th padded input row;
#: horizontal shift in pixels).
Ref = tuple[int, int]


def _odd_even_merge(lo: int, n: int, r: int) -> Iterator[tuple[int, int]]:
    """Batcher's odd-even merge of wires lo..lo+n-1 whose halves are sorted (n a power of 2)."""
    step = r * 2
    if step < n:
        yield from _odd_even_merge(lo, n, step)
        yield from _odd_even_merge(lo + r, n, step)
        yield from ((i, i + r) for i in range(lo + r, lo + n - r, step))
    else:
        yield (lo, lo + r)


class _Network:
    """Builds a network of min/max operations on shifted whole-image signals."""

    def __init__(self) -> None:
        self.nodes: list[tuple[str, Ref, Ref]] = []

    def op(self, kind: str, a: Ref, b: Ref) -> Ref:
        self.nodes.append((kind, a, b))
        return (len(self.nodes) - 1, 0)

    def sort(self, wires: list[Ref], comparators) -> list[Ref]:
        wires = list(wires)
        for i, j in comparators:
            a, b = wires[i], wires[j]
            wires[i], wires[j] = self.op("min", a, b), self.op("max", a, b)
        return wires

    def merge(self, first: list[Ref], second: list[Ref]) -> list[Ref]:
        """Merge two sorted runs (odd-even merge, padded with +inf to a power of two)."""
        m = 1
        while m < max(len(first), len(second)):
            m *= 2
        wires = list(first) + [_INF] * (m - len(first)) + list(second) + [_INF] * (m - len(second))
        for i, j in _odd_even_merge(0, 2 * m, 1):
            a, b = wires[i], wires[j]
            if b is _INF:
                continue
            if a is _INF:
                wires[i], wires[j] = b, a
                continue
            wires[i], wires[j] = self.op("min", a, b), self.op("max", a, b)
        return wires[: len(first) + len(second)]

    def kth_of_two(self, first: list[Ref], second: list[Ref], k: int) -> Ref:
        """The k-th smallest (1-based) of two sorted runs: min over i of max(a_i, b_(k-i))."""
        terms = []
        for i in range(k + 1):
            j = k - i
            if i > len(first) or j > len(second):
                continue
            if i == 0:
                terms.append(second[j - 1])
            elif j == 0:
                terms.append(first[i - 1])
            else:
                terms.append(self.op("max", first[i - 1], second[j - 1]))
        result = terms[0]
        for term in terms[1:]:
            result = self.op("min", result, term)
        return result


def _shift(refs: list[Ref], pixels: int) -> list[Ref]:
    return [(node, shift + pixels) for node, shift in refs]


def median7_network() -> tuple[list[tuple[str, Ref, Ref]], Ref]:
    """The 7 x 7 median as min/max operations on shifted signals; returns (nodes, output).

    Inputs are the 7 row-shifted copies of the padded image (refs ``(-1 - k, shift)``).
    """
    net = _Network()
    columns = net.sort([(-1 - k, 0) for k in range(7)], SORT7)  # each 7-pixel column, sorted
    pairs = net.merge(columns, _shift(columns, 1))  # columns x, x+1: 14
    triples = net.merge(pairs, _shift(columns, 2))  # columns x..x+2: 21
    sixes = net.merge(triples, _shift(triples, 3))  # columns x..x+5: 42
    return net.nodes, net.kth_of_two(sixes, _shift(columns, 6), 25)


def _live_nodes(nodes, output: Ref) -> list[int]:
    live, stack = {output[0]}, [output[0]]
    while stack:
        _, a, b = nodes[stack.pop()]
        for node, _shift_px in (a, b):
            if node >= 0 and node not in live:
                live.add(node)
                stack.append(node)
    return sorted(live)


class Median7:
    """``cv2.medianBlur(image, 7)`` (border replicated), exactly, as a sorting network.

    Every signal is a flat uint8 buffer over rows of the padded image's width (W + 6), so that
    a horizontal shift by s pixels is a flat offset of s and a vertical one of k rows an offset
    of k * (W + 6): every operation is one contiguous min or max. The network runs on strips
    of ``strip_rows`` output rows (:func:`voke.live.kernels.run_min_max_network`, compiled), so
    that its 30 buffers stay in the core's cache. Values at positions no output depends on are
    left unspecified. One instance is not thread-safe (it owns its buffers).

    Args:
        height, width: the image size, pixels.
        strip_rows: output rows per strip.
    """

    RADIUS = 3

    def __init__(self, height: int, width: int, strip_rows: int = 16) -> None:
        r = self.RADIUS
        if height < 1 or width < 1 or strip_rows < 1:
            raise ValueError(f"need positive sizes, got {height} x {width}, strip {strip_rows}")
        self.height, self.width = height, width
        self.strip_rows = rows = min(strip_rows, height)
        row_step = width + 2 * r
        nodes, output = median7_network()
        live = _live_nodes(nodes, output)
        # Positions each node must hold for one strip: the output's, plus each reader's shift.
        length = {output[0]: (rows - 1) * row_step + width}
        for node in reversed(live):
            _, a, b = nodes[node]
            for src, shift in (a, b):
                if src >= 0:
                    length[src] = max(length.get(src, 0), length[node] + shift)
        input_reach = max(
            (-1 - src) * row_step + shift + length[node]
            for node in live
            for src, shift in nodes[node][1:]
            if src < 0
        )
        strips = -(-height // rows)
        input_rows = -(-((strips - 1) * rows * row_step + input_reach) // row_step)
        input_size = input_rows * row_step
        buffer_size = max(length.values())
        last_reader = {}
        for node in live:
            for src, _shift_px in nodes[node][1:]:
                if src >= 0:
                    last_reader[src] = node
        free: list[int] = []
        slot_of: dict[int, int] = {}
        n_slots = 0

        def offset(ref: Ref) -> int:
            src, shift = ref
            if src < 0:
                return (-1 - src) * row_step + shift
            return input_size + slot_of[src] * buffer_size + shift

        ops = []
        for node in live:
            kind, a, b = nodes[node]
            if free:
                slot = free.pop()
            else:
                slot, n_slots = n_slots, n_slots + 1
            slot_of[node] = slot
            out = input_size + slot * buffer_size
            ops.append((0 if kind == "min" else 1, offset(a), offset(b), length[node], out))
            for src in {a[0], b[0]}:
                if src >= 0 and last_reader.get(src) == node:
                    free.append(slot_of[src])
        self.n_operations = len(ops)
        self.n_buffers = n_slots
        self._ops = np.array(ops, np.int64)
        self._workspace = np.zeros(input_size + n_slots * buffer_size, np.uint8)
        self._padded = self._workspace[:input_size].reshape(input_rows, row_step)
        result = input_size + slot_of[output[0]] * buffer_size
        self._args = (input_size, rows * row_step, rows, row_step, result)

    def __call__(self, image: np.ndarray) -> np.ndarray:
        """(H, W) uint8 -> new (H, W) uint8, the median-filtered image."""
        if image.shape != (self.height, self.width) or image.dtype != np.uint8:
            raise ValueError(
                f"expected a ({self.height}, {self.width}) uint8 image, got {image.shape} "
                f"{image.dtype}"
            )
        r = self.RADIUS
        cv2.copyMakeBorder(
            image, r, r, r, r, cv2.BORDER_REPLICATE, dst=self._padded[: self.height + 2 * r]
        )
        out = np.empty((self.height, self.width), np.uint8)
        run_min_max_network(self._workspace, self._ops, *self._args, out)
        return out


class FastMasker:
    """:func:`voke.preprocess.preprocess_image` for one camera, bit for bit, faster.

    The steps are also available one by one (:meth:`resized`, :meth:`threshold`,
    :meth:`finish`). One instance per thread (it owns the median's buffers).

    Args:
        crop: the camera's square crop box, or None for the centred square.
        cfg: the preprocessing parameters.
        background: the camera's image of the empty scene, (H, W, 3) uint8 RGB like its images
            (needed by the ``background`` method only).
    """

    def __init__(
        self,
        crop: CropConfig | None,
        cfg: PreprocessConfig,
        background: np.ndarray | None = None,
    ) -> None:
        check_threshold_method(cfg.threshold_method)
        check_background_given(cfg, background)
        self.crop = crop
        self.cfg = cfg
        self.background = background if cfg.threshold_method == "background" else None
        #: the fixed threshold level (steps 4-5 by counting), or None (median, then threshold)
        self.level = fixed_threshold_level(cfg)
        sort = cfg.median_ksize == 7 and self.level is None
        self._median = Median7(cfg.output_size, cfg.output_size) if sort else None
        # the reference's morphology, then the compiled largest region
        self._finish_cfg = dataclasses.replace(cfg, largest_component=False)
        size = cfg.output_size
        self._largest = LargestComponent(size, size) if cfg.largest_component else None
        self._resizers: dict[int, AreaResize] = {}  # by crop edge

    def resized(self, image: np.ndarray) -> np.ndarray:
        """Steps 1-3: (H, W, 3) uint8 RGB (or (H, W) gray) -> (S, S) uint8 crop.

        The crop is of the channel the pipeline thresholds (grayscale, the colour key's
        similarity, or the difference from the empty scene).
        """
        image = np.asarray(image)
        if image.dtype != np.uint8 or image.ndim not in (2, 3):
            raise ValueError(
                f"expected an (H, W, 3) or (H, W) uint8 image, got {image.shape} {image.dtype}"
            )
        box = resolve_crop(self.crop, image.shape[1], image.shape[0])
        square = image[box.y : box.y + box.size, box.x : box.x + box.size]
        if square.ndim == 3 and square.shape[2] != 3:
            raise ValueError(f"expected 3 colour channels, got shape {image.shape}")
        if self.background is not None:
            check_background_shape(image, self.background)
            background_square = self.background[box.y : box.y + box.size, box.x : box.x + box.size]
            gray = max_abs_difference(square, background_square)
        else:
            gray = to_channel(square, self.cfg)
        if square.ndim == 2:
            gray = np.ascontiguousarray(gray)
        size = self.cfg.output_size
        if box.size == size:
            return gray
        if box.size < size or box.size % size == 0:  # OpenCV's fast paths
            return cv2.resize(gray, (size, size), interpolation=cv2.INTER_AREA)
        if box.size not in self._resizers:
            self._resizers[box.size] = AreaResize(box.size, size)
        return self._resizers[box.size](gray)

    def threshold(self, resized: np.ndarray) -> np.ndarray:
        """Steps 4-5: the threshold of the median-filtered (S, S) uint8 image, 0 or 255.

        By counting (:func:`thresholded_median`) for a fixed level, else the median (the
        sorting network for 7 x 7) and the reference's threshold.
        """
        ksize = self.cfg.median_ksize
        if self.level is not None:
            return thresholded_median(resized, ksize, self.level)
        median = median_filter(resized, ksize) if self._median is None else self._median(resized)
        return threshold_image(median, self.cfg)

    def finish(self, thr: np.ndarray) -> np.ndarray:
        """Step 6: erosion, dilation (and ``largest_component``) -> (S, S) bool mask.

        The morphology is the reference's own function.
        """
        mask = mask_from_threshold(thr, self._finish_cfg)[-1]
        return mask if self._largest is None else self._largest(mask)

    def __call__(self, image: np.ndarray) -> np.ndarray:
        """(H, W, 3) uint8 RGB (or (H, W) uint8 gray) -> (S, S) bool mask."""
        return self.finish(self.threshold(self.resized(image)))


class PairMasker:
    """One image per camera -> (C, S, S) bool masks.

    Equal to :func:`voke.preprocess.preprocess_pair` bit for bit.

    With ``parallel``, each camera's masks are made in its own thread (the caller takes the
    first camera, one worker thread per further camera); the compiled kernels and OpenCV
    release the GIL, so the threads run at once.

    Args:
        crops: one crop box (or None for the centred square) per camera, in camera order.
        cfg: the preprocessing parameters (the run's).
        parallel: use worker threads.
        backgrounds: one image of the empty scene (or None) per camera, same order; None:
            none for any camera.
    """

    def __init__(
        self,
        crops: Sequence[CropConfig | None],
        cfg: PreprocessConfig,
        parallel: bool = True,
        backgrounds: Sequence[np.ndarray | None] | None = None,
    ) -> None:
        self.crops = list(crops)
        self.cfg = cfg
        self.parallel = parallel and len(self.crops) > 1
        backgrounds = [None] * len(self.crops) if backgrounds is None else list(backgrounds)
        if len(backgrounds) != len(self.crops):
            raise ValueError(
                f"expected one background per camera, got {len(self.crops)} crops, "
                f"{len(backgrounds)} backgrounds"
            )
        self._maskers = [FastMasker(c, cfg, b) for c, b in zip(self.crops, backgrounds)]
        self._lock = threading.Lock()
        self._pool: ThreadPoolExecutor | None = None

    def __call__(self, images: Sequence[np.ndarray]) -> np.ndarray:
        if len(images) != len(self.crops):
            raise ValueError(
                f"expected {len(self.crops)} images (one per camera), got {len(images)}"
            )
        with self._lock:  # the maskers own buffers: one pair at a time
            if not self.parallel:
                return np.stack([m(image) for m, image in zip(self._maskers, images)])
            if self._pool is None:
                self._pool = ThreadPoolExecutor(len(self.crops) - 1, thread_name_prefix="voke-mask")
            futures = [
                self._pool.submit(m, image) for m, image in zip(self._maskers[1:], images[1:])
            ]
            first = self._maskers[0](images[0])
            return np.stack([first, *(f.result() for f in futures)])

    def close(self) -> None:
        """Stop the worker threads."""
        with self._lock:
            if self._pool is not None:
                self._pool.shutdown()
                self._pool = None


__all__ = [
    "SORT7",
    "FastMasker",
    "Median7",
    "PairMasker",
    "max_abs_difference",
    "median7_network",
    "thresholded_median",
]
