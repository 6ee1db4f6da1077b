"""The sample-index clock disciplined by arrival times (drivers/serial/clock.py) and the
reader's decoder (drivers/serial/reader.py): lines lost whole are found and inserted
where they were lost; host stalls and latency jitter are not taken for losses."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.device_string import parse_device_string
from drivers.serial import vectornav
from drivers.serial.clock import ArrivalClock
from drivers.serial.reader import StreamDecoder

RATE = 200.0
pytestmark = pytest.mark.slow  # about a minute of simulated stream through the decoder


def stream(n: int, drop: np.ndarray, seed: int, stalls: bool = True):
    """VectorNav lines without time, ``drop`` lost whole; host read times with jitter."""
    rng = np.random.default_rng(seed)
    a, g = rng.normal(0, 5, (n, 3)), rng.normal(0, 1, (n, 3))
    lines = [ln + b"\n" for ln in vectornav.encode(a, g).split(b"\n")[:-1]]
    for i in drop:
        lines[i] = b""
    emit = np.arange(n) / RATE
    reads, t = [], 0.0
    while t < emit[-1] + 1.0:
        t += rng.uniform(0.002, 0.01) + rng.exponential(0.001)
        if stalls and rng.random() < 0.005:
            t += rng.uniform(0.05, 0.3)  # the host did not read for a while
        reads.append(t)
    return lines, emit, np.asarray(reads)


def decode(lines, emit, reads, clock="auto"):
    dec = StreamDecoder(
        parse_device_string(f"serial:/dev/null?format=vectornav&rate={RATE:g}&clock={clock}")
    )
    idx = np.searchsorted(emit + 3e-4, reads, side="right")
    # the reader joins a running stream: it drops the bytes up to the first newline
    # (here the end of the line before the first), then counts from the next line
    blocks, lo = dec.feed(b"\n", 0.0), 0
    for at, hi in zip(reads, idx, strict=True):
        if hi > lo:
            blocks += dec.feed(b"".join(lines[lo:hi]), float(at))
            lo = hi
    blocks += dec.flush()
    t = np.concatenate([b.t[b.keep] for b in blocks if len(b)])
    return t, sum(b.lost for b in blocks), dec.clock_state()


def test_lines_lost_whole_are_found_where_they_were_lost() -> None:
    n = 12000  # 60 s
    rng = np.random.default_rng(4)
    # from 4 s on: the first 2 s hold the rate check (no loss is looked for there)
    drop = np.sort(rng.choice(np.arange(800, n - 400), 25, replace=False))
    lines, emit, reads = stream(n, drop, 4)
    t, lost, state = decode(lines, emit, reads)
    good = np.setdiff1d(np.arange(n), drop)
    err = (t - good / RATE) * RATE  # samples
    assert lost == 25 and state["inferred_lost"] == 25
    assert state["source"] == "sample_index+arrival"
    assert abs(err[-1]) < 0.5  # the end is exact
    assert np.abs(err).max() <= 2.0  # within a sample or two everywhere
    # without the discipline the clock falls behind by every line lost
    t_idx, lost_idx, state_idx = decode(lines, emit, reads, clock="index")
    assert state_idx["source"] == "sample_index" and lost_idx == 0
    assert (t_idx[-1] - good[-1] / RATE) * RATE < -24


def test_stalls_and_jitter_are_not_losses() -> None:
    lines, emit, reads = stream(8000, np.array([], int), 7, stalls=True)
    t, lost, state = decode(lines, emit, reads)
    assert lost == 0 and state["inferred_lost"] == 0
    assert np.allclose(np.diff(t), 1 / RATE)


def test_a_stream_faster_than_its_rate_switches_the_discipline_off() -> None:
    """A simulated device at 10x real time (or a wrong rate=): arrivals say nothing."""
    clock = ArrivalClock(RATE)
    out = []
    for i in range(400):
        k = np.arange(i * 20, (i + 1) * 20)
        out += clock.push(i * 0.01, k, None)  # 2000 samples/s at a nominal 200 Hz
    out += clock.flush()
    assert clock.mode == "index" and "at 10x the nominal 200 Hz" in clock.note
    assert clock.inferred_lost == 0
    ks = np.concatenate([k for k, _ in out])
    assert np.array_equal(ks, np.arange(8000))  # nothing held back or lost
