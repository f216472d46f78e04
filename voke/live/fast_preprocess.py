"""Mask preprocessing for the live path: the same masks as :func:`voke.preprocess.preprocess_image`,
bit for bit, in less time.

:func:`voke.preprocess.preprocess_image` stays the definition of the masks (and the reference in
``tests/test_live_fast_preprocess.py``, which compares both on rendered frames for several
configs). What differs here:

1. Grayscale conversion of the crop box only (``cv2.cvtColor`` is per pixel, so converting the
   crop equals cropping the converted image).
2. The 7 x 7 median (OpenCV's ``medianBlur`` takes a slow histogram path for kernels above 5:
   2.7 ms of the 4.3 ms per frame) as a sorting network of whole-image ``numpy.minimum`` /
   ``numpy.maximum`` operations (:class:`Median7`): the rows of each 7-pixel column are sorted
   once for the whole image (16 comparators), three neighbouring sorted columns are merged
   (odd-even merges, shared by every output pixel through horizontal shifts), two such
   21-element runs are merged, and the 25th smallest of that 42-element run and the seventh
   column is selected with ``min_i max(a_i, b_(25-i))``. Only the comparisons that feed the
   median are kept: 238 whole-image operations instead of a sort per pixel. Borders are
   replicated as in OpenCV. Min and max of integers are exact, so the result equals
   ``cv2.medianBlur(image, 7)`` exactly.
3. The two cameras run in parallel threads (:class:`PairMasker`; OpenCV and numpy release the
   GIL).

Every other step calls the same OpenCV function with the same arguments as the reference.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor

import cv2
import numpy as np

from voke.config import CropConfig, PreprocessConfig
from voke.preprocess import resolve_crop

_THRESHOLD_METHODS = {
    "mean": cv2.ADAPTIVE_THRESH_MEAN_C,
    "gaussian": cv2.ADAPTIVE_THRESH_GAUSSIAN_C,
}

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

    Every signal is a flat uint8 buffer over the padded image's rows (width W + 6), so that a
    horizontal shift by s pixels is a flat offset of s and a vertical one of k rows an offset of
    k * (W + 6): every operation is one contiguous ``numpy.minimum``/``maximum``. Values at
    positions no output depends on are left unspecified. Buffers are reused once their last
    reader ran (30 buffers in all). Several images of one size can go through at once (their
    padded copies lie one after the other; each operation then covers all of them, which costs
    less than one pass per image). One instance is not thread-safe (it owns its buffers).

    Args:
        height, width: the image size, pixels.
        count: images per call.
    """

    RADIUS = 3

    def __init__(self, height: int, width: int, count: int = 1) -> None:
        r = self.RADIUS
        if count < 1:
            raise ValueError(f"count must be >= 1, got {count}")
        self.height, self.width, self.count = height, width, count
        padded_w, padded_h = width + 2 * r, height + 2 * r
        nodes, output = median7_network()
        live = _live_nodes(nodes, output)
        # Positions each node must hold: the output's, plus each reader's shift, backwards.
        block = padded_h * padded_w
        length = {output[0]: (count - 1) * block + (height - 1) * padded_w + width}
        for node in reversed(live):
            _, a, b = nodes[node]
            for src, shift in (a, b):
                if src >= 0:
                    length[src] = max(length.get(src, 0), length[node] + shift)
        last_reader = {}
        for node in live:
            _, a, b = nodes[node]
            for src, _shift_px in (a, b):
                if src >= 0:
                    last_reader[src] = node
        total = count * block
        self._padded = np.zeros((count, padded_h, padded_w), np.uint8)
        flat_input = self._padded.reshape(-1)
        buffers: list[np.ndarray] = []
        free: list[int] = []
        slot_of: dict[int, int] = {}

        def view(ref: Ref, n: int) -> np.ndarray:
            src, shift = ref
            if src < 0:
                start = (-1 - src) * padded_w + shift
                return flat_input[start : start + n]
            return buffers[slot_of[src]][shift : shift + n]

        self._steps = []
        for node in live:
            kind, a, b = nodes[node]
            if free:
                slot = free.pop()
            else:
                buffers.append(np.zeros(total, np.uint8))
                slot = len(buffers) - 1
            slot_of[node] = slot
            n = length[node]
            ufunc = np.minimum if kind == "min" else np.maximum
            self._steps.append((ufunc, view(a, n), view(b, n), buffers[slot][:n]))
            for src in {a[0], b[0]}:
                if src >= 0 and last_reader.get(src) == node:
                    free.append(slot_of[src])
        self.n_operations = len(self._steps)
        self.n_buffers = len(buffers)
        out = buffers[slot_of[output[0]]]
        self._out = out.reshape(count, padded_h, padded_w)[:, :height, :width]

    def __call__(self, images: np.ndarray | Sequence[np.ndarray]) -> np.ndarray:
        """(H, W) uint8 -> (H, W) uint8 median-filtered copy; with ``count`` > 1, a sequence of
        ``count`` (H, W) images -> (count, H, W)."""
        single = isinstance(images, np.ndarray) and images.ndim == 2
        batch = [images] if single else list(images)
        if len(batch) != self.count:
            raise ValueError(f"expected {self.count} image(s), got {len(batch)}")
        r = self.RADIUS
        for i, image in enumerate(batch):
            if image.shape != (self.height, self.width) or image.dtype != np.uint8:
                raise ValueError(
                    f"expected a ({self.height}, {self.width}) uint8 image, got {image.shape} "
                    f"{image.dtype}"
                )
            cv2.copyMakeBorder(image, r, r, r, r, cv2.BORDER_REPLICATE, dst=self._padded[i])
        for ufunc, a, b, out in self._steps:
            ufunc(a, b, out=out)
        return self._out[0].copy() if single else self._out.copy()


class FastMasker:
    """:func:`voke.preprocess.preprocess_image` for one camera, bit for bit, faster.

    The steps are also available one by one (:meth:`resized`, :meth:`median`, :meth:`finish`)
    for :class:`PairMasker`'s schedule. One instance per thread (it owns the median's buffers).

    Args:
        crop: the camera's square crop box, or None for the centred square.
        cfg: the preprocessing parameters.
    """

    def __init__(self, crop: CropConfig | None, cfg: PreprocessConfig) -> None:
        if cfg.threshold_method not in _THRESHOLD_METHODS:
            raise ValueError(
                f"unknown threshold_method {cfg.threshold_method!r}; expected one of "
                f"{sorted(_THRESHOLD_METHODS)}"
            )
        self.crop = crop
        self.cfg = cfg
        self._kernel = np.ones((cfg.morph_ksize, cfg.morph_ksize), np.uint8)
        self._median = Median7(cfg.output_size, cfg.output_size) if cfg.median_ksize == 7 else None

    def resized(self, image: np.ndarray) -> np.ndarray:
        """Steps 1-3: (H, W, 3) uint8 RGB (or (H, W) gray) -> (S, S) uint8 gray crop."""
        image = np.asarray(image)
        if image.dtype != np.uint8 or image.ndim not in (2, 3):
            raise ValueError(
                f"expected an (H, W, 3) or (H, W) uint8 image, got {image.shape} {image.dtype}"
            )
        box = resolve_crop(self.crop, image.shape[1], image.shape[0])
        square = image[box.y : box.y + box.size, box.x : box.x + box.size]
        if square.ndim == 3:
            if square.shape[2] != 3:
                raise ValueError(f"expected 3 colour channels, got shape {image.shape}")
            gray = cv2.cvtColor(square, cv2.COLOR_RGB2GRAY)
        else:
            gray = np.ascontiguousarray(square)
        size = self.cfg.output_size
        if box.size != size:
            gray = cv2.resize(gray, (size, size), interpolation=cv2.INTER_AREA)
        return gray

    def median(self, resized: np.ndarray) -> np.ndarray:
        """Step 4: the median filter of the (S, S) uint8 image."""
        if self._median is not None:
            return self._median(resized)
        if self.cfg.median_ksize > 1:
            return cv2.medianBlur(resized, self.cfg.median_ksize)
        return resized

    def finish(self, median: np.ndarray) -> np.ndarray:
        """Steps 5-6: adaptive threshold, erosion, dilation -> (S, S) bool mask."""
        cfg = self.cfg
        thr = cv2.adaptiveThreshold(
            median,
            255,
            _THRESHOLD_METHODS[cfg.threshold_method],
            cv2.THRESH_BINARY,
            cfg.threshold_block_size,
            cfg.threshold_c,
        )
        eroded = cv2.erode(thr, self._kernel, iterations=cfg.erode_iterations)
        dilated = cv2.dilate(eroded, self._kernel, iterations=cfg.dilate_iterations)
        return dilated == 0 if cfg.invert else dilated > 0

    def __call__(self, image: np.ndarray) -> np.ndarray:
        """(H, W, 3) uint8 RGB (or (H, W) uint8 gray) -> (S, S) bool mask."""
        return self.finish(self.median(self.resized(image)))


class SplitMedian7:
    """The 7 x 7 medians of two images computed in two parts that can run at once: the top rows
    of both images with one sorting network (:class:`Median7`, numpy: it holds the GIL between
    its short operations) and the bottom rows with OpenCV's ``medianBlur`` (long calls that
    release the GIL), so that two threads share the work. Each part reads 3 rows of the other
    (the kernel's reach), so the results equal ``cv2.medianBlur(image, 7)`` exactly.

    Args:
        height, width: the image size.
        top_rows: rows done by the sorting network (the rest by OpenCV).
    """

    def __init__(self, height: int, width: int, top_rows: int) -> None:
        r = Median7.RADIUS
        if not 0 < top_rows < height - r:
            raise ValueError(f"top_rows must lie in 1..{height - r - 1}, got {top_rows}")
        self.height, self.top_rows = height, top_rows
        self._top = Median7(top_rows + r, width, count=2)

    def top(self, images: Sequence[np.ndarray]) -> np.ndarray:
        """Rows ``[0, top_rows)`` of both medians, (2, top_rows, W)."""
        r = Median7.RADIUS
        return self._top([image[: self.top_rows + r] for image in images])[:, : self.top_rows]

    def bottom(self, image: np.ndarray) -> np.ndarray:
        """Rows ``[top_rows, H)`` of one image's median, (H - top_rows, W)."""
        start = max(0, self.top_rows - Median7.RADIUS)  # the rows the kernel reaches above
        strip = np.ascontiguousarray(image[start:])
        return cv2.medianBlur(strip, 7)[self.top_rows - start :]


class PairMasker:
    """One image per camera -> (C, S, S) bool masks, equal to
    :func:`voke.preprocess.preprocess_pair` bit for bit.

    With ``parallel`` and two cameras with the 7 x 7 median, two threads (the caller and one
    worker) share the work so that neither waits long: each crops and resizes one camera
    (OpenCV, GIL released), then the caller runs the sorting-network median of both cameras'
    top rows while the worker runs OpenCV's median on their bottom rows (:class:`SplitMedian7`;
    ``split_fraction`` of the rows go to the sorting network, several times faster per row),
    and each finishes one camera. Other cases: one camera per
    thread, or one after the other.

    Args:
        crops: one crop box (or None for the centred square) per camera, in camera order.
        cfg: the preprocessing parameters (the run's).
        parallel: use a worker thread.
        split_fraction: share of the median rows done by the sorting network.
    """

    def __init__(
        self,
        crops: Sequence[CropConfig | None],
        cfg: PreprocessConfig,
        parallel: bool = True,
        split_fraction: float = 0.75,
    ) -> None:
        self.crops = list(crops)
        self.cfg = cfg
        self.parallel = parallel and len(self.crops) > 1
        self._maskers = [FastMasker(crop, cfg) for crop in self.crops]
        self._split = None
        if self.parallel and len(self.crops) == 2 and cfg.median_ksize == 7:
            size = cfg.output_size
            top = int(np.clip(round(split_fraction * size), 1, size - Median7.RADIUS - 1))
            self._split = SplitMedian7(size, size, top)
        self._lock = threading.Lock()
        self._pool: ThreadPoolExecutor | None = None

    def _pool_(self) -> ThreadPoolExecutor:
        if self._pool is None:
            self._pool = ThreadPoolExecutor(len(self.crops) - 1, thread_name_prefix="voke-mask")
        return self._pool

    def __call__(self, images: Sequence[np.ndarray]) -> np.ndarray:
        if len(images) != len(self.crops):
            raise ValueError(
                f"expected {len(self.crops)} images (one per camera), got {len(images)}"
            )
        with self._lock:  # the maskers own buffers: one pair at a time
            if self._split is not None:
                return self._split_schedule(images)
            if not self.parallel:
                return np.stack([m(image) for m, image in zip(self._maskers, images)])
            pool = self._pool_()
            futures = [pool.submit(m, image) for m, image in zip(self._maskers[1:], images[1:])]
            first = self._maskers[0](images[0])
            return np.stack([first, *(f.result() for f in futures)])

    def _split_schedule(self, images: Sequence[np.ndarray]) -> np.ndarray:
        m0, m1 = self._maskers
        split = self._split
        pool = self._pool_()
        # The worker runs its jobs in order: camera 1's crop and resize, the OpenCV medians of
        # both bottoms, camera 0's finish. The caller resizes camera 0 meanwhile, then runs the
        # sorting network on both tops, then finishes camera 1.
        resized1 = pool.submit(m1.resized, images[1])
        resized0 = m0.resized(images[0])

        def bottoms() -> list[np.ndarray]:
            return [split.bottom(resized0), split.bottom(resized1.result())]

        bottom = pool.submit(bottoms)
        top = split.top([resized0, resized1.result()])
        bottom0, bottom1 = bottom.result()
        finish0 = pool.submit(m0.finish, np.vstack([top[0], bottom0]))
        mask1 = m1.finish(np.vstack([top[1], bottom1]))
        return np.stack([finish0.result(), mask1])

    def close(self) -> None:
        """Stop the worker thread."""
        with self._lock:
            if self._pool is not None:
                self._pool.shutdown()
                self._pool = None


__all__ = ["SORT7", "FastMasker", "Median7", "PairMasker", "SplitMedian7", "median7_network"]
