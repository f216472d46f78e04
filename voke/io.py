"""Atomic file writes: every file VOKE writes goes through here.

A file is written to a hidden temporary file beside it (``.NAME.XXXXXXXX.tmp``, same folder,
so the same file system) and renamed into place only once it is complete. A reader never sees
a half-written file, and a write that fails or is interrupted (an error, Ctrl-C, a full disk)
leaves the old file as it was and no temporary file behind. The new file keeps the mode of the
file it replaces (a new one gets 0666 less the umask, as ``open`` would give it). Missing
parent folders are created.

- :func:`atomic_open`: the binary file object to write through, for any writer;
- :func:`atomic_write_bytes`, :func:`atomic_write_text`: bytes, UTF-8 text;
- :func:`atomic_torch_save`: a ``torch.save`` checkpoint;
- :func:`save_figure`: a matplotlib figure (PNG, PDF, SVG ... from the suffix), then closed.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any, BinaryIO


def _current_umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike, *, sync: bool = True) -> Iterator[BinaryIO]:
    """Open a temporary binary file beside ``path`` to write ``path`` atomically.

    On a clean exit of the ``with`` block the file is flushed, synced to disk and renamed to
    ``path``; on an error (any exception, Ctrl-C included) it is removed and ``path`` is left
    as it was.

    Args:
        path: The file to write.
        sync: ``fsync`` the data before the rename, so that the new file survives a power cut;
            False skips it for many small files that can be written again (dataset images).

    Yields:
        The temporary file, opened for binary writing.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # mkstemp creates owner-only files; give the new file the mode open() would
    mode = path.stat().st_mode & 0o777 if path.exists() else 0o666 & ~_current_umask()
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.fchmod(fd, mode)
        with os.fdopen(fd, "wb") as fh:
            yield fh
            fh.flush()
            if sync:
                os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_bytes(path: str | os.PathLike, data: bytes, *, sync: bool = True) -> None:
    """Write ``data`` to ``path`` atomically (see :func:`atomic_open`, also for ``sync``)."""
    with atomic_open(path, sync=sync) as fh:
        fh.write(data)


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` to ``path`` atomically, as UTF-8 (see :func:`atomic_open`)."""
    atomic_write_bytes(path, text.encode("utf-8"))


def atomic_torch_save(obj: object, path: str | os.PathLike) -> None:
    """``torch.save(obj)`` to ``path`` atomically (see :func:`atomic_open`).

    Args:
        obj: What to save: a checkpoint dictionary, a state dict, a tensor.
        path: The checkpoint file (``best.pt``, ``last.pt``).
    """
    import torch

    with atomic_open(path) as fh:
        torch.save(obj, fh)


def save_figure(
    fig: Any,
    path: str | os.PathLike,
    *,
    dpi: float | str = 120,
    bbox_inches: str | None = "tight",
    close: bool = True,
    **savefig_options: Any,
) -> None:
    """Save a matplotlib figure to ``path`` atomically (see :func:`atomic_open`).

    Args:
        fig: A ``matplotlib.figure.Figure``.
        path: The image file; its suffix (``.png``, ``.pdf``, ``.svg``) picks the format.
        dpi: Dots per inch of a raster image; ``"figure"``: the figure's own dpi.
        bbox_inches: ``"tight"`` crops the white border; None keeps the whole figure.
        close: Close the figure afterwards (``plt.close``), freeing its memory.
        **savefig_options: More keyword arguments of ``Figure.savefig`` (``metadata`` ...).
    """
    path = Path(path)
    image_format = path.suffix[1:].lower() or None
    with atomic_open(path) as fh:
        fig.savefig(fh, format=image_format, dpi=dpi, bbox_inches=bbox_inches, **savefig_options)
    if close:
        import matplotlib.pyplot as plt

        plt.close(fig)
