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
    spec = parse_device_string("sim:?rate=400&seed=x", check=False)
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


@pytest.mark.parametrize(
    ("text", "words"),
    [
        ("sim:?sede=3&bogus=1", ["unknown options 'sede' (did you mean 'seed'?)", "'bogus'"]),
        ("sim:?seed=", ["seed=''", "must be an integer ≥ 0", "e.g. seed=3"]),
        ("sim:?seed=3.5", ["must be an integer"]),
        ("sim:?rate=fast", ["rate='fast'", "must be a number > 0"]),
        ("sim:?speed=nan", ["speed='nan'"]),
        ("sim:?scripted=maybe", ["scripted='maybe'", "1 or 0"]),
        ("sim:?seed=1&seed=2", ["seed given more than once"]),
        ("sim:/dev/x", ["takes no target"]),
        ("mavlink:tcp:127.0.0.1:x", ["tcp:HOST:PORT"]),
        ("mavlink:udpin:0.0.0.0:70000", ["port 1..65535"]),
        ("mavlink:tcp:127.0.0.1:5760?imu=0,7", ["imu='0,7'", "≤ 2"]),
        ("mavlink:tcp:127.0.0.1:5760?profile=inav", ["one of ardupilot, px4"]),
        ("can:virtual?node=1", ["INTERFACE:CHANNEL"]),
        ("can:virtual:0?node=300", ["node='300'", "≤ 127"]),
        ("serial:/dev/ttyUSB0?fromat=csv", ["(did you mean 'format'?)"]),
        ("serial:/dev/ttyUSB0?baud=", ["baud=''", "e.g. baud=921600"]),
    ],
)
def test_bad_options_are_refused_when_parsed(text: str, words: list[str]) -> None:
    with pytest.raises(BadDeviceString) as err:
        parse_device_string(text)
    text_out = str(err.value)
    for w in words:
        assert w in text_out
    assert "invalid literal" not in text_out and "could not convert" not in text_out


def test_unknown_option_lists_the_valid_ones() -> None:
    with pytest.raises(BadDeviceString) as err:
        parse_device_string("serial:/dev/ttyUSB0?bogus=1")
    from drivers.options import OPTIONS

    for name in OPTIONS["serial"]:
        assert name in err.value.hint


def test_open_driver_checks_a_hand_built_spec() -> None:
    from drivers.device_string import DeviceSpec

    with pytest.raises(BadDeviceString, match="did you mean 'seed'"):
        open_driver(DeviceSpec("sim", "", {"sede": "3"}, "sim:?sede=3"))


@pytest.mark.parametrize(
    "text",
    [
        "mavlink:tcp:127.0.0.1:5760?profile=ardupilot&imu=0,2&reconnect=20&link_timeout=3",
        "mavlink:udpin:0.0.0.0:14550?msg=highres&trunc=0",
        "mavlink:/dev/ttyACM0?baud=115200&accel_id=1310988",
        "can:virtual:0?protocol=dronecan&node=42&simulate=1&rate=200&seed=2&speed=4",
        "can:socketcan:can0?dbc=configs/can/imu.dbc&map=configs/can/imu.toml&bitrate=500000",
        "serial:/dev/ttyUSB0?baud=921600&format=csv&columns=t,ax,ay,az,gx,gy,gz"
        "&t_unit=ms&accel_unit=g&gyro_unit=deg/s&wrap=65.536&params=none",
        "serial:/dev/ttyUSB0?format=vectornav&rate=200&time_field=0&clock=arrival&reader=thread",
        "sim:?seed=3&speed=5&rate=400&warmup=0&hold=5&move=2&noise=0&scripted=0&repeat=1"
        "&unplug_after=120&refuse=ACC_OFF_X,GYR_M11&mismatch=ACC_M22&silent=ACC_M33&batch_ms=5",
    ],
)
def test_documented_options_are_accepted(text: str) -> None:
    parse_device_string(text)


def test_every_configured_device_string_parses() -> None:
    import tomllib
    from pathlib import Path

    root = Path(__file__).resolve().parents[2] / "configs" / "devices"
    texts = [tomllib.loads(p.read_text())["device"] for p in sorted(root.glob("*.toml"))]
    assert texts
    for text in texts:
        parse_device_string(text)
