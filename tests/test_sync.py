"""Clock synchronisation: motion cross-correlation on synthetic signals with a known offset,
arrival timestamps, marked events, and the errors."""

from __future__ import annotations

import numpy as np
import pytest

from voke.data.sync import (
    estimate_offset_motion,
    image_motion,
    mocap_motion,
    offset_from_event,
    offset_from_timestamps,
)


def _smooth_motion(t: np.ndarray, seed: int) -> np.ndarray:
    """Marker positions (F, 2, 3) of a smooth random motion at times t."""
    rng = np.random.default_rng(seed)
    freq = rng.uniform(0.3, 2.0, size=(2, 3, 5))
    phase = rng.uniform(0, 2 * np.pi, size=(2, 3, 5))
    return 0.02 * np.sin(2 * np.pi * freq[None] * t[:, None, None, None] + phase).sum(-1)


@pytest.mark.parametrize("true_offset", [0.0, 0.4137, -2.25])
def test_motion_offset_is_recovered_within_a_fraction_of_a_frame(true_offset):
    t_mocap = np.arange(0, 12, 0.01)  # 100 Hz
    points = _smooth_motion(t_mocap, seed=3)
    t_cam = np.arange(1.0, 7.0, 1 / 30)  # 30 Hz, camera clock
    # what the cameras see: the same motion (mocap clock = camera clock + offset), nonlinearly
    # mapped and with noise, like image-difference energy
    energy = np.full(len(t_cam), np.nan)
    disp = mocap_motion(t_mocap, points, t_cam[:-1] + true_offset, t_cam[1:] + true_offset)
    rng = np.random.default_rng(0)
    energy[1:] = np.sqrt(disp) * (1 + 0.05 * rng.standard_normal(len(disp)))
    res = estimate_offset_motion(t_cam, energy, t_mocap, points, max_offset_s=3.0)
    assert abs(res.offset_s - true_offset) < 0.25 / 30
    assert 0 < res.uncertainty_s < 1 / 30
    assert res.peak_correlation > 0.9
    assert res.method == "motion" and "ms" in res.describe()
    assert len(res.offsets_s) == len(res.correlation)


def test_motion_sync_without_overlap_says_so():
    t_mocap = np.arange(0, 2, 0.01)
    points = _smooth_motion(t_mocap, seed=1)
    t_cam = np.arange(10.0, 14.0, 1 / 30)
    with pytest.raises(ValueError, match=r"no offset within \+0\.000 \+- 1\.000 s overlaps"):
        estimate_offset_motion(t_cam, np.ones(len(t_cam)), t_mocap, points, max_offset_s=1.0)


def test_image_motion_is_zero_for_still_frames_and_grows_with_change():
    still = np.full((48, 64, 3), 100, np.uint8)
    moved = still.copy()
    moved[10:20, 10:20] = 200
    e = image_motion([still, still, moved, moved])
    assert np.isnan(e[0]) and e[1] == 0 and e[2] > 0 and e[3] == 0


def test_timestamps_and_events():
    rng = np.random.default_rng(2)
    host = np.arange(0, 5, 0.01) + 1000.0
    mocap = host - 1000.0 + 0.25 + rng.normal(0, 0.001, len(host))
    res = offset_from_timestamps(mocap, host)
    assert res.offset_s == pytest.approx(-999.75, abs=2e-4)
    assert res.uncertainty_s == pytest.approx(0.001, rel=0.2)
    ev = offset_from_event(event_time_s=3.5, camera_time_s=1.2, camera_period_s=1 / 30)
    assert ev.offset_s == pytest.approx(2.3) and ev.uncertainty_s == pytest.approx(1 / 30 / 12**0.5)
