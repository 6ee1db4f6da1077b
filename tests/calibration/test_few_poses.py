"""Few poses, honest std (issue 8): 9–11 well-spread still intervals are fitted, with
a few_poses warning, and their std is what the errors against the truth show."""

from __future__ import annotations

import numpy as np
import pytest
from cal_helpers import sim, truth_accel, truth_gyro

from station.calibration import calibrate
from station.calibration.errors import TooFewPosesError

GROUPS = {
    "accel misalignment": (0, slice(0, 3)),
    "accel scale": (0, slice(3, 6)),
    "accel bias": (0, slice(6, 9)),
    "gyro misalignment": (1, slice(0, 6)),
    "gyro scale": (1, slice(6, 9)),
    "gyro bias": (1, slice(9, 12)),
}


def test_nine_intervals_are_fitted_with_a_warning():
    rec = sim(100, poses=8)  # + the initial still period = 9 intervals
    res = calibrate(rec.t, rec.accel, rec.gyro, gravity=rec.gravity)
    assert len(res.intervals) == 9
    flag = next(f for f in res.flags if f["code"] == "few_poses")
    assert flag["severity"] == "warning" and "std" in flag["message"]


def test_fewer_than_nine_are_refused_saying_how_many_more():
    rec = sim(101, poses=6)
    with pytest.raises(TooFewPosesError) as exc:
        calibrate(rec.t, rec.accel, rec.gyro, gravity=rec.gravity)
    assert exc.value.needed == 9 and exc.value.found < 9 and "more" in exc.value.hint


@pytest.mark.slow
def test_std_is_honest_with_nine_to_eleven_intervals():
    z: dict[str, list[np.ndarray]] = {k: [] for k in GROUPS}
    for seed in range(18):
        rec = sim(200 + seed, poses=8 + seed % 3)
        res = calibrate(rec.t, rec.accel, rec.gyro, gravity=rec.gravity)
        assert 9 <= len(res.intervals) <= 12
        errs = (
            (res.accel_theta - truth_accel(rec), res.accel_std),
            (res.gyro_theta - truth_gyro(rec), res.gyro_std),
        )
        for name, (k, sl) in GROUPS.items():
            e, s = errs[k][0][sl], errs[k][1][sl]
            z[name].append(e[s > 0] / s[s > 0])  # held parameters (std 0) left out
    for name, values in z.items():
        v = np.concatenate(values)
        rms = float(np.sqrt(np.mean(v**2)))
        assert v.size >= 30 and 0.6 < rms < 1.4, (name, rms)
