"""Thermal compensation on (ArduPilot INS_TCALn_*, PX4 TC_A*/TC_G*): the station un-applies
it from the streamed samples with the streamed temperature, so they equal the sensor's
uncorrected raw samples (issue 9 leftover), against the simulated vehicle whose
temperature ramps while it streams."""

from __future__ import annotations

import time

import numpy as np
import pytest
from mavlink_helpers import match_raw

from drivers.base import SampleBatch
from drivers.mavlink.thermal import ThermalUncorrection
from drivers.simulated.mavlink_vehicle import PX4_ACC_IDS, PX4_GYRO_IDS

SCALED_LSB = 0.0099  # m/s²: one int16 mG step
GYRO_LSB = 1e-3  # rad/s: one mrad/s step
# soak at 20 °C for 40 device s, then 0.4 °C/s to 40 °C (the driver connects in the soak)
RAMP = {
    "thermal": "ramp",
    "thermal_from": "20",
    "thermal_to": "40",
    "thermal_rate": "24",
    "thermal_soak": "40",
}


def ardupilot_tcal(n: int) -> dict[str, float]:
    """Large coefficients (so a missed un-correction shows): ~0.02 m/s²/°C, 1 mrad/s/°C."""
    p = f"INS_TCAL{n}_"
    out = {p + "ENABLE": 1.0, p + "TMIN": 10.0, p + "TMAX": 60.0}
    for k, (ca, cg) in enumerate(((2e4, 1e3), (3e2, 20.0), (4.0, 0.5)), start=1):
        for j, a in enumerate("XYZ"):
            out[f"{p}ACC{k}_{a}"] = ca * (1 + 0.3 * j) * (-1) ** (n + j)
            out[f"{p}GYR{k}_{a}"] = cg * (1 - 0.2 * j)
    out[f"INS_ACC{n}_CALTEMP"] = 24.0
    out[f"INS_GYR{n}_CALTEMP"] = 26.0
    return out


def px4_tc(slot: int, acc_id: int, gyro_id: int) -> dict[str, float]:
    out = {"TC_A_ENABLE": 1.0, "TC_G_ENABLE": 1.0}
    for s, dev, c in (
        ("A", acc_id, (0.05, 0.02, 3e-4, 4e-6)),
        ("G", gyro_id, (0.01, 1e-3, 2e-5, 0)),
    ):
        out[f"TC_{s}{slot}_ID"] = float(dev)
        out[f"TC_{s}{slot}_TREF"] = 30.0
        out[f"TC_{s}{slot}_TMIN"] = 10.0
        out[f"TC_{s}{slot}_TMAX"] = 60.0
        for i in range(3):
            for k in range(4):
                out[f"TC_{s}{slot}_X{k}_{i}"] = c[k] * (1 + 0.25 * i)
    return out


def set_vehicle_params(vehicle, values: dict[str, float]) -> None:
    """As if the vehicle had been thermally calibrated before (saved params)."""
    for name, value in values.items():
        assert name in vehicle.params, name
        vehicle.params[name][0] = float(np.float32(value))
        vehicle.saved[name] = vehicle.params[name][0]
    for hold in vehicle._px4_hold:
        hold.reset()


def stream_over_ramp(driver, vehicle, imu: int, until_c: float, timeout: float = 60.0):
    """Batches of IMU ``imu`` until its temperature passed ``until_c``."""
    batches: list[SampleBatch] = []
    deadline = time.monotonic() + timeout
    while True:
        assert time.monotonic() < deadline, "the ramp did not reach its end in time"
        b = driver.read(timeout=0.5)
        if b is None or b.imu != imu:
            continue
        batches.append(b)
        if b.temp is not None and np.nanmax(b.temp) > until_c:
            return SampleBatch.concat(batches)


def thermal_offsets_applied(vehicle, imu: int, batch: SampleBatch) -> np.ndarray:
    """What the vehicle subtracted from these samples (so the test can fail)."""
    acc, gyr = match_raw(vehicle, batch)
    temp = batch.temp
    return np.abs(vehicle.correct(imu, acc, gyr, temp)[0] - vehicle.correct(imu, acc, gyr)[0])


@pytest.mark.slow
def test_ardupilot_tcal_is_unapplied_over_a_ramp(make_vehicle, connect) -> None:
    vehicle = make_vehicle(
        flavour="ardupilot", imus=2, rate_hz=50.0, speed=10.0, record_raw=True, thermal=RAMP
    )
    set_vehicle_params(vehicle, {**ardupilot_tcal(1), **ardupilot_tcal(2)})
    driver = connect(vehicle)
    # HIGHRES_IMU carries the barometer's temperature: the IMU's SCALED_IMU is streamed
    assert "HIGHRES_IMU" not in driver._candidates[0]
    assert "thermal compensation un-applied" in driver.info.imus[0].source
    driver.start(50)
    batch = stream_over_ramp(driver, vehicle, 0, 38.0)
    assert driver.sources[0] == "SCALED_IMU"
    acc, gyr = match_raw(vehicle, batch)
    assert batch.temp is not None and np.ptp(batch.temp) > 15.0
    # the streamed temperature is the IMU's own (c°C)
    usec, _, _ = vehicle.raw_samples(0)
    idx = np.searchsorted(usec, np.rint(batch.t * 1e6).astype(np.int64))
    np.testing.assert_allclose(batch.temp, vehicle.raw_temperatures(0)[idx], atol=0.006)
    # the station's samples are the uncorrected truth, within one int16 step
    assert np.abs(batch.accel - acc).max() < 1.2 * SCALED_LSB
    assert np.abs(batch.gyro - gyr).max() < 1.2 * GYRO_LSB
    # and the vehicle really subtracted much more than that over the ramp
    assert thermal_offsets_applied(vehicle, 0, batch).max() > 20 * SCALED_LSB


@pytest.mark.slow
def test_ardupilot_tcal_written_through_the_driver_follows_at_once(make_vehicle, connect) -> None:
    vehicle = make_vehicle(
        flavour="ardupilot", imus=1, rate_hz=50.0, speed=10.0, record_raw=True, thermal=RAMP
    )
    driver = connect(vehicle, msg="scaled")
    assert driver._thermal == {}
    driver.start(50)
    for name, value in ardupilot_tcal(1).items():  # coefficients first, ENABLE last
        if not name.endswith("ENABLE"):
            driver.set_param(name, value)
    driver.set_param("INS_TCAL1_ENABLE", 1)
    assert isinstance(driver._thermal.get(0), ThermalUncorrection)
    driver.read_all()
    time.sleep(0.3)
    driver.read_all()  # what was in flight while the params changed
    batch = stream_over_ramp(driver, vehicle, 0, 30.0)
    acc, gyr = match_raw(vehicle, batch)
    assert np.abs(batch.accel - acc).max() < 1.2 * SCALED_LSB
    assert np.abs(batch.gyro - gyr).max() < 1.2 * GYRO_LSB
    assert thermal_offsets_applied(vehicle, 0, batch).max() > 5 * SCALED_LSB


@pytest.mark.slow
def test_px4_tc_is_unapplied_with_its_held_offsets(make_vehicle, connect) -> None:
    vehicle = make_vehicle(
        flavour="px4", imus=2, rate_hz=50.0, speed=10.0, record_raw=True, thermal=RAMP
    )
    # slot order differs from the IMU order: found by device id (TC_A{j}_ID)
    set_vehicle_params(
        vehicle,
        {
            **px4_tc(1, PX4_ACC_IDS[0], PX4_GYRO_IDS[0]),
            **px4_tc(0, PX4_ACC_IDS[1], PX4_GYRO_IDS[1]),
        },
    )
    ids = ",".join(map(str, PX4_ACC_IDS[:2]))
    driver = connect(vehicle, accel_id=ids)
    th = driver._thermal
    assert (th[0].index, th[0].gyro_index, th[1].index, th[1].gyro_index) == (1, 1, 0, 0)
    driver.start(50)
    batch = stream_over_ramp(driver, vehicle, 1, 38.0)
    acc, gyr = match_raw(vehicle, batch)
    assert np.abs(batch.accel - acc).max() < 1.2 * SCALED_LSB
    assert np.abs(batch.gyro - gyr).max() < 1.2 * GYRO_LSB
    assert thermal_offsets_applied(vehicle, 1, batch).max() > 20 * SCALED_LSB


def test_px4_hold_follows_one_degree_steps_at_whole_seconds() -> None:
    u = ThermalUncorrection("px4", px4_tc(0, 1, 2), 0, 0)
    t = np.arange(0, 10, 0.1)
    temp = 20.0 + 0.4 * t  # 0.4 °C/s
    a1, _ = u.offsets(t[:50], temp[:50])
    a2, _ = u.offsets(t[50:], temp[50:])
    acc = np.concatenate([a1, a2])
    # held: 20 until the poll at 3 s (21.2 °C), then 22.4 at 6 s, 23.6 at 9 s
    expect = np.select([t < 3, t < 6, t < 9], [20.0, 21.2, 22.4], 23.6)
    from drivers.thermal_convention import thermal_offset

    np.testing.assert_allclose(
        acc, thermal_offset("px4", u.params, 0, "accelerometer", expect), atol=1e-12
    )


def test_missing_temperature_holds_the_last_one() -> None:
    u = ThermalUncorrection("ardupilot", ardupilot_tcal(1), 1, None, 24.0, 26.0)
    assert u.offsets(np.zeros(2), None) is None  # nothing known yet
    a, _ = u.offsets(np.arange(3.0), np.array([np.nan, 30.0, np.nan]))
    assert np.all(a == a[1])
    b, _ = u.offsets(np.arange(2.0), None)
    np.testing.assert_allclose(b, a[:2])
