"""Progress of long work, in the form its context wants.

On a terminal, a tqdm bar. In a log file, a pipe or CI, where a bar's redraws become thousands of
lines, one line per tenth of the work (``validate: 120 of 1200 frame (10 %), 1.2 s``) and one when
it ends; work of unknown length prints a line every :data:`LINE_INTERVAL_S` seconds.
:func:`progress_bar` takes tqdm's arguments, and what it returns has the parts of tqdm's API
VOKE uses: iteration, ``update``, ``set_postfix``, ``close`` and ``with``.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Iterable, Iterator
from typing import IO, Any

#: Lines printed over a piece of work of known length (one per tenth).
LINES_PER_TASK = 10
#: Seconds between lines for work of unknown length.
LINE_INTERVAL_S = 10.0


class LineProgress:
    """Progress as a few whole lines (see the module docstring)."""

    def __init__(
        self,
        iterable: Iterable | None,
        total: int | None,
        desc: str,
        unit: str,
        file: IO[str],
    ) -> None:
        self.iterable = iterable
        if total is None and iterable is not None and hasattr(iterable, "__len__"):
            total = len(iterable)
        self.total = total
        self.desc, self.unit, self.file = desc, unit, file
        self.n = 0
        self.postfix = ""
        self.start_s = time.monotonic()
        self._last_line_s = self.start_s
        self._next_line_at = self._step()
        self._closed = False

    def _step(self) -> int:
        """Items per line for a known total."""
        return max(1, math.ceil((self.total or 0) / LINES_PER_TASK))

    def _line(self) -> str:
        elapsed = f"{time.monotonic() - self.start_s:.1f} s"
        if self.total:
            done = f"{self.n} of {self.total} {self.unit} ({100 * self.n / self.total:.0f} %)"
        else:
            done = f"{self.n} {self.unit}"
        postfix = f", {self.postfix}" if self.postfix else ""
        return f"{self.desc}: {done}, {elapsed}{postfix}"

    def _print(self) -> None:
        print(self._line(), file=self.file, flush=True)
        self._last_line_s = time.monotonic()

    def update(self, n: int = 1) -> None:
        """Count ``n`` more items done; print a line when a tenth (or the interval) is passed."""
        self.n += n
        if self.total:
            if self.n >= self._next_line_at and self.n < self.total:
                self._print()
                while self._next_line_at <= self.n:
                    self._next_line_at += self._step()
        elif time.monotonic() - self._last_line_s >= LINE_INTERVAL_S:
            self._print()

    def set_postfix(self, **values: Any) -> None:
        """Values shown at the end of the next line (``loss=0.0123``)."""
        self.postfix = ", ".join(f"{k}={v}" for k, v in values.items())

    def close(self) -> None:
        """Print the final line (once)."""
        if not self._closed:
            self._closed = True
            self._print()

    def __iter__(self) -> Iterator:
        try:
            for item in self.iterable:
                yield item
                self.update(1)
        finally:
            self.close()

    def __enter__(self) -> LineProgress:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def progress_bar(
    iterable: Iterable | None = None,
    *,
    total: int | None = None,
    desc: str = "",
    unit: str = "it",
    disable: bool = False,
    file: IO[str] | None = None,
    **tqdm_options: Any,
):
    """A tqdm bar on a terminal, :class:`LineProgress` elsewhere, nothing when ``disable``.

    Args:
        iterable: what to iterate over (or None and call ``update``).
        total: the number of items (default: ``len(iterable)`` when it has one).
        desc: what the work is (the line's or bar's prefix).
        unit: the items' unit (``frame``).
        disable: report nothing (iteration still works).
        file: where to write (default: standard error).
        tqdm_options: further tqdm arguments, used on a terminal only.
    """
    from tqdm import tqdm

    file = file or sys.stderr
    if disable:
        return tqdm(iterable, total=total, disable=True)
    if file.isatty():
        return tqdm(iterable, total=total, desc=desc, unit=unit, file=file, **tqdm_options)
    return LineProgress(iterable, total, desc, unit, file)


__all__ = ["LINES_PER_TASK", "LineProgress", "progress_bar"]
