"""Time synchronisation between the cameras and the motion-capture system.

The offset ``offset_s`` maps camera time to mocap time: the mocap sample taken at the same
instant as a camera frame at ``t_cam`` is at ``t_mocap = t_cam + offset_s``. Four ways to get it:

- ``timestamps``: the recorder stamped each mocap sample with its own clock on arrival (the clock
  of the camera frames), so the offset is the median of ``mocap time - arrival time``; its
  uncertainty is the spread of that difference (transport jitter; a constant transport latency
  is not visible and stays in the offset).
- ``motion``: cross-correlate the motion seen in the images (mean absolute difference of
  consecutive frames) with the motion of the mocap markers over the same frame intervals, over
  a grid of candidate offsets; the peak (refined by a parabola) is the offset, and its
  uncertainty is the jackknife standard error over blocks of frames.
- ``event``: a mocap event (a QTM ``EVENT``) marks the instant of a known camera frame.
- a given offset.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

import cv2
import numpy as np


@dataclass(frozen=True)
class SyncResult:
    """An estimated clock offset.

    Attributes:
        offset_s: ``t_mocap = t_camera + offset_s``, seconds.
        uncertainty_s: one standard error of ``offset_s``, seconds (0 when given exactly).
        method: ``timestamps``, ``motion``, ``event`` or ``given``.
        peak_correlation: motion only: the correlation at the peak (1 = identical motion).
        offsets_s: motion only: the coarse candidate offsets searched (G,).
        correlation: motion only: the correlation at each coarse candidate (G,).
        note: how the offset was found, for reports.
    """

    offset_s: float
    uncertainty_s: float
    method: str
    peak_correlation: float | None = None
    offsets_s: np.ndarray | None = field(default=None, repr=False)
    correlation: np.ndarray | None = field(default=None, repr=False)
    note: str = ""

    def describe(self) -> str:
        """One line for people: offset and uncertainty in milliseconds."""
        text = (
            f"offset {self.offset_s * 1e3:+.1f} ms +- {self.uncertainty_s * 1e3:.1f} ms "
            f"({self.method})"
        )
        if self.peak_correlation is not None:
            text += f", peak correlation {self.peak_correlation:.3f}"
        return text + (f"; {self.note}" if self.note else "")

    def to_dict(self) -> dict:
        """A JSON-ready summary (seconds)."""
        return {
            "offset_s": self.offset_s,
            "uncertainty_s": self.uncertainty_s,
            "method": self.method,
            "peak_correlation": self.peak_correlation,
            "note": self.note,
        }


def image_motion(frames: Iterable[np.ndarray], width: int = 160) -> np.ndarray:
    """Motion energy per frame: mean absolute grey-level difference to the previous frame.

    Args:
        frames: N images (H, W, 3) uint8 RGB or (H, W) grey, in time order.
        width: images are shrunk to this width first (less noise, faster).

    Returns:
        (N,) energies; entry 0 is NaN (no previous frame), entry i covers frames i-1 to i.
    """
    out, prev = [], None
    for img in frames:
        grey = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY) if img.ndim == 3 else img
        h = max(1, round(grey.shape[0] * width / grey.shape[1]))
        small = cv2.resize(grey, (width, h), interpolation=cv2.INTER_AREA).astype(np.float32)
        out.append(np.nan if prev is None else float(np.mean(np.abs(small - prev))))
        prev = small
    return np.asarray(out)


def _interp_points(t: np.ndarray, points: np.ndarray, query: np.ndarray) -> np.ndarray:
    """Linear interpolation of (F, P, 3) points at times ``query`` (any shape).

    NaN outside the recording or next to a missing sample.
    """
    right = np.clip(np.searchsorted(t, query, side="right"), 1, len(t) - 1)
    left = right - 1
    w = (query - t[left]) / (t[right] - t[left])
    w = np.where((query >= t[0]) & (query <= t[-1]), w, np.nan)
    left = np.where(w == 1.0, right, left)  # a query on a sample takes that sample alone
    right = np.where(w == 0.0, left, right)
    w = w[..., None, None]
    return (1 - w) * points[left] + w * points[right]


def mocap_motion(
    mocap_time_s: np.ndarray, points_m: np.ndarray, start_s: np.ndarray, end_s: np.ndarray
) -> np.ndarray:
    """Summed displacement of the mocap points between ``start_s`` and ``end_s``.

    Args:
        mocap_time_s: (F,) mocap sample times, increasing.
        points_m: (F, P, 3) marker positions, metres; NaN where missing.
        start_s: interval starts on the mocap clock, seconds, any shape S.
        end_s: interval ends on the mocap clock, seconds, the same shape S.

    Returns:
        Shape S, metres: the sum over the points seen at both ends of their displacement
        (NaN when no point is seen at both ends).
    """
    a = _interp_points(mocap_time_s, points_m, start_s)
    b = _interp_points(mocap_time_s, points_m, end_s)
    d = np.linalg.norm(b - a, axis=-1)
    seen = np.isfinite(d)
    total = np.where(seen, d, 0.0).sum(axis=-1)
    return np.where(seen.any(axis=-1), total, np.nan)


def _correlations(
    camera_motion: np.ndarray, mocap_matrix: np.ndarray, keep: np.ndarray, min_pairs: int
) -> np.ndarray:
    """Pearson correlation of ``camera_motion`` (N,) with each row of ``mocap_matrix`` (G, N).

    Over the entries in ``keep`` that both have; NaN with fewer than ``min_pairs``.
    """
    ok = np.isfinite(mocap_matrix) & np.isfinite(camera_motion)[None] & keep[None]
    count = ok.sum(axis=1)
    x = np.where(ok, camera_motion[None], 0.0)
    y = np.where(ok, mocap_matrix, 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        mx = x.sum(1) / count
        my = y.sum(1) / count
        dx = np.where(ok, x - mx[:, None], 0.0)
        dy = np.where(ok, y - my[:, None], 0.0)
        r = (dx * dy).sum(1) / np.sqrt((dx**2).sum(1) * (dy**2).sum(1))
    return np.where(count >= min_pairs, r, np.nan)


def _peak(offsets: np.ndarray, corr: np.ndarray) -> tuple[float, float]:
    """Offset and value at the maximum of ``corr``, refined by a parabola through its neighbours."""
    i = int(np.nanargmax(corr))
    if 0 < i < len(corr) - 1 and np.isfinite(corr[i - 1 : i + 2]).all():
        a, b, c = corr[i - 1 : i + 2]
        denom = a - 2 * b + c
        if denom < 0:
            shift = 0.5 * (a - c) / denom
            step = offsets[i + 1] - offsets[i]
            return float(offsets[i] + shift * step), float(b - 0.25 * (a - c) * shift)
    return float(offsets[i]), float(corr[i])


def estimate_offset_motion(
    camera_time_s: np.ndarray,
    camera_motion: np.ndarray,
    mocap_time_s: np.ndarray,
    points_m: np.ndarray,
    max_offset_s: float,
    center_s: float = 0.0,
    n_blocks: int = 8,
    min_overlap: float = 0.5,
) -> SyncResult:
    """Estimate the clock offset by cross-correlating image motion with mocap motion.

    The camera frame interval (t[i-1], t[i]) is matched with the mocap interval shifted by each
    candidate offset: first on a grid of half a camera period over ``center_s +- max_offset_s``,
    then on a grid of a quarter of the shorter sample period around the best coarse candidate. The uncertainty is the jackknife standard error: the offset is
    estimated again with each of ``n_blocks`` contiguous blocks of frames left out.

    Args:
        camera_time_s: (N,) camera frame times, seconds, increasing.
        camera_motion: (N,) image motion per frame (:func:`image_motion`; entry 0 unused).
        mocap_time_s: (F,) mocap sample times, seconds, increasing.
        points_m: (F, P, 3) the moving markers, metres; NaN where missing.
        max_offset_s: half-width of the searched window, seconds.
        center_s: centre of the searched window (e.g. the difference of the clocks' starts).
        n_blocks: blocks for the jackknife.
        min_overlap: fewest frame intervals, as a fraction of all, that an offset must overlap
            the mocap recording with.

    Raises:
        ValueError: too few frames, or no candidate offset overlaps enough of the recording.
    """
    t = np.asarray(camera_time_s, dtype=float)
    e = np.asarray(camera_motion, dtype=float)
    if len(t) < 3 * n_blocks:
        raise ValueError(f"motion sync needs at least {3 * n_blocks} frames, got {len(t)}")
    dt_cam = float(np.median(np.diff(t)))
    dt_mocap = float(np.median(np.diff(mocap_time_s)))
    min_pairs = int(min_overlap * (len(t) - 1))

    def motion_matrix(offsets: np.ndarray) -> np.ndarray:
        out = np.full((len(offsets), len(t)), np.nan)
        for lo in range(0, len(offsets), 64):  # chunks keep the interpolation small in memory
            o = offsets[lo : lo + 64, None]
            out[lo : lo + 64, 1:] = mocap_motion(mocap_time_s, points_m, t[:-1] + o, t[1:] + o)
        return out

    # Coarse search over the whole window, then a fine grid around the coarse peak.
    coarse = center_s + np.arange(-max_offset_s, max_offset_s + dt_cam / 4, dt_cam / 2)
    keep = np.ones(len(t), dtype=bool)
    corr_coarse = _correlations(e, motion_matrix(coarse), keep, min_pairs)
    if not np.isfinite(corr_coarse).any():
        raise ValueError(
            f"no offset within {center_s:+.3f} +- {max_offset_s:.3f} s overlaps "
            f"{min_overlap:.0%} of the camera frames with the mocap recording "
            f"(cameras {t[0]:.3f}..{t[-1]:.3f} s, mocap {mocap_time_s[0]:.3f}.."
            f"{mocap_time_s[-1]:.3f} s)"
        )
    step = min(dt_cam, dt_mocap) / 4
    best = coarse[int(np.nanargmax(corr_coarse))]
    fine = best + np.arange(-2 * dt_cam, 2 * dt_cam + step / 2, step)
    mocap = motion_matrix(fine)
    offset, peak = _peak(fine, _correlations(e, mocap, keep, min_pairs))
    estimates = []
    for block in np.array_split(np.arange(len(t)), n_blocks):
        keep_k = np.ones(len(t), dtype=bool)
        keep_k[block] = False
        corr_k = _correlations(e, mocap, keep_k, int(min_overlap * (len(t) - 1 - len(block))))
        if np.isfinite(corr_k).any():
            estimates.append(_peak(fine, corr_k)[0])
    est = np.asarray(estimates)
    k = len(est)
    se = float(np.sqrt((k - 1) / k * np.sum((est - est.mean()) ** 2))) if k > 1 else np.inf
    return SyncResult(
        offset_s=offset,
        uncertainty_s=se,
        method="motion",
        peak_correlation=peak,
        offsets_s=coarse,
        correlation=corr_coarse,
        note=f"{len(t)} frames, {k}-block jackknife, grid step {step * 1e3:.1f} ms",
    )


def offset_from_timestamps(mocap_time_s: np.ndarray, host_time_s: np.ndarray) -> SyncResult:
    """The offset from mocap samples stamped with the recorder's clock on arrival.

    Args:
        mocap_time_s: (F,) the mocap's own sample times, seconds.
        host_time_s: (F,) the recorder's clock when each sample arrived, seconds.
    """
    diff = np.asarray(mocap_time_s, dtype=float) - np.asarray(host_time_s, dtype=float)
    diff = diff[np.isfinite(diff)]
    if len(diff) == 0:
        raise ValueError("no mocap sample has both a mocap time and an arrival time")
    offset = float(np.median(diff))
    spread = 1.4826 * float(np.median(np.abs(diff - offset)))
    return SyncResult(
        offset_s=offset,
        uncertainty_s=spread,
        method="timestamps",
        note=f"{len(diff)} samples; arrival jitter (1.4826 MAD) as the uncertainty",
    )


def offset_from_event(
    event_time_s: float, camera_time_s: float, camera_period_s: float
) -> SyncResult:
    """The offset from a mocap event seen in a known camera frame.

    The event's instant is known to within the camera frame it shows in: the uncertainty is the
    standard deviation of a uniform distribution over one camera period.
    """
    return SyncResult(
        offset_s=float(event_time_s - camera_time_s),
        uncertainty_s=float(camera_period_s / np.sqrt(12.0)),
        method="event",
    )
