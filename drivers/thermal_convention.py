"""Thermal calibration parameters of ArduPilot (INS_TCALn_*) and PX4 (TC_A*/TC_G*).

Takes the station's thermal record (``ThermalFit.to_record()``, schema
``station.thermal/1``: per sensor ``coefficients`` (3, 4) of ``offset(T) = c0 + c1 x +
c2 x^2 + c3 x^3``, ``x = T - reference_c``, in SI, offset sign ``raw = truth +
offset``) and maps it to each firmware's parameters. Imports nothing of ``station``
(a plain mapping crosses the layer).

Facts, from the firmware's source:

ArduPilot (libraries/AP_InertialSensor/AP_InertialSensor_tempcal.cpp):
* ``INS_TCAL{n}_ENABLE`` 0 disabled, 1 enabled, 2 learn (``@Values``), n = IMU 1..3;
  ``@RebootRequired: True``.
* ``INS_TCAL{n}_TMIN``, ``_TMAX`` °C, ``@Range: -70 80``.
* ``INS_TCAL{n}_ACC{k}_{X,Y,Z}``, ``_GYR{k}_{X,Y,Z}``, k = 1..3: the k-th order
  coefficients of a polynomial *without constant* in ``T - TEMP_REFERENCE`` (35 °C),
  stored multiplied by ``SCALE_FACTOR`` 1e6 (``polynomial_eval`` multiplies by
  ``INV_SCALE_FACTOR``).
* Applied (``correct_sensor``) with T and CALTEMP clamped to [TMIN, TMAX]:
  ``v -= poly(T - 35) - poly(CALTEMP - 35)``, **before** the offsets and scales
  (AP_InertialSensor_Backend.cpp, ``_rotate_and_correct_accel``: correct_accel, then
  ``accel -= offset``, then ``accel *= scale``; gyro likewise with its offset).
  ``INS_ACC{n}_CALTEMP`` / ``INS_GYR{n}_CALTEMP`` (default -300: unset) hold the
  temperature at which the offsets were measured.
PX4 (src/modules/temperature_compensation/TemperatureCompensation.cpp and
temp_comp_params_accel_0.yaml / gyro):
* ``TC_A_ENABLE`` / ``TC_G_ENABLE`` (1 = on) for all slots; per slot j = 0..2:
  ``TC_A{j}_ID`` (int32, the sensor's device id: ``set_sensor_id`` maps a sensor to the
  slot whose ID equals its device id), ``TC_A{j}_X{0..3}_{0,1,2}`` (per axis),
  ``TC_A{j}_TREF`` (default 25), ``_TMIN`` (0), ``_TMAX`` (100).
* ``calc_thermal_offsets_3D``: ``offset = X0 + X1 d + X2 d^2 + X3 d^3`` with ``d = T -
  TREF``, T clamped to [TMIN, TMAX]; applied as ``data - thermal_offset - CAL offset``
  then ``* CAL scale`` (src/lib/sensor_calibration/Accelerometer.hpp ``Correct``).
* No SCL: TemperatureCompensation.cpp reads no scale parameter (the old
  Tools/process_sensor_caldata.py wrote ``TC_A0_SCL_*`` = 1.0, never fitted), so the
  scale over temperature can be stored by neither firmware: the station reports it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from drivers.errors import DriverError

FIRMWARES = ("ardupilot", "px4")
AXES = "XYZ"

# AP_InertialSensor_tempcal.cpp: TEMP_REFERENCE, SCALE_FACTOR, @Range of TMIN/TMAX
ARDUPILOT_TEMP_REFERENCE = 35.0
ARDUPILOT_SCALE_FACTOR = 1.0e6
ARDUPILOT_TEMP_RANGE = (-70.0, 80.0)
# AP_InertialSensor.cpp param INS_ACC1_CALTEMP: default -300 (not calibrated)
ARDUPILOT_CALTEMP_UNSET = -300.0
# PX4 temp_comp_params_accel_0.yaml defaults: TREF 25, TMIN 0, TMAX 100
PX4_DEFAULTS = {"TREF": 25.0, "TMIN": 0.0, "TMAX": 100.0}
# Station limits (not the firmware's): coefficients stay float32-representable and
# plausible; a correction over the range beyond these is refused before writing
COEFFICIENT_LIMIT = 1.0e7
CORRECTION_LIMIT = {"accelerometer": 3.5, "gyroscope": 0.5}  # m/s² (INS_ACCOFFS range), rad/s

ORDER = {
    "ardupilot": (
        "ArduPilot applies the thermal correction first, on the raw sensor reading: "
        "v - [poly(T-35) - poly(CALTEMP-35)], then subtracts INS_ACCOFFS / INS_GYROFFS and "
        "multiplies by INS_ACCSCAL (AP_InertialSensor_Backend.cpp). The polynomial has no "
        "constant and is zero at CALTEMP, so the six-point/multi-position offsets stay the raw "
        "offsets measured at CALTEMP: write the offsets and INS_ACCn_CALTEMP/INS_GYRn_CALTEMP "
        "= the temperature of the poses together with INS_TCALn_*; neither has to be redone "
        "after the other as long as CALTEMP is that temperature. ArduPilot's own accel "
        "calibration runs with the thermal correction off and sets CALTEMP itself; its boot "
        "gyro calibration (INS_GYR_CAL=1) re-learns the gyro offsets and INS_GYRn_CALTEMP."
    ),
    "px4": (
        "PX4 subtracts the thermal offset TC (X0..X3 about TREF) and the CAL offset together, "
        "then applies CAL_ACCn_xSCALE (sensor_calibration/Accelerometer.hpp). Its accel/gyro "
        "calibrations measure the CAL offsets on data with the thermal offset already removed, "
        "and its own thermal calibration resets CAL_ACCn offsets to 0 and scales to 1. So "
        "thermal first: write TC_* (and TC_A_ENABLE/TC_G_ENABLE), then the multi-position "
        "offsets must be (re)computed on thermally corrected data: the station writes "
        "CAL_ACCn_xOFF = multi-position offset at T_cal minus the TC polynomial at T_cal, and "
        "CAL_GYROn_xOFF = the gyro residual (about 0 when X0 holds the gyro offset). A new PX4 "
        "six-point calibration after this keeps TC valid; a new TC calibration needs a new "
        "six-point."
    ),
}


class ThermalParamError(DriverError):
    """The thermal calibration cannot be turned into this firmware's parameters."""

    code = "thermal_params"


def _shift(coef: np.ndarray, old_ref: float, new_ref: float) -> np.ndarray:
    """(3, 4) polynomial about old_ref re-expressed about new_ref (binomial)."""
    d = new_ref - old_ref
    j = np.zeros((4, 4))
    for k in range(4):
        for m in range(k + 1):
            j[m, k] = math.comb(k, m) * d ** (k - m)
    return np.asarray(coef, float) @ j.T


def _record(fit: Any) -> Mapping[str, Any]:
    rec = fit.to_record() if hasattr(fit, "to_record") else fit
    if not isinstance(rec, Mapping) or rec.get("schema") != "station.thermal/1":
        raise ThermalParamError(
            "not a thermal calibration record (schema station.thermal/1)",
            hint="pass ThermalFit or its to_record()",
        )
    return rec


def _coef(rec: Mapping[str, Any], sensor: str) -> tuple[np.ndarray, float]:
    s = rec[sensor]
    c = np.asarray(s["coefficients"], float)
    if c.shape != (3, 4) or not np.all(np.isfinite(c)):
        raise ThermalParamError(f"{sensor} coefficients must be 3×4 finite numbers")
    return c, float(s["reference_c"])


def ardupilot_names(imu: int) -> list[str]:
    """Parameter names of IMU ``imu`` (1..3), in write order (ENABLE last: the
    coefficients must be in place before the correction is switched on)."""
    if imu not in (1, 2, 3):
        raise ThermalParamError(f"ArduPilot has INS_TCAL1..3, not IMU {imu}")
    p = f"INS_TCAL{imu}_"
    names = [p + "TMIN", p + "TMAX"]
    for kind in ("ACC", "GYR"):
        names += [f"{p}{kind}{k}_{a}" for k in (1, 2, 3) for a in AXES]
    return [*names, p + "ENABLE"]


def px4_names(slot: int) -> list[str]:
    """PX4 thermal parameter names of slot ``slot`` (0..2), ENABLE flags last."""
    if slot not in (0, 1, 2):
        raise ThermalParamError(f"PX4 has thermal slots 0..2, not {slot}")
    names = []
    for s in ("A", "G"):
        names += [f"TC_{s}{slot}_ID"]
        names += [f"TC_{s}{slot}_X{k}_{i}" for i in range(3) for k in range(4)]
        names += [f"TC_{s}{slot}_{n}" for n in ("TREF", "TMIN", "TMAX")]
    return [*names, "TC_A_ENABLE", "TC_G_ENABLE"]


def thermal_params(
    fit: Any,
    firmware: str,
    imu_instance: int,
    device_ids: Mapping[str, int] | Sequence[int] | None = None,
    *,
    slot: int | None = None,
    tref: float | None = None,
    margin_c: float = 0.0,
) -> dict[str, float]:
    """The thermal parameters to write for one IMU, in write order.

    ``fit``: ThermalFit or its record. ``firmware``: ``ardupilot`` | ``px4``.
    ``imu_instance``: 0-based IMU instance (ArduPilot INS_TCAL{instance+1}; PX4 slot =
    ``slot`` or the instance). ``device_ids``: PX4 only, ``{"accel": id, "gyro": id}``
    or ``(accel_id, gyro_id)``: TC_A{slot}_ID / TC_G{slot}_ID (the slot is found by ID
    on board). ``tref``: PX4 TREF (default: the middle of the fitted range).
    ``margin_c``: widen [TMIN, TMAX] beyond the fitted range (the correction is
    clamped there, so a small margin only extrapolates a little).

    ArduPilot: ``INS_TCALn_ACCk_*`` = 1e6 × k-th coefficient about 35 °C. PX4: accel X0
    = 0 (the correction is normalised to zero at TREF, as PX4's own calibration does;
    the offset at TREF belongs in CAL_ACCn_xOFF, see :func:`offsets_after_thermal`), gyro
    X0 = the fitted absolute gyro offset at TREF.
    """
    rec = _record(fit)
    temp = rec["temperature"]
    tmin, tmax = float(temp["min"]) - margin_c, float(temp["max"]) + margin_c
    acc, ref_a = _coef(rec, "accelerometer")
    gyr, ref_g = _coef(rec, "gyroscope")
    out: dict[str, float] = {}
    if firmware == "ardupilot":
        lo, hi = ARDUPILOT_TEMP_RANGE
        if tmin < lo or tmax > hi:
            raise ThermalParamError(
                f"the range {tmin:.1f}..{tmax:.1f} °C is outside ArduPilot's TMIN/TMAX "
                f"range {lo:g}..{hi:g} °C"
            )
        n = imu_instance + 1
        names = ardupilot_names(n)
        p = f"INS_TCAL{n}_"
        out[p + "TMIN"] = tmin
        out[p + "TMAX"] = tmax
        for kind, c, ref in (("ACC", acc, ref_a), ("GYR", gyr, ref_g)):
            c35 = _shift(c, ref, ARDUPILOT_TEMP_REFERENCE)
            for k in (1, 2, 3):
                for i, a in enumerate(AXES):
                    out[f"{p}{kind}{k}_{a}"] = float(c35[i, k] * ARDUPILOT_SCALE_FACTOR)
        out[p + "ENABLE"] = 1.0
        return {k: out[k] for k in names}
    if firmware == "px4":
        j = imu_instance if slot is None else slot
        names = px4_names(j)
        if device_ids is None:
            raise ThermalParamError(
                "PX4 needs the sensors' device ids for TC_A/TC_G ID",
                hint="pass {'accel': CAL_ACCn_ID, 'gyro': CAL_GYROn_ID}",
            )
        ids = (
            (device_ids["accel"], device_ids["gyro"])
            if isinstance(device_ids, Mapping)
            else tuple(device_ids)
        )
        t_ref = 0.5 * (tmin + tmax) if tref is None else float(tref)
        for s, c, ref, dev in (("A", acc, ref_a, ids[0]), ("G", gyr, ref_g, ids[1])):
            if int(dev) <= 0:
                raise ThermalParamError(f"device id {dev!r} is not a PX4 sensor id")
            cr = _shift(c, ref, t_ref)
            if s == "A":
                cr[:, 0] = 0.0
            out[f"TC_{s}{j}_ID"] = float(int(dev))
            for i in range(3):
                for k in range(4):
                    out[f"TC_{s}{j}_X{k}_{i}"] = float(cr[i, k])
            out[f"TC_{s}{j}_TREF"] = t_ref
            out[f"TC_{s}{j}_TMIN"] = tmin
            out[f"TC_{s}{j}_TMAX"] = tmax
        out["TC_A_ENABLE"] = 1.0
        out["TC_G_ENABLE"] = 1.0
        return {k: out[k] for k in names}
    raise ThermalParamError(f"firmware must be one of {FIRMWARES}, not {firmware!r}")


def thermal_param_ranges(firmware: str, names: Sequence[str]) -> dict[str, tuple[float, float]]:
    """Valid range of each thermal parameter (firmware's where it states one, else the
    station's COEFFICIENT_LIMIT)."""
    out = {}
    for n in names:
        if n.endswith(("_TMIN", "_TMAX")):
            out[n] = ARDUPILOT_TEMP_RANGE if firmware == "ardupilot" else (-100.0, 200.0)
        elif n.endswith("_TREF"):
            out[n] = (-100.0, 200.0)
        elif n.endswith("_ENABLE"):
            out[n] = (0.0, 2.0) if firmware == "ardupilot" else (0.0, 1.0)
        elif n.endswith("_ID"):
            out[n] = (0.0, 2.0**31 - 1)  # int32 (temp_comp_params_accel_0.yaml: type int32)
        else:
            out[n] = (-COEFFICIENT_LIMIT, COEFFICIENT_LIMIT)
    return out


def check_thermal_params(firmware: str, params: Mapping[str, float]) -> list[str]:
    """Problems that must stop a write (empty list = fine): values out of range, and
    corrections over [TMIN, TMAX] larger than CORRECTION_LIMIT."""
    problems = []
    for n, (lo, hi) in thermal_param_ranges(firmware, list(params)).items():
        v = float(params[n])
        if not math.isfinite(v) or not lo <= v <= hi:
            problems.append(f"{n} = {v!r} is outside {lo:g}..{hi:g}")
    for imu_or_slot, sensor in _groups(firmware, params):
        temps = np.linspace(*_range(firmware, params, imu_or_slot, sensor), 41)
        corr = thermal_offset(firmware, params, imu_or_slot, sensor, temps)
        span = float(np.max(np.ptp(corr, axis=0)))
        if span > CORRECTION_LIMIT[sensor]:
            problems.append(
                f"{sensor} correction varies by {span:.3g} over the range (limit "
                f"{CORRECTION_LIMIT[sensor]:g}): the fit is implausible"
            )
    return problems


def _groups(firmware: str, params: Mapping[str, float]) -> list[tuple[int, str]]:
    out = []
    for n in params:
        if firmware == "ardupilot" and n.startswith("INS_TCAL") and n.endswith("_TMIN"):
            i = int(n[8])
            out += [(i, "accelerometer"), (i, "gyroscope")]
        if firmware == "px4" and n.startswith("TC_") and n.endswith("_TREF"):
            out.append((int(n[4]), "accelerometer" if n[3] == "A" else "gyroscope"))
    return out


def _range(firmware: str, params: Mapping[str, float], i: int, sensor: str) -> tuple[float, float]:
    if firmware == "ardupilot":
        return float(params[f"INS_TCAL{i}_TMIN"]), float(params[f"INS_TCAL{i}_TMAX"])
    s = "A" if sensor == "accelerometer" else "G"
    return float(params[f"TC_{s}{i}_TMIN"]), float(params[f"TC_{s}{i}_TMAX"])


def thermal_offset(
    firmware: str,
    params: Mapping[str, float],
    imu_or_slot: int,
    sensor: str,
    temp: np.ndarray,
    *,
    cal_temp: float | None = None,
) -> np.ndarray:
    """What the firmware subtracts from the raw reading (n, 3) at ``temp`` (n,) °C.

    ArduPilot (``imu_or_slot`` = n, 1..3): ``poly(T-35) - poly(CALTEMP-35)`` with both
    clamped to [TMIN, TMAX]; ``cal_temp``: the INS_ACCn/GYRn_CALTEMP value (None or
    -300, unset: no CALTEMP term); zero unless ENABLE = 1.
    PX4 (slot 0..2): ``X0 + X1 d + X2 d² + X3 d³``, d = clamp(T) - TREF; zero unless
    TC_A_ENABLE / TC_G_ENABLE = 1. A driver un-applies the device's thermal correction
    by adding this back to the streamed (corrected) reading before its offsets.
    """
    temp = np.asarray(temp, float)
    if firmware == "ardupilot":
        p = f"INS_TCAL{imu_or_slot}_"
        if int(params.get(p + "ENABLE", 0)) != 1:
            return np.zeros((len(temp), 3))
        tmin, tmax = float(params[p + "TMIN"]), float(params[p + "TMAX"])
        kind = "ACC" if sensor == "accelerometer" else "GYR"
        c = np.zeros((3, 4))
        for k in (1, 2, 3):
            for i, a in enumerate(AXES):
                c[i, k] = float(params.get(f"{p}{kind}{k}_{a}", 0.0)) / ARDUPILOT_SCALE_FACTOR

        def poly(tt: np.ndarray) -> np.ndarray:
            x = np.clip(tt, tmin, tmax)[:, None] - ARDUPILOT_TEMP_REFERENCE
            return x * (c[:, 1] + x * (c[:, 2] + x * c[:, 3]))

        out = poly(temp)
        if cal_temp is not None and cal_temp > ARDUPILOT_CALTEMP_UNSET:
            out = out - poly(np.array([cal_temp]))
        return out
    if firmware == "px4":
        s = "A" if sensor == "accelerometer" else "G"
        if int(params.get(f"TC_{s}_ENABLE", 0)) != 1:
            return np.zeros((len(temp), 3))
        j = imu_or_slot
        tref = float(params.get(f"TC_{s}{j}_TREF", PX4_DEFAULTS["TREF"]))
        tmin = float(params.get(f"TC_{s}{j}_TMIN", PX4_DEFAULTS["TMIN"]))
        tmax = float(params.get(f"TC_{s}{j}_TMAX", PX4_DEFAULTS["TMAX"]))
        d = np.clip(temp, tmin, tmax)[:, None] - tref
        c = np.array(
            [[float(params.get(f"TC_{s}{j}_X{k}_{i}", 0.0)) for k in range(4)] for i in range(3)]
        )
        return c[:, 0] + d * (c[:, 1] + d * (c[:, 2] + d * c[:, 3]))
    raise ThermalParamError(f"firmware must be one of {FIRMWARES}, not {firmware!r}")


def offsets_after_thermal(
    firmware: str,
    params: Mapping[str, float],
    imu_or_slot: int,
    sensor: str,
    offset_at_tcal: np.ndarray,
    t_cal: float,
) -> dict[str, Any]:
    """The multi-position offsets to write together with the thermal parameters.

    ``offset_at_tcal`` (3,): raw offset (SI, firmware sign) the multi-position fit
    measured at mean temperature ``t_cal``. ArduPilot: unchanged, with CALTEMP =
    ``t_cal``. PX4: minus the TC polynomial at ``t_cal`` (PX4 subtracts both).
    Returns ``{"offset": [3], "caltemp": t_cal or None}``.
    """
    o = np.asarray(offset_at_tcal, float)
    if firmware == "ardupilot":
        return {"offset": o.tolist(), "caltemp": float(t_cal)}
    if firmware == "px4":
        tc = thermal_offset("px4", params, imu_or_slot, sensor, np.array([t_cal]))[0]
        return {"offset": (o - tc).tolist(), "caltemp": None}
    raise ThermalParamError(f"firmware must be one of {FIRMWARES}, not {firmware!r}")


def order_statement(firmware: str) -> str:
    """Which correction the firmware applies first and what must be redone (for the review)."""
    try:
        return ORDER[firmware]
    except KeyError:
        raise ThermalParamError(f"firmware must be one of {FIRMWARES}, not {firmware!r}") from None
