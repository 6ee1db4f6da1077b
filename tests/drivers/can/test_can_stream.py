"""Device-clock bookkeeping: unwrap, reboots, gaps (timestamps and counters)."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.can.stream import ClockTracker


def test_unwraps_a_32_bit_microsecond_counter_across_batches():
    tr = ClockTracker(32, counter_modulo=256)
    t_us = (2**32 - 30_000) + 10_000 * np.arange(8)  # wraps after the third sample
    raw = t_us % 2**32
    a = tr.process(raw[:5], np.arange(5))
    b = tr.process(raw[5:], np.arange(5, 8))
    t = np.concatenate([a.t, b.t])
    np.testing.assert_allclose(np.diff(t), 0.01)
    assert a.gaps == b.gaps == 0 and a.reboots == b.reboots == 0


def test_timestamp_jump_counts_lost_samples():
    tr = ClockTracker(56, period_s=0.005)
    t_us = np.array([0, 5000, 10000, 30000, 35000])
    res = tr.process(t_us)
    assert res.gaps == 1 and res.lost == 3


def test_counter_jump_counts_lost_samples_without_a_known_period():
    tr = ClockTracker(56, counter_modulo=32)
    t_us = 5000 * np.arange(6)
    res = tr.process(t_us, np.array([30, 31, 0, 3, 4, 5]))  # 1, 2 missing (and wraps)
    assert res.gaps == 1 and res.lost == 2


def test_reboot_starts_a_new_epoch():
    tr = ClockTracker(56, period_s=0.01)
    tr.process(np.array([50_000_000, 50_010_000]))
    res = tr.process(np.array([50_020_000, 1_000, 11_000]))
    assert res.reboots == 1
    assert res.epochs == [(0, 1), (1, 3)] and res.reboot_at == [1]
    assert res.t[1:].tolist() == pytest.approx([0.001, 0.011])
    assert res.gaps == 0


def test_duplicates_are_dropped_and_counted():
    tr = ClockTracker(56)
    res = tr.process(np.array([1000, 2000, 2000, 3000]))
    assert res.duplicates == 1 and res.keep.tolist() == [True, True, False, True]
    assert res.t.tolist() == pytest.approx([0.001, 0.002, 0.003])
