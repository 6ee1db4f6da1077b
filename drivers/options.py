"""The options each device-string scheme knows, and their check (DESIGN section 8).

Every device string is checked against this table when it is parsed
(:func:`drivers.device_string.parse_device_string`) and again when a driver is
built (:func:`drivers.registry.open_driver`), so that a misspelled option or a
value that is not a number is refused at the edge, in the operator's words::

    sim:?sede=3&bogus=1  →  unknown options 'sede' (did you mean 'seed'?) and
                            'bogus' in 'sim:?sede=3&bogus=1' (sim options: batch_ms, ...)
    sim:?seed=           →  option seed='' in 'sim:?seed=' must be an integer ≥ 0 (e.g. seed=3)

The table mirrors the options documented in each driver's module docstring
(drivers/sim.py, drivers/mavlink/driver.py, drivers/can/base.py,
drivers/can/dronecan_driver.py, drivers/can/dbc_driver.py,
drivers/serial/__init__.py). A driver that learns a new option must add it
here too, or device strings using it are refused.

Kinds: ``int``, ``float`` (finite), ``bool`` (1/0, true/false, yes/no, on/off),
``choice`` (one of ``choices``), ``ints`` (a comma list of integers, e.g.
``imu=0,2``), ``names`` (a comma list of parameter names), ``str`` (any text,
checked by the driver: CSV ``columns``, file paths).
"""

from __future__ import annotations

import difflib
import math
from dataclasses import dataclass

from drivers.errors import DriverError

BOOL_WORDS = {"1": True, "true": True, "yes": True, "on": True}
BOOL_WORDS.update({"0": False, "false": False, "no": False, "off": False})


class BadOption(DriverError):
    """A device-string option that is unknown or whose value cannot be used.

    Same ``code`` as :class:`drivers.device_string.BadDeviceString` (the API and
    the sessions treat both alike)."""

    code = "bad_device_string"


@dataclass(frozen=True)
class Opt:
    """One option: its kind, allowed range and a short description (for messages)."""

    kind: str
    help: str = ""
    choices: tuple[str, ...] = ()
    lo: float | None = None  # inclusive lower bound (``gt`` makes it exclusive)
    hi: float | None = None  # inclusive upper bound
    gt: bool = False
    example: str = ""

    def describe(self) -> str:
        """What a valid value looks like, e.g. ``an integer ≥ 0``."""
        if self.kind == "choice":
            return "one of " + ", ".join(self.choices)
        if self.kind == "bool":
            return "1 or 0 (true/false, yes/no)"
        if self.kind == "names":
            return "a comma-separated list of parameter names"
        if self.kind == "str":
            return "some text"
        base = {"int": "an integer", "float": "a number", "ints": "a comma list of integers"}[
            self.kind
        ]
        bounds = []
        if self.lo is not None:
            bounds.append(f"{'>' if self.gt else '≥'} {_num(self.lo)}")
        if self.hi is not None:
            bounds.append(f"≤ {_num(self.hi)}")
        if self.kind == "ints" and bounds:
            return f"{base}, each {' and '.join(bounds)}"
        return f"{base} {' and '.join(bounds)}".rstrip()


def _num(x: float) -> str:
    return str(int(x)) if float(x).is_integer() else f"{x:g}"


def _i(help: str = "", lo: float | None = None, hi: float | None = None, ex: str = "") -> Opt:
    return Opt("int", help, lo=lo, hi=hi, example=ex)


def _f(help: str = "", lo: float | None = 0.0, hi: float | None = None, gt: bool = True) -> Opt:
    return Opt("float", help, lo=lo, hi=hi, gt=gt)


def _c(help: str, *choices: str) -> Opt:
    return Opt("choice", help, choices=choices)


_BOOL = Opt("bool")
_NAMES = Opt("names", "parameter names")
_SIM_DEVICE = {  # the in-process simulated devices' own knobs (sim:, can:...&simulate=1)
    "seed": _i("the device's intrinsics, trajectory and noise", 0, ex="3"),
    "rate": _f("output rate, Hz", 0.0, 100_000.0),
    "speed": _f("device clock / wall clock", 0.0, 10_000.0),
}

_THERMAL = {  # temperature of the simulated devices (drivers/simulated/thermal.py)
    "thermal": _c("temperature profile", "ramp", "selfheat"),
    "thermal_from": _f("ramp start, °C", -100.0, 200.0, gt=False),
    "thermal_to": _f("ramp end, °C", -100.0, 200.0, gt=False),
    "thermal_rate": _f("ramp rate, °C/min", 0.0, 100.0),
    "thermal_tau": _f("self-heating time constant, s", 0.0, 1e6),
    "thermal_soak": _f("soak before the ramp, s", 0.0, 1e6, gt=False),
    "thermal_drift": _f("drift multiplier", 0.0, 1000.0, gt=False),
}

#: scheme → option name → Opt
OPTIONS: dict[str, dict[str, Opt]] = {
    "sim": {
        **_SIM_DEVICE,
        "batch_ms": _f("device time per batch, ms", 0.0, 10_000.0),
        "warmup": _f("initial still period, s", 0.0, 3600.0, gt=False),
        "hold": _f("still time per pose, s", 0.0, 3600.0),
        "move": _f("time per motion, s", 0.0, 3600.0),
        "scripted": _BOOL,
        "repeat": _i("operator repeats the previous pose N times", 0, 1000, ex="1"),
        "noise": _f("white-noise multiplier", 0.0, 1000.0, gt=False),
        "unplug_after": _f("device seconds before the cable goes", 0.0, None, gt=False),
        "refuse": _NAMES,
        "mismatch": _NAMES,
        "silent": _NAMES,
        "param_timeout": _f("s per parameter answer", 0.0, 600.0),
        "replug_s": _f("wall s the unplugged device stays away", 0.0, None, gt=False),
        "imus": _i("IMUs on the board", 1, 4, ex="3"),
        # a human-like operator following the prompts (drivers/simulated/operator.py)
        "operator": _c("who moves the device", "scripted", "human"),
        "react": _f("operator reaction time, s", 0.0, 60.0, gt=False),
        "turn_rate": _f("operator peak turn rate, °/s", 0.0, 10_000.0),
        "miss": _f("operator's miss of the target, °", 0.0, 180.0, gt=False),
        "tremor": _f("operator's hand tremor, °", 0.0, 90.0, gt=False),
        "start": _c("operator's first pose", "level", "random"),
        # a fixture holding several devices (drivers/simulated/fixture.py)
        "fixture": Opt("str", "fixture name shared by the devices it holds"),
        "mount": Opt("str", "slot rotation, quaternion w,x,y,z", example="1,0,0,0"),
        "pace": _c("fixture pace", "robot", "human"),
        "follow": _c("fixture follows", "prompt", "command"),
        "fixture_seed": _i("fixture motion seed", 0, ex="0"),
        # temperature (drivers/simulated/thermal.py)
        **_THERMAL,
        # a label the session tests give their test doubles (ignored by the sim driver)
        "fake": Opt("str", "test double label"),
    },
    "mavlink": {
        "profile": _c("autopilot", "ardupilot", "px4"),
        "imu": Opt("ints", "IMU instances", lo=0, hi=2, example="0,2"),
        "rate": _f("stream rate, Hz", 0.0, 10_000.0),
        "baud": _i("serial baud rate", 1, ex="115200"),
        "msg": _c("IMU message", "auto", "highres", "scaled", "raw"),
        "trunc": _BOOL,
        "timeout": _f("s to wait for HEARTBEAT / first IMU message", 0.0, 3600.0),
        "link_timeout": _f("s of silence before the link counts as lost", 0.0, 3600.0),
        "param_timeout": _f("s per parameter answer", 0.0, 600.0),
        "retries": _i("tries per parameter request", 1, 100, ex="3"),
        "reconnect": _i("reconnect attempts", 0, 100_000, ex="20"),
        # one per streamed IMU, in instance order (PX4 publishes no running sensor's id)
        "accel_id": Opt("ints", "PX4 accelerometer device ids", lo=0, example="1310988,1442060"),
        "gyro_id": Opt("ints", "PX4 gyroscope device ids", lo=0, example="2490380,2621452"),
    },
    "can": {
        **_SIM_DEVICE,
        "protocol": _c("CAN protocol", "dronecan", "dbc"),
        "bitrate": _i("bus bit rate", 1, 10_000_000, ex="1000000"),
        "timeout": _f("s per request", 0.0, 600.0),
        "retries": _i("tries per request", 1, 100, ex="3"),
        "offline": _f("s without frames before the node counts as unplugged", 0.0, 3600.0),
        "simulate": _BOOL,
        "node": _i("node id", 0, 127, ex="42"),
        "local": _i("the station's own node id", 1, 127, ex="127"),
        "discover": _f("s to wait for the node", 0.0, 3600.0),
        "dbc": Opt("str", "DBC file"),
        "map": Opt("str", "signal mapping TOML"),
        "status_hz": _f("simulated node's NodeStatus rate, Hz", 0.0, 1000.0),
        # the simulated node's temperature (simulate=1; drivers/simulated/can_node.py)
        **_THERMAL,
        "temp_hz": _f("simulated DroneCAN node's Temperature rate, Hz", 0.0, 1000.0, gt=False),
    },
    "serial": {
        "baud": _i("baud rate", 1, 100_000_000, ex="921600"),
        "format": _c("line format", "csv", "vectornav", "witmotion"),
        "rate": _f("the device's output rate, Hz", 0.0, 100_000.0),
        "wrap": _f("modulus of the device clock, s", 0.0, None),
        "columns": Opt("str", "CSV columns, e.g. t,ax,ay,az,gx,gy,gz,temp"),
        "t_unit": _c("CSV time unit", "s", "ms", "us"),
        "accel_unit": _c("CSV accelerometer unit", "m/s2", "m/s^2", "g", "mg"),
        "gyro_unit": _c("CSV gyroscope unit", "rad/s", "deg/s", "mrad/s"),
        "time_field": _c("VectorNav T field", "auto", "0", "1", "true", "false", "yes", "no"),
        "params": _c("parameter protocol", "auto", "station", "none"),
        "param_timeout": _f("s per parameter try", 0.0, 600.0),
        "open_timeout": _f("s to wait for the first samples", 0.0, 3600.0),
        "reader": _c("where the port is read", "process", "thread"),
        "clock": _c("clock of streams without time", "auto", "index", "arrival"),
    },
}


def check_options(scheme: str, options: dict[str, str], text: str) -> None:
    """Refuse unknown options and unusable values of ``scheme``. Raises :class:`BadOption`."""
    table = OPTIONS.get(scheme)
    if table is None:
        return
    unknown = [k for k in options if k not in table]
    if unknown:
        parts = []
        for key in unknown:
            close = difflib.get_close_matches(key, table, n=1, cutoff=0.6)
            parts.append(f"{key!r} (did you mean {close[0]!r}?)" if close else repr(key))
        which = "option" if len(parts) == 1 else "options"
        listed = parts[0] if len(parts) == 1 else ", ".join(parts[:-1]) + " and " + parts[-1]
        raise BadOption(
            f"unknown {which} {listed} in {text!r}",
            hint=f"{scheme} options: {', '.join(sorted(table))}",
        )
    for key, raw in options.items():
        _check_value(key, raw, table[key], text)


def _check_value(key: str, raw: str, opt: Opt, text: str) -> None:
    def bad() -> BadOption:
        example = f" (e.g. {key}={opt.example})" if opt.example else ""
        return BadOption(
            f"option {key}={raw!r} in {text!r} must be {opt.describe()}{example}",
            hint=f"{key}: {opt.help}" if opt.help else None,
        )

    value = raw.strip()
    if opt.kind == "str":
        return
    if opt.kind == "bool":
        if value.lower() not in BOOL_WORDS:
            raise bad()
        return
    if opt.kind == "choice":
        if value not in opt.choices:
            raise bad()
        return
    if opt.kind == "names":
        names = [n.strip() for n in value.split(",")]
        if value and not all(n and n.replace("_", "").isalnum() for n in names):
            raise bad()
        return
    items = value.split(",") if opt.kind == "ints" else [value]
    for item in items:
        try:
            x: float = int(item.strip()) if opt.kind in ("int", "ints") else float(item)
        except ValueError:
            raise bad() from None
        if not math.isfinite(x):
            raise bad()
        if opt.lo is not None and (x <= opt.lo if opt.gt else x < opt.lo):
            raise bad()
        if opt.hi is not None and x > opt.hi:
            raise bad()
