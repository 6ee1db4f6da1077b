"""The detector's choice: the most informative candidate among those whose every
interval is consistent with the still period's noise (short holds count)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from cal_helpers import sim

from station.calibration import calibrate


def _camera_module(seed: int):
    """Like a phone camera-module IMU: 200 Hz, stamps in 10 ms ticks, the accel
    interpolated from 100 Hz, ~45 poses held 0.5–3 s."""
    return sim(
        seed, rate_hz=200.0, poses=45, hold_s=(0.5, 3.0), acc_native_hz=100.0,
        resample="linear", clock_tick_s=0.01,
    )  # fmt: skip


def _found(res, rec) -> np.ndarray:
    t = np.array([p["t"] for p in res.poses])
    h0, h1 = rec.holds[:, 0:1], rec.holds[:, 1:2]
    overlap = np.clip(np.minimum(t[:, 1], h1) - np.maximum(t[:, 0], h0), 0, None).sum(axis=1)
    return overlap / (rec.holds[:, 1] - rec.holds[:, 0]) >= 0.3


def test_camera_module_keeps_its_poses_and_every_x_up_one() -> None:
    for seed in (0, 1):
        rec = _camera_module(seed)
        res = calibrate(rec.t, rec.accel, rec.gyro, gravity=rec.gravity, init_s=30.0)
        found = _found(res, rec)
        assert found.mean() >= 0.9
        x_up = rec.poses[:, 0] > 0.8
        assert x_up.any() and found[x_up].all()
        assert not [f for f in res.flags if f["severity"] == "error"]


def test_the_choice_is_recorded_and_the_most_informative_consistent_one() -> None:
    rec = _camera_module(0)
    res = calibrate(rec.t, rec.accel, rec.gyro, gravity=rec.gravity, init_s=30.0)
    det = json.loads(json.dumps(res.to_record()))["detector"]
    choice, sweep = det["choice"], det["sweep"]
    assert choice["reason"] and choice["criterion"].startswith("max log det")
    chosen = [c for c in sweep if c["chosen"]]
    assert len(chosen) == 1 and chosen[0]["consistent"]
    consistent = [c for c in sweep if c["consistent"] and c["logdet"] is not None]
    assert chosen[0]["logdet"] >= max(c["logdet"] for c in consistent) - 1e-6
    # a tighter candidate that keeps fewer intervals lost: holds of 0.5 s need the short window
    assert any(c["intervals"] < chosen[0]["intervals"] for c in consistent)
    assert choice["window_s"] < 1.0


def test_looser_candidate_adding_consistent_poses_wins() -> None:
    """On a plain session every consistent candidate finds all holds; the chosen one
    keeps at least as many still samples as any other consistent candidate."""
    rec = sim(0)
    res = calibrate(rec.t, rec.accel, rec.gyro, gravity=rec.gravity)
    sweep = res.to_record()["detector"]["sweep"]
    chosen = next(c for c in sweep if c["chosen"])
    others = [c for c in sweep if c["consistent"] and not c["chosen"]]
    assert others and all(
        c["samples"] <= chosen["samples"] or c["logdet"] <= chosen["logdet"] for c in others
    )
    assert res.static_intervals == len(rec.holds)


def test_long_holds_after_a_short_still_start_are_all_kept() -> None:
    """A station lagging behind a fast device, or an operator who waits: 5 s of still
    start, then holds of 20–40 s. The start's noise covariance is then itself a few %
    off by chance; the consistency test must allow for that (an F test), or every long
    hold fails it and the fit loses poses (a fixture slot once kept 9 of 14 that way)."""
    for seed in range(4):
        rec = sim(seed, rate_hz=200.0, poses=13, init_still_s=5.0, hold_s=(20.0, 40.0))
        res = calibrate(rec.t, rec.accel, rec.gyro, gravity=rec.gravity, init_s=5.0)
        assert _found(res, rec).all(), (seed, res.to_record()["detector"]["choice"])
        choice = res.to_record()["detector"]["choice"]
        assert choice["left_out_inconsistent"] == 0, (seed, choice)


def test_f_quantile_matches_scipy() -> None:
    from scipy import stats

    from station.calibration.static_detection import _normal_upper, f_upper

    nu1 = np.array([30.0, 300.0, 3e3, 3e4, 3e5])
    for p in (1e-3, 1e-3 / 3):
        for nu2 in (30.0, 300.0, 3e3, 1e6):
            ratio = f_upper(nu1, nu2, _normal_upper(p)) / stats.f.isf(p, nu1, nu2)
            assert np.all((ratio >= 1.0 - 1e-3) & (ratio <= 1.011)), (p, nu2, ratio)


def test_a_recording_that_never_leaves_its_first_pose_is_too_short() -> None:
    """400 s still at one orientation: the tightest threshold splits the hold at noisy
    windows into many fragments. They are one pose: the fit must say "too few poses",
    not fit ten fragments of one orientation and fail on coverage (a session left on
    the bench gave pose_coverage or too_few_poses depending on how long it ran)."""
    from station.calibration.errors import TooFewPosesError

    n = 40_000
    t = np.arange(n) / 100.0
    up = np.array([-0.085, -0.409, -0.931])
    mg = 0.00980665  # SCALED_IMU's step: quantised noise makes more noisy windows
    for seed in range(4):
        rng = np.random.default_rng(seed)
        accel = 9.81 * up / np.linalg.norm(up) + rng.normal(0.0, 0.01, (n, 3))
        accel = np.round(accel / mg) * mg
        gyro = rng.normal(0.0, 0.002, (n, 3))
        with pytest.raises(TooFewPosesError) as err:
            calibrate(t, accel, gyro, init_s=20.0)
        assert err.value.found <= 2, (seed, err.value)
