"""The engine on real-sensor quirks, one simulated (seeded) session per quirk: what
the engine does (flags, record) and its error against the truth, in its own std."""

from __future__ import annotations

import numpy as np
import pytest
from cal_helpers import sim, truth_accel, truth_gyro

from station.calibration import FitOptions, calibrate
from station.calibration.errors import NotStillError

#: the largest |estimate − truth| / std tolerated on one session (21 parameters:
#: 4.5 σ is exceeded by chance once in ~7000 sessions)
Z_MAX = 4.5


def _fit(rec, **kw):
    return calibrate(rec.t, rec.accel, rec.gyro, gravity=rec.gravity, **kw)


def _z(res, rec) -> tuple[np.ndarray, np.ndarray]:
    za = (res.accel_theta - truth_accel(rec)) / res.accel_std
    zg = (res.gyro_theta - truth_gyro(rec)) / res.gyro_std
    return za, zg


def _codes(res) -> set[str]:
    return {f["code"] for f in res.flags}


def _holds_found(res, rec, share: float = 0.3) -> np.ndarray:
    """(holds,) bool: a detected interval covers at least ``share`` of each true hold."""
    t = np.array([p["t"] for p in res.poses])
    h0, h1 = rec.holds[:, 0:1], rec.holds[:, 1:2]
    overlap = np.clip(np.minimum(t[:, 1], h1) - np.maximum(t[:, 0], h0), 0, None).sum(axis=1)
    return overlap / (rec.holds[:, 1] - rec.holds[:, 0]) >= share


def test_coarse_clock_ticks_are_retimed() -> None:
    rec = sim(1, rate_hz=200.0, clock_tick_s=0.01)
    assert np.mean(np.diff(rec.t) == 0) > 0.4  # half the stamps repeat
    res = _fit(rec)
    assert "clock_regularised" in _codes(res)
    clock = res.details["quality"]["input"]["clock"]
    assert clock["kind"] == "coarse_tick" and clock["rate_hz"] == pytest.approx(200.0, rel=1e-4)
    za, zg = _z(res, rec)
    assert np.abs(za).max() < Z_MAX and np.abs(zg).max() < Z_MAX
    assert _holds_found(res, rec).all()


def test_jittered_stamps_with_drops_go_back_on_the_grid() -> None:
    rec = sim(2, jitter_s=0.001, drop=40)
    res = _fit(rec)
    clock = res.details["quality"]["input"]["clock"]
    assert clock["kind"] == "jitter" and clock["dropped"] == 40
    assert clock["jitter_s"] == pytest.approx(0.001, rel=0.1)
    za, zg = _z(res, rec)
    assert np.abs(za).max() < Z_MAX and np.abs(zg).max() < Z_MAX


def test_dropped_samples_alone() -> None:
    rec = sim(3, drop=60)
    res = _fit(rec)
    assert res.details["quality"]["input"]["clock"]["dropped"] == 60
    za, zg = _z(res, rec)
    assert np.abs(za).max() < Z_MAX and np.abs(zg).max() < Z_MAX


def test_held_accel_counts_its_independent_samples() -> None:
    """Accel at 100 Hz held to 200 Hz: τ ≈ 2, so the std is √2 larger than if every
    sample counted — the same as a truly 100 Hz accelerometer's."""
    held = sim(4, rate_hz=200.0, acc_native_hz=100.0, resample="hold")
    res = _fit(held)
    tau = res.noise["effective_samples"]["accelerometer"]["factor"]
    assert 1.6 < tau < 2.5
    white = _fit(sim(4, rate_hz=200.0))
    ratio = np.median(res.accel_std / white.accel_std)
    assert 1.2 < ratio < 1.7  # √2 = 1.41
    za, zg = _z(res, held)
    assert np.abs(za).max() < Z_MAX and np.abs(zg).max() < Z_MAX


def test_interpolated_accel_and_held_gyro() -> None:
    rec = sim(5, rate_hz=200.0, acc_native_hz=50.0, gyro_native_hz=100.0, resample="hold")
    res = _fit(rec)
    eff = res.noise["effective_samples"]
    assert 3.0 < eff["accelerometer"]["factor"] < 5.0  # 4 repeats
    assert 1.6 < eff["gyroscope"]["factor"] < 2.5
    za, zg = _z(res, rec)
    assert np.abs(za).max() < Z_MAX and np.abs(zg).max() < Z_MAX
    lin = sim(5, rate_hz=200.0, acc_native_hz=100.0, resample="linear")
    za, zg = _z(_fit(lin), lin)
    assert np.abs(za).max() < Z_MAX and np.abs(zg).max() < Z_MAX


def test_short_holds_count() -> None:
    rec = sim(6, rate_hz=200.0, poses=45, hold_s=(0.5, 1.5))
    res = _fit(rec)
    assert _holds_found(res, rec).mean() >= 0.9
    za, zg = _z(res, rec)
    assert np.abs(za).max() < Z_MAX and np.abs(zg).max() < Z_MAX


def test_slow_gyro_bias_drift_is_interpolated() -> None:
    rec = sim(7, gyro_bias_walk=1e-4)
    res = _fit(rec, options=FitOptions(gyro_bias="auto"))
    assert "gyro_bias_drift" in _codes(res)
    assert res.gyro_bias_model == "interpolated"
    _, zg = _z(res, rec)
    assert np.abs(zg[:9]).max() < Z_MAX  # misalignment, scale (the bias moves by design)


def test_saturated_samples_and_motions_are_left_out() -> None:
    rec = sim(8, acc_range=9.55, gyro_range=1.5)
    res = _fit(rec)
    codes = _codes(res)
    assert {"accel_saturated_excluded", "gyro_saturated_excluded"} <= codes
    clipped = np.any(np.abs(rec.accel) >= 9.55, axis=1)
    for p in res.poses:  # no still pose holds a clipped sample
        i0, i1 = p["interval"]
        assert not clipped[i0 : i1 + 1].any()
    sat_motions = res.details["quality"]["input"]["gyro_saturated_motions"]
    assert sat_motions >= 1
    assert sum(m["outlier"] for m in res.motions) >= sat_motions
    za, zg = _z(res, rec)
    assert np.abs(za).max() < Z_MAX and np.abs(zg).max() < Z_MAX


def test_moving_before_init_s_ends_shortens_the_still_period() -> None:
    rec = sim(9, init_still_s=22.0)
    res = _fit(rec, init_s=30.0)
    assert "init_period_shortened" in _codes(res)
    msg = next(f["message"] for f in res.flags if f["code"] == "init_period_shortened")
    assert "--init-s" in msg
    assert 20.0 < res.noise["init_s_used"] < 22.0
    za, zg = _z(res, rec)
    assert np.abs(za).max() < Z_MAX and np.abs(zg).max() < Z_MAX


def test_moving_long_before_init_s_ends_is_a_typed_error() -> None:
    rec = sim(9, init_still_s=10.0)
    with pytest.raises(NotStillError) as exc:
        _fit(rec, init_s=30.0)
    assert "moved after" in exc.value.message and "--init-s" in exc.value.hint
