"""Stream parsers (CSV, VectorNav, WitMotion), the parameter protocol codec and the
timeline: exact decoding, any chunking, and property tests with random and corrupted bytes."""

from __future__ import annotations

from functools import reduce
from itertools import pairwise
from operator import xor

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drivers.serial import csv_format, vectornav, witmotion
from drivers.serial import station_protocol as sp
from drivers.serial.frames import Parsed
from drivers.serial.timing import Timeline

PROPS = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def sample_data(n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    t = 12.5 + np.arange(n) * 0.0025
    accel = rng.uniform(-30, 30, (n, 3))
    gyro = rng.uniform(-5, 5, (n, 3))
    temp = rng.uniform(10, 40, n)
    return t, accel, gyro, temp


def feed_chunks(parser, data: bytes, cuts: list[int]) -> Parsed:
    cuts = sorted({c % (len(data) + 1) for c in cuts} | {0, len(data)})
    return Parsed.concat([parser.feed(data[a:b]) for a, b in pairwise(cuts)])


# -------------------------------------------------------------------- encoders/decoders
def test_vectornav_exact() -> None:
    t, a, g, temp = sample_data(50)
    data = vectornav.encode(a, g, temp, np.round(t * 1e6).astype(int))
    first = data.split(b"\r\n")[0]
    body = first[1 : first.index(b"*")]
    assert int(first[-2:], 16) == reduce(xor, body, 0)  # the XOR checksum of $..*
    p = vectornav.VectorNavParser().feed(data)
    assert len(p) == 50 and p.malformed == 0
    assert np.allclose(p.t, t) and np.allclose(p.accel, a, atol=1e-5)
    assert np.allclose(p.gyro, g, atol=1e-6) and np.allclose(p.temp, temp, atol=0.05)
    assert np.array_equal(p.k, np.arange(50))


def test_vectornav_without_time_field_counts_slots() -> None:
    _, a, g, temp = sample_data(10)
    data = bytearray(vectornav.encode(a, g, temp))
    data[150] ^= 0x01  # corrupt the second line: bad checksum
    p = vectornav.VectorNavParser().feed(bytes(data))
    assert p.malformed == 1 and len(p) == 9
    assert np.isnan(p.t).all()
    assert p.k.tolist() == [0, *range(2, 10)]  # the corrupt line keeps its slot


def test_vectornav_rejects_bad_lines() -> None:
    _, a, g, temp = sample_data(1)
    good = vectornav.encode(a, g, temp, [1000])
    body = good[1 : good.index(b"*")]
    fields = body.decode().split(",")
    bad = [
        good.replace(b"*", b"#"),  # no checksum
        b"$VNIMU,1,2,3*00\r\n",  # too few fields
        sp.encode(*body.decode().replace("VNIMU", "VNYMR").split(",")),  # other message
        sp.encode(*fields[:10], "nan", *fields[11:]),  # not finite
        sp.encode(*body.decode().replace("T1000", "1000").split(",")),  # time field shape
    ]
    parser = vectornav.VectorNavParser(time_field=True)
    p = parser.feed(b"".join(bad) + good)
    assert len(p) == 1 and p.malformed == len(bad)
    assert p.t[0] == pytest.approx(1e-3)


def test_csv_exact_units_and_header() -> None:
    t, a, g, temp = sample_data(20)
    data = b"t,ax,ay,az,gx,gy,gz,temp\n" + csv_format.encode(t, a, g, temp)
    p = csv_format.CsvParser().feed(data)
    assert len(p) == 20 and p.malformed == 0
    assert np.allclose(p.t, t, atol=1e-6) and np.allclose(p.accel, a, atol=1e-5)
    # configured columns and units: ms, g, deg/s, an ignored column, no temp
    lines = b"".join(
        b"%d,%f,%f,%f,7,%f,%f,%f\n" % (ms, *acc, *gyr)
        for ms, acc, gyr in zip([10, 20, 30], [(1, 0, 0)] * 3, [(90, 0, 0)] * 3, strict=True)
    )
    parser = csv_format.CsvParser(
        ["t", "ax", "ay", "az", "_", "gx", "gy", "gz"], "ms", "g", "deg/s"
    )
    q = parser.feed(lines)
    assert np.allclose(q.t, [0.01, 0.02, 0.03])
    assert np.allclose(q.accel[:, 0], 9.80665) and np.allclose(q.gyro[:, 0], np.pi / 2)
    assert q.temp is None


def test_csv_optional_temp_and_bad_rows() -> None:
    p = csv_format.CsvParser().feed(
        b"0.1,1,2,3,4,5,6\n0.2,1,2,3,4,5,6,21.5\n0.3,1,x,3,4,5,6\n0.4,1,2\n0.5,1,2,3,4,5,6,7,8\n0.6,1e999,2,3,4,5,6\n"
    )
    assert len(p) == 2 and p.malformed == 4
    assert np.isnan(p.temp[0]) and p.temp[1] == 21.5


def test_witmotion_scales_and_checksum() -> None:
    # +1 g on z, +250 °/s on x: raw = value / range * 32768
    frame_a = bytes([0x55, 0x51]) + np.array([0, 0, 2048, 2500], "<i2").tobytes()
    frame_a += bytes([sum(frame_a) & 0xFF])
    frame_g = bytes([0x55, 0x52]) + np.array([4096, 0, -4096, 0], "<i2").tobytes()
    frame_g += bytes([sum(frame_g) & 0xFF])
    p = witmotion.WitMotionParser().feed(frame_a + frame_g)
    assert len(p) == 1 and p.malformed == 0
    assert p.accel[0] == pytest.approx([0, 0, 9.80665])
    assert p.gyro[0] == pytest.approx(np.radians([250.0, 0, -250.0]))
    assert p.temp[0] == pytest.approx(25.0)
    broken = bytearray(frame_a + frame_g)
    broken[5] ^= 0xFF
    q = witmotion.WitMotionParser().feed(bytes(broken) + frame_a + frame_g)
    assert len(q) == 1 and q.malformed >= 1


def test_witmotion_roundtrip_with_time() -> None:
    t, a, g, temp = sample_data(40)
    a, g = a / 3, g / 2  # inside ±16 g / ±2000 °/s
    data = witmotion.encode(a, g, temp, t)
    p = witmotion.WitMotionParser().feed(data)
    assert len(p) == 40
    assert np.allclose(p.t, np.round(t * 1000) / 1000)
    assert np.allclose(p.accel, a, atol=witmotion.ACCEL_LSB)
    assert np.allclose(p.gyro, g, atol=witmotion.GYRO_LSB)


# --------------------------------------------------------------------------- properties
FORMATS = {
    "csv": (csv_format.CsvParser, lambda t, a, g, temp: csv_format.encode(t, a, g, temp)),
    "vectornav": (
        vectornav.VectorNavParser,
        lambda t, a, g, temp: vectornav.encode(a, g, temp, np.round(t * 1e6).astype(int)),
    ),
    "witmotion": (
        witmotion.WitMotionParser,
        lambda t, a, g, temp: witmotion.encode(a / 3, g / 2, temp, t),
    ),
}


@pytest.mark.parametrize("fmt", list(FORMATS))
@PROPS
@given(st.binary(max_size=2000), st.lists(st.integers(0, 4000), max_size=12))
def test_random_bytes_never_crash(fmt: str, junk: bytes, cuts: list[int]) -> None:
    parser = FORMATS[fmt][0]()
    p = feed_chunks(parser, junk, cuts)
    assert p.malformed >= 0
    assert p.accel.shape == (len(p), 3) and p.gyro.shape == (len(p), 3)
    assert np.all(np.isfinite(p.accel)) and np.all(np.isfinite(p.gyro))


@pytest.mark.parametrize("fmt", list(FORMATS))
@PROPS
@given(
    st.binary(min_size=1, max_size=300),
    st.lists(st.integers(0, 10_000), max_size=15),
    st.integers(0, 1000),
)
def test_good_frames_after_garbage_are_decoded(
    fmt: str, junk: bytes, cuts: list[int], seed: int
) -> None:
    make, encode = FORMATS[fmt]
    t, a, g, temp = sample_data(12, seed)
    good = encode(t, a, g, temp)
    # text formats resynchronise at the next line; a newline ends the junk's own line
    data = junk + (b"\n" if fmt != "witmotion" else b"") + good
    p = feed_chunks(make(), data, cuts)
    expected = a / 3 if fmt == "witmotion" else a
    # the last 11 samples always decode (the first may be eaten by a lookalike frame)
    assert len(p) >= 11
    assert np.allclose(p.accel[-11:], expected[-11:], atol=0.01)
    if len(p) > 12:
        assert p.malformed >= 0
    if junk.strip(b"\r\n") and fmt != "witmotion":
        assert p.malformed + len(p) >= 12


@pytest.mark.parametrize("fmt", ["csv", "vectornav", "witmotion"])
@PROPS
@given(st.lists(st.integers(0, 11), min_size=1, max_size=4, unique=True), st.integers(0, 99))
def test_corrupted_samples_are_counted_and_skipped(fmt: str, bad: list[int], seed: int) -> None:
    make, encode = FORMATS[fmt]
    n = 13  # the last sample is always good: it completes a binary sample cut before it
    t, a, g, temp = sample_data(n, seed)
    rng = np.random.default_rng(seed)
    chunks = []
    for i in range(n):
        piece = bytearray(encode(t[i : i + 1], a[i : i + 1], g[i : i + 1], temp[i : i + 1]))
        if i in bad:
            if fmt == "witmotion":
                pos = len(piece) - 4 - int(rng.integers(0, 6))  # inside the gyro frame's data
                piece[pos] ^= 0x10
            else:
                pos = int(rng.integers(1, len(piece) - 4))
                piece[pos : pos + 1] = b"#"
        chunks.append(bytes(piece))
    p = make().feed(b"".join(chunks))
    good = [i for i in range(n) if i not in bad]
    assert len(p) == len(good)
    assert p.malformed == len(bad)
    expected = a / 3 if fmt == "witmotion" else a
    assert np.allclose(p.accel, expected[good], atol=0.01)


# ---------------------------------------------------------------------- param protocol
@given(
    st.text(alphabet="ABCDEFGHIJKLMNOPQRSTUVWXYZ_0123456789", min_size=1, max_size=16),
    st.floats(allow_nan=False, allow_infinity=False, width=32),
)
def test_protocol_roundtrip(name: str, value: float) -> None:
    line = sp.encode("PVAL", name, sp.format_value(value))
    msg = sp.decode(line)
    assert msg is not None and msg.kind == "PVAL" and msg.fields[0] == name
    assert np.float32(float(msg.fields[1])) == np.float32(value)


@given(st.binary(max_size=80))
def test_protocol_garbage_is_rejected(junk: bytes) -> None:
    msg = sp.decode(junk)
    if msg is not None:  # only a line with a valid checksum decodes
        body = junk.strip()[junk.strip().rfind(b"$") + 1 : junk.strip().rfind(b"*")]
        assert reduce(xor, body, 0) == int(junk.strip()[-2:], 16)


def test_protocol_lines_are_routed_with_their_position() -> None:
    _, a, g, temp = sample_data(6)
    lines = vectornav.encode(a, g, temp, [0, 1000, 2000, 3000, 4000, 5000]).split(b"\r\n")
    reply = sp.encode("PVAL", "ACC_M11", "1.5")
    data = b"\r\n".join(lines[:4]) + b"\r\n" + reply + b"\r\n".join(lines[4:])
    p = vectornav.VectorNavParser().feed(data)
    assert len(p) == 6 and p.malformed == 0
    assert p.replies == [(4, reply.strip())]


# ---------------------------------------------------------------------------- timeline
def test_timeline_unwraps_and_counts_gaps_and_reboots() -> None:
    wrap = vectornav.TIME_WRAP_S
    raw = (wrap - 1.0 + np.arange(800) * 0.0025) % wrap  # crosses the 32-bit µs wrap
    tl = Timeline(400.0, wrap)
    s1 = tl.stamp(raw[:400], np.arange(400))
    s2 = tl.stamp(np.delete(raw[400:], [10, 11, 12]), np.arange(397))
    t = np.concatenate([s1.t, s2.t])
    assert np.all(np.diff(t) > 0)
    assert t[-1] - t[0] == pytest.approx(799 * 0.0025)
    assert (s1.gaps, s2.gaps, s2.lost, s2.reboots) == (0, 1, 3, 0)
    s3 = tl.stamp(np.array([0.5, 0.5025]), np.array([0, 1]))  # the device restarted
    assert s3.reboots == 1 and s3.t[0] == pytest.approx(t[-1] + 0.0025)


def test_timeline_counter_mode_and_learned_rate() -> None:
    tl = Timeline(200.0)
    s = tl.stamp(np.full(4, np.nan), np.array([0, 1, 2, 5]))
    assert np.allclose(s.t, [0, 0.005, 0.01, 0.025]) and s.gaps == 1 and s.lost == 2
    learn = Timeline(None)
    s = learn.stamp(np.arange(30) * 0.01, np.arange(30))
    assert learn.dt == pytest.approx(0.01) and s.gaps == 0
    assert learn.stamp(np.array([0.35]), np.array([30])).lost == 5
    none = Timeline(None).stamp(np.full(3, np.nan), np.arange(3))
    assert not none.keep.any()  # no rate, no time: nothing is stamped by guesswork


@PROPS
@given(st.binary(max_size=300), st.lists(st.integers(0, 10_000), max_size=15))
def test_vectornav_resyncs_at_dollar_without_newline(junk: bytes, cuts: list[int]) -> None:
    t, a, g, temp = sample_data(12)
    good = vectornav.encode(a, g, temp, np.round(t * 1e6).astype(int))
    p = feed_chunks(vectornav.VectorNavParser(), junk + good, cuts)
    assert len(p) == 12
    assert np.allclose(p.accel, a, atol=1e-5)
