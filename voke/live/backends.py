"""Inference back-ends: one trained network, several ways to run its forward pass on the CPU.

Every back-end is a callable ``(B, C, S, S) bool or float32 masks -> (B, D) float32 outputs`` with a
``name``; the outputs are the network's raw (standardised) outputs, which the run's target codec
turns into key points. Back-ends (:data:`BACKENDS`):

* ``torch``: eager PyTorch under ``torch.inference_mode`` with channels-last memory format.
* ``torch-int8``: the same, with every ``nn.Linear`` dynamically quantised to int8 weights
  (``torch.ao.quantization.quantize_dynamic``). VGG-s-bn's fc1 holds 8.19 M of its 8.30 M
  parameters, so this cuts the weights read per forward pass from 33 MB to 8 MB.
* ``torchscript``: ``torch.jit.trace`` + ``torch.jit.freeze`` (a file written by
  ``voke export --format torchscript``, or traced in memory).
* ``onnx``: ONNX Runtime's CPU provider with all graph optimisations; its pool threads spin
  only within a forward pass (exported in memory, or a file written by ``voke export --format
  onnx``).
* ``onnx-int8``: ONNX Runtime on the model with its fully connected layers dynamically quantised
  to int8 (``onnxruntime.quantization.quantize_dynamic``).
* ``compiled`` (the live default): VGG-s-bn's first block and fully connected head as compiled
  kernels (numba), its other convolution blocks in ONNX Runtime (:class:`CompiledBackend`);
  fp32 throughout, equal to ``torch`` up to float rounding. Other networks (or an exported
  file) run whole in ONNX Runtime, as ``onnx``.
* ``compiled-w8``: ``compiled`` with fc1's weights in int8, one scale per output (weight-only:
  the inputs, the sums and every other layer stay fp32;
  :func:`voke.live.kernels.sparse_linear_int8`).
  fc1 reads 8 MB instead of 33 MB, which pays most where its inputs are dense. Unlike the
  dynamic int8 back-ends it does not round the activations: on a dense trained network its key
  points lay 0.02 mm from fp32's (``torch-int8`` 0.36, ``onnx-int8`` 0.16 mm). Other networks
  run whole in ONNX Runtime, as ``compiled``.

A quantised back-end changes the outputs; check the change on a test split (``voke bench
--run ... --accuracy``, see :func:`compare_backends`) before using it.
"""

from __future__ import annotations

import contextlib
import copy
import io
import logging
import os
import tempfile
import threading
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Protocol

import numpy as np

#: Back-end names, in the order benchmarks list them.
BACKENDS = ("torch", "torch-int8", "torchscript", "onnx", "onnx-int8", "compiled", "compiled-w8")
ONNX_INPUT, ONNX_OUTPUT = "masks", "outputs"


class Backend(Protocol):
    """A forward pass: ``(B, C, S, S) bool or float32 masks -> (B, D) float32``."""

    name: str

    def __call__(self, masks: np.ndarray) -> np.ndarray: ...


def set_threads(threads: int | None) -> None:
    """Use ``threads`` intra-op threads in PyTorch (process-wide); None leaves it alone."""
    if threads is not None:
        import torch

        if threads < 1:
            raise ValueError(f"threads must be >= 1, got {threads}")
        torch.set_num_threads(threads)


class TorchBackend:
    """Eager PyTorch, channels-last, under ``torch.inference_mode``.

    Args:
        net: the network (copied; the original is left as it is).
        channels_last: use the channels-last memory format (faster convolutions on the CPU).
        int8: dynamically quantise every ``nn.Linear`` to int8 weights.
    """

    def __init__(self, net, channels_last: bool = True, int8: bool = False) -> None:
        import torch

        self._torch = torch
        model = copy.deepcopy(net).eval()
        if int8:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # torch.ao.quantization's move to torchao
                model = torch.ao.quantization.quantize_dynamic(
                    model, {torch.nn.Linear}, dtype=torch.qint8
                )
        self.channels_last = channels_last
        if channels_last:
            model = model.to(memory_format=torch.channels_last)
        self.model = model
        self.name = "torch-int8" if int8 else "torch"

    def __call__(self, masks: np.ndarray) -> np.ndarray:
        torch = self._torch
        x = torch.from_numpy(np.ascontiguousarray(masks, dtype=np.float32))
        if self.channels_last:
            x = x.contiguous(memory_format=torch.channels_last)
        with torch.inference_mode():
            return self.model(x).numpy()


def _example_input(shape: Sequence[int]):
    import torch

    generator = torch.Generator().manual_seed(0)
    return (torch.rand(tuple(shape), generator=generator) > 0.5).float()


class TorchScriptBackend:
    """A frozen TorchScript module.

    Args:
        module: a ``torch.jit.ScriptModule`` (from :func:`torchscript_module` or
            ``torch.jit.load``).
    """

    name = "torchscript"

    def __init__(self, module) -> None:
        import torch

        self._torch = torch
        self.module = module

    @classmethod
    def from_file(cls, path: str | os.PathLike) -> TorchScriptBackend:
        import torch

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FutureWarning)  # torch.jit's deprecation notice
            return cls(torch.jit.load(str(path), map_location="cpu"))

    def __call__(self, masks: np.ndarray) -> np.ndarray:
        x = self._torch.from_numpy(np.ascontiguousarray(masks, dtype=np.float32))
        with self._torch.inference_mode():
            return self.module(x).numpy()


def torchscript_module(net, input_shape: Sequence[int]):
    """Trace and freeze ``net`` (eval mode) for inputs of ``input_shape`` (B, C, S, S)."""
    import torch

    model = copy.deepcopy(net).eval()
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)  # torch.jit's deprecation notice
        return torch.jit.freeze(torch.jit.trace(model, (_example_input(input_shape),)))


def onnx_bytes(net, input_shape: Sequence[int]) -> bytes:
    """Export ``net`` (eval mode) to ONNX with a dynamic batch axis; returns the model bytes."""
    import torch

    model = copy.deepcopy(net).eval()
    buffer = io.BytesIO()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the TorchScript-based exporter's deprecation notice
        torch.onnx.export(
            model,
            (_example_input(input_shape),),
            buffer,
            input_names=[ONNX_INPUT],
            output_names=[ONNX_OUTPUT],
            dynamic_axes={ONNX_INPUT: {0: "batch"}, ONNX_OUTPUT: {0: "batch"}},
            dynamo=False,
        )
    return buffer.getvalue()


def quantize_onnx_bytes(model: bytes) -> bytes:
    """Dynamically quantise the MatMul/Gemm weights of an ONNX model to int8."""
    from onnxruntime.quantization import QuantType, quantize_dynamic

    with tempfile.TemporaryDirectory(prefix="voke-onnx-") as tmp:
        src, dst = Path(tmp) / "fp32.onnx", Path(tmp) / "int8.onnx"
        src.write_bytes(model)
        # quietly: the quantiser prints, and logs a pre-processing hint on the root logger
        with contextlib.redirect_stdout(io.StringIO()), _logging_below_error():
            quantize_dynamic(
                str(src),
                str(dst),
                op_types_to_quantize=["MatMul", "Gemm"],
                weight_type=QuantType.QInt8,
            )
        return dst.read_bytes()


@contextlib.contextmanager
def _logging_below_error():
    """Drop log records below ERROR while inside (every logger's)."""
    logging.disable(logging.WARNING)
    try:
        yield
    finally:
        logging.disable(logging.NOTSET)


def _onnx_session(model: bytes | str | os.PathLike, threads: int | None):
    import onnxruntime as ort

    options = ort.SessionOptions()
    # ORT_ENABLE_ALL includes the NCHWc layout transform (blocks of 16 channels).
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    options.inter_op_num_threads = 1
    # Pool threads spin between the operators of a run (waking a sleeping thread costs more
    # than a small operator takes on a virtual machine) and stop spinning when the run ends,
    # so that the live pipeline's other stages have the cores between forward passes.
    options.add_session_config_entry("session.intra_op.allow_spinning", "1")
    options.add_session_config_entry("session.force_spinning_stop", "1")
    if threads is not None:
        options.intra_op_num_threads = threads
    source = model if isinstance(model, bytes) else str(model)
    return ort.InferenceSession(source, options, providers=["CPUExecutionProvider"])


def _batch_norm_affine(bn) -> tuple[np.ndarray, np.ndarray]:
    """An eval-mode ``nn.BatchNorm2d`` as ``scale * x + shift``: (C,) float32 each."""
    import torch

    with torch.no_grad():
        scale = bn.weight.double() / torch.sqrt(bn.running_var.double() + bn.eps)
        shift = bn.bias.double() - bn.running_mean.double() * scale
    return scale.float().numpy(), shift.float().numpy()


class CompiledFirstBlock:
    """VGG-s-bn's first block and the second block's batch norm, as compiled kernels.

    The first block is batch norm, 3 x 3 convolution 2 -> 6 channels, ReLU, 2 x 2 max pooling; the
    kernels are :func:`voke.live.kernels.conv3x3_relu_pool_affine`.

    That block has few channels at the full 256 x 256: ONNX Runtime spends 0.7 ms on it
    (im2col with 18 values per pixel, a separate pooling pass, and the NCHWc transform's
    padding of 6 channels to 16 if allowed), the fused kernel 0.5 ms in one thread. (Split
    between two threads it gained nothing here: waking the second thread costs about as much
    as its half of the work on a virtual machine.) The result equals PyTorch's up to float
    rounding (the sums run in another order).

    Args:
        net: a :class:`voke.nets.vgg_s_bn.VGGsBN` (eval mode).
    """

    #: The modules of ``net.features`` this block replaces (the second block's batch norm is
    #: the fifth).
    N_MODULES = 5

    def __init__(self, net) -> None:
        import torch

        bn1, conv, _relu, _pool, bn2 = list(net.features)[: self.N_MODULES]
        self.in_scale, self.in_shift = _batch_norm_affine(bn1)
        self.out_scale, self.out_shift = _batch_norm_affine(bn2)
        with torch.no_grad():
            self.weight = np.ascontiguousarray(conv.weight.float().numpy())
            self.bias = np.ascontiguousarray(conv.bias.float().numpy())
        self.channels = self.weight.shape[0]
        self._scratch: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}
        self._lock = threading.Lock()  # the scratch buffers serve one call at a time

    def _buffers(self, channels: int, size: int) -> tuple[np.ndarray, np.ndarray]:
        key = (channels, size)
        if key not in self._scratch:  # zero borders stay zero: only the inside is written
            padded = np.zeros((channels, size + 2, size + 2), np.float32)
            self._scratch[key] = (padded, np.empty((2, size), np.float32))
        return self._scratch[key]

    def __call__(self, masks: np.ndarray) -> np.ndarray:
        """(B, C, S, S) bool or float32 masks -> (B, 6, S / 2, S / 2) float32."""
        from voke.live.kernels import affine_into_padded, conv3x3_relu_pool_affine

        masks = np.asarray(masks)
        if masks.dtype == bool:
            masks = np.ascontiguousarray(masks).view(np.uint8)
        else:
            masks = np.ascontiguousarray(masks, dtype=np.float32)
        batch, channels, size = masks.shape[0], masks.shape[1], masks.shape[2]
        out = np.empty((batch, self.channels, size // 2, size // 2), np.float32)
        with self._lock:
            padded, rows = self._buffers(channels, size)
            args = (self.weight, self.bias, self.out_scale, self.out_shift, rows)
            for b in range(batch):
                affine_into_padded(masks[b], self.in_scale, self.in_shift, padded)
                conv3x3_relu_pool_affine(padded, *args, out[b])
        return out


class CompiledHead:
    """VGG-s-bn's head (fc1, ReLU, dropout, fc2) at inference, with a sparse fc1.

    It uses :func:`voke.live.kernels.sparse_linear`: fc1 reads only the weight rows of its non-zero
    inputs. After the last ReLU and pooling most are 0 on a trained run (94 % on the accuracy
    benchmark's), so fc1 reads about 2 MB of its 33 MB of weights, in one thread. Denser inputs (an
    untrained or barely trained network: half of them non-zero) go to ``dense``, which reads all
    weights with every core. Equal to PyTorch's up to float rounding.

    With ``int8_weights`` fc1's weights are int8 with one scale per output
    (:func:`voke.live.kernels.sparse_linear_int8`): 8 MB to read, so the kernel is used for
    every input and ``dense`` is not needed. That changes the outputs by the weights' rounding.

    Args:
        head: ``VGGsBN.head`` (Flatten, Linear, ReLU, Dropout, Linear).
        dense: the head for dense inputs, ``(B, K) -> (B, D)``, or None to use the sparse
            kernel always.
        max_density: the share of non-zero inputs up to which the sparse kernel is used.
        int8_weights: store fc1's weights in int8 (fc2, 1000 x D, stays float32).
    """

    #: The default ``max_density``: the sparse kernel in one thread reads a share d of the
    #: weights, ONNX Runtime reads all of them with two cores (break-even near d = 0.5).
    MAX_DENSITY = 0.3

    def __init__(
        self,
        head,
        dense: Callable[[np.ndarray], np.ndarray] | None = None,
        max_density: float = MAX_DENSITY,
        int8_weights: bool = False,
    ) -> None:
        import torch

        from voke.live.kernels import quantize_columns

        linears = [m for m in head if isinstance(m, torch.nn.Linear)]
        if len(linears) != 2:
            raise ValueError(f"expected a head with two Linear layers, got {len(linears)}")
        with torch.no_grad():
            self.layers = [
                (np.ascontiguousarray(m.weight.float().numpy().T), m.bias.float().numpy().copy())
                for m in linears
            ]
        #: fc1's int8 weights (K, N) and their scales (N,), or None for float32 ones.
        self.fc1_int8 = quantize_columns(self.layers[0][0]) if int8_weights else None
        self.dense = None if int8_weights else dense
        self.max_density = max_density

    def __call__(self, features: np.ndarray) -> np.ndarray:
        """(B, K) float32 features -> (B, D) float32 outputs."""
        from voke.live.kernels import sparse_linear, sparse_linear_int8

        features = np.ascontiguousarray(features, dtype=np.float32)
        if self.dense is not None and (
            np.count_nonzero(features) > self.max_density * features.size
        ):
            return self.dense(features)
        (w1, b1), (w2, b2) = self.layers
        hidden = np.empty((len(features), w1.shape[1]), np.float32)
        out = np.empty((len(features), w2.shape[1]), np.float32)
        for b, x in enumerate(features):
            if self.fc1_int8 is None:
                sparse_linear(x, w1, b1, True, hidden[b])
            else:
                sparse_linear_int8(x, *self.fc1_int8, b1, True, hidden[b])
            sparse_linear(hidden[b], w2, b2, False, out[b])
        return out


class CompiledBackend:
    """VGG-s-bn with compiled kernels where ONNX Runtime is slow, and ONNX Runtime between.

    :class:`CompiledFirstBlock` (2 -> 6 channels at full size), ONNX Runtime for convolution blocks
    2-5 (:func:`onnx_middle_of_vgg`), and :class:`CompiledHead` (sparse fc1; ONNX Runtime for dense
    inputs). The outputs equal the eager model's up to float rounding.

    With ``int8_weights`` (the ``compiled-w8`` back-end) fc1's weights are int8
    (:class:`CompiledHead`), and the outputs move by their rounding.

    Args:
        net: a :class:`voke.nets.vgg_s_bn.VGGsBN` (eval mode).
        input_shape: (B, C, S, S) of the inputs (batch may vary).
        threads: ONNX Runtime's intra-op threads (the compiled layers run in the caller's).
        int8_weights: fc1's weights in int8, one scale per output.
    """

    def __init__(
        self,
        net,
        input_shape: Sequence[int],
        threads: int | None = None,
        int8_weights: bool = False,
    ) -> None:
        self.name = "compiled-w8" if int8_weights else "compiled"
        self.first = CompiledFirstBlock(net)
        self.middle = OnnxBackend(onnx_middle_of_vgg(net, input_shape), threads)
        dense = None
        if not int8_weights:
            dense = OnnxBackend(onnx_bytes(net.head, (1, net.head[1].in_features)), threads)
        self.head = CompiledHead(net.head, dense, int8_weights=int8_weights)

    def __call__(self, masks: np.ndarray) -> np.ndarray:
        """(B, C, S, S) bool or float32 masks -> (B, D) float32."""
        features = self.middle(self.first(masks))
        return self.head(features.reshape(len(features), -1))


class OnnxBackend:
    """ONNX Runtime, CPU provider, all graph optimisations.

    Args:
        model: the ONNX model (bytes or a ``.onnx`` path).
        threads: intra-op threads (None: ONNX Runtime's default, one per core).
        name: the back-end name to report.
    """

    def __init__(
        self, model: bytes | str | os.PathLike, threads: int | None = None, name: str = "onnx"
    ) -> None:
        self.session = _onnx_session(model, threads)
        self.input_name = self.session.get_inputs()[0].name
        self.name = name

    def __call__(self, masks: np.ndarray) -> np.ndarray:
        """(B, ...) bool or float32 inputs -> the model's first output."""
        x = np.ascontiguousarray(masks, dtype=np.float32)
        return self.session.run(None, {self.input_name: x})[0]


def onnx_middle_of_vgg(net, input_shape: Sequence[int]) -> bytes:
    """ONNX model of VGG-s-bn's convolution blocks after :class:`CompiledFirstBlock`.

    (B, 6, S / 2, S / 2) -> (B, 128, S / 32, S / 32).
    """
    import torch

    model = copy.deepcopy(net).eval()
    first = torch.nn.Sequential(*list(model.features)[: CompiledFirstBlock.N_MODULES])
    middle = torch.nn.Sequential(*list(model.features)[CompiledFirstBlock.N_MODULES :])
    with torch.no_grad():
        middle_shape = tuple(first(_example_input(input_shape)).shape)
    return onnx_bytes(middle, middle_shape)


def make_backend(
    name: str,
    net,
    input_shape: Sequence[int] = (1, 2, 256, 256),
    threads: int | None = None,
    model_file: str | os.PathLike | None = None,
) -> Backend:
    """Build back-end ``name`` for ``net``.

    Args:
        name: one of :data:`BACKENDS`.
        net: the trained network (eval mode).
        input_shape: (B, C, S, S) of the inputs (for tracing and export; batch may vary).
        threads: intra-op threads (PyTorch: process-wide; ONNX Runtime: per session).
        model_file: an exported model to load instead of exporting in memory (``torchscript``:
            a ``.ts`` file; ``onnx``: an ``.onnx`` file, also quantised for ``onnx-int8``, and
            run whole in ONNX Runtime for ``compiled``).

    Raises:
        ValueError: an unknown name.
    """
    if name not in BACKENDS:
        raise ValueError(f"unknown back-end {name!r}; expected one of {', '.join(BACKENDS)}")
    set_threads(threads)
    if name in ("torch", "torch-int8"):
        return TorchBackend(net, int8=name == "torch-int8")
    if name == "torchscript":
        if model_file is not None:
            return TorchScriptBackend.from_file(model_file)
        return TorchScriptBackend(torchscript_module(net, input_shape))
    from voke.nets.vgg_s_bn import VGGsBN

    if name in ("compiled", "compiled-w8") and model_file is None and isinstance(net, VGGsBN):
        return CompiledBackend(net, input_shape, threads, int8_weights=name == "compiled-w8")
    if model_file is not None:
        model = Path(model_file).read_bytes()
    else:
        model = onnx_bytes(net, input_shape)
    if name == "onnx-int8":
        model = quantize_onnx_bytes(model)
    return OnnxBackend(model, threads, name=name)


def compare_backends(
    reference: Callable[[np.ndarray], np.ndarray],
    candidate: Callable[[np.ndarray], np.ndarray],
    masks: np.ndarray,
    to_keypoints: Callable[[np.ndarray], np.ndarray],
    batch_size: int = 16,
) -> np.ndarray:
    """Key-point distance between two back-ends on the same inputs.

    Args:
        reference: the back-end to compare against: (B, C, S, S) masks -> (B, D) outputs.
        candidate: the back-end under test, called like ``reference``.
        masks: (N, C, S, S) inputs (a test split's masks).
        to_keypoints: (B, D) outputs -> (B, K, 3) key points, metres (the run's decoder).
        batch_size: inputs per call.

    Returns:
        (N, K) Euclidean distance of every key point, metres.
    """
    distances = []
    for start in range(0, len(masks), batch_size):
        batch = np.ascontiguousarray(masks[start : start + batch_size], dtype=np.float32)
        ref = to_keypoints(reference(batch))
        cand = to_keypoints(candidate(batch))
        distances.append(np.linalg.norm(cand - ref, axis=-1))
    return np.concatenate(distances)


__all__ = [
    "BACKENDS",
    "Backend",
    "CompiledBackend",
    "CompiledFirstBlock",
    "CompiledHead",
    "OnnxBackend",
    "TorchBackend",
    "TorchScriptBackend",
    "compare_backends",
    "make_backend",
    "onnx_bytes",
    "onnx_middle_of_vgg",
    "quantize_onnx_bytes",
    "set_threads",
    "torchscript_module",
]
