"""The reading signature (station.sessions.signature): the same unit reads gravity as its
poses so far predict, another unit of the same type mostly does not."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.simulated.physics import ImuIntrinsics
from station.sessions.signature import MIN_POSES, fit_signature

G = 9.80665


def _still_means(intr: ImuIntrinsics, dirs: np.ndarray, rng, noise: float = 0.002) -> np.ndarray:
    """Mean raw readings (k, 3) m/s² of a unit held still with gravity along ``dirs``."""
    true = G * dirs
    raw, _ = intr.raw_from_true(true, np.zeros_like(true))
    return raw + rng.normal(0.0, noise, raw.shape)


def _dirs(rng, k: int) -> np.ndarray:
    d = rng.normal(size=(k, 3))
    return d / np.linalg.norm(d, axis=1, keepdims=True)


@pytest.mark.parametrize("poses", [MIN_POSES, 24])
def test_the_same_unit_passes_and_most_other_units_fail(poses: int) -> None:
    rng = np.random.default_rng(poses)
    same_ok, other_fail, trials = 0, 0, 300
    for trial in range(trials):
        unit = ImuIntrinsics.random(np.random.default_rng(1000 + trial))
        other = ImuIntrinsics.random(np.random.default_rng(5000 + trial))
        sig = fit_signature(_still_means(unit, _dirs(rng, poses), rng), G)
        assert sig is not None and sig.poses == poses
        back = _dirs(rng, 1)
        same_ok += sig.check(_still_means(unit, back, rng)[0], G, 0.002)["ok"]
        other_fail += not sig.check(_still_means(other, back, rng)[0], G, 0.002)["ok"]
    # the same unit: the quick fit leaves its misalignment (σ 0.01 rad) in the residual
    assert same_ok / trials >= 0.995, same_ok  # measured 1000 of 1000
    # another unit: offsets σ 0.2 m/s², scales σ 2 % apart; it can cancel in one pose
    print(f"other units refused: {other_fail}/{trials}")
    assert other_fail / trials >= 0.8, other_fail  # measured 0.89 over 1000


def test_too_few_or_degenerate_poses_give_no_signature() -> None:
    rng = np.random.default_rng(1)
    unit = ImuIntrinsics.random(rng)
    assert fit_signature(_still_means(unit, _dirs(rng, MIN_POSES - 1), rng), G) is None
    # every pose tilted in the x-z plane: y is not seen
    ang = np.linspace(0, 2 * np.pi, 12, endpoint=False)
    planar = np.column_stack([np.sin(ang), np.zeros(12), np.cos(ang)])
    assert fit_signature(_still_means(unit, planar, rng), G) is None
    bad = _still_means(unit, _dirs(rng, 9), rng)
    bad[2, 1] = np.nan
    assert fit_signature(bad, G) is None
    assert fit_signature(np.zeros((0, 3)), G) is None


def test_the_still_run_of_the_check_may_span_batches_or_sit_inside_one() -> None:
    from station.sessions.phases.reconnect import _still_run

    acc = np.arange(30, dtype=float)[:, None] * np.ones(3)
    still = np.zeros(30, bool)
    still[5:17] = True  # 12 still samples inside the batch, moving after them
    run, carry = _still_run(np.empty((0, 3)), acc, still, 10)
    assert run is not None and run[0, 0] == 5 and len(run) == 10 and len(carry) == 0
    # a run open at the batch's end is carried into the next
    still = np.zeros(30, bool)
    still[24:] = True
    run, carry = _still_run(np.empty((0, 3)), acc, still, 10)
    assert run is None and len(carry) == 6 and carry[0, 0] == 24
    run, carry = _still_run(carry, acc[:8] + 100, np.ones(8, bool), 10)
    assert run is not None and run[0, 0] == 24 and run[-1, 0] == 103
    # moving at the start of the next batch ends the carried run
    run, carry = _still_run(acc[:6], acc[:8], np.array([False] + [True] * 7), 10)
    assert run is None and len(carry) == 7
