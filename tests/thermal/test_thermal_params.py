"""Firmware parameter mapping, ranges, the firmware's own correction, exports, plot."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.thermal_convention import (
    ARDUPILOT_SCALE_FACTOR,
    ThermalParamError,
    ardupilot_names,
    check_thermal_params,
    offsets_after_thermal,
    order_statement,
    px4_names,
    thermal_offset,
    thermal_params,
)
from station.exports import ExportError
from station.thermal_exports import (
    export_thermal,
    render_thermal_params,
    render_thermal_parm,
    render_thermal_svg,
)

IDS = {"accel": 2490378, "gyro": 2490634}


def test_ardupilot_params_reproduce_the_fit_as_the_firmware_applies_them(one_pose):
    _, _, fit = one_pose
    p = thermal_params(fit, "ardupilot", 1)
    assert list(p) == ardupilot_names(2)  # INS_TCAL2_*: instance 1 is the 2nd IMU
    assert p["INS_TCAL2_ENABLE"] == 1 and list(p)[-1] == "INS_TCAL2_ENABLE"
    assert p["INS_TCAL2_TMIN"] == pytest.approx(fit.t_min)
    temps = np.linspace(fit.t_min - 5, fit.t_max + 5, 30)
    t_cal = 22.0
    for sensor in ("accelerometer", "gyroscope"):
        fw = thermal_offset("ardupilot", p, 2, sensor, temps, cal_temp=t_cal)
        clamped = np.clip(temps, fit.t_min, fit.t_max)
        want = fit.offset(sensor, clamped) - fit.offset(sensor, np.array([t_cal]))
        np.testing.assert_allclose(fw, want, atol=1e-9)
    # the stored scaling: ACC1_X is the linear coefficient about 35 °C times 1e6
    c35, _ = fit.coefficients("accelerometer", 35.0)
    assert p["INS_TCAL2_ACC1_X"] == pytest.approx(c35[0, 1] * ARDUPILOT_SCALE_FACTOR)
    assert check_thermal_params("ardupilot", p) == []


def test_px4_params_match_the_fit_and_the_device_ids(one_pose):
    _, _, fit = one_pose
    p = thermal_params(fit, "px4", 0, IDS)
    assert list(p) == px4_names(0)
    assert p["TC_A0_ID"] == IDS["accel"] and p["TC_G0_ID"] == IDS["gyro"]
    assert p["TC_A0_TREF"] == pytest.approx(fit.t_center)
    temps = np.linspace(fit.t_min, fit.t_max, 25)
    gy = thermal_offset("px4", p, 0, "gyroscope", temps)
    np.testing.assert_allclose(gy, fit.offset("gyroscope", temps), atol=1e-9)  # X0 kept
    ac = thermal_offset("px4", p, 0, "accelerometer", temps)
    want = fit.offset("accelerometer", temps) - fit.offset(
        "accelerometer", np.array([fit.t_center])
    )
    np.testing.assert_allclose(ac, want, atol=1e-9)  # X0 = 0 at TREF
    assert [p[f"TC_A0_X0_{i}"] for i in range(3)] == [0.0, 0.0, 0.0]
    # slot by argument, ids as a pair
    p2 = thermal_params(fit, "px4", 0, (5, 6), slot=2, tref=30.0)
    assert p2["TC_A2_ID"] == 5 and p2["TC_G2_TREF"] == 30.0


def test_offsets_after_thermal_follow_each_firmwares_order(one_pose):
    _, _, fit = one_pose
    o = np.array([0.1, -0.2, 0.05])
    ap = offsets_after_thermal(
        "ardupilot", thermal_params(fit, "ardupilot", 0), 1, "accelerometer", o, 20.0
    )
    assert ap == {"offset": o.tolist(), "caltemp": 20.0}
    p = thermal_params(fit, "px4", 0, IDS)
    px = offsets_after_thermal("px4", p, 0, "accelerometer", o, 20.0)
    tc = thermal_offset("px4", p, 0, "accelerometer", np.array([20.0]))[0]
    np.testing.assert_allclose(px["offset"], o - tc)
    # PX4 then subtracts TC(T) + CAL: at t_cal the total is the measured offset again
    np.testing.assert_allclose(np.array(px["offset"]) + tc, o)
    for fw in ("ardupilot", "px4"):
        assert "first" in order_statement(fw)


def test_bad_requests_are_typed(one_pose):
    _, _, fit = one_pose
    with pytest.raises(ThermalParamError):
        thermal_params(fit, "px4", 0)  # no device ids
    with pytest.raises(ThermalParamError):
        thermal_params(fit, "betaflight", 0)
    with pytest.raises(ThermalParamError):
        thermal_params(fit, "ardupilot", 3)  # INS_TCAL4 does not exist
    with pytest.raises(ThermalParamError):
        thermal_params({"schema": "station.calibration/1"}, "ardupilot", 0)
    with pytest.raises(ThermalParamError):
        thermal_params(fit, "px4", 0, {"accel": 0, "gyro": 1})


def test_check_refuses_out_of_range_and_implausible_corrections(one_pose):
    _, _, fit = one_pose
    p = thermal_params(fit, "ardupilot", 0)
    bad = dict(p, INS_TCAL1_TMAX=95.0)
    assert any("INS_TCAL1_TMAX" in m for m in check_thermal_params("ardupilot", bad))
    huge = dict(p, INS_TCAL1_ACC1_X=5e6)  # 5 m/s² per °C
    assert any("implausible" in m for m in check_thermal_params("ardupilot", huge))


def test_disabled_correction_is_zero(one_pose):
    _, _, fit = one_pose
    p = dict(thermal_params(fit, "ardupilot", 0), INS_TCAL1_ENABLE=0.0)
    assert not thermal_offset("ardupilot", p, 1, "gyroscope", np.array([10.0, 40.0])).any()
    q = dict(thermal_params(fit, "px4", 0, IDS), TC_G_ENABLE=0.0)
    assert not thermal_offset("px4", q, 0, "gyroscope", np.array([10.0])).any()


def test_parameter_files_round_trip(one_pose):
    _, _, fit = one_pose
    rec = fit.to_record()
    p = thermal_params(fit, "ardupilot", 0)
    text = render_thermal_parm(p, record=rec)
    rows = [ln.split(",") for ln in text.splitlines() if ln and not ln.startswith("#")]
    back = {k: float(v) for k, v in rows}
    assert list(back) == list(p)
    for k in p:
        assert np.float32(back[k]) == np.float32(p[k]), k
    assert "# order:" in text
    mav = render_thermal_parm(p, mavproxy=True)
    assert all(ln[:16].rstrip() in p for ln in mav.splitlines() if ln and not ln.startswith("#"))
    q = thermal_params(fit, "px4", 0, IDS)
    qt = render_thermal_params(q, record=rec, vehicle=3)
    assert "# Vehicle-Id Component-Id Name Value Type" in qt
    body = [ln.split("\t") for ln in qt.splitlines() if ln and not ln.startswith("#")]
    assert all(len(r) == 5 and r[0] == "3" for r in body)
    types = {r[2]: r[4] for r in body}
    assert types["TC_A0_ID"] == "6" and types["TC_A_ENABLE"] == "6" and types["TC_A0_X1_0"] == "9"
    assert {r[2]: int(r[3]) for r in body if r[2].endswith("_ID")} == {
        "TC_A0_ID": IDS["accel"],
        "TC_G0_ID": IDS["gyro"],
    }
    e = export_thermal(q, "px4", record=rec, serial="DUT-1")
    assert e.filename == "DUT-1-tc.params" and e.content == render_thermal_params(q, record=rec)
    with pytest.raises(ExportError):
        export_thermal(q, "inav")


def test_svg_plot(faces):
    _, _, fit = faces
    svg = render_thermal_svg(fit.to_record(), "accelerometer")
    assert svg.startswith("<svg") and svg.rstrip().endswith("</svg>")
    assert svg.count("<polygon") == 3 and svg.count("<polyline") == 3
    import xml.etree.ElementTree as ET

    ET.fromstring(svg)  # well-formed
    with pytest.raises(ExportError):
        render_thermal_svg({"gyroscope": {}}, "gyroscope")
