"""Torn frames across a replug, fuzzed with Hypothesis, through the reader's own decoder
(:class:`drivers.serial.reader.StreamDecoder`, the code of the reader process).

The cable goes in the middle of a line or frame: the rest of it never comes. The device
goes on (its clock running on, or restarted by the power cycle) and the next connection
picks the stream up at any byte of a later sample, with a new decoder that carries the
timeline of the old one, as the driver does on a reopen. Whatever the cut points and the
chunking: the torn sample is never decoded, no sample is decoded that the device did not
send whole, every whole sample after the first one of the new connection is decoded, and
the station's time is monotonic across the seam."""

from __future__ import annotations

from itertools import pairwise

import numpy as np
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from drivers.device_string import parse_device_string
from drivers.serial import csv_format, vectornav, witmotion
from drivers.serial.reader import Block, StreamDecoder

FUZZ = settings(max_examples=60, deadline=None, suppress_health_check=list(HealthCheck))
RATE = 200.0
DT = 1.0 / RATE
STEP = 0.05  # accel x of sample i is -5 + STEP * i: each decoded sample names its index
N = 160  # samples the device makes (before and after the unplug)


def samples(n: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    acc = rng.uniform(-9, 9, (n, 3))
    acc[:, 0] = -5.0 + STEP * np.arange(n)
    return acc, rng.uniform(-3, 3, (n, 3)), rng.uniform(10, 40, n), np.arange(n) * DT


def encode(fmt: str, acc, gyr, temp, t) -> list[bytes]:
    """One bytes object per sample, as the device sends it."""
    if fmt == "csv":
        return [csv_format.encode(t[i : i + 1], acc[i : i + 1], gyr[i : i + 1], temp[i : i + 1])
                for i in range(len(t))]  # fmt: skip
    if fmt == "witmotion":
        blob = witmotion.encode(acc / 3, gyr / 3, temp, t)
        per = len(blob) // len(t)
        return [blob[i * per : (i + 1) * per] for i in range(len(t))]
    t_us = np.round(t * 1e6).astype(np.int64) if fmt == "vectornav" else None
    lines = vectornav.encode(acc, gyr, temp, t_us).split(b"\n")[:-1]
    return [ln + b"\n" for ln in lines]


def index_of(fmt: str, accel_x: np.ndarray) -> np.ndarray:
    x = accel_x * 3 if fmt == "witmotion" else accel_x
    idx = np.rint((x + 5.0) / STEP).astype(int)
    tol = 0.02 if fmt == "witmotion" else 1e-4  # WitMotion: 16-bit counts over ±16 g
    assert np.all(np.abs(x - (-5.0 + STEP * idx)) < tol), "a value the device never sent"
    return idx


def spec_for(fmt: str) -> str:
    if fmt == "vectornav-untimed":
        return f"serial:/dev/null?format=vectornav&time_field=0&rate={RATE:g}"
    return f"serial:/dev/null?format={fmt}&rate={RATE:g}"


def run_decoder(dec: StreamDecoder, parts: list[bytes], arrival: list[float]) -> list[Block]:
    blocks: list[Block] = []
    for data, at in zip(parts, arrival, strict=True):
        blocks += dec.feed(data, at)
    return blocks + dec.flush()


def chunks(blob: bytes, cuts: list[int]) -> list[bytes]:
    edges = sorted({c % (len(blob) + 1) for c in cuts} | {0, len(blob)})
    return [blob[a:b] for a, b in pairwise(edges)]


def decoded(fmt: str, blocks: list[Block]) -> tuple[np.ndarray, np.ndarray]:
    """(sample indices, station times) of what the blocks carry, stamped samples only."""
    if not blocks:
        return np.empty(0, int), np.empty(0)
    acc = np.concatenate([b.accel for b in blocks]) if blocks else np.empty((0, 3))
    t = np.concatenate([b.t for b in blocks])
    keep = np.concatenate([b.keep for b in blocks])
    return index_of(fmt, acc[keep, 0]), t[keep]


@FUZZ
@given(
    fmt=st.sampled_from(["csv", "vectornav", "vectornav-untimed", "witmotion"]),
    before=st.integers(20, 60),
    torn_at=st.floats(0.05, 0.95),
    away=st.integers(1, 60),
    head_cut=st.floats(0.0, 0.99),
    power_cycle=st.booleans(),
    cuts=st.lists(st.integers(0, 10**6), max_size=10),
    seed=st.integers(0, 99),
)
# found by Hypothesis: the time frame of the new connection's first sample torn off, that
# sample alone in the first read, so the stream looked untimed and that sample came last
@example(fmt="witmotion", before=20, torn_at=0.5, away=1, head_cut=0.25, power_cycle=False,
         cuts=[25], seed=0)  # fmt: skip
def test_torn_frame_at_the_unplug_then_a_new_connection(
    fmt, before, torn_at, away, head_cut, power_cycle, cuts, seed
) -> None:
    wire_fmt = "vectornav" if fmt == "vectornav-untimed" else fmt
    acc, gyr, temp, t = samples(N, seed)
    after0 = before + away  # the first sample the device sends on the new connection
    t_sent = t.copy()
    if power_cycle:  # its clock starts again at 0 with the first sample after the replug
        t_sent[after0:] -= t_sent[after0]
    frames = encode(fmt if fmt != "vectornav-untimed" else "untimed", acc, gyr, temp, t_sent)
    torn = frames[before]
    first_blob = b"".join(frames[:before]) + torn[: max(1, int(len(torn) * torn_at))]
    head = frames[after0]
    second_blob = head[int(len(head) * head_cut) :] + b"".join(frames[after0 + 1 :])

    spec = parse_device_string(spec_for(fmt), check=False)
    one = StreamDecoder(spec)
    parts = chunks(first_blob, cuts)
    # arrival times as the bytes came (untimed VectorNav is stamped against them)
    ends = np.cumsum([len(p) for p in parts]) / max(len(first_blob), 1) * before * DT
    blocks = run_decoder(one, parts, [float(e) for e in ends])
    idx1, t1 = decoded(wire_fmt, blocks)
    state = next((b.timeline for b in reversed(blocks) if b.timeline is not None), None)

    two = StreamDecoder(spec, state)  # the reopened port: a new reader, the same timeline
    parts = chunks(second_blob, cuts)
    t_back = (after0 + 1) * DT + 1.0  # host time: the replug took a while
    span = (N - after0) * DT
    ends = t_back + np.cumsum([len(p) for p in parts]) / max(len(second_blob), 1) * span
    idx2, t2 = decoded(wire_fmt, run_decoder(two, parts, [float(e) for e in ends]))

    # the first connection: every sample before the torn one, in order, the torn one never
    # (a connection may have been opened mid-line: the reader drops its first line)
    assert list(idx1) in (list(range(before)), list(range(1, before)))
    # the new connection: only samples the device sent after the replug, in order, once
    assert before not in idx2 and np.all(idx2 >= after0) and np.all(np.diff(idx2) > 0)
    # all whole ones after its first (a head cut right at a sample start looks torn)
    assert set(range(after0 + 1, N)) <= set(idx2.tolist())
    # one monotonic station clock across the seam, a restarted device clock included
    both = np.concatenate([t1, t2])
    assert np.all(np.diff(both) > 0)
    if not power_cycle and fmt in ("csv", "vectornav"):  # device time: the gap is kept
        assert t2[0] - t1[-1] >= (idx2[0] - idx1[-1]) * DT - 1e-6
