"""Parameter values on the wire: ArduPilot's C cast and PX4's bytewise ints."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from drivers.mavlink import params as P


def f32_bits(x: float) -> bytes:
    return struct.pack("<f", x)


@pytest.mark.parametrize("value", [0, 1, -1, 2753028, 1310988, 2**31 - 1, -(2**31)])
def test_px4_int32_bytewise_round_trip(value: int) -> None:
    wire = P.encode_value(value, P.INT32, "bytewise")
    # the float carries the int's bits, not its value
    assert struct.unpack("<i", f32_bits(wire))[0] == value
    assert P.decode_value(f32_bits(wire), P.INT32, "bytewise") == value


def test_px4_bytewise_small_int_is_a_denormal_not_the_number() -> None:
    wire = P.encode_value(1310988, P.INT32, "bytewise")
    assert wire != 1310988.0
    assert 0 < abs(wire) < np.finfo(np.float32).tiny  # exponent bits 0


@pytest.mark.parametrize("ptype", [P.INT8, P.INT16, P.INT32])
def test_ardupilot_ints_are_c_cast_floats(ptype: int) -> None:
    wire = P.encode_value(20, ptype, "ccast")
    assert wire == 20.0
    assert P.decode_value(f32_bits(wire), ptype, "ccast") == 20.0


def test_ccast_decodes_the_float_not_its_bits() -> None:
    raw = f32_bits(2753028.0)
    assert P.decode_value(raw, P.INT32, "ccast") == 2753028
    assert P.decode_value(raw, P.INT32, "bytewise") != 2753028


def test_int_param_rejects_fraction_and_out_of_range() -> None:
    with pytest.raises(ValueError, match="not an integer"):
        P.encode_value(1.5, P.INT8, "ccast")
    with pytest.raises(ValueError, match="outside int8"):
        P.encode_value(200, P.INT8, "ccast")


def test_float_compare_within_float32() -> None:
    x = 0.1234567
    assert P.same_value(x, float(np.float32(x)), P.REAL32)
    assert not P.same_value(x, x + 1e-5, P.REAL32)
    assert P.same_value(3.0, 3.0000001, P.INT32)
    assert not P.same_value(3.0, 4.0, P.INT32)


def test_param_name_strips_nul_padding() -> None:
    assert P.param_name(b"INS_ACC_ID\0\0\0\0\0\0") == "INS_ACC_ID"
    assert P.param_name("CAL_ACC0_XOFF") == "CAL_ACC0_XOFF"
