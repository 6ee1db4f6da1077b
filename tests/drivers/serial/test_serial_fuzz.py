"""Parsers fuzzed with Hypothesis: torn lines and frames, corrupt bytes, garbage, any
chunking, and reconnects (a new parser picks the stream up mid-line or mid-frame).

VectorNav without time is checked exactly: every sample the device sent is counted
(torn, corrupt, head lost: each a slot), garbage is not, so each decoded sample's
counter is its true index and the sample-index clock loses nothing it could see."""

from __future__ import annotations

from itertools import pairwise

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drivers.serial import csv_format, vectornav, witmotion
from drivers.serial import station_protocol as sp
from drivers.serial.frames import Parsed

FUZZ = settings(max_examples=40, deadline=None, suppress_health_check=list(HealthCheck))
#: what happens to a line: 0 intact, 1 bad checksum, 2 torn end (newline lost too),
#: 3 head lost, 4 garbage before it (the line intact)
FATES = st.lists(st.sampled_from([0, 0, 0, 1, 2, 3, 4]), min_size=5, max_size=60)


def data(n: int, seed: int):
    rng = np.random.default_rng(seed)
    return (
        np.arange(n) * 0.005 + 1.0,
        rng.uniform(-20, 20, (n, 3)),
        rng.uniform(-4, 4, (n, 3)),
        rng.uniform(-40, 85, n),  # °C: below zero too (signed fields)
    )


def spoil(lines: list[bytes], fates: list[int], rng: np.random.Generator) -> list[bytes]:
    out = []
    for ln, f in zip(lines, fates, strict=True):
        body = ln[:-2]  # without CR LF
        if f == 1:
            j = 8 + int(rng.integers(len(body) - 12))
            ln = body[:j] + bytes([body[j] ^ 0x04]) + body[j + 1 :] + b"\r\n"
        elif f == 2:
            ln = body[: 2 + int(rng.integers(len(body) - 4))]  # the rest and the newline lost
        elif f == 3:
            ln = ln[3 + int(rng.integers(len(body) - 8)) :]
        elif f == 4:
            junk = rng.integers(0, 256, int(rng.integers(1, 10))).astype(np.uint8)
            ln = junk[(junk != 10) & (junk != 36)].tobytes() + ln
        out.append(ln)
    return out


def feed(parser, blob: bytes, cuts: list[int]) -> Parsed:
    cuts = sorted({c % (len(blob) + 1) for c in cuts} | {0, len(blob)})
    out = Parsed.concat([parser.feed(blob[a:b]) for a, b in pairwise(cuts)])
    if out.temp is None and parser.has_temp:  # nothing fed at all: no part to take it from
        out.temp = np.empty(0)
    return out


@FUZZ
@given(fates=FATES, cuts=st.lists(st.integers(0, 10**6), max_size=12), seed=st.integers(0, 99))
def test_vectornav_every_sample_sent_is_counted(fates, cuts, seed) -> None:
    n = len(fates)
    fates[-1] = 0  # a torn last line would wait for its newline forever
    for i in range(n - 1):
        # the end of a line, its newline and the start of the next lost together leave
        # what looks like one corrupt line: only the arrival clock sees the second loss
        # (drivers/serial/clock.py, tested in test_serial_clock.py)
        if fates[i] == 2 and fates[i + 1] == 3:
            fates[i + 1] = 1
    _, a, g, temp = data(n, seed)
    lines = [ln + b"\n" for ln in vectornav.encode(a, g, temp).split(b"\n")[:-1]]
    blob = b"".join(spoil(lines, fates, np.random.default_rng(seed)))
    p = feed(vectornav.VectorNavParser(time_field=False), blob, cuts)
    intact = np.flatnonzero(np.isin(fates, [0, 4]))
    assert np.array_equal(p.k, intact)  # each good sample at its true index
    assert np.allclose(p.accel, a[intact], atol=1e-5) and np.allclose(p.gyro, g[intact], atol=1e-6)
    assert np.allclose(p.temp, temp[intact], atol=0.051)  # the Temp field, 0.1 °C text
    lost = int(np.count_nonzero(np.isin(fates, [1, 2, 3])))
    assert p.malformed >= lost


@FUZZ
@given(
    fates=FATES,
    cut=st.integers(0, 10**6),
    cuts=st.lists(st.integers(0, 10**6), max_size=8),
    seed=st.integers(0, 99),
)
def test_vectornav_reconnect_mid_line(fates, cut, cuts, seed) -> None:
    """The cable goes mid-line; a new connection (new parser) starts mid-line: the torn
    ends on both sides are never decoded as samples, everything else is."""
    n = len(fates)
    fates[-1] = 0
    _, a, g, temp = data(n, seed)
    lines = [ln + b"\n" for ln in vectornav.encode(a, g, temp).split(b"\n")[:-1]]
    blob = b"".join(spoil(lines, fates, np.random.default_rng(seed)))
    cut %= len(blob) + 1
    first = feed(vectornav.VectorNavParser(time_field=False), blob[:cut], cuts)
    again = vectornav.VectorNavParser(time_field=False)
    again.resync = True
    second = feed(again, blob[cut:], cuts)
    got = np.concatenate([first.accel, second.accel])
    got_temp = np.concatenate([first.temp, second.temp])
    # every decoded sample is one the device sent intact, in order, none twice
    idx = [int(np.argmin(np.abs(a - row).sum(1))) for row in got]
    assert all(np.allclose(a[i], row, atol=1e-5) for i, row in zip(idx, got, strict=True))
    assert np.allclose(got_temp, temp[idx], atol=0.051)
    assert idx == sorted(set(idx)) and all(fates[i] in (0, 4) for i in idx)
    # at most the line torn by the cut and the one after it (a cut right at a line start
    # looks like a torn line to the new connection, which drops it) are missing
    assert len(idx) >= int(np.count_nonzero(np.isin(fates, [0, 4]))) - 2


@FUZZ
@given(
    bad=st.lists(st.integers(0, 39), max_size=10),
    cut=st.integers(0, 10**6),
    cuts=st.lists(st.integers(0, 10**6), max_size=10),
    seed=st.integers(0, 99),
)
def test_csv_torn_rows_and_reconnect(bad, cut, cuts, seed) -> None:
    t, a, g, temp = data(40, seed)
    rows = csv_format.encode(t, a, g, temp).split(b"\n")[:-1]
    for i in set(bad):  # torn: the end of the row and its newline lost
        rows[i] = rows[i][: max(1, len(rows[i]) // 2)]
    blob = b"\n".join(rows) + b"\n"
    cut %= len(blob) + 1
    parts = [feed(csv_format.CsvParser(), blob[:cut], cuts)]
    again = csv_format.CsvParser()
    again.resync = True  # as the driver's reader makes it: the connection starts mid-row
    parts.append(feed(again, blob[cut:], cuts))
    got_t = np.concatenate([p.t for p in parts])
    got_temp = np.concatenate([p.temp for p in parts])
    # only rows the device sent whole, each with its own values
    for tt, row, tc in zip(got_t, np.concatenate([p.accel for p in parts]), got_temp, strict=True):
        i = int(np.argmin(np.abs(t - tt)))
        assert abs(t[i] - tt) < 1e-9 and np.allclose(a[i], row, atol=1e-5)
        # a row torn inside its temp field may keep the first digits: still a number the
        # device sent only if whole, so a torn row must not parse at all (checked here)
        assert abs(tc - temp[i]) < 0.0051 or np.isnan(tc)
    assert np.all(np.diff(got_t) > 0)


@FUZZ
@given(
    bad=st.lists(st.integers(0, 39), max_size=10),
    cuts=st.lists(st.integers(0, 10**6), max_size=10),
    seed=st.integers(0, 99),
    where=st.integers(0, 7),
)
def test_csv_temperature_column_anywhere_with_torn_rows(bad, cuts, seed, where) -> None:
    """``temp`` named at any position: its values come out as °C whatever the position;
    a torn row is never a sample (temp in the middle is required on every row)."""
    t, a, g, temp = data(40, seed)
    cols = ["t", "ax", "ay", "az", "gx", "gy", "gz"]
    cols.insert(where, "temp")
    values = {"t": t, "temp": temp, **{c: a[:, i] for i, c in enumerate(("ax", "ay", "az"))}}
    values.update({c: g[:, i] for i, c in enumerate(("gx", "gy", "gz"))})
    table = np.column_stack([values[c] for c in cols])
    rows = [",".join(f"{v:.6f}" for v in r).encode() for r in table]
    torn = set(bad)
    for i in torn:
        rows[i] = rows[i][: max(1, len(rows[i]) // 2)]
    blob = b"\n".join([",".join(cols).encode(), *rows]) + b"\n"
    p = feed(csv_format.CsvParser(cols), blob, cuts)
    assert p.temp is not None
    for tt, tc, row in zip(p.t, p.temp, p.accel, strict=True):
        i = int(np.argmin(np.abs(t - tt)))
        assert abs(t[i] - tt) < 1e-9 and np.allclose(a[i], row, atol=1e-5)
        assert abs(tc - temp[i]) < 1e-6
    if cols[-1] != "temp":  # a row cut anywhere has too few fields: never a sample
        assert len(p) == 40 - len(torn)


@FUZZ
@given(
    flips=st.lists(st.integers(0, 10**6), max_size=12),
    cut=st.integers(0, 10**6),
    cuts=st.lists(st.integers(0, 10**6), max_size=10),
    seed=st.integers(0, 99),
)
def test_witmotion_flipped_bytes_and_reconnect(flips, cut, cuts, seed) -> None:
    t, a, g, temp = data(40, seed)
    blob = bytearray(witmotion.encode(a / 3, g / 3, temp, t))
    per = len(blob) // 40
    frames = sorted({f % 40 for f in flips})
    for f in frames:  # one byte of the frame flipped: its checksum must catch it
        blob[f * per + 2 + (f % (per - 3))] ^= 0x21
    cut %= len(blob) + 1
    parts = [feed(witmotion.WitMotionParser(), bytes(blob[:cut]), cuts)]
    parts.append(feed(witmotion.WitMotionParser(), bytes(blob[cut:]), cuts))
    got = np.concatenate([p.accel for p in parts])
    got_temp = np.concatenate([p.temp for p in parts])
    ref = a / 3
    for row, tc in zip(got, got_temp, strict=True):  # never a value the device did not send
        i = int(np.argmin(np.abs(ref - row).sum(1)))
        assert np.abs(ref[i] - row).sum() < 0.05 * 3
        assert abs(tc - temp[i]) < 0.0051  # TL/TH of the 0x51 frame, signed, 0.01 °C
    assert len(got) <= 40


@FUZZ
@given(
    name=st.from_regex(r"[A-Z][A-Z0-9_]{0,15}", fullmatch=True),
    value=st.floats(allow_nan=False, allow_infinity=False, width=32),
    cut=st.integers(0, 200),
    junk=st.binary(max_size=20),
)
def test_station_protocol_torn_and_garbled(name, value, cut, junk) -> None:
    line = sp.encode("PVAL", name, sp.format_value(value)).rstrip(b"\r\n")
    msg = sp.decode(line)
    assert msg is not None and msg.field(0) == name
    assert sp.parse_value(msg.field(1)) == np.float32(value)
    torn = line[: cut % max(len(line), 1)]
    assert sp.decode(torn) is None  # a torn reply never completes a request
    assert sp.decode(junk + b"\x00" + line[1:]) is None or junk == b""
    # replies inside a VectorNav stream, torn samples around them: routed, never decoded
    _, a, g, temp = data(4, 1)
    vn = vectornav.encode(a, g, temp).split(b"\n")
    blob = vn[0] + b"\n" + vn[1][:20] + line + b"\r\n" + vn[2] + b"\n"
    p = vectornav.VectorNavParser(time_field=False).feed(blob)
    assert [r for _, r in p.replies] == [line]
    assert list(p.k) == [0, 2]  # the torn sample before the reply is counted
