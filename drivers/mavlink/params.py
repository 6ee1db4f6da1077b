"""MAVLink parameter values on the wire.

PARAM_VALUE / PARAM_SET carry every value in a float32 field plus a type tag.
Integer parameters are encoded in one of two ways:

* ArduPilot: a C cast, ``(float)int_value`` (exact up to 2^24).
* PX4: bytewise, the int32's bits stored in the float's 4 bytes
  (``MAV_PARAM_TYPE_INT32`` with, e.g., 1310988 arriving as a denormal float).

Decoding PX4 ints reads the raw payload bytes, never the float pymavlink made
of them (a float → double → float trip could alter NaN bit patterns).
"""

from __future__ import annotations

import struct
from typing import Literal

import numpy as np

Encoding = Literal["ccast", "bytewise"]

# MAV_PARAM_TYPE
UINT8, INT8, UINT16, INT16, UINT32, INT32, UINT64, INT64, REAL32, REAL64 = range(1, 11)
INT_TYPES = frozenset({UINT8, INT8, UINT16, INT16, UINT32, INT32})
_RANGES = {
    UINT8: (0, 2**8 - 1),
    INT8: (-(2**7), 2**7 - 1),
    UINT16: (0, 2**16 - 1),
    INT16: (-(2**15), 2**15 - 1),
    UINT32: (0, 2**32 - 1),
    INT32: (-(2**31), 2**31 - 1),
}
TYPE_NAMES = {
    UINT8: "uint8",
    INT8: "int8",
    UINT16: "uint16",
    INT16: "int16",
    UINT32: "uint32",
    INT32: "int32",
    REAL32: "float",
}

_F32 = struct.Struct("<f")
_I32 = struct.Struct("<i")
_U32 = struct.Struct("<I")


def payload(msg: object) -> bytes:
    """The payload bytes of a decoded pymavlink message (header, CRC and signature cut)."""
    buf = bytes(msg.get_msgbuf())  # type: ignore[attr-defined]
    if buf[0] == 0xFD:
        signed = 13 if buf[2] & 0x01 else 0
        return buf[10 : len(buf) - 2 - signed]
    return buf[6:-2]


def value_bytes(msg: object) -> bytes:
    """The 4 raw bytes of ``param_value`` (first field of PARAM_VALUE and PARAM_SET)."""
    return payload(msg)[:4].ljust(4, b"\0")


def decode_value(raw4: bytes, param_type: int, encoding: Encoding) -> float:
    """4 wire bytes + type → the parameter's value (ints returned as exact floats)."""
    if param_type in INT_TYPES and encoding == "bytewise":
        if param_type == UINT32:
            return float(_U32.unpack(raw4)[0])
        value = _I32.unpack(raw4)[0]
        if param_type in (UINT8, UINT16):
            value &= 0xFF if param_type == UINT8 else 0xFFFF
        elif param_type == INT8:
            value = ((value & 0xFF) ^ 0x80) - 0x80
        elif param_type == INT16:
            value = ((value & 0xFFFF) ^ 0x8000) - 0x8000
        return float(value)
    value = _F32.unpack(raw4)[0]
    if param_type in INT_TYPES:
        return float(round(value))
    return float(value)


def encode_value(value: float, param_type: int, encoding: Encoding) -> float:
    """The float to put in PARAM_SET/PARAM_VALUE's ``param_value`` for ``value``.

    Raises ValueError for an integer parameter given a non-integer or
    out-of-range value, or an int whose bit pattern a float cannot carry.
    """
    if param_type not in INT_TYPES:
        return float(np.float32(value))
    as_int = round(float(value))
    if abs(as_int - float(value)) > 1e-6:
        raise ValueError(f"{value!r} is not an integer ({TYPE_NAMES.get(param_type, param_type)})")
    lo, hi = _RANGES[param_type]
    if not lo <= as_int <= hi:
        raise ValueError(f"{as_int} is outside {TYPE_NAMES[param_type]} range [{lo}, {hi}]")
    if encoding == "ccast":
        return float(as_int)
    bits = _U32.pack(as_int & 0xFFFFFFFF)
    out = _F32.unpack(bits)[0]
    if _F32.pack(out) != bits:  # a signalling-NaN pattern: Python floats quiet it
        raise ValueError(f"int {as_int} cannot be sent bytewise through a Python float")
    return out


def same_value(a: float, b: float, param_type: int) -> bool:
    """Equal as stored: ints exactly, floats within one float32 step."""
    if param_type in INT_TYPES:
        return round(a) == round(b)
    fa, fb = np.float32(a), np.float32(b)
    if not (np.isfinite(fa) and np.isfinite(fb)):
        return bool(fa == fb)
    return bool(abs(float(fa) - float(fb)) <= float(np.spacing(max(abs(fa), abs(fb)))))


def param_name(raw: str | bytes) -> str:
    """PARAM_VALUE's param_id as text (NUL-padded, up to 16 chars)."""
    if isinstance(raw, (bytes, bytearray)):
        raw = bytes(raw).split(b"\0", 1)[0].decode("ascii", "replace")
    return raw.split("\0", 1)[0]
