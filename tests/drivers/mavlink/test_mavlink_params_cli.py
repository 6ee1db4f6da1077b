"""``station params DEVICE set`` checks the firmware's documented ranges before sending."""

from __future__ import annotations

import pytest

from drivers.mavlink import ArdupilotConvention, Px4Convention
from drivers.mavlink.param_meta import param_range
from station.cli import main


def test_documented_ranges_per_firmware() -> None:
    ap = ArdupilotConvention(1).ranges()
    assert (ap["INS_ACC2SCAL_X"].lo, ap["INS_ACC2SCAL_X"].hi) == (0.8, 1.2)
    assert ap["INS_ACC2OFFS_Z"].source == "ardupilot" and ap["INS_ACC2OFFS_Z"].hi == 3.5
    assert ap["INS_GYR2OFFS_Y"].source == "station"  # ArduPilot documents none
    assert ArdupilotConvention(1).limits()["INS_ACC2OFFS_Z"] == (-3.5, 3.5)
    px = Px4Convention(2).ranges()
    assert all(r.source == "station" for r in px.values())  # PX4 documents none
    assert set(px) == set(Px4Convention(2).param_names())
    assert param_range("INS_ACC_ID") is None  # not a calibration value
    assert "AP_InertialSensor_Params.cpp" in param_range("INS_ACCSCAL_X").describe()


def test_out_of_range_is_refused_in_one_line_and_nothing_sent(make_vehicle, capsys) -> None:
    vehicle = make_vehicle()
    device = vehicle.device_string(param_timeout=0.3, imu=0)
    old = vehicle.params["INS_ACCSCAL_X"][0]
    sets = vehicle.param_sets
    rc = main(["params", device, "set", "INS_ACCOFFS_Y=0.2", "INS_ACCSCAL_X=5.0"])
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert len(err.splitlines()) == 1, err
    assert "INS_ACCSCAL_X=5 is outside 0.8..1.2" in err and "--force" in err
    assert vehicle.param_sets == sets  # nothing sent, not even the value in range
    assert vehicle.params["INS_ACCSCAL_X"][0] == old


def test_force_writes_it_anyway(make_vehicle, capsys) -> None:
    vehicle = make_vehicle()
    device = vehicle.device_string(param_timeout=0.3, imu=0)
    assert main(["params", device, "set", "INS_ACCSCAL_X=5.0", "--force"]) == 0
    out = capsys.readouterr().out
    assert "warning (--force)" in out and "INS_ACCSCAL_X" in out
    assert vehicle.params["INS_ACCSCAL_X"][0] == 5.0  # the vehicle takes it: no check there


@pytest.mark.parametrize(
    ("flavour", "item", "ok"),
    [
        ("ardupilot", "INS_ACC3OFFS_X=-3.4", True),
        ("ardupilot", "INS_ACC3OFFS_X=-3.6", False),  # IMU 2: not streamed, still checked
        ("px4", "CAL_GYRO1_ZOFF=0.7", False),  # station sanity limit
        ("px4", "CAL_ACC0_XSCALE=1.05", True),
    ],
)
def test_each_firmware_and_imu(make_vehicle, capsys, flavour, item, ok) -> None:
    vehicle = make_vehicle(flavour=flavour)
    device = vehicle.device_string(param_timeout=0.3, imu=0)
    assert main(["params", device, "set", item]) == (0 if ok else 2)
    name, value = item.split("=")
    assert (vehicle.params[name][0] == pytest.approx(float(value))) == ok
