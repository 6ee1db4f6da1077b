"""``station simulate mavlink --thermal ramp ...``: a simulated vehicle whose IMUs warm along
the given ramp, their offsets following the curves of ``--truth``; the MAVLink driver
asked for temperature (a thermal session) streams the messages that carry it."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from drivers.errors import DriverError
from drivers.registry import open_driver


def _start(repo_root: Path, *args: str) -> tuple[subprocess.Popen, str]:
    proc = subprocess.Popen(
        [sys.executable, "-m", "station", "simulate", "mavlink", "--port", "0", *args],
        cwd=repo_root, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    line = proc.stdout.readline()
    assert "device string: " in line, (line, proc.stderr.read() if proc.poll() else "")
    return proc, line


def _temps(driver, seconds: float) -> tuple[np.ndarray, np.ndarray]:
    t, temp = [], []
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        b = driver.read(timeout=1.0)
        if b is not None and b.temp is not None:
            t.append(b.t)
            temp.append(np.asarray(b.temp, float))
    return np.concatenate(t), np.concatenate(temp)


def test_simulate_mavlink_with_a_thermal_ramp(repo_root: Path, tmp_path: Path) -> None:
    truth = tmp_path / "truth.json"
    proc, line = _start(
        repo_root, "--imus", "1", "--speed", "10", "--rate", "50", "--thermal", "ramp",
        "--thermal-from", "10", "--thermal-to", "40", "--thermal-rate", "20",
        "--thermal-soak", "1", "--truth", str(truth),
    )  # fmt: skip
    try:
        assert "temperature ramp" in line
        device = line.rsplit("device string: ", 1)[1].strip()
        assert "msg=" not in device  # a thermal session picks the messages itself
        data = json.loads(truth.read_text())
        assert len(data["thermal"]) == 1 and len(data["thermal"][0]["gyro_coef"]) == 3
        driver = open_driver(device + "&param_timeout=0.5")
        try:
            driver.open()
            driver.require_temperature()
            driver.start()
            t, temp = _temps(driver, 3.0)
            assert driver.source in ("SCALED_IMU", "RAW_IMU")  # not HIGHRES_IMU: baro temp
        finally:
            driver.close()
        # 20 °C/min from 10 °C after 1 s: the temperature the stream carries follows it
        assert np.all(np.isfinite(temp)) and temp.min() >= 9.0 and temp.max() <= 41.0
        slope = np.polyfit(t - t[0], temp, 1)[0] * 60.0
        assert 15.0 < slope < 25.0 or temp.max() > 39.0, slope
    finally:
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=10) == 0


def test_a_bad_thermal_value_is_refused_before_the_vehicle_starts(repo_root: Path) -> None:
    r = subprocess.run(
        [sys.executable, "-m", "station", "simulate", "mavlink", "--port", "0",
         "--thermal", "ramp", "--thermal-rate", "0"],
        cwd=repo_root, capture_output=True, text=True, timeout=30,
    )  # fmt: skip
    assert r.returncode != 0
    assert "thermal_rate" in r.stderr and "must be a number > 0" in r.stderr


def test_msg_highres_is_refused_for_a_thermal_session(repo_root: Path) -> None:
    proc, line = _start(repo_root, "--imus", "1", "--speed", "5", "--thermal", "selfheat")
    try:
        device = line.rsplit("device string: ", 1)[1].strip()
        driver = open_driver(device + "&param_timeout=0.5&msg=highres")
        try:
            driver.open()
            with pytest.raises(DriverError, match="barometer") as err:
                driver.require_temperature()
            assert err.value.code == "bad_device_string"
            assert "msg=scaled" in (err.value.hint or "")
        finally:
            driver.close()
    finally:
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=10) == 0
