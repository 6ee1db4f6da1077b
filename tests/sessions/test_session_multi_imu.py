"""Several IMUs in one session (DESIGN section 9): one pose sequence, one fit, write, verify
and record per IMU; writes all or nothing."""

from __future__ import annotations

import numpy as np
from session_helpers import wait_state

from station.sessions import CreateSession

FAST = "speed=100&seed=6&imus=3&rate=200"


def _truth(driver, instance: int):
    imu = driver.device.imu if instance == 0 else driver.extra_imus[instance - 1]
    return imu.intrinsics


def _keeping_drivers():
    """A driver factory that keeps the drivers it opens (their truth, after the session)."""
    from drivers.registry import open_driver

    drivers = []

    def factory(text):
        d = open_driver(text)
        drivers.append(d)
        return d

    return drivers, factory


def test_three_imus_one_session_each_fitted_written_and_verified(make_manager, store):
    drivers, factory = _keeping_drivers()
    m = make_manager(driver_factory=factory)
    s = m.create(CreateSession(device=f"sim:?{FAST}", poses=14, warmup_s=15))
    assert wait_state(s, "review", timeout=120) == "review"
    snap = s.snapshot()
    assert [i["instance"] for i in snap["imus"]] == [0, 1, 2]
    assert all(i["poses"] == len(snap["poses"]) for i in snap["imus"])  # the same poses
    result = s.result()
    assert len(result["imus"]) == 3
    params = result["params"]
    assert {"ACC_OFF_X", "ACC2_OFF_X", "ACC3_OFF_X", "GYR3_M33"} <= set(params)
    drv = drivers[0]
    for k, imu in enumerate(result["imus"]):
        truth = _truth(drv, k)
        scale = np.asarray(imu["accelerometer"]["scale"])
        assert np.max(np.abs(scale - truth.acc_scale)) < 2e-3, (k, scale, truth.acc_scale)
        assert imu["sensor"]["instance"] == k
    # one stored record per IMU under the session
    rows = store.list_calibrations(session_id=s.id)
    assert len(rows) == 3
    assert snap["review"]["agreement"] and all(c["pass"] for c in snap["review"]["agreement"])
    m.write(s.id, confirm=True, force=True)
    assert wait_state(s, "done", timeout=120) == "done"
    snap = s.snapshot()
    assert snap["verify"]["ok"] and len(snap["verify"]["imus"]) == 3
    assert snap["write"]["total"] == len(snap["write"]["writes"]) == 72
    held = {k: v for fw in drv.firmwares for k, v in fw.saved.items()}  # what the device saved
    for name, value in params.items():
        assert abs(held[name] - value) < 1e-5 * max(1, abs(value))


def test_a_refused_write_on_the_second_imu_rolls_back_the_first(make_manager):
    drivers, factory = _keeping_drivers()
    m = make_manager(driver_factory=factory)
    s = m.create(CreateSession(device=f"sim:?{FAST}&refuse=ACC2_OFF_Y", poses=14, warmup_s=15))
    assert wait_state(s, "review", timeout=120) == "review"
    m.write(s.id, confirm=True, force=True)
    assert wait_state(s, "failed", timeout=60) == "failed"
    snap = s.snapshot()
    assert snap["error"]["code"] == "write_refused"
    restored = {r["name"] for r in snap["write"]["rollback"]}
    assert "ACC_OFF_X" in restored and "ACC2_OFF_X" in restored  # IMU 1's and IMU 2's
    assert all(r["ok"] for r in snap["write"]["rollback"])
    drv = drivers[0]
    held = {k: v for fw in drv.firmwares for k, v in fw.params.items()}
    assert held["ACC_OFF_X"] == 0.0 and held["ACC_M11"] == 1.0 and held["ACC2_OFF_X"] == 0.0
