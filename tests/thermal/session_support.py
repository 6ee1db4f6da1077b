"""Helpers of the thermal session tests: small thermal plans, drivers kept for their truth,
a session driven to an end (the test plays the chamber: it sets the verify temperatures)."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from drivers.registry import open_driver
from drivers.simulated.physics import GRAVITY
from drivers.simulated.thermal import polynomial_about

#: a chamber ramp of 12 °C at 2 °C/min: about 7 device minutes, seconds at speed 50
SMALL_CHAMBER = """
name = "{name}"
description = "a small chamber ramp for the tests"
poses = {poses}
hold_s = 3.0
min_separation_deg = 0.0
warmup_s = 10.0
min_coverage = 0.0
min_intervals = 3
target_tolerance_deg = 20.0
{targets}

[thermal]
mode = "chamber"
t_start_c = 20.0
t_end_c = 32.0
ramp_c_per_min = {ramp}
soak_min = 0.3
min_span_c = 10.0
bin_c = 1.0
bin_min_s = 5.0
pose_temps_c = {pose_temps}
pose_tolerance_c = 2.0
still_fraction_min = 0.8
max_duration_min = {max_min}
bin_s = 2.0
"""

SELFHEAT = """
name = "small-selfheat"
description = "self-heating that cannot reach its span"
poses = 1
hold_s = 3.0
min_separation_deg = 0.0
warmup_s = 10.0
min_intervals = 3

[thermal]
mode = "selfheat"
min_span_c = 10.0
bin_c = 1.0
bin_min_s = 5.0
max_duration_min = 60.0
plateau_c_per_min = 0.05
bin_s = 2.0
"""

#: the simulated chamber of SMALL_CHAMBER (20 → 32 °C at 2 °C/min after 20 s)
SIM_RAMP = "thermal=ramp&thermal_from=20&thermal_to=32&thermal_rate=2&thermal_soak=20"
SIM_FAST = "speed=50&rate=50&scripted=0"
#: the faces plan's chamber, at 1 °C/min: each pose temperature's window (±2 °C; the
#: second ends below the 32 °C plateau, whose noise would close it early) lasts
#: 4 device minutes, room for six faces even when a loaded station reads the 50x-fast
#: sim in batches of half a device minute
SIM_RAMP_SLOW = "thermal=ramp&thermal_from=20&thermal_to=32&thermal_rate=1&thermal_soak=20"


def write_plans(folder: Path) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    faces = "targets = [[0, 0, 1], [0, 0, -1], [1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0]]"
    plans = {
        "small-chamber": SMALL_CHAMBER.format(
            name="small-chamber", poses=1, targets="", pose_temps="[]", max_min=30.0, ramp=2.0
        ),
        "small-chamber-faces": SMALL_CHAMBER.format(
            name="small-chamber-faces", poses=6, targets=faces, pose_temps="[22.0, 28.0]",
            max_min=30.0, ramp=1.0,
        ),
        "small-chamber-short": SMALL_CHAMBER.format(
            name="small-chamber-short", poses=1, targets="", pose_temps="[]", max_min=2.0, ramp=2.0
        ),
        "small-selfheat": SELFHEAT,
    }  # fmt: skip
    for name, text in plans.items():
        (folder / f"{name}.toml").write_text(text, encoding="utf-8")
    return folder


class KeepDrivers:
    """A driver factory that keeps what it opens (the sim's truth, its chamber)."""

    def __init__(self) -> None:
        self.drivers: list[Any] = []

    def __call__(self, text: str) -> Any:
        d = open_driver(text)
        self.drivers.append(d)
        return d

    @property
    def last(self) -> Any:
        return self.drivers[-1]


def play_chamber(get_snapshot, driver, end_states: set[str], timeout: float = 120.0) -> dict:
    """Poll the session; when the verify prompt names a temperature, set the sim's chamber
    there (5 °C/min). Returns the snapshot in one of ``end_states``."""
    deadline = time.monotonic() + timeout
    asked = None
    snap = get_snapshot()
    while time.monotonic() < deadline:
        snap = get_snapshot()
        if snap["state"] in end_states:
            return snap
        prompt = snap.get("prompt") or {}
        target = prompt.get("temperature_c")
        if prompt.get("verify") and target is not None and target != asked:
            asked = target
            driver.set_temperature(float(target), 5.0)
        time.sleep(0.05)
    raise AssertionError(f"session stuck in {snap['state']}: {snap.get('error')}")


def expected_coefficients(driver: Any, instance: int, sensor: str, reference: float) -> np.ndarray:
    """The sim's true offset polynomial (3, 4) of IMU ``instance`` about ``reference`` °C,
    as a one-pose fit sees it: the accelerometer's scale over temperature acts on the
    gravity it reads, which adds ``k (a_raw − o)`` to the linear term."""
    truth = driver.thermals[instance].truth
    if sensor == "gyroscope":
        return polynomial_about(truth.gyro_coef, reference)
    coef = truth.accel_coef.copy()
    intr = driver.device.intrinsics if instance == 0 else driver.extra_imus[instance - 1].intrinsics
    g = driver.device.gravity_dir()
    raw, _ = intr.raw_from_true(GRAVITY * g[None, :], np.zeros((1, 3)))
    coef[:, 1] += truth.accel_scale_tc * (raw[0] + intr.acc_bias)
    return polynomial_about(coef, reference)
