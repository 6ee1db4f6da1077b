"""The bulk stream parser, the device clock tracker and the int16 conversion."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import all as mav

from drivers.mavlink.stream import HIGHRES, ClockTracker, FrameParser, decode_imu
from drivers.units import MILLI_G

TX = mav.MAVLink(None, srcSystem=1, srcComponent=1)


def highres_frame(k: int) -> bytes:
    msg = mav.MAVLink_highres_imu_message(
        1_000_000 + 5000 * k,
        0.1 * k,
        -0.2,
        9.8,
        0.01,
        -0.02,
        0.03,
        0,
        0,
        0,
        0,
        0,
        0,
        25.0,
        0x103F,
        1,
    )
    return msg.pack(TX)


def times(msgs) -> list[int]:
    return [m.time_usec for m in msgs if m.get_type() == HIGHRES]


def feed_in_chunks(parser: FrameParser, data: bytes, cuts: list[int]) -> list:
    out, last = [], 0
    for cut in [*sorted(c % (len(data) + 1) for c in cuts), len(data)]:
        out += parser.feed(data[last:cut])
        last = max(last, cut)
    return out


def test_clean_stream_decodes_every_frame_in_bulk() -> None:
    data = b"".join(highres_frame(k) for k in range(500))
    parser = FrameParser()
    msgs = feed_in_chunks(parser, data, list(range(0, len(data), 997)))
    assert times(msgs) == [1_000_000 + 5000 * k for k in range(500)]
    assert parser.malformed == 0 and parser.garbage_bytes == 0


def test_frame_hidden_behind_a_fake_header_is_recovered() -> None:
    # a stray start marker and a length byte claim the next good frames: the parser
    # must restart one byte later instead of dropping them with the fake frame
    fake = bytes([0xFD, 0x40, 0, 0, 0, 1, 1, 0x69, 0, 0])
    data = fake + b"".join(highres_frame(k) for k in range(5)) + bytes(300)
    parser = FrameParser()
    assert times(parser.feed(data)) == [1_000_000 + 5000 * k for k in range(5)]
    assert parser.malformed >= 1


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    pieces=st.lists(st.tuples(st.binary(max_size=40), st.integers(0, 3)), min_size=1, max_size=12),
    corrupt=st.lists(
        st.tuples(st.integers(0, 11), st.integers(0, 60), st.integers(1, 255)), max_size=4
    ),
    cuts=st.lists(st.integers(0, 10_000), max_size=8),
)
def test_garbage_and_corruption_never_crash_and_good_frames_survive(pieces, corrupt, cuts) -> None:
    frames, data, expected, k = [], bytearray(), [], 0
    bad = {i for i, _, _ in corrupt}
    for i, (garbage, count) in enumerate(pieces):
        data += garbage
        for _ in range(count):
            frame = bytearray(highres_frame(k))
            if i in bad:  # flip one byte of this piece's frames
                _, pos, flip = next(c for c in corrupt if c[0] == i)
                frame[pos % len(frame)] ^= flip
            else:
                expected.append(1_000_000 + 5000 * k)
            frames.append(frame)
            data += frame
            k += 1
    data += bytes(300)  # enough trailing bytes to expose any frame claimed by garbage
    parser = FrameParser()
    got = times(feed_in_chunks(parser, bytes(data), cuts))
    # every intact frame decoded, in order; nothing decoded twice
    assert [t for t in got if t in set(expected)] == expected
    assert len(got) == len(set(got))
    if any(g for g, _ in pieces) or (bad & {i for i, (_, c) in enumerate(pieces) if c}):
        assert parser.malformed + parser.unknown >= 1


def test_clock_unwraps_ms_counter_and_counts_gaps() -> None:
    clock = ClockTracker(1e-3, 2**32)
    ticks = (2**32 - 50 + np.arange(100)) % 2**32
    ticks = np.delete(ticks, [70, 71, 72])  # three samples lost after the wrap
    t1, ev1 = clock.convert(ticks[:40])
    t2, ev2 = clock.convert(ticks[40:])
    t = np.concatenate([t1, t2])
    assert np.all(np.diff(t) > 0)
    assert t[-1] - t[0] == pytest.approx(0.099, abs=1e-9)
    assert (ev1.gaps + ev2.gaps, ev1.lost + ev2.lost) == (1, 3)
    assert ev1.reboots == ev2.reboots == 0


def test_clock_detects_reboot_and_starts_a_new_epoch() -> None:
    clock = ClockTracker(1e-6)
    before = 50_000_000 + 5000 * np.arange(20)
    after = 300_000 + 5000 * np.arange(20)
    clock.convert(before)
    t, ev = clock.convert(np.concatenate([before[-1:] + 5000, after]))
    assert ev.reboots == 1 and ev.epoch_starts == (1,)
    assert t[1] == pytest.approx(0.3)  # the device's own time after the reboot
    assert ev.gaps == 0


def test_int16_truncation_compensation_removes_half_lsb_bias() -> None:
    rng = np.random.default_rng(3)
    true = rng.uniform(-3 * 9.8, 3 * 9.8, (20000, 3))
    lsb = np.trunc(true / MILLI_G).astype(np.int64)  # the firmware's C cast
    zeros = np.zeros_like(lsb)
    msgs = [
        mav.MAVLink_scaled_imu_message(k, *a, *g, 0, 0, 0, 2500)
        for k, (a, g) in enumerate(zip(lsb.tolist(), zeros.tolist(), strict=True))
    ]
    plain = decode_imu("SCALED_IMU", msgs, compensate_truncation=False)
    fixed = decode_imu("SCALED_IMU", msgs, compensate_truncation=True)
    bias_plain = np.mean((plain.accel - true) * np.sign(true), axis=0)
    bias_fixed = np.mean((fixed.accel - true) * np.sign(true), axis=0)
    np.testing.assert_allclose(bias_plain, -0.5 * MILLI_G, atol=2e-4)  # ≈ −0.0049 m/s²
    assert np.all(np.abs(bias_fixed) < 2e-4)
    assert fixed.temp is not None and fixed.temp[0] == 25.0


def test_scaled_temperature_zero_means_not_sent() -> None:
    from pymavlink.dialects.v20 import all as mav

    from drivers.mavlink.stream import decode_imu

    msgs = [mav.MAVLink_scaled_imu2_message(k, 0, 0, 1000, 0, 0, 0, 0, 0, 0, t)
            for k, t in enumerate((2512, 0, -150))]  # fmt: skip
    temp = decode_imu("SCALED_IMU2", msgs).temp
    assert temp is not None and temp[0] == 25.12 and np.isnan(temp[1]) and temp[2] == -1.5
    none = [mav.MAVLink_scaled_imu2_message(k, 0, 0, 1000, 0, 0, 0, 0, 0, 0, 0) for k in range(3)]
    assert decode_imu("SCALED_IMU2", none).temp is None  # a firmware that sends no temperature


@settings(max_examples=80, deadline=None, suppress_health_check=list(HealthCheck))
@given(
    before=st.integers(1, 30),
    torn_at=st.integers(1, 10_000),
    away=st.integers(1, 40),
    head_cut=st.integers(0, 10_000),
    same_parser=st.booleans(),
    cuts=st.lists(st.integers(0, 10_000), max_size=8),
)
def test_torn_frame_across_a_reconnect(before, torn_at, away, head_cut, same_parser, cuts) -> None:
    """The link goes in the middle of a frame and the rest of it never comes; the vehicle
    goes on, and the next connection starts at any byte of a later frame. With a new parser
    (what the driver makes on a reconnect) or the same one (bytes of both connections in
    one buffer): the torn frame is never decoded, every whole frame is, once, in order —
    the first whole frame after the replug included."""
    frames = [highres_frame(k) for k in range(before + away + 25)]
    torn = frames[before][: 1 + torn_at % (len(frames[before]) - 1)]
    first = b"".join(frames[:before]) + torn
    after0 = before + away  # the frame the new connection starts inside
    head = frames[after0]
    cut = head_cut % len(head)
    second = head[cut:] + b"".join(frames[after0 + 1 :])
    parser = FrameParser()
    got = times(feed_in_chunks(parser, first, cuts))
    assert got == [1_000_000 + 5000 * k for k in range(before)]
    again = parser if same_parser else FrameParser()
    got2 = times(feed_in_chunks(again, second, cuts))
    whole = [1_000_000 + 5000 * k for k in range(after0 + 1, len(frames))]
    head_t = 1_000_000 + 5000 * after0
    assert [t for t in got2 if t != head_t] == whole  # the next good frame on: all of them
    assert 1_000_000 + 5000 * before not in got2  # the torn frame: never
    # a frame whose start was lost: never (unless, in one buffer, the torn bytes are the
    # very bytes it lost — the same header — so that the bytes make it whole again)
    if cut and not (same_parser and torn == head[:cut]):
        assert head_t not in got2
