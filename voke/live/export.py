"""``voke export``: a trained run's network as an ONNX or TorchScript file.

The file is checked against the eager model.

The file (for use outside VOKE: a controller in C++, another runtime) goes to
``RUN/export/model.onnx`` (or ``model.ts``) unless told otherwise; ``voke live`` exports in
memory (VGG-s-bn after its first block run by compiled kernels, see
:class:`voke.live.backends.CompiledFirstBlock`), and
``voke.live.backends.make_backend(..., model_file=...)`` loads such a file. The input is
``masks`` (B, C, S, S) float32 (0 or 1, cameras in the run's order) and the output ``outputs`` (B, D): the run's
standardised targets, which ``RUN/targets.json`` (mean, std) turns into metres (key points) or
1/m (PCC ``kappa cos phi, kappa sin phi`` per section).
"""

from __future__ import annotations

import os
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from voke.io import atomic_write_bytes
from voke.live.backends import make_backend, onnx_bytes, quantize_onnx_bytes, torchscript_module

FORMATS = {"onnx": "model.onnx", "torchscript": "model.ts"}
EXPORT_DIRNAME = "export"


def default_export_path(run_dir: str | os.PathLike, fmt: str) -> Path:
    """``RUN/export/model.onnx`` or ``RUN/export/model.ts``."""
    if fmt not in FORMATS:
        raise ValueError(f"unknown format {fmt!r}; expected one of {', '.join(FORMATS)}")
    return Path(run_dir) / EXPORT_DIRNAME / FORMATS[fmt]


def check_export_target(path: str | os.PathLike, run_dir: str | os.PathLike) -> None:
    """Check that an export may be written to ``path``: never over the run's own files.

    Inside the run folder only ``RUN/export/`` holds exports; an existing file elsewhere in it
    (``best.pt``, ``run.yaml``, ...) is refused, even with ``--force``.

    Raises:
        ValueError: ``path`` is a folder, or an existing file of the run.
    """
    path, run = Path(path), Path(run_dir).resolve()
    if path.is_dir():
        raise ValueError(f"{path}: is a folder; give the export file's name")
    resolved = path.resolve()
    in_run = resolved.is_relative_to(run) and not resolved.is_relative_to(run / EXPORT_DIRNAME)
    if in_run and resolved.exists():
        raise ValueError(
            f"{path}: is a file of run {run_dir}, never replaced by an export; write to "
            f"{Path(run_dir) / EXPORT_DIRNAME}/ or outside the run"
        )


@dataclass(frozen=True)
class ExportResult:
    """What :func:`export_run` wrote and how close the file's outputs are to the eager model.

    Attributes:
        path: the written file.
        format: ``onnx`` or ``torchscript``.
        int8: whether the fully connected layers were quantised to int8.
        size_bytes: file size.
        max_output_diff: largest absolute difference of the raw outputs, over the check inputs.
        max_keypoint_diff_m: largest key-point distance after decoding, metres.
        check_inputs: number of inputs checked.
    """

    path: Path
    format: str
    int8: bool
    size_bytes: int
    max_output_diff: float
    max_keypoint_diff_m: float
    check_inputs: int


def check_masks(run, count: int = 8, seed: int = 0) -> np.ndarray:
    """Inputs to check an export with: (count, C, S, S) float32 random binary masks."""
    size = run.preprocess.output_size
    rng = np.random.default_rng(seed)
    return (rng.random((count, len(run.cameras), size, size)) < 0.2).astype(np.float32)


def export_run(
    run_dir: str | os.PathLike,
    fmt: str,
    out: str | os.PathLike | None = None,
    int8: bool = False,
    overwrite: bool = False,
) -> ExportResult:
    """Export a run's best network and check the file against the eager model.

    Args:
        run_dir: the run folder (``voke train --out``).
        fmt: ``onnx`` or ``torchscript``.
        out: the file to write (default: :func:`default_export_path`).
        int8: ONNX only: quantise the fully connected layers' weights to int8.
        overwrite: replace an existing file.

    Raises:
        FileExistsError: the file exists and ``overwrite`` is off.
        ValueError: an unknown format, or int8 with TorchScript.
    """
    from voke.training import load_run

    path = Path(out) if out is not None else default_export_path(run_dir, fmt)
    if fmt not in FORMATS:
        raise ValueError(f"unknown format {fmt!r}; expected one of {', '.join(FORMATS)}")
    if int8 and fmt != "onnx":
        raise ValueError("--int8 is only available for --format onnx")
    check_export_target(path, run_dir)
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path}: exists; pass --force to replace it")
    run = load_run(run_dir)
    size = run.preprocess.output_size
    shape = (1, len(run.cameras), size, size)
    if fmt == "onnx":
        data = onnx_bytes(run.net, shape)
        if int8:
            data = quantize_onnx_bytes(data)
        atomic_write_bytes(path, data)
        exported = make_backend("onnx", run.net, shape, model_file=path)
    else:
        import io

        import torch

        buffer = io.BytesIO()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FutureWarning)  # torch.jit's deprecation notice
            torch.jit.save(torchscript_module(run.net, shape), buffer)
        atomic_write_bytes(path, buffer.getvalue())
        exported = make_backend("torchscript", run.net, shape, model_file=path)
    reference = make_backend("torch", run.net, shape)
    masks = check_masks(run)
    ref_out = np.concatenate([reference(m[None]) for m in masks])
    exp_out = np.concatenate([exported(m[None]) for m in masks])
    ref_kp = run.codec.keypoints(ref_out, run.robot)
    exp_kp = run.codec.keypoints(exp_out, run.robot)
    return ExportResult(
        path=path,
        format=fmt,
        int8=int8,
        size_bytes=path.stat().st_size,
        max_output_diff=float(np.abs(exp_out - ref_out).max()),
        max_keypoint_diff_m=float(np.linalg.norm(exp_kp - ref_kp, axis=-1).max()),
        check_inputs=len(masks),
    )


__all__ = ["FORMATS", "ExportResult", "check_masks", "default_export_path", "export_run"]
