"""Pose rounds at temperatures held before a station restart count after it: rebuilt from
the recording's still runs (their mean gravity and temperature), not asked again and not
reported missed because the temperature has gone past them meanwhile."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from station.sessions.phases.thermal_collect import Round, rebuild_rounds, replay_track

G = 9.80665
RATE = 20.0
FACES = [np.array(v, float) for v in ([0, 0, 1], [0, 0, -1], [1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0])]  # fmt: skip


def _recording(holds: list[tuple[np.ndarray, float, float]], seed: int = 0) -> np.ndarray:
    """Rows (n, 8) t, accel, gyro, temp: each hold (gravity, seconds, °C) still, then 2 s
    of motion before the next."""
    rng = np.random.default_rng(seed)
    parts, t0 = [], 0.0
    for g, secs, temp in holds:
        for moving, dur in ((False, secs), (True, 2.0)):
            t = t0 + np.arange(int(dur * RATE)) / RATE
            acc = np.tile(G * g, (t.size, 1)) + rng.normal(0, 0.01, (t.size, 3))
            gyr = rng.normal(0, 0.001, (t.size, 3))
            if moving:
                acc += 4.0 * np.sin(5.0 * t)[:, None]
                gyr += 1.0
            parts.append(np.column_stack([t, acc, gyr, np.full(t.size, temp)]))
            t0 = float(t[-1]) + 1.0 / RATE
    return np.vstack(parts)


def _stream() -> SimpleNamespace:
    return SimpleNamespace(window=10, threshold=0.02, detector=None, still=False, instance=0)


def _rebuilt(rows: np.ndarray) -> list[Round]:
    tr = replay_track(_stream(), rows)
    rounds = [Round(22.0, 6), Round(28.0, 6)]
    rebuild_rounds(
        rounds, FACES, tr, rotation=np.eye(3), tolerance_c=2.0, tolerance_deg=15.0, hold_s=3.0
    )
    return rounds


def test_a_round_done_before_the_restart_is_done_and_a_part_done_one_goes_on() -> None:
    holds = [(FACES[0], 30.0, 20.0)]  # resting on the first face while warming
    holds += [(f, 5.0, 22.0 + 0.1 * k) for k, f in enumerate(FACES)]  # the round at 22 °C
    holds += [(FACES[0], 30.0, 25.0)]
    holds += [(f, 5.0, 28.0) for f in FACES[:3]]  # three faces at 28 °C, then the restart
    first, second = _rebuilt(_recording(holds))
    assert first.state == "done" and first.faces_done == 6
    assert second.state == "pending" and second.faces_done == 3  # goes on at face 4
    assert all(b[0] >= a[0] for a, b in zip(first.face_t, first.face_t[1:], strict=False))


def test_holds_too_short_off_temperature_or_out_of_order_do_not_count() -> None:
    holds = [(FACES[0], 30.0, 20.0)]
    holds += [(FACES[0], 5.0, 22.0), (FACES[1], 1.5, 22.0)]  # face 2 held too briefly
    holds += [(f, 5.0, 22.0) for f in FACES[2:]]
    holds += [(f, 5.0, 31.0) for f in FACES]  # 3 °C off the second round's temperature
    first, second = _rebuilt(_recording(holds))
    assert first.faces_done == 1 and first.state == "pending"
    assert second.faces_done == 0
