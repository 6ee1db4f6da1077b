"""Clock regularisation, effective samples and saturation masks on their own."""

from __future__ import annotations

import numpy as np

from drivers.simulated.physics import stream_quirks
from station.calibration.effective_samples import integrated_autocorrelation
from station.calibration.saturation import saturated_mask
from station.calibration.timebase import regularise


def test_exact_clock_is_left_alone() -> None:
    t = np.arange(5000) / 100.0 + 1234.5
    out, info = regularise(t)
    assert info is None and out is t


def test_coarse_ticks_are_retimed_from_the_index() -> None:
    t = np.arange(6000) / 200.0
    ticked = np.floor(t / 0.01 + 1e-9) * 0.01
    out, info = regularise(ticked)
    assert info["kind"] == "coarse_tick"
    np.testing.assert_allclose(out - out[0], t, atol=0.004)
    np.testing.assert_allclose(np.diff(out), 0.005, rtol=1e-4)


def test_jitter_and_drops_recover_the_grid() -> None:
    n = 20000
    t = np.arange(n) / 100.0
    z = np.zeros((n, 3))
    for seed in range(3):
        tj, _, _, _, q = stream_quirks(t, z, z, None, seed=seed, rate_hz=100.0, drop=50,
                                       jitter_s=0.001)  # fmt: skip
        out, info = regularise(tj)
        keep = np.ones(n, bool)
        keep[q["dropped_indices"]] = False
        assert info["kind"] == "jitter" and info["dropped"] == 50
        assert np.max(np.abs(out - t[keep])) < 1e-4  # 0.01 periods, from 0.1 of jitter


def test_backwards_stamps_are_not_touched() -> None:
    t = np.arange(100) / 100.0
    t[50] = t[48]
    out, info = regularise(t)
    assert info is None and out is t


def test_integrated_autocorrelation() -> None:
    rng = np.random.default_rng(0)
    w = rng.normal(size=(6000, 3))
    np.testing.assert_array_equal(integrated_autocorrelation(w), 1.0)  # white: exactly 1
    held = np.repeat(w[:3000], 2, axis=0)
    assert np.all(np.abs(integrated_autocorrelation(held) - 2.0) < 0.5)
    x = w[:3000]
    lin = np.empty((5999, 3))
    lin[0::2], lin[1::2] = x, 0.5 * (x[:-1] + x[1:])
    assert np.all(np.abs(integrated_autocorrelation(lin) - 8 / 3) < 0.7)
    drift = w + np.linspace(0, 50, 6000)[:, None]  # a slow drift is not correlation
    np.testing.assert_array_equal(integrated_autocorrelation(drift), 1.0)


def test_saturated_mask_finds_the_rail_and_its_neighbours() -> None:
    rng = np.random.default_rng(1)
    x = rng.normal(size=(1000, 3))
    x[100:120, 1] = 3.5  # stuck at the top of the range
    x = np.clip(x, -3.5, 3.5)
    m = saturated_mask(x)
    assert m[98:122].all() and m.sum() < 40
    assert not saturated_mask(rng.normal(size=(1000, 3))).any()
