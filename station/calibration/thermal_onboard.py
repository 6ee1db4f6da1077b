"""The firmware's own on-board thermal calibrations, re-implemented from their source for
like-with-like comparisons with the station's fit (:func:`station.calibration.thermal.fit_thermal`):
:func:`ardupilot_learn` (ArduPilot libraries/AP_InertialSensor/AP_InertialSensor_tempcal.cpp,
``Learn::add_sample`` / ``save_calibration``) and :func:`px4_onboard_fit` (PX4
src/modules/temperature_compensation/temperature_calibration/accel.cpp, gyro.cpp, task.cpp).
Same sign convention as :mod:`station.calibration.thermal` (offsets)."""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy import signal

from station.calibration.errors import InvalidInputError
from station.calibration.thermal import (
    ARDUPILOT_BIN_MIN_RISE_C,
    ARDUPILOT_BIN_MIN_SAMPLES,
    ARDUPILOT_TEMP_FILTER,
    ARDUPILOT_TEMP_RANGE_MIN,
    ARDUPILOT_TEMP_REFERENCE,
    PX4_SYS_CAL_TDEL,
    PX4_SYS_CAL_TMAX,
    PX4_SYS_CAL_TMIN,
    FirmwarePolynomial,
    ThermalSpanError,
)


def _poly_lsq(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Unweighted least-squares cubic with constant, (4,) lowest order first, from the
    normal equations as both firmwares accumulate them (ArduPilot AP_Math/polyfit.cpp,
    PX4 temperature_calibration/polyfit.hpp)."""
    v = np.vander(x, 4, increasing=True)
    return np.linalg.solve(v.T @ v, v.T @ y)


def ardupilot_learn(
    t: np.ndarray,
    accel: np.ndarray,
    gyro: np.ndarray,
    temp: np.ndarray,
    *,
    tmax: float,
    version: str = "current",
) -> dict[str, Any]:
    """ArduPilot's on-board learning (INS_TCALn_ENABLE = 2) replayed on a recording.

    AP_InertialSensor_tempcal.cpp, Learn::add_sample: the temperature goes through a
    2-pole low-pass (as if at 1 kHz, 0.5 Hz); samples are summed until at least 100
    are in and the filtered temperature rose 0.5 °C since the last bin; the bin mean is
    one point at T = mean of the two filtered temperatures; the first accel bin is
    the baseline subtracted from every accel bin (the gyro has none); a cubic with
    constant is fitted to the points against ``T - 35`` (``version="current"``) or
    against ``T - 0.5 (TMAX + start)`` (``"original"``); the constant is dropped
    (save_calibration stores p[2-k] * SCALE_FACTOR for k = 0..2). Learning finishes
    when the rise since the start reaches TEMP_RANGE_MIN and the temperature reaches
    ``tmax`` (the INS_TCALn_TMAX target); TMIN = the first bin's T, TMAX = the filtered
    temperature then. At the end of the data without finishing, ``finished`` is False
    (the firmware keeps a partial calibration saved every 15 s once the span is met).

    Returns ``{"accelerometer": FirmwarePolynomial, "gyroscope": ..., "finished",
    "bins", "tmin", "tmax", "reference"}``.
    """
    if version not in ARDUPILOT_TEMP_RANGE_MIN:
        raise InvalidInputError(f"version must be 'current' or 'original', not {version!r}")
    temp = np.asarray(temp, float)
    fs, fc = ARDUPILOT_TEMP_FILTER
    b, a = signal.butter(2, fc / (fs / 2.0))
    zi = signal.lfilter_zi(b, a) * temp[0]  # LowPassFilter2p::reset(start temperature)
    tf, _ = signal.lfilter(b, a, temp, zi=zi)
    n = len(tf)
    cs_a = np.vstack([np.zeros(3), np.cumsum(accel, axis=0)])
    cs_g = np.vstack([np.zeros(3), np.cumsum(gyro, axis=0)])
    bins_t, bins_a, bins_g = [], [], []
    start, last = 0, float(temp[0])  # Learn::reset: last_temp = start temperature
    start_temp = last
    finished = False
    tmax_seen = last
    range_min = ARDUPILOT_TEMP_RANGE_MIN[version]
    while True:  # one pass per bin (hundreds), not per sample
        i0 = start + ARDUPILOT_BIN_MIN_SAMPLES - 1
        if i0 >= n:
            break
        hit = np.nonzero(tf[i0:] - last >= ARDUPILOT_BIN_MIN_RISE_C)[0]
        if len(hit) == 0:
            break
        i = i0 + int(hit[0])
        cnt = i - start + 1
        mean_a = (cs_a[i + 1] - cs_a[start]) / cnt
        mean_g = (cs_g[i + 1] - cs_g[start]) / cnt
        tb = 0.5 * (tf[i] + last)
        if not bins_t:
            start_temp = tb  # "we use the first accel sample as the zero baseline"
            base = mean_a
        bins_t.append(tb)
        bins_a.append(mean_a - base)
        bins_g.append(mean_g)
        last = float(tf[i])
        tmax_seen = last
        start = i + 1
        if last - start_temp >= range_min and last >= tmax:
            finished = True
            break
    if len(bins_t) < 4:
        raise ThermalSpanError(
            f"ArduPilot's learning closed only {len(bins_t)} bins (0.5 °C rise each)",
            hint="the temperature must rise steadily over the whole calibration",
        )
    bt = np.array(bins_t)
    ref = ARDUPILOT_TEMP_REFERENCE if version == "current" else 0.5 * (tmax + start_temp)
    coef = {}
    for name, ys in (("accelerometer", np.array(bins_a)), ("gyroscope", np.array(bins_g))):
        c = np.stack([_poly_lsq(bt - ref, ys[:, k]) for k in range(3)])
        c[:, 0] = 0.0  # the constant is not stored
        coef[name] = FirmwarePolynomial(c, ref, start_temp, tmax_seen, "ardupilot-learn")
    return {
        **coef,
        "finished": finished,
        "span_met": bool(tmax_seen - start_temp >= range_min),
        "bins": len(bins_t),
        "tmin": start_temp,
        "tmax": tmax_seen,
        "reference": ref,
    }


def px4_onboard_fit(
    t: np.ndarray,
    accel: np.ndarray,
    gyro: np.ndarray,
    temp: np.ndarray,
    *,
    tdel: float = PX4_SYS_CAL_TDEL,
    start_min: float = PX4_SYS_CAL_TMIN,
    start_max: float = PX4_SYS_CAL_TMAX,
    settle_s: float = 10.0,
) -> dict[str, Any]:
    """PX4's on-board thermal calibration (``sensors tempcal`` task) replayed.

    temperature_calibration/accel.cpp and gyro.cpp, update_sensor_instance: wait until
    the sensor is at least SYS_CAL_TMIN warm; after 10 s (hrt_absolute_time() > 10E6),
    refuse when warmer than SYS_CAL_TMAX, else low = high = that temperature and
    TREF = low + SYS_CAL_TDEL / 2; from then on a sample is used only when its
    temperature exceeds the highest so far (a new maximum); done when high - low >
    SYS_CAL_TDEL. finish_sensor_instance: unweighted cubic with constant against T -
    TREF; the accelerometer's X0 is set to 0 ("normalise the correction to be zero at
    the reference temperature"), the gyro keeps X0; TMIN = low, TMAX = high.

    Raises ThermalSpanError when the start is too warm (TC_ERROR_INITIAL_TEMP_TOO_HIGH)
    or too few samples were used.
    """
    temp = np.asarray(temp, float)
    t = np.asarray(t, float)
    ready = np.nonzero((temp >= start_min) & (t - t[0] > settle_s))[0]
    if len(ready) == 0:
        raise ThermalSpanError(
            "PX4's calibration never started: the sensor did not reach SYS_CAL_TMIN", hint=""
        )
    i0 = int(ready[0])
    if temp[i0] > start_max:
        raise ThermalSpanError(
            f"PX4 refuses to start at {temp[i0]:.1f} °C (SYS_CAL_TMAX {start_max:g} °C)",
            hint="cold-soak the board first",
        )
    low = float(temp[i0])
    ref = low + 0.5 * tdel
    rest = temp[i0 + 1 :]
    prev_max = np.maximum.accumulate(np.concatenate([[low], rest]))[:-1]
    used = np.nonzero(rest > prev_max)[0] + i0 + 1  # strictly above the highest so far
    done = np.nonzero(temp[used] - low > tdel)[0]
    finished = len(done) > 0
    if finished:
        used = used[: int(done[0]) + 1]
    if len(used) < 4:
        raise ThermalSpanError(f"PX4's calibration used only {len(used)} samples", hint="")
    high = float(temp[used].max())
    x = temp[used] - ref
    out: dict[str, Any] = {
        "finished": finished,
        "samples": len(used),
        "tmin": low,
        "tmax": high,
        "reference": ref,
    }
    for name, data in (("accelerometer", accel), ("gyroscope", gyro)):
        c = np.stack([_poly_lsq(x, np.asarray(data, float)[used, k]) for k in range(3)])
        if name == "accelerometer":
            c[:, 0] = 0.0
        out[name] = FirmwarePolynomial(c, ref, low, high, "px4-onboard")
    return out
