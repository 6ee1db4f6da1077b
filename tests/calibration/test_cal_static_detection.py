"""Static detection: the moving-variance definition, known segments, errors."""

from __future__ import annotations

import numpy as np
import pytest
from cal_helpers import sim

from station.calibration import DetectorConfig, detect_static, moving_variance
from station.calibration.errors import NotStillError, TooFewPosesError
from station.calibration.static_detection import choose_candidate, intervals_below


def test_moving_variance_is_the_trailing_window_population_variance() -> None:
    rng = np.random.default_rng(0)
    x = rng.normal(size=(200, 3)) * [1.0, 2.0, 0.5] + 32768.0  # ADC-like offset
    w = 17
    mv = moving_variance(x, w)
    ref = np.array(
        [np.linalg.norm(np.var(x[max(0, i - w + 1) : i + 1], axis=0)) for i in range(len(x))]
    )  # the definition, sample by sample
    np.testing.assert_allclose(mv, ref, rtol=1e-8, atol=1e-9)


def test_moving_variance_keeps_precision_on_long_count_recordings() -> None:
    rng = np.random.default_rng(1)
    n = 400_000
    x = 32768.0 + 400 * np.sin(np.arange(n)[:, None] / 5e4 + [0, 1, 2]) + rng.normal(size=(n, 3))
    mv = moving_variance(x, 100)
    tail = np.linalg.norm(np.var(x[-100:], axis=0))
    assert mv[-1] == pytest.approx(tail, rel=1e-6)


def _segments(rng: np.random.Generator, still: list[tuple[int, int]], n: int) -> np.ndarray:
    """Accel of unit norm: still on the given sample ranges, tumbling elsewhere."""
    direction = np.array([0.0, 0.0, 1.0])
    moving = np.ones(n, dtype=bool)
    for a, b in still:  # a few segments
        moving[a:b] = False
    # piecewise constant directions on still parts, random walk elsewhere (vectorised)
    steps = rng.normal(size=(n, 3)) * 0.05 * moving[:, None]
    path = direction + np.cumsum(steps, axis=0)
    x = 9.8 * path / np.linalg.norm(path, axis=1, keepdims=True)
    return x + rng.normal(0, 0.01, (n, 3))


def test_intervals_below_finds_known_segments() -> None:
    rng = np.random.default_rng(2)
    still = [(0, 3000), (3300, 3700), (4000, 4500), (4800, 5200)]
    x = _segments(rng, still, 5500)
    mv = moving_variance(x, 100)
    thr = 3 * np.linalg.norm(np.var(x[:3000], axis=0))
    starts, ends = intervals_below(mv, thr, 100, 150)
    assert len(starts) == len(still)
    for (a, b), s, e in zip(still, starts, ends, strict=True):
        # union of still windows: within a few samples of the truth, never into the motion
        assert a - 2 <= s <= a + 30
        assert b - 30 <= e <= b + 2


def test_detect_static_on_a_simulated_session() -> None:
    rec = sim(0)
    si = detect_static(rec.t, rec.accel, 30.0, gyro=rec.gyro)
    assert len(si) == len(rec.holds)
    t0, t1 = rec.t[si.starts], rec.t[si.ends - 1]
    # every detected interval lies inside a true hold and covers most of it
    assert np.all(t0 >= rec.holds[:, 0] - 0.03)
    assert np.all(t1[:-1] <= rec.holds[:-1, 1] + 0.03)  # the recording ends still after the last
    covered = (t1 - t0) / (rec.holds[:, 1] - rec.holds[:, 0])
    assert covered.min() > 0.85
    assert any(c.get("chosen") for c in si.sweep)


def test_gyro_refinement_cuts_the_slow_start_of_motions() -> None:
    rec = sim(0)
    plain = detect_static(rec.t, rec.accel, 30.0)
    refined = detect_static(rec.t, rec.accel, 30.0, gyro=rec.gyro)
    over_plain = np.maximum(rec.t[plain.ends[:-1] - 1] - rec.holds[:-1, 1], 0)
    over_ref = np.maximum(rec.t[refined.ends[:-1] - 1] - rec.holds[:-1, 1], 0)
    assert over_ref.max() <= 0.03 < 0.1 < over_plain.max()


def test_too_few_poses_says_how_many_more() -> None:
    rec = sim(0, poses=6)
    with pytest.raises(TooFewPosesError) as exc:
        detect_static(rec.t, rec.accel, 30.0)
    err = exc.value
    assert err.found == 7 and err.needed == DetectorConfig().min_intervals
    assert f"{err.needed - err.found} more" in err.hint


def test_initial_period_that_moves_is_refused() -> None:
    rec = sim(0, init_still_s=10.0)
    with pytest.raises(NotStillError):
        detect_static(rec.t, rec.accel, 30.0)


def test_candidate_choice_prefers_more_data_unless_the_rest_is_noisier() -> None:
    big = {"samples": 10000, "cost": 1.00e-4}
    same = {"samples": 9000, "cost": 0.999e-4}  # the extra samples as noisy as the others
    assert choose_candidate([big, same], 2.0) is big
    quieter = {"samples": 9000, "cost": 0.90e-4}  # the extra samples 1.9× noisier
    assert choose_candidate([big, quieter], 2.0) is quieter
    middle = {"samples": 9500, "cost": 0.901e-4}  # adds 500 samples as quiet as the best's
    assert choose_candidate([big, quieter, middle], 2.0) is middle


@pytest.mark.parametrize("h", [1, 5, 20])
def test_centred_window_means(h: int) -> None:
    from station.calibration.static_detection import window_means

    x = np.random.default_rng(h).normal(size=(300, 3))
    ref = np.array([x[max(0, i - h) : i + h + 1].mean(axis=0) for i in range(len(x))]).T
    np.testing.assert_allclose(window_means(x, h), ref, atol=1e-12)
