"""The thermal collect step gives the same temperatures, still runs and history whatever
the length of the batches it reads: a loaded station reads thousands of samples at once
(CI saw a 12 °C ramp binned as 8 °C when long batches took one temperature)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from drivers.base import SampleBatch
from station.calibration.thermal_plan import ThermalPlan, thermal_progress
from station.sessions.detector import LiveDetector
from station.sessions.phases.thermal_collect import Track, _advance

RATE = 50.0
WINDOW = 25


def _ramp(seconds: float = 400.0) -> SampleBatch:
    """Still on its base, the temperature ramping 20 → 33 °C, one 4 s move in the middle."""
    rng = np.random.default_rng(7)
    t = np.arange(int(seconds * RATE)) / RATE
    accel = np.tile([0.0, 0.0, 9.81], (len(t), 1)) + 0.01 * rng.standard_normal((len(t), 3))
    moving = (t > 200.0) & (t < 204.0)
    accel[moving, 0] += 3.0 * np.sin(2 * np.pi * t[moving])
    gyro = 0.001 * rng.standard_normal((len(t), 3))
    temp = 20.0 + 13.0 * t / seconds + 0.01 * rng.standard_normal(len(t))
    return SampleBatch(t, accel, gyro, temp)


def _collect(batch: SampleBatch, size: int) -> Track:
    stream = SimpleNamespace(
        window=WINDOW, detector=LiveDetector(WINDOW), threshold=3 * 0.01**2 * np.sqrt(3), still=True
    )
    tr = Track()
    for a in range(0, len(batch), size):
        sl = slice(a, a + size)
        _advance(
            stream, tr, SampleBatch(batch.t[sl], batch.accel[sl], batch.gyro[sl], batch.temp[sl])
        )
    return tr


def test_long_batches_keep_each_sample_at_its_own_temperature() -> None:
    batch = _ramp()
    small, large = _collect(batch, 20), _collect(batch, 6000)
    ts, ss = small.arrays()
    tl, sl = large.arrays()
    np.testing.assert_array_equal(ss, sl)
    np.testing.assert_allclose(tl, ts, atol=1e-4)
    # each decided sample's temperature is the one it was measured at
    decided = batch.temp[WINDOW - 1 :]
    np.testing.assert_allclose(tl, decided, atol=1e-4)
    assert (
        sl[: int(190 * RATE)].all()
        and not sl[int(201 * RATE) - WINDOW : int(203 * RATE) - WINDOW].any()
    )


def test_long_batches_bin_the_whole_ramp() -> None:
    plan = ThermalPlan(mode="chamber", t_start_c=20.0, t_end_c=33.0, min_span_c=10.0)
    tr = _collect(_ramp(), 6000)
    temp, still = tr.arrays()
    p = thermal_progress(temp, still, RATE, plan)
    assert p["covered_c"] > 12.5
    assert p["bins_filled"] == p["bins_total"] == 13


def test_history_has_a_point_per_device_second_however_long_the_batch() -> None:
    batch = _ramp()
    small, large = _collect(batch, 20), _collect(batch, 6000)
    hs, hl = np.array(small.history), np.array(large.history)
    assert abs(len(hl) - 400) <= 2 and abs(len(hs) - 400) <= 2
    assert np.all(np.diff(hl[:, 0]) >= 1.0 - 1e-9)
    # the points lie on the ramp: means of the 16 samples up to their time (7.5 samples
    # of lag, 0.0025 °C of noise); the first is one sample
    lagged = 20.0 + 13.0 * (hl[1:, 0] - 7.5 / RATE) / 400.0
    np.testing.assert_allclose(hl[1:, 1], lagged, atol=0.012)
