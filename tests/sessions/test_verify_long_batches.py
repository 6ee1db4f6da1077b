"""Verification on a lagging station: one batch can carry tens of device seconds (the
station reads what queued while it was busy). Every still run in the batch counts, and
the samples up to the deadline count even when the batch goes past it (before, only
the run at a batch's end counted, and a batch ending past the deadline failed whole:
`test_several_sessions_at_once_one_per_device` failed so under load)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from station.sessions import detector as live
from station.sessions.phases.verify import _advance

G = 9.80665
RATE = 100.0


def _batch(t: np.ndarray, moving: np.ndarray, seed: int = 0) -> SimpleNamespace:
    """Corrected output: still at +z gravity, or swinging where ``moving``."""
    rng = np.random.default_rng(seed)
    acc = np.tile([0.0, 0.0, G], (t.size, 1)) + rng.normal(0, 0.01, (t.size, 3))
    acc[moving, 0] += 3.0 * np.sin(7.0 * t[moving])
    gyr = rng.normal(0, 0.002, (t.size, 3))
    gyr[moving, 1] += 1.0
    return SimpleNamespace(t=t, accel=acc, gyro=gyr, corrected=True)


def _state() -> dict:
    return {
        "skip": -np.inf,
        "deadline": np.inf,
        "wall_deadline": np.inf,
        "det": live.LiveDetector(20),
        "a": [],
        "g": [],
        "t0": None,
        "t1": None,
    }


def _session() -> SimpleNamespace:
    cfg = SimpleNamespace(verify_s=2.0, verify_timeout_s=60.0, gravity=G, limits={})
    return SimpleNamespace(cfg=cfg)


def _stream() -> SimpleNamespace:
    return SimpleNamespace(threshold=0.05, record=None, stored=None)


@pytest.mark.parametrize("ends_past_deadline", [False, True])
def test_a_still_run_inside_one_long_batch_verifies(ends_past_deadline: bool) -> None:
    s, stream, st = _session(), _stream(), _state()
    st["deadline"], st["skip"] = 60.0, 0.25
    # 0-20 s moving, 20-25 s still, then moving to the batch's end (70 s or 50 s)
    t = np.arange(0.0, 70.0 if ends_past_deadline else 50.0, 1.0 / RATE)
    moving = (t < 20.0) | (t >= 25.0)
    res = _advance(s, stream, st, _batch(t, moving))
    assert res is not None and res.get("ok") is True, res
    t0, t1 = res["t"]
    assert 20.0 <= t0 < 21.0 and t1 - t0 >= 2.0 and t1 < 25.0


def test_no_still_run_before_the_deadline_still_fails() -> None:
    s, stream, st = _session(), _stream(), _state()
    st["deadline"], st["skip"] = 60.0, 0.25
    t = np.arange(0.0, 70.0, 1.0 / RATE)
    moving = t < 59.0  # still only from 59 s: 1 s before the deadline
    res = _advance(s, stream, st, _batch(t, moving))
    assert res is not None and res["ok"] is False
    assert "did not hold still for 2 s within 60 s" in res["message"]


def test_a_thermal_hold_inside_one_long_batch_counts() -> None:
    """Thermal verification: the temperature passes through the target window inside
    one long batch (a ramping chamber, a lagging station); the still stretch in the
    window counts although the batch ends past it."""
    from station.sessions.phases.thermal_verify import _advance as thermal_advance
    from station.sessions.phases.thermal_verify import _Hold

    t = np.arange(0.0, 120.0, 1.0 / RATE)
    batch = _batch(t, np.zeros(t.size, bool))
    batch.temp = 20.0 + 0.1 * t  # 1 °C per 10 s: within 30 ± 0.5 °C from 95 s to 105 s
    hold = _Hold(live.LiveDetector(20))
    thermal_advance(_stream(), hold, batch, 30.0, 0.5, 5.0)
    assert hold.done is not None
    temps = hold.done.temp
    assert temps.min() >= 29.5 and temps.max() <= 30.5 and np.ptp(hold.done.t) >= 5.0
    # the window after the deadline does not count
    late = _Hold(live.LiveDetector(20))
    thermal_advance(_stream(), late, batch, 30.0, 0.5, 5.0, deadline=90.0)
    assert late.done is None
