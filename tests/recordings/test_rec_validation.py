"""Validation and repair: NaN rows, backwards time, quantised clocks, irregular stamps, gaps."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from rec_helpers import make_samples

from station.recordings import (
    InvalidRows,
    IrregularTime,
    LongGap,
    NonMonotonicTime,
    TooShort,
    ValidationPolicy,
    preprocess,
)
from station.recordings.errors import RecordingError


def test_clean_recording_passes_unchanged():
    t, a, g, temp = make_samples(1000)
    p = preprocess(t, a, g, temp)
    assert p.warnings == [] and p.report["bridged_samples"] == 0 and p.report["retimed"] is None
    np.testing.assert_array_equal(p.t, t)
    np.testing.assert_array_equal(p.accel, a)


def test_jittery_clock_is_kept():
    t, a, g, _ = make_samples(2000)
    jitter = np.random.default_rng(1).uniform(-0.002, 0.002, t.shape)  # ±20 % of a step
    p = preprocess(t + jitter, a, g)
    assert p.warnings == []
    np.testing.assert_array_equal(p.t, t + jitter)


def test_few_nan_rows_dropped_and_bridged_with_warnings():
    t, a, g, temp = make_samples(1000)
    a = a.copy()
    a[100, 1] = np.nan
    g = g.copy()
    g[500, 2] = np.inf
    p = preprocess(t, a, g, temp, first_line=2)
    assert p.report["dropped_invalid_rows"] == 2
    assert "lines 102, 502" in p.warnings[0]
    assert p.report["bridged_samples"] == 2 and len(p.t) == 1000
    assert np.isfinite(p.accel).all()
    np.testing.assert_allclose(p.t, t, atol=1e-12)
    # the bridged value is the mean of its neighbours
    np.testing.assert_allclose(p.accel[100], (a[99] + a[101]) / 2)


def test_many_nan_rows_refused_with_count():
    t, a, g, _ = make_samples(1000)
    a = a.copy()
    a[::20, 0] = np.nan
    with pytest.raises(InvalidRows, match=r"50 of 1000 rows \(5.0%\) hold NaN") as info:
        preprocess(t, a, g, first_line=2)
    assert "line 2, 22, 42" in str(info.value).replace("lines", "line")


def test_nan_time_rows_are_invalid_too():
    t, a, g, _ = make_samples(1000)
    t = t.copy()
    t[10] = np.nan
    p = preprocess(t, a, g)
    assert p.report["dropped_invalid_rows"] == 1 and np.isfinite(p.t).all()


def test_temp_gaps_interpolated():
    t, a, g, temp = make_samples(100)
    temp = temp.copy()
    temp[5] = np.nan
    p = preprocess(t, a, g, temp)
    assert p.temp[5] == pytest.approx((temp[4] + temp[6]) / 2)
    assert any("temperature" in w for w in p.warnings)


def test_backwards_time_refused_with_line():
    t, a, g, _ = make_samples(1000)
    t = t.copy()
    t[600:] -= 3.0  # a device reset
    with pytest.raises(NonMonotonicTime, match=r"backwards at line 602 \(t = 3 s after 5.99 s\)"):
        preprocess(t, a, g, first_line=2)


@pytest.mark.parametrize(
    ("rate", "tick"), [(200.0, 0.01), (1000.0, 0.01), (400.0, 0.004), (150.0, 0.01)]
)
def test_quantised_clock_retimed_from_index(rate, tick):
    n = 3000
    t_true = 12.0 + np.arange(n) / rate
    stamped = np.floor(t_true / tick + 1e-9) * tick
    _, a, g, _ = make_samples(n)
    p = preprocess(stamped, a, g)
    assert p.report["retimed"]["rate_hz"] == pytest.approx(rate, rel=1e-4)
    assert "re-timed from the sample index" in p.warnings[0]
    dt = np.diff(p.t)
    np.testing.assert_allclose(dt, 1 / rate, rtol=1e-4)
    # within one tick of the true times, and no sample lost or added
    assert len(p.t) == n and np.abs(p.t - t_true).max() < tick
    np.testing.assert_array_equal(p.accel, a)


def test_repeated_stamps_without_steady_rate_refused():
    _, a, g, _ = make_samples(1000)
    t = np.round(np.cumsum(np.random.default_rng(0).exponential(0.01, 1000)), 2)
    with pytest.raises(IrregularTime, match="repeat the previous timestamp"):
        preprocess(t, a, g)


def test_exact_duplicate_rows_dropped():
    t, a, g, _ = make_samples(500)
    idx = np.insert(np.arange(500), [100, 300], [100, 300])
    p = preprocess(t[idx], a[idx], g[idx], first_line=2)
    assert len(p.t) == 500 and p.report["dropped_duplicate_rows"] == 2
    assert "lines 103, 304" in p.warnings[0]


def test_irregular_stamps_refused():
    _, a, g, _ = make_samples(1000)
    t = np.cumsum(np.random.default_rng(2).uniform(0.002, 0.03, 1000))
    with pytest.raises(IrregularTime, match=r"irregular timestamps: .* off the nominal"):
        preprocess(t, a, g)


def test_few_irregular_intervals_tolerated_with_warning():
    t, a, g, _ = make_samples(2000)
    t = t.copy()
    t[1000] += 0.006  # one late sample: 1.6 then 0.4 steps
    p = preprocess(t, a, g)
    assert p.report["irregular_intervals"] == 2 and "kept as stamped" in p.warnings[0]
    assert p.report["bridged_samples"] == 0


def test_dropped_samples_bridged_linearly():
    n = 1000
    t = np.arange(n) / 100.0
    a = np.column_stack([t, 2 * t, np.sin(t)])  # linear columns are restored exactly
    g = np.column_stack([-t, 3 * t + 1, t**2])
    keep = np.ones(n, bool)
    keep[[50, 51, 52, 400, 777]] = False
    p = preprocess(t[keep], a[keep], g[keep])
    assert p.report["bridged_samples"] == 5 and p.report["bridged_gaps"] == 3
    assert "bridged 3 gap(s) (5 missing sample(s))" in p.warnings[0]
    np.testing.assert_allclose(p.t, t, atol=1e-12)
    np.testing.assert_allclose(p.accel[:, :2], a[:, :2], atol=1e-12)
    np.testing.assert_allclose(p.gyro[:, :2], g[:, :2], atol=1e-12)


def test_long_gap_refused_or_longest_part_kept():
    t, a, g, _ = make_samples(3000)
    keep = np.ones(3000, bool)
    keep[1000:1200] = False  # 2 s lost
    with pytest.raises(
        LongGap, match=r"a gap of 2.01 s \(200 missing samples\) at t = 9.99"
    ) as info:
        preprocess(t[keep], a[keep], g[keep], first_line=2)
    assert "--long-gap longest" in str(info.value)
    p = preprocess(t[keep], a[keep], g[keep], policy=ValidationPolicy(long_gap="longest"))
    assert len(p.t) == 1800 and p.t[0] == pytest.approx(12.0)
    assert "kept the longest" in p.warnings[0]


def test_too_many_dropped_samples_refused():
    t, a, g, _ = make_samples(3000)
    keep = np.ones(3000, bool)
    keep[10:3000:50] = False  # 2 % lost, each alone
    with pytest.raises(LongGap, match="missing in 60 gaps"):
        preprocess(t[keep], a[keep], g[keep])


def test_too_short_and_bad_shapes():
    t, a, g, _ = make_samples(5)
    with pytest.raises(TooShort):
        preprocess(t, a, g)
    t, a, g, _ = make_samples(50)
    with pytest.raises(TooShort, match="shape"):
        preprocess(t, a[:, :2], g)


@settings(max_examples=60, deadline=None)
@given(
    n=st.integers(20, 400),
    drops=st.lists(st.integers(1, 398), max_size=4, unique=True),
    offset=st.floats(-1e5, 1e5),
    rate=st.sampled_from([50.0, 100.0, 400.0, 1000.0]),
)
def test_property_bridging_restores_the_grid(n, drops, offset, rate):
    """Dropping a few isolated samples and bridging gives back the full time grid."""
    drops = sorted({d for d in drops if 0 < d < n - 1})
    t = offset + np.arange(n) / rate
    a = np.column_stack([t - offset, np.zeros(n), np.ones(n)])
    keep = np.ones(n, bool)
    keep[drops] = False
    try:
        p = preprocess(t[keep], a[keep], a[keep].copy())
    except RecordingError:
        # refused only when too many are missing for the recording's length
        assert len(drops) > 0.01 * n
        return
    assert len(p.t) == n
    np.testing.assert_allclose(p.t, t, atol=1e-9 * max(1.0, abs(offset)))
    np.testing.assert_allclose(p.accel[:, 0], t - offset, atol=1e-6)


def test_identical_rows_under_a_coarse_clock_are_real_samples():
    """A quiet integer-count sensor repeats values; with a 10 ms tick at 200 Hz they are kept."""
    n = 2000
    t = np.floor((np.arange(n) / 200.0) / 0.01 + 1e-9) * 0.01
    a = np.full((n, 3), 33000.0)
    g = np.full((n, 3), 32768.0)
    p = preprocess(t, a, g)
    assert len(p.t) == n and p.report["dropped_duplicate_rows"] == 0
    assert p.report["retimed"]["rate_hz"] == pytest.approx(200.0, rel=1e-6)


def test_long_gap_of_a_fractional_length_is_still_a_gap():
    t, a, g, _ = make_samples(3000)
    t = t.copy()
    t[1500:] += 3.337  # not a whole number of steps
    with pytest.raises(LongGap, match=r"a gap of 3.347 s \(334 missing samples\)"):
        preprocess(t, a, g)


def test_huge_finite_values_are_not_taken_for_inf():
    t, a, g, _ = make_samples(500)
    a, g = a.copy(), g.copy()
    a[5] = [1e308, 1e308, -1e308]  # their sum overflows, each is finite
    g[9, 1] = -np.inf
    g[11, 0] = np.nan
    p = preprocess(t, a, g)
    assert p.report["dropped_invalid_rows"] == 2 and p.accel[5, 0] == 1e308
