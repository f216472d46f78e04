"""``csv:PATH``: a recorder, one row per estimate (:func:`~voke.live.sinks.base.csv_header`)."""

from __future__ import annotations

import csv
import math
import os
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from voke.live.sinks.base import PartialFile, SinkOptions, csv_header

if TYPE_CHECKING:
    from voke.live.pipeline import Estimate

#: How a CSV recording begins (its header's first column), checked before one is replaced.
CSV_MAGIC = b"seq,"


def _cell(value) -> str:
    if value is None:
        return ""
    value = float(value)
    return "" if not math.isfinite(value) else repr(value)


class CsvSink:
    """Records every estimate as a CSV row (:func:`~voke.live.sinks.base.csv_header`).

    The file is written as ``.NAME.partial`` beside ``path`` (flushed every row) and renamed to
    ``path`` when the sink closes (:class:`~voke.live.sinks.base.PartialFile`), so ``path``
    only ever holds a finished recording.

    Args:
        path: the CSV file to write.
        keypoint_names: key point names (default ``p1``, ``p2``, ... by the first estimate).
        pcc_sections: PCC sections to record (0: none; default: as the first estimate has).
        with_truth: record ground truth and errors (default: when the first estimate has it).
        overwrite: replace an earlier CSV recording instead of refusing.

    Raises:
        FileExistsError: ``path`` exists and ``overwrite`` is off.
        FileNotFoundError: the folder of ``path`` does not exist (it is never created).
        IsADirectoryError: ``path`` is a folder.
        ValueError: with ``overwrite``, ``path`` is not a CSV recording.
        OSError: the folder cannot be written (read-only, permission denied).
    """

    def __init__(
        self,
        path: str | os.PathLike,
        keypoint_names: Sequence[str] | None = None,
        pcc_sections: int | None = None,
        with_truth: bool | None = None,
        overwrite: bool = False,
    ) -> None:
        self._file = PartialFile(path, overwrite, magic=CSV_MAGIC)
        self.path, self.partial = self._file.path, self._file.partial
        self.name = f"csv:{self.path}"
        self.queue_size = 10_000  # a recorder keeps every row while the disk catches up
        self.keypoint_names = None if keypoint_names is None else list(keypoint_names)
        self.pcc_sections = pcc_sections
        self.with_truth = with_truth
        self._writer = csv.writer(self._file.file)
        self._header: list[str] | None = None
        self.rows = 0

    def _start(self, estimate: Estimate) -> None:
        if self.keypoint_names is None:
            self.keypoint_names = [f"p{i + 1}" for i in range(len(estimate.keypoints))]
        if self.pcc_sections is None:
            self.pcc_sections = 0 if estimate.pcc is None else len(estimate.pcc)
        if self.with_truth is None:
            self.with_truth = estimate.truth is not None
        self.refined = estimate.refinement is not None
        self.novelty = estimate.novelty_mm is not None
        self._header = csv_header(
            self.keypoint_names, self.pcc_sections, self.with_truth, self.refined, self.novelty
        )
        self._writer.writerow(self._header)

    def send(self, estimate: Estimate) -> None:
        """Append the estimate's row (the header first) and flush it.

        Raises:
            ValueError: the estimate has another number of key points than the recording.
        """
        if self._header is None:
            self._start(estimate)
        K = len(self.keypoint_names)
        keypoints = np.asarray(estimate.keypoints, dtype=float)
        if keypoints.shape != (K, 3):
            raise ValueError(f"expected key points of shape ({K}, 3), got {keypoints.shape}")
        stages = estimate.stage_ms
        row = [
            estimate.seq,
            repr(float(estimate.t_capture_s)),
            repr(float(estimate.t_estimate_s)),
            f"{estimate.latency_s * 1e3:.3f}",
            f"{stages.get('preprocess', math.nan):.3f}",
            f"{stages.get('inference', math.nan):.3f}",
            "" if estimate.index is None else estimate.index,
            _cell(estimate.time_s),
        ]
        row += [_cell(v) for v in keypoints.ravel()]
        if self.pcc_sections:
            pcc = np.full((self.pcc_sections, 2), np.nan)
            if estimate.pcc is not None:
                pcc = np.asarray(estimate.pcc, dtype=float)[:, :2]
            row += [_cell(v) for v in pcc.ravel()]
        if self.with_truth:
            truth = np.full((K, 3), np.nan)
            if estimate.truth is not None:
                truth = np.asarray(estimate.truth.keypoints, dtype=float)
            row += [_cell(v) for v in truth.ravel()]
            row += [_cell(v) for v in np.linalg.norm(keypoints - truth, axis=1) * 1e3]
        if self.refined:
            row += [_cell(v) for v in np.asarray(estimate.raw_keypoints, dtype=float).ravel()]
            row += [_cell(estimate.refinement.worst_residual_px()), int(estimate.doubtful)]
        if self.novelty:
            row += [_cell(estimate.novelty_mm), int(estimate.novel)]
        self._writer.writerow(row)
        self._file.file.flush()
        self.rows += 1

    def close(self) -> None:
        """Rename the recording into place (see :meth:`PartialFile.commit`)."""
        self._file.commit()

    def discard(self) -> None:
        """Remove the unfinished recording; ``path`` stays as it was."""
        self._file.discard()


def open_csv(spec: str, target: str, options: SinkOptions) -> CsvSink:
    """The registry's factory: ``csv:PATH``.

    Args:
        spec: the whole spec, for messages.
        target: the path.
        options: key point names, PCC sections, overwrite.

    Raises:
        ValueError: no path.
        OSError: see :class:`CsvSink`.
    """
    if not target:
        raise ValueError(f"sink {spec!r}: expected csv:PATH")
    return CsvSink(target, options.keypoint_names, options.pcc_sections,
                   overwrite=options.overwrite)  # fmt: skip
