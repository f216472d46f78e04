"""Compiled kernels of the live path (numba).

* :class:`AreaResize`: ``cv2.resize(..., interpolation=cv2.INTER_AREA)`` of a uint8 image for a
  non-integer shrink factor (the 480 px crop of a 640 x 480 camera to 256 px). OpenCV runs a
  scattered horizontal pass per source row and output row (0.8-0.9 ms); here each pass runs
  over contiguous memory (the source is transposed first, the intermediate back), 0.2 ms. The
  arithmetic is OpenCV's, in its order, in float32: the horizontal taps summed from 0, the
  vertical ones started with a product, then rounded half to even and saturated. A tap of
  weight 0 pads every output to the same number of taps (adding an exact 0 changes no float).
* :func:`run_min_max_network`: runs a network of whole-image ``min``/``max`` operations on
  shifted signals (the 7 x 7 median of :mod:`voke.live.fast_preprocess`) strip by strip, so
  the working set stays in the core's cache and no Python runs between operations.
* :func:`affine_into_padded` and :func:`conv3x3_relu_pool_affine`: a convolution block of few
  channels (VGG-s-bn's first: 2 -> 6 channels at 256 x 256, where ONNX Runtime's im2col and
  separate pooling take 0.7 ms), fused with its ReLU, pooling and the next batch norm; equal to
  PyTorch's up to float rounding.
* :func:`sparse_linear`: a fully connected layer that reads only the weight rows of non-zero
  inputs (VGG-s-bn's fc1 after ReLU and pooling); :func:`sparse_linear_int8` the same
  with 8-bit weights, one scale per output (:func:`quantize_columns`), float32 inputs and
  sums.
* :class:`LargestComponent`: :func:`voke.preprocess.largest_component` from the mask's runs of
  pixels, in OpenCV's label order (``connectedComponentsWithStats`` took 0.4-0.5 ms of a 256 px mask).

The mask kernels equal their OpenCV counterparts bit for bit. Every kernel releases the GIL
(``nogil``), so that the two cameras' masks are made in parallel threads, and is compiled once
per machine (``cache``: the machine code is kept next to this file, or in numba's user cache
directory if that is not writable).
"""

from __future__ import annotations

import math

import cv2
import numba
import numpy as np

#: Taps per output pixel of :func:`area_taps` (a shrink factor below 2 touches at most 3 source
#: pixels per output pixel; larger factors need more).
_MIN_TAPS = 3


def area_taps(src_size: int, dst_size: int) -> tuple[np.ndarray, np.ndarray]:
    """OpenCV's INTER_AREA weights (``computeResizeAreaTab``) for one axis, as fixed taps.

    Args:
        src_size: source length, pixels (``src_size > dst_size``).
        dst_size: output length, pixels.

    Returns:
        index (dst_size, T) int64 source pixel of each tap; weight (dst_size, T) float32, 0 for
        the taps that pad an output to T.
    """
    if not src_size > dst_size > 0:
        raise ValueError(
            f"area_taps shrinks: need src_size > dst_size > 0, got {src_size}, {dst_size}"
        )
    scale = src_size / dst_size
    rows = []
    for dx in range(dst_size):
        fsx1 = dx * scale
        fsx2 = fsx1 + scale
        cell = min(scale, src_size - fsx1)
        sx2 = min(math.floor(fsx2), src_size - 1)
        sx1 = min(math.ceil(fsx1), sx2)
        taps = []
        if sx1 - fsx1 > 1e-3:
            taps.append((sx1 - 1, (sx1 - fsx1) / cell))
        taps += [(sx, 1.0 / cell) for sx in range(sx1, sx2)]
        if fsx2 - sx2 > 1e-3:
            taps.append((sx2, min(min(fsx2 - sx2, 1.0), cell) / cell))
        rows.append(taps)
    width = max(_MIN_TAPS, max(len(t) for t in rows))
    index = np.zeros((dst_size, width), np.int64)
    weight = np.zeros((dst_size, width), np.float32)
    for dx, taps in enumerate(rows):
        for k, (sx, alpha) in enumerate(taps):
            index[dx, k], weight[dx, k] = sx, np.float32(alpha)
        index[dx, len(taps) :] = taps[-1][0]  # weight 0
    return index, weight


@numba.njit(
    "void(uint8[:, ::1], int64[:, ::1], float32[:, ::1], float32[:, ::1], float32[:, ::1], "
    "uint8[:, ::1])",
    nogil=True,
    cache=True,
    boundscheck=False,
)
def _resize_area_transposed(source_t, index, weight, across_t, across, out):
    """The two passes of :class:`AreaResize` on the transposed source.

    Args:
        source_t: (S, S) uint8, the source transposed (row x = source column x).
        index: (D, T) int64 source pixel of each tap (:func:`area_taps`, both axes alike).
        weight: (D, T) float32 weight of each tap (:func:`area_taps`, both axes alike).
        across_t: (D, S) float32 scratch.
        across: (S, D) float32 scratch.
        out: (D, D) uint8 result.
    """
    size = source_t.shape[1]
    dst, taps = index.shape
    for dx in range(dst):  # horizontal pass: across_t[dx, y] = sum_k source[y, s_k] * w_k
        row = across_t[dx]
        for y in range(size):
            row[y] = np.float32(0.0)
        for k in range(taps):
            src = source_t[index[dx, k]]
            alpha = weight[dx, k]
            for y in range(size):
                row[y] += np.float32(src[y]) * alpha
    for y in range(size):
        for dx in range(dst):
            across[y, dx] = across_t[dx, y]
    acc = across_t[0, :dst]  # reused as the vertical pass's accumulator
    for dy in range(dst):  # vertical pass: out[dy, dx] = sum_k across[s_k, dx] * w_k
        beta = weight[dy, 0]
        src = across[index[dy, 0]]
        for dx in range(dst):
            acc[dx] = src[dx] * beta
        for k in range(1, taps):
            beta = weight[dy, k]
            src = across[index[dy, k]]
            for dx in range(dst):
                acc[dx] += src[dx] * beta
        for dx in range(dst):
            out[dy, dx] = np.uint8(min(max(np.rint(acc[dx]), np.float32(0.0)), np.float32(255.0)))


class AreaResize:
    """``cv2.resize(square, (D, D), interpolation=cv2.INTER_AREA)``, bit for bit.

    For (S, S) uint8 images with S > D and S / D not an integer (:func:`_resize_area_transposed`).
    One instance per thread (it owns its scratch buffers).

    Args:
        src_size: edge of the input square, pixels.
        dst_size: edge of the output square, pixels.
    """

    def __init__(self, src_size: int, dst_size: int) -> None:
        if src_size % dst_size == 0:
            raise ValueError(
                f"{src_size} -> {dst_size} is an integer shrink (OpenCV's fast path: use it)"
            )
        self.src_size, self.dst_size = src_size, dst_size
        self.index, self.weight = area_taps(src_size, dst_size)
        self._source_t = np.empty((src_size, src_size), np.uint8)
        self._across_t = np.empty((dst_size, src_size), np.float32)
        self._across = np.empty((src_size, dst_size), np.float32)

    def __call__(self, square: np.ndarray) -> np.ndarray:
        """(S, S) uint8 -> new (D, D) uint8."""
        if square.shape != (self.src_size, self.src_size) or square.dtype != np.uint8:
            raise ValueError(
                f"expected a ({self.src_size}, {self.src_size}) uint8 image, got {square.shape} "
                f"{square.dtype}"
            )
        cv2.transpose(square, self._source_t)
        out = np.empty((self.dst_size, self.dst_size), np.uint8)
        _resize_area_transposed(
            self._source_t, self.index, self.weight, self._across_t, self._across, out
        )
        return out


@numba.njit(
    "void(uint8[::1], int64[:, ::1], int64, int64, int64, int64, int64, uint8[:, ::1])",
    nogil=True,
    cache=True,
    boundscheck=False,
)
def run_min_max_network(workspace, ops, input_size, strip_step, rows, row_step, result, out):
    """Run a min/max network strip by strip in one flat workspace.

    The workspace holds the input (``input_size`` bytes: the rows of every strip's input, one
    strip after the other, ``row_step`` bytes a row) followed by the network's buffers.
    Operation ``j`` is ``ops[j] = (kind, a, b, n, o)``: ``workspace[o + i]`` = min (kind 0) or
    max (kind 1) of ``workspace[a + i]`` and ``workspace[b + i]`` for ``i < n``, where an offset
    below ``input_size`` points into the input and moves on by ``strip_step`` bytes a strip.
    After each strip, ``rows`` rows of the buffer at offset ``result`` (``row_step`` bytes a
    row) are the strip's output rows.

    Args:
        workspace: uint8 input and buffers.
        ops: (N, 5) int64 operations.
        input_size: bytes of the input part.
        strip_step: input bytes from one strip to the next.
        rows: output rows per strip.
        row_step: bytes from one row to the next, input and buffers alike.
        result: offset of the network's output buffer.
        out: (H, W) uint8, the output (H <= strips * rows).
    """
    height, width = out.shape
    strips = (height + rows - 1) // rows
    for strip in range(strips):
        base = strip * strip_step
        for j in range(ops.shape[0]):
            a, b, n, o = ops[j, 1], ops[j, 2], ops[j, 3], ops[j, 4]
            if a < input_size:
                a += base
            if b < input_size:
                b += base
            x = workspace[a : a + n]
            y = workspace[b : b + n]
            z = workspace[o : o + n]
            if ops[j, 0] == 0:
                for i in range(n):
                    z[i] = x[i] if x[i] < y[i] else y[i]
            else:
                for i in range(n):
                    z[i] = y[i] if x[i] < y[i] else x[i]
        for r in range(min(rows, height - strip * rows)):
            row = workspace[result + r * row_step : result + r * row_step + width]
            dst = out[strip * rows + r]
            for i in range(width):
                dst[i] = row[i]


@numba.njit(
    [
        "void(uint8[:, :, ::1], float32[::1], float32[::1], float32[:, :, ::1])",
        "void(float32[:, :, ::1], float32[::1], float32[::1], float32[:, :, ::1])",
    ],
    nogil=True,
    cache=True,
    boundscheck=False,
)
def affine_into_padded(masks, scale, shift, padded):
    """``padded[c, 1:-1, 1:-1] = scale[c] * masks[c] + shift[c]`` (a batch norm of the masks).

    The one-pixel border of ``padded`` is left as it is (zero: the convolution's padding).

    Args:
        masks: (C, S, S) float32, or uint8 0/1 (a bool array's bytes).
        scale: (C,) float32 per-channel factor.
        shift: (C,) float32 per-channel offset.
        padded: (C, S + 2, S + 2) float32.
    """
    channels, size = masks.shape[0], masks.shape[1]
    for c in range(channels):
        for y in range(size):
            src = masks[c, y]
            dst = padded[c, y + 1]
            for x in range(size):
                dst[x + 1] = np.float32(src[x]) * scale[c] + shift[c]


@numba.njit(
    "void(float32[:, :, ::1], float32[:, :, :, ::1], float32[::1], float32[::1], float32[::1], "
    "float32[:, ::1], float32[:, :, ::1])",
    nogil=True,
    cache=True,
    boundscheck=False,
    fastmath={"contract"},
)
def conv3x3_relu_pool_affine(padded, weight, bias, scale, shift, rows, out):
    """A 3 x 3 convolution, ReLU, 2 x 2 max pooling with stride 2, then a per-channel affine map.

    The affine map is ``scale * x + shift`` (the next layer's batch norm).

    Args:
        padded: (C, S + 2, S + 2) float32 input with its one-pixel zero border.
        weight: (O, C, 3, 3) float32 kernels.
        bias: (O,) float32 convolution bias.
        scale: (O,) float32 per-channel factor applied after the pooling.
        shift: (O,) float32 per-channel offset applied after the pooling.
        rows: (2, S) float32 scratch (two convolution rows).
        out: (O, S / 2, S / 2) float32 result.
    """
    channels = padded.shape[0]
    size = padded.shape[1] - 2
    for o in range(weight.shape[0]):
        for yo in range(size // 2):
            for r in range(2):
                acc = rows[r]
                for x in range(size):
                    acc[x] = bias[o]
                for c in range(channels):
                    w = weight[o, c]
                    r0 = padded[c, 2 * yo + r]
                    r1 = padded[c, 2 * yo + r + 1]
                    r2 = padded[c, 2 * yo + r + 2]
                    for x in range(size):
                        acc[x] += (
                            w[0, 0] * r0[x] + w[0, 1] * r0[x + 1] + w[0, 2] * r0[x + 2]
                            + w[1, 0] * r1[x] + w[1, 1] * r1[x + 1] + w[1, 2] * r1[x + 2]
                            + w[2, 0] * r2[x] + w[2, 1] * r2[x + 1] + w[2, 2] * r2[x + 2]
                        )  # fmt: skip
            dst = out[o, yo]
            for xo in range(size // 2):
                v = max(
                    max(rows[0, 2 * xo], rows[0, 2 * xo + 1]),
                    max(rows[1, 2 * xo], rows[1, 2 * xo + 1]),
                )
                dst[xo] = max(v, np.float32(0.0)) * scale[o] + shift[o]


@numba.njit(
    "void(float32[::1], float32[:, ::1], float32[::1], boolean, float32[::1])",
    nogil=True,
    cache=True,
    boundscheck=False,
    fastmath={"contract"},
)
def sparse_linear(x, weight_t, bias, relu, out):
    """A fully connected layer, ``out = bias + x @ weight_t``, reading only the rows it needs.

    Reads only the weight rows of the inputs that are not 0 (then ReLU if ``relu``).

    After a ReLU and max pooling most inputs are exactly 0 (94 % for VGG-s-bn's fc1 on a
    trained run), and skipping their rows skips most of the layer's memory traffic (fc1's
    weights are 33 MB). Dense inputs take the same time as a plain product.

    Args:
        x: (K,) float32 inputs.
        weight_t: (K, N) float32, the layer's weight transposed (one row per input).
        bias: (N,) float32.
        relu: apply a ReLU.
        out: (N,) float32 result.
    """
    out[:] = bias
    n = out.shape[0]
    for j in range(x.shape[0]):
        v = x[j]
        if v != 0:
            row = weight_t[j]  # a contiguous row: the inner loop vectorises
            for i in range(n):
                out[i] += v * row[i]
    if relu:
        for i in range(n):
            out[i] = max(out[i], np.float32(0.0))


def quantize_columns(weight_t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A layer's weights as int8 with one scale per output (weight-only quantisation).

    Args:
        weight_t: (K, N) float32, the layer's weight transposed (one row per input).

    Returns:
        weight_q (K, N) int8, ``round(weight_t / scale)`` within [-127, 127]; scale (N,) float32,
        each output's largest absolute weight / 127 (1 for an output whose weights are all 0).
    """
    largest = np.abs(weight_t).max(axis=0)
    scale = np.where(largest > 0, largest / 127, 1).astype(np.float32)
    weight_q = np.clip(np.rint(weight_t / scale), -127, 127).astype(np.int8)
    return np.ascontiguousarray(weight_q), scale


@numba.njit(
    "void(float32[::1], int8[:, ::1], float32[::1], float32[::1], boolean, float32[::1])",
    nogil=True,
    cache=True,
    boundscheck=False,
    fastmath={"contract"},
)
def sparse_linear_int8(x, weight_q, scale, bias, relu, out):
    """:func:`sparse_linear` with int8 weights: ``out = bias + scale * (x @ weight_q)``.

    The inputs and the sums stay float32; only the weights are 8-bit (:func:`quantize_columns`),
    a quarter of the memory traffic of float32 weights. Reads only the rows of non-zero inputs.

    Args:
        x: (K,) float32 inputs.
        weight_q: (K, N) int8 weights, one row per input.
        scale: (N,) float32, each output's weight scale.
        bias: (N,) float32.
        relu: apply a ReLU.
        out: (N,) float32 result.
    """
    n = out.shape[0]
    for i in range(n):
        out[i] = np.float32(0.0)
    for j in range(x.shape[0]):
        v = x[j]
        if v != 0:
            row = weight_q[j]  # a contiguous row: the inner loop vectorises
            for i in range(n):
                out[i] += v * np.float32(row[i])
    for i in range(n):
        y = out[i] * scale[i] + bias[i]
        out[i] = max(y, np.float32(0.0)) if relu else y


@numba.njit(nogil=True, cache=True)
def _root(parent, i):
    """The root of run ``i`` in the union-find forest ``parent``, halving the path."""
    while parent[i] != i:
        parent[i] = parent[parent[i]]
        i = parent[i]
    return i


@numba.njit(
    "void(boolean[:, ::1], int64[:, ::1], int64[::1], boolean[:, ::1])",
    nogil=True,
    cache=True,
    boundscheck=False,
)
def _largest_component(mask, runs, parent, out):
    """The largest 8-connected region of ``mask`` into ``out`` (see :class:`LargestComponent`).

    Runs of True pixels per row are joined to the runs of the row above that touch them
    (8-connected: their column ranges overlap when widened by one pixel), in a union-find
    forest; a region's area is the sum of its runs' lengths.

    Ties are broken as OpenCV numbers its labels: its 8-connected labelling (Spaghetti, like
    BBDT before it) scans 2 x 2 blocks, row of blocks by row of blocks, and numbers a region by
    the first block holding a pixel of it, so of equally large regions the one whose first
    block comes first wins, as in :func:`voke.preprocess.largest_component`.

    Args:
        mask: (H, W) bool.
        runs: (H * (W + 1) / 2 + 1, 3) int64 scratch: row, first and end column of each run.
        parent: (len(runs),) int64 scratch.
        out: (H, W) bool result.
    """
    height, width = mask.shape
    n = 0
    above_start, above_end = 0, 0  # the runs of the row above: [above_start, above_end)
    for y in range(height):
        row = mask[y]
        row_start = n
        x = 0
        while x < width:
            if not row[x]:
                x += 1
                continue
            first = x
            while x < width and row[x]:
                x += 1
            runs[n, 0], runs[n, 1], runs[n, 2] = y, first, x
            parent[n] = n
            for j in range(above_start, above_end):
                if runs[j, 2] >= first and runs[j, 1] <= x:  # touching, diagonals included
                    a, b = _root(parent, n), _root(parent, j)
                    if a != b:
                        parent[max(a, b)] = min(a, b)
            n += 1
        above_start, above_end = row_start, n
    out[:] = False
    if n == 0:
        return
    area = np.zeros(n, np.int64)
    key = np.full(n, height * width, np.int64)  # a region's first 2 x 2 block, in scan order
    for i in range(n):
        r = _root(parent, i)
        area[r] += runs[i, 2] - runs[i, 1]
        block = (runs[i, 0] // 2) * width + runs[i, 1] // 2
        if block < key[r]:
            key[r] = block
    best = -1
    for i in range(n):
        if parent[i] == i and (
            best < 0 or area[i] > area[best] or (area[i] == area[best] and key[i] < key[best])
        ):
            best = i
    for i in range(n):
        if _root(parent, i) == best:
            out[runs[i, 0], runs[i, 1] : runs[i, 2]] = True


class LargestComponent:
    """:func:`voke.preprocess.largest_component`, equal to it, for (H, W) bool masks.

    One instance per thread (it owns its scratch buffers).

    Args:
        height, width: the mask size, pixels.
    """

    def __init__(self, height: int, width: int) -> None:
        self.shape = (height, width)
        most_runs = height * ((width + 1) // 2) + 1
        self._runs = np.empty((most_runs, 3), np.int64)
        self._parent = np.empty(most_runs, np.int64)

    def __call__(self, mask: np.ndarray) -> np.ndarray:
        """(H, W) bool -> new (H, W) bool, the largest region (all False when there is none)."""
        if mask.shape != self.shape or mask.dtype != bool:
            raise ValueError(f"expected a {self.shape} bool mask, got {mask.shape} {mask.dtype}")
        out = np.empty(self.shape, bool)
        _largest_component(np.ascontiguousarray(mask), self._runs, self._parent, out)
        return out


__all__ = [
    "AreaResize",
    "LargestComponent",
    "affine_into_padded",
    "area_taps",
    "conv3x3_relu_pool_affine",
    "quantize_columns",
    "run_min_max_network",
    "sparse_linear",
    "sparse_linear_int8",
]
