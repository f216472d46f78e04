"""Inference back-ends: one trained network, several ways to run its forward pass on the CPU.

Every back-end is a callable ``(B, C, S, S) float32 masks -> (B, D) float32 outputs`` with a
``name``; the outputs are the network's raw (standardised) outputs, which the run's target codec
turns into key points. Back-ends (:data:`BACKENDS`):

* ``torch``: eager PyTorch under ``torch.inference_mode`` with channels-last memory format.
* ``torch-int8``: the same, with every ``nn.Linear`` dynamically quantised to int8 weights
  (``torch.ao.quantization.quantize_dynamic``). VGG-s-bn's fc1 holds 8.19 M of its 8.30 M
  parameters, so this cuts the weights read per forward pass from 33 MB to 8 MB.
* ``torchscript``: ``torch.jit.trace`` + ``torch.jit.freeze`` (a file written by
  ``voke export --format torchscript``, or traced in memory).
* ``onnx``: ONNX Runtime's CPU provider with all graph optimisations and idle threads that
  sleep rather than spin (exported in memory; VGG-s-bn in two stages, see :class:`OnnxBackend`;
  or a file written by ``voke export --format onnx``).
* ``onnx-int8``: ONNX Runtime on the model with its fully connected layers dynamically quantised
  to int8 (``onnxruntime.quantization.quantize_dynamic``).

A quantised back-end changes the outputs; check the change on a test split (``voke bench
--run ... --accuracy``, see :func:`compare_backends`) before using it.
"""

from __future__ import annotations

import contextlib
import copy
import io
import os
import tempfile
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Protocol

import numpy as np

#: Back-end names, in the order benchmarks list them.
BACKENDS = ("torch", "torch-int8", "torchscript", "onnx", "onnx-int8")
ONNX_INPUT, ONNX_OUTPUT = "masks", "outputs"


class Backend(Protocol):
    """A forward pass: ``(B, C, S, S) float32 -> (B, D) float32``."""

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
        with contextlib.redirect_stdout(io.StringIO()):
            quantize_dynamic(
                str(src),
                str(dst),
                op_types_to_quantize=["MatMul", "Gemm"],
                weight_type=QuantType.QInt8,
            )
        return dst.read_bytes()


def _onnx_session(model: bytes | str | os.PathLike, threads: int | None, layout_transform: bool):
    import onnxruntime as ort

    options = ort.SessionOptions()
    # ORT_ENABLE_ALL adds the NCHWc layout transform (blocks of 16 channels), which pays off
    # except on layers with few channels.
    options.graph_optimization_level = (
        ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        if layout_transform
        else ort.GraphOptimizationLevel.ORT_ENABLE_EXTENDED
    )
    options.inter_op_num_threads = 1
    # Idle pool threads sleep instead of spinning: the live pipeline's other stages (and other
    # back-ends in the same process) need those cores between forward passes.
    options.add_session_config_entry("session.intra_op.allow_spinning", "0")
    if threads is not None:
        options.intra_op_num_threads = threads
    source = model if isinstance(model, bytes) else str(model)
    return ort.InferenceSession(source, options, providers=["CPUExecutionProvider"])


class OnnxBackend:
    """ONNX Runtime, CPU provider, all graph optimisations, one model or a chain of stages.

    VGG-s-bn runs as two stages (:func:`onnx_stages`): its first block (2 input channels, 6
    output channels at 256 x 256) without ONNX Runtime's NCHWc layout transform, which pads
    those 6 channels to 16 and makes the block twice as slow, and the rest with it.

    Args:
        model: the ONNX model (bytes or a ``.onnx`` path), or a list of stage models whose
            outputs feed the next stage.
        threads: intra-op threads (None: ONNX Runtime's default, one per core).
        name: the back-end name to report.
    """

    def __init__(
        self,
        model: bytes | str | os.PathLike | Sequence[bytes],
        threads: int | None = None,
        name: str = "onnx",
    ) -> None:
        stages = list(model) if isinstance(model, list | tuple) else [model]
        self.sessions = [
            _onnx_session(m, threads, layout_transform=(i > 0 or len(stages) == 1))
            for i, m in enumerate(stages)
        ]
        self.input_names = [s.get_inputs()[0].name for s in self.sessions]
        self.name = name

    def __call__(self, masks: np.ndarray) -> np.ndarray:
        x = np.ascontiguousarray(masks, dtype=np.float32)
        for session, input_name in zip(self.sessions, self.input_names):
            x = session.run(None, {input_name: x})[0]
        return x


def onnx_stages(net, input_shape: Sequence[int]) -> list[bytes]:
    """ONNX models of ``net`` in stages: for VGG-s-bn its first block and the rest, else the
    whole network (see :class:`OnnxBackend`)."""
    import torch

    from voke.nets.vgg_s_bn import VGGsBN

    if not isinstance(net, VGGsBN):
        return [onnx_bytes(net, input_shape)]
    model = copy.deepcopy(net).eval()
    first = torch.nn.Sequential(*list(model.features)[:4])
    rest = torch.nn.Sequential(*list(model.features)[4:], model.head)
    with torch.no_grad():
        middle_shape = tuple(first(_example_input(input_shape)).shape)
    return [onnx_bytes(first, input_shape), onnx_bytes(rest, middle_shape)]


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
            a ``.ts`` file; ``onnx``: an ``.onnx`` file, also quantised for ``onnx-int8``; one
            stage).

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
    stages = (
        [Path(model_file).read_bytes()] if model_file is not None else onnx_stages(net, input_shape)
    )
    if name == "onnx-int8":
        stages[-1] = quantize_onnx_bytes(stages[-1])  # the fully connected layers are last
    return OnnxBackend(stages, threads, name=name)


def compare_backends(
    reference: Callable[[np.ndarray], np.ndarray],
    candidate: Callable[[np.ndarray], np.ndarray],
    masks: np.ndarray,
    to_keypoints: Callable[[np.ndarray], np.ndarray],
    batch_size: int = 16,
) -> np.ndarray:
    """Key-point distance between two back-ends on the same inputs.

    Args:
        reference, candidate: back-ends.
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
    "OnnxBackend",
    "TorchBackend",
    "TorchScriptBackend",
    "compare_backends",
    "make_backend",
    "onnx_bytes",
    "onnx_stages",
    "quantize_onnx_bytes",
    "set_threads",
    "torchscript_module",
]
