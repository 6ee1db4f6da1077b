"""The station's own checksummed parameter line protocol (docs/serial-protocol.md).

Lines are ASCII, NMEA-style: ``$BODY*CS\\r\\n`` where CS is the XOR of every
byte between ``$`` and ``*`` as two upper-case hex digits. Host → device:
``PGET,NAME``, ``PSET,NAME,VALUE``, ``PSAVE``, ``PLIST``, ``PINFO``,
``PPOSE,X,Y,Z`` (simulated devices only). Device → host: ``PVAL,NAME,VALUE``,
``PACK,SAVE``, ``PACK,LIST,N``, ``PINFO,UID,FIRMWARE,NAME``,
``PERR,CODE,NAME,TEXT``.

Values travel as decimal text with 9 significant digits, enough to round-trip
the float32 a device stores.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import reduce
from operator import xor

import numpy as np

#: error codes a device may send in PERR, and what each means
ERROR_CODES = {
    "UNKNOWN": "no parameter of that name",
    "REFUSED": "the device refused the write",
    "BADCMD": "command not understood",
    "BADCS": "checksum mismatch",
    "BADVALUE": "value is not a number",
}


def checksum(body: bytes) -> int:
    """XOR of all bytes of ``body`` (the text between ``$`` and ``*``)."""
    return reduce(xor, body, 0)


def encode(*fields: str) -> bytes:
    """One protocol line from its fields, e.g. ``encode("PSET", "ACC_M11", "1.0")``."""
    body = ",".join(fields).encode("ascii")
    return b"$%s*%02X\r\n" % (body, checksum(body))


def format_value(value: float) -> str:
    """Decimal text that round-trips a float32 (9 significant digits)."""
    return f"{float(value):.9g}"


def parse_value(text: str) -> float:
    """The float32 a device holds, from its decimal text. Raises ValueError."""
    return float(np.float32(float(text)))


@dataclass(frozen=True)
class Message:
    """A decoded protocol line: ``kind`` is the first field (``PVAL``, ``PERR``, ...)."""

    kind: str
    fields: tuple[str, ...]

    def field(self, i: int, default: str = "") -> str:
        return self.fields[i] if i < len(self.fields) else default


def decode(line: bytes) -> Message | None:
    """Parse one line (with or without ``\\r\\n``); None when it is not a valid
    protocol line (bad framing, bad checksum, non-ASCII)."""
    line = line.strip()
    start = line.rfind(b"$")
    if start < 0:
        return None
    line = line[start:]
    star = line.rfind(b"*")
    if star < 2 or len(line) != star + 3:
        return None
    body = line[1:star]
    try:
        expected = int(line[star + 1 :], 16)
        text = body.decode("ascii")
    except (ValueError, UnicodeDecodeError):
        return None
    if checksum(body) != expected or not text.startswith("P"):
        return None
    parts = text.split(",")
    return Message(parts[0], tuple(parts[1:]))


def is_protocol_line(line: bytes) -> bool:
    """Cheap test used by the stream splitter: a line of this protocol starts with ``$P``."""
    return line.startswith(b"$P")
