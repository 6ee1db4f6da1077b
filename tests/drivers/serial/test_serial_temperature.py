"""Temperature through the serial formats (°C): CSV ``temp`` column, VectorNav's Temp
field, WitMotion's 0x51 TL/TH word; the simulated serial device follows a thermal
profile with ``thermal=`` (as ``sim:?thermal=``) or sends a constant board temperature."""

from __future__ import annotations

import time

import numpy as np
import pytest

from drivers.base import SampleBatch
from drivers.registry import open_driver
from drivers.serial import csv_format, vectornav, witmotion
from drivers.simulated.serial_peer import SerialPeer

# 2 °C per device second from the start (the stream starts a few device seconds in)
RAMP = {"thermal": "ramp", "thermal_from": "0", "thermal_to": "80", "thermal_rate": "120",
        "thermal_soak": "0"}  # fmt: skip
#: text resolution of each format's temperature (+ 4 σ of the simulated sensor noise)
RESOLUTION = {"csv": 0.005, "vectornav": 0.05, "witmotion": 0.005}


@pytest.fixture
def serial_pair():
    """As conftest's, with timeouts for a loaded machine (the parameter list at open)."""
    made = []

    def make(fmt: str, options: str = "", **kw):
        kw.setdefault("rate_hz", 400.0)
        peer = SerialPeer(fmt, **kw)
        path = peer.start()
        drv = open_driver(f"serial:{path}?format={fmt}&baud=921600&param_timeout=1{options}")
        made.append((peer, drv))
        drv.open()
        return peer, drv

    yield make
    for peer, drv in made:
        drv.stop()
        drv.close()
        peer.stop()


def collect(drv, n: int, timeout: float = 20.0) -> SampleBatch:
    got, total, deadline = [], 0, time.monotonic() + timeout
    while total < n:
        assert time.monotonic() < deadline, f"only {total} of {n} samples"
        b = drv.read(timeout=0.5)
        if b is not None:
            got.append(b)
            total += len(b)
    return SampleBatch.concat(got)


@pytest.mark.parametrize("fmt", ["csv", "vectornav", "witmotion"])
def test_temperature_follows_the_thermal_profile(serial_pair, fmt: str) -> None:
    extra = "&rate=200" if fmt == "witmotion" else ""
    peer, drv = serial_pair(fmt, extra, rate_hz=200.0, speed=2.0, thermal=RAMP)
    assert peer.thermal is not None
    drv.start()
    b = collect(drv, 1500)
    assert b.temp is not None and np.all(np.isfinite(b.temp))
    truth = peer.thermal.profile.true_temperature(b.t)  # the device clock = the peer's
    err = np.abs(b.temp - truth)
    assert err.max() < RESOLUTION[fmt] + 4 * peer.thermal.profile.noise_c
    assert np.ptp(b.temp) > 5.0  # it follows the ramp (below zero: the parser tests)
    assert drv.stats.malformed == 0


@pytest.mark.parametrize("fmt", ["csv", "vectornav", "witmotion"])
def test_constant_board_temperature_without_a_profile(serial_pair, fmt: str) -> None:
    extra = "&rate=400" if fmt == "witmotion" else ""
    peer, drv = serial_pair(fmt, extra, speed=4.0)
    assert peer.thermal is None
    drv.start()
    b = collect(drv, 400)
    np.testing.assert_allclose(b.temp, 25.0, atol=RESOLUTION[fmt] + 1e-9)


def test_thermal_options_are_checked_like_sim() -> None:
    with pytest.raises(ValueError, match="ramp or selfheat"):
        SerialPeer("csv", thermal={"thermal": "oven"})


def test_csv_temperature_column_in_the_middle_and_its_unit() -> None:
    p = csv_format.CsvParser(["t", "temp", "ax", "ay", "az", "gx", "gy", "gz"], accel_unit="g")
    out = p.feed(b"t,temp,ax,ay,az,gx,gy,gz\n0.5,-12.25,0,0,1,0,0,0\n0.6,85.5,0,0,1,0,0,0\n")
    np.testing.assert_allclose(out.temp, [-12.25, 85.5])  # °C as sent, never scaled
    np.testing.assert_allclose(out.accel[:, 2], 9.80665)
    # in the middle, temp is required: a row without it is malformed, not shifted
    short = p.feed(b"0.7,0,0,1,0,0,0\n")
    assert len(short) == 0 and short.malformed == 1


def test_vectornav_temp_field_is_the_tenth() -> None:
    acc, gyr = np.array([[1.0, 2.0, 3.0]]), np.array([[0.1, 0.2, 0.3]])
    line = vectornav.encode(acc, gyr, np.array([-5.4]))
    fields = line.split(b"*")[0].split(b",")
    assert fields[10] == b"-5.4"  # MagX..Z, AccelX..Z, GyroX..Z, Temp, Pressure
    out = vectornav.VectorNavParser().feed(line)
    np.testing.assert_allclose(out.temp, [-5.4])
    np.testing.assert_allclose(out.accel, acc, atol=1e-5)


def test_witmotion_temperature_is_signed_centidegrees() -> None:
    acc, gyr = np.zeros((2, 3)), np.zeros((2, 3))
    data = witmotion.encode(acc, gyr, np.array([-20.37, 71.5]))
    # the 0x51 frame's fourth word: TL TH, int16 little-endian, T = value / 100 °C
    assert data[8:10] == (-2037).to_bytes(2, "little", signed=True)
    out = witmotion.WitMotionParser().feed(data)
    np.testing.assert_allclose(out.temp, [-20.37, 71.5], atol=1e-9)
