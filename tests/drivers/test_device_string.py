"""Device strings (DESIGN section 8)."""

from __future__ import annotations

import pytest

from drivers.device_string import BadDeviceString, parse_device_string
from drivers.registry import driver_class, open_driver


@pytest.mark.parametrize(
    ("text", "scheme", "target", "options"),
    [
        ("sim:", "sim", "", {}),
        ("sim:?seed=3&speed=5&rate=400", "sim", "", {"seed": "3", "speed": "5", "rate": "400"}),
        (
            "mavlink:tcp:127.0.0.1:5760?profile=ardupilot",
            "mavlink",
            "tcp:127.0.0.1:5760",
            {"profile": "ardupilot"},
        ),
        ("mavlink:/dev/ttyACM0?baud=115200", "mavlink", "/dev/ttyACM0", {"baud": "115200"}),
        (
            "can:virtual:0?protocol=dronecan&node=42",
            "can",
            "virtual:0",
            {"protocol": "dronecan", "node": "42"},
        ),
        (
            "serial:/dev/ttyUSB0?baud=921600&format=vectornav",
            "serial",
            "/dev/ttyUSB0",
            {"baud": "921600", "format": "vectornav"},
        ),
        ("serial:/dev/ttyUSB0", "serial", "/dev/ttyUSB0", {}),
        (
            "  serial:/tmp/x?columns=t,ax,ay,az,gx,gy,gz  ",
            "serial",
            "/tmp/x",
            {"columns": "t,ax,ay,az,gx,gy,gz"},
        ),
    ],
)
def test_parse(text: str, scheme: str, target: str, options: dict[str, str]) -> None:
    spec = parse_device_string(text)
    assert (spec.scheme, spec.target, spec.options) == (scheme, target, options)
    assert spec.text == text.strip()


@pytest.mark.parametrize("text", ["", "   ", "nosuch:thing", "ardupilot", "/dev/ttyUSB0"])
def test_bad_strings_are_typed(text: str) -> None:
    with pytest.raises(BadDeviceString) as err:
        parse_device_string(text)
    assert err.value.hint  # tells the operator what a device string looks like


def test_typed_options() -> None:
    spec = parse_device_string("sim:?rate=400&seed=x")
    assert spec.opt_float("rate", 1.0) == 400.0
    assert spec.opt_float("speed", 2.5) == 2.5
    with pytest.raises(BadDeviceString, match="seed"):
        spec.opt_int("seed", 0)


def test_registry_maps_my_schemes() -> None:
    from drivers.serial import SerialDriver
    from drivers.sim import SimDriver

    assert driver_class("sim") is SimDriver
    assert driver_class("serial") is SerialDriver
    assert isinstance(open_driver("sim:?seed=2"), SimDriver)


@pytest.mark.parametrize(
    "text",
    [
        "sim:?rate=-5",
        "sim:?speed=0",
        "serial:",
        "serial:/dev/null?format=nmea",
        "serial:/dev/null?params=maybe",
        "serial:/dev/null?format=witmotion&params=station",
        "serial:/dev/null?format=csv&columns=t,ax,ay",
        "serial:/dev/null?format=csv&accel_unit=furlong",
    ],
)
def test_bad_options_fail_when_built(text: str) -> None:
    from drivers.errors import DriverError

    with pytest.raises(DriverError):
        open_driver(text)
