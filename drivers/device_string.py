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


def parse_device_string(text: str) -> DeviceSpec:
    """Split a device string into scheme, target and options.

    The query string is the part after the *last* ``?`` so that targets such as
    ``tcp:127.0.0.1:5760`` or ``/dev/ttyACM0`` stay intact.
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
    options = dict(parse_qsl(query, keep_blank_values=True))
    return DeviceSpec(scheme=scheme, target=target, options=options, text=text)
