"""Device strings (DESIGN section 8): ``scheme:target?key=value&...``.

Examples::

    sim:?seed=3&speed=5&rate=400
    mavlink:tcp:127.0.0.1:5760?profile=ardupilot
    can:virtual:0?protocol=dronecan&node=42
    serial:/dev/ttyUSB0?baud=921600&format=vectornav
"""

from __future__ import annotations

from dataclasses import dataclass, field
from urllib.parse import parse_qsl

from drivers.errors import DriverError

KNOWN_SCHEMES = ("sim", "mavlink", "can", "serial")


class BadDeviceString(DriverError):
    code = "bad_device_string"


@dataclass(frozen=True)
class DeviceSpec:
    """A parsed device string."""

    scheme: str
    target: str
    options: dict[str, str] = field(default_factory=dict)
    text: str = ""

    def opt(self, key: str, default: str | None = None) -> str | None:
        return self.options.get(key, default)

    def opt_float(self, key: str, default: float) -> float:
        raw = self.options.get(key)
        if raw is None:
            return default
        try:
            return float(raw)
        except ValueError:
            raise BadDeviceString(
                f"option {key}={raw!r} in {self.text!r} is not a number"
            ) from None

    def opt_int(self, key: str, default: int) -> int:
        raw = self.options.get(key)
        if raw is None:
            return default
        try:
            return int(raw)
        except ValueError:
            raise BadDeviceString(
                f"option {key}={raw!r} in {self.text!r} is not an integer"
            ) from None


def parse_device_string(text: str, *, check: bool = True) -> DeviceSpec:
    """Split a device string into scheme, target and options.

    The query string is the part after the *last* ``?`` so that targets such as
    ``tcp:127.0.0.1:5760`` or ``/dev/ttyACM0`` stay intact. With ``check`` (the
    default) every option is checked against its scheme's table
    (:mod:`drivers.options`): unknown names are refused with the valid ones,
    values with what a valid value looks like (:class:`BadDeviceString`).
    """
    if not isinstance(text, str) or not text.strip():
        raise BadDeviceString(
            "empty device string", hint="e.g. 'sim:' or 'mavlink:tcp:127.0.0.1:5760'"
        )
    text = text.strip()
    scheme, sep, rest = text.partition(":")
    if not sep or scheme not in KNOWN_SCHEMES:
        raise BadDeviceString(
            f"unknown device {text!r}",
            hint=f"a device string starts with one of {', '.join(s + ':' for s in KNOWN_SCHEMES)} "
            "or names a profile in configs/devices/",
        )
    target, _, query = rest.rpartition("?") if "?" in rest else (rest, "", "")
    pairs = parse_qsl(query, keep_blank_values=True)
    options = dict(pairs)
    if len(options) != len(pairs):
        twice = sorted({k for k, _ in pairs if sum(1 for j, _ in pairs if j == k) > 1})
        raise BadDeviceString(
            f"option {', '.join(twice)} given more than once in {text!r}",
            hint="give each option once",
        )
    if query and not pairs:
        raise BadDeviceString(
            f"cannot read the options {query!r} in {text!r}",
            hint="options are a query string: KEY=VALUE&KEY=VALUE",
        )
    if check:
        check_target(scheme, target, text)
        from drivers.options import check_options

        try:
            check_options(scheme, options, text)
        except DriverError as exc:
            raise BadDeviceString(exc.message, hint=exc.hint) from None
    return DeviceSpec(scheme=scheme, target=target, options=options, text=text)


def check_target(scheme: str, target: str, text: str) -> None:
    """The part between the scheme and the options, in the shape each scheme needs."""
    if scheme == "sim" and target:
        raise BadDeviceString(
            f"sim: takes no target ({target!r} in {text!r})", hint="e.g. sim:?seed=3"
        )
    if scheme == "mavlink":
        kind, sep, rest = target.partition(":")
        if kind in ("tcp", "tcpin", "udp", "udpin", "udpout", "udpbcast") and sep:
            host, sep2, port = rest.rpartition(":")
            if not sep2 or not host or not port.isdigit() or not 0 < int(port) < 65536:
                raise BadDeviceString(
                    f"MAVLink address {target!r} in {text!r} needs {kind}:HOST:PORT "
                    "with a port 1..65535",
                    hint="e.g. mavlink:tcp:127.0.0.1:5760 or mavlink:udpin:0.0.0.0:14550",
                )
        elif not target:
            raise BadDeviceString(
                f"no MAVLink connection in {text!r}",
                hint="e.g. mavlink:tcp:127.0.0.1:5760 or mavlink:/dev/ttyACM0?baud=115200",
            )
    if scheme == "can":
        interface, sep, channel = target.partition(":")
        if not sep or not interface or not channel:
            raise BadDeviceString(
                f"CAN device {text!r} needs INTERFACE:CHANNEL",
                hint="e.g. can:virtual:0?protocol=dronecan&node=42 or can:socketcan:can0?dbc=...",
            )
    if scheme == "serial" and not target:
        raise BadDeviceString(
            f"no port in {text!r}", hint="e.g. serial:/dev/ttyUSB0?format=vectornav"
        )
