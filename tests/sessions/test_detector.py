"""The live detector reproduces the offline static detection sample by sample."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.simulated.physics import RecordingConfig, simulate_recording
from station.calibration import static_detection as sd
from station.sessions.detector import LiveDetector, LiveIntervals, threshold_from_still


@pytest.fixture(scope="module")
def recording():
    return simulate_recording(RecordingConfig(seed=7, poses=16, bumps=2))


def _feed(rec, chunks, partial=True):
    det = LiveDetector(sd.window_samples(1.0, rec.rate_hz), partial=partial)
    out, i = [], 0
    for m in chunks:
        out.append(det.push(rec.t[i : i + m], rec.accel[i : i + m], rec.gyro[i : i + m]))
        i += m
    return out


@given(st.lists(st.integers(1, 400), min_size=1, max_size=200), st.integers(0, 2**31 - 1))
@settings(max_examples=10, deadline=None)
def test_moving_variance_equals_offline_for_any_chunking(recording, sizes, seed):
    n = len(recording.t)
    rng = np.random.default_rng(seed)
    chunks = []
    total = 0
    while total < n:
        m = sizes[len(chunks) % len(sizes)] if rng.random() < 0.8 else int(rng.integers(1, 50))
        chunks.append(min(m, n - total))
        total += chunks[-1]
    dec = _feed(recording, chunks)
    live = np.concatenate([d.variance for d in dec])
    idx = np.concatenate([d.index for d in dec])
    offline = sd.moving_variance(recording.accel, sd.window_samples(1.0, recording.rate_hz))
    np.testing.assert_array_equal(idx, np.arange(n))
    # both use float64 running sums: equal to rounding (the variance is ~1e-4 of |a|² ~ 100)
    np.testing.assert_allclose(live, offline, rtol=1e-6, atol=1e-10)


def _offline_config(k: float) -> sd.DetectorConfig:
    """The offline detector at one threshold, without its extra trimming of interval ends
    (which needs the sweep's fits and is not part of the still/moving rule)."""
    return dataclasses.replace(sd.DetectorConfig(), k_values=(k,), trim_values_s=(0.0,))


@pytest.mark.parametrize("k", [2.0, 3.0, 6.0])
def test_live_intervals_equal_offline_detection(recording, k):
    rec = recording
    cfg = _offline_config(k)
    offline = sd.detect_static(rec.t, rec.accel, init_s=30.0, config=cfg)
    w = sd.window_samples(cfg.window_s, rec.rate_hz)
    n_init = int(np.searchsorted(rec.t - rec.t[0], 30.0, side="left"))
    thr = threshold_from_still(rec.accel[:n_init], k)
    assert thr == pytest.approx(offline.threshold, rel=1e-12)
    intervals = LiveIntervals(w, thr, LiveIntervals.min_len_for(rec.rate_hz, cfg), n_init)
    rng = np.random.default_rng(3)
    sizes = rng.integers(1, 120, size=len(rec.t))
    sizes = sizes[: np.searchsorted(np.cumsum(sizes), len(rec.t)) + 1]
    for d in _feed(rec, sizes):
        intervals.push(d)
    intervals.close()
    np.testing.assert_array_equal(intervals.starts, offline.starts)
    np.testing.assert_array_equal(intervals.ends, offline.ends)
    assert len(offline) >= 12


def test_live_intervals_on_the_real_recording(xsens_files):
    acc = np.loadtxt(xsens_files[0])
    t, a = acc[:, 0], acc[:, 1:4]
    cfg = _offline_config(3.0)
    offline = sd.detect_static(t, a, init_s=50.0, config=cfg)
    w = offline.window
    n_init = int(np.searchsorted(t - t[0], 50.0, side="left"))
    intervals = LiveIntervals(w, offline.threshold, LiveIntervals.min_len_for(100.0, cfg), n_init)
    det = LiveDetector(w, partial=True)
    for i in range(0, len(t), 37):
        intervals.push(det.push(t[i : i + 37], a[i : i + 37], a[i : i + 37]))
    intervals.close()
    np.testing.assert_array_equal(intervals.starts, offline.starts)
    np.testing.assert_array_equal(intervals.ends, offline.ends)


def test_session_detector_holds_back_short_windows(recording):
    w = sd.window_samples(1.0, recording.rate_hz)
    (first,) = _feed(recording, [w + 5], partial=False)
    assert first.index[0] == w - 1 and len(first) == 6
