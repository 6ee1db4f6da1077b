"""A VectorNav-style stream without time, 1 % of its lines corrupted: losses and the clock.

    .venv/bin/python benchmarks/bench_serial_clock.py [--seconds 150] [--rate 200]
        [--corrupt 0.01] [--seed 1]

A simulated device (drivers.simulated.device.SimulatedDevice, scripted poses)
streams ``$VNIMU`` lines without the time field at ``--rate`` Hz for
``--seconds``; its crystal runs 40 ppm slow against the host. ``--corrupt`` of
the lines are spoiled, each one way at random: a bad checksum (30 %), a torn
line that loses its end and newline (25 %), a line that loses its start
(15 %), garbage bytes before an intact line (20 %: nothing lost), or a line
lost whole, leaving no trace in the bytes (10 %). The host reads the port as
a loaded machine would (reads every 2–10 ms, 1 ms latency jitter, stalls of
50–300 ms now and then) and the bytes go through the serial reader's own
decoder (drivers.serial.reader.StreamDecoder, the code the reader process
runs) with the clock disciplined by arrival times (``clock=auto``) and without
(``clock=index``), and through the clean stream.

Figures: samples lost counted vs true, the clock error at the end (station
stamp of the last sample − its true device time, in samples), the worst clock
error over the stream, and the gyro scale / misalignment errors of the fit
(station.calibration.calibrate) on what each delivered, against the truth;
the ratio to the clean stream's errors (goal ≤ 1.2). Ends with one JSON line.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from drivers.device_string import parse_device_string  # noqa: E402
from drivers.serial import vectornav  # noqa: E402
from drivers.serial.reader import StreamDecoder  # noqa: E402
from drivers.simulated.device import OperatorConfig, SimulatedDevice  # noqa: E402

PPM = -40e-6  # device crystal against the host: 40 ppm slow


def make_stream(seconds: float, rate: float, corrupt: float, seed: int):
    """Lines, their emission times (host s) and what happened to each."""
    dev = SimulatedDevice(
        seed=seed, rate_hz=rate, operator=OperatorConfig(warmup_s=30.0, hold_s=(3.5, 4.5))
    )
    n = int(seconds * rate)
    s = dev.samples(n)
    lines = vectornav.encode(s["accel"], s["gyro"], s["temp"]).split(b"\n")[:-1]
    lines = [ln + b"\n" for ln in lines]
    rng = np.random.default_rng(seed + 100)
    fate = np.zeros(n, np.int8)  # 0 intact, 1 bad cs, 2 torn end, 3 head lost, 4 garbage, 5 gone
    hit = np.flatnonzero(rng.random(n) < corrupt)
    fate[hit] = rng.choice([1, 2, 3, 4, 5], size=hit.size, p=[0.30, 0.25, 0.15, 0.20, 0.10])
    out = []
    for i in range(n):
        ln, f = lines[i], fate[i]
        if f == 1:
            j = 10 + int(rng.integers(len(ln) - 16))
            ln = ln[:j] + bytes([ln[j] ^ 0x01]) + ln[j + 1 :]
        elif f == 2:
            ln = ln[: 5 + int(rng.integers(len(ln) - 10))]
        elif f == 3:
            ln = ln[3 + int(rng.integers(len(ln) - 12)) :]
        elif f == 4:
            junk = rng.integers(0, 256, int(rng.integers(1, 12))).astype(np.uint8)
            junk = junk[(junk != 10) & (junk != 36)].tobytes()  # no newline, no '$'
            ln = junk + ln
        elif f == 5:
            ln = b""
        out.append(ln)
    emit = np.arange(n) / rate * (1 - PPM)  # host time each line leaves the device
    return dev.intrinsics, lines, out, emit, fate


def reads(emit: np.ndarray, seed: int) -> np.ndarray:
    """Host read times of a loaded machine: 2-10 ms apart, jitter, stalls."""
    rng = np.random.default_rng(seed + 200)
    t, times = 0.0, []
    end = emit[-1] + 0.5
    while t < end:
        t += rng.uniform(0.002, 0.010) + rng.exponential(0.001)
        if rng.random() < 0.003:
            t += rng.uniform(0.05, 0.3)
        times.append(t)
    return np.asarray(times)


def run_decoder(chunks: list[bytes], emit: np.ndarray, read_t: np.ndarray, clock: str):
    spec = parse_device_string(f"serial:/dev/null?format=vectornav&rate={RATE:g}&clock={clock}")
    dec = StreamDecoder(spec)
    # bytes of line i are readable from emit[i] + 0.3 ms (the UART and the USB)
    idx = np.searchsorted(emit + 3e-4, read_t, side="right")
    # the reader joins a running stream: it drops the bytes up to the first newline
    # (here the end of the line before the first), then counts from the next line
    blocks, lo = dec.feed(b"\n", 0.0), 0
    for at, hi in zip(read_t, idx, strict=True):
        if hi > lo:
            blocks += dec.feed(b"".join(chunks[lo:hi]), float(at))
            lo = hi
    blocks += dec.flush()
    keep = [b for b in blocks if len(b)]
    t = np.concatenate([b.t[b.keep] for b in keep])
    acc = np.concatenate([b.accel[b.keep] for b in keep])
    gyr = np.concatenate([b.gyro[b.keep] for b in keep])
    lost = sum(b.lost for b in blocks)
    return t, acc, gyr, lost, dec.clock_state()


def fit_errors(t, acc, gyr, intr) -> dict[str, float]:
    from station.calibration import calibrate

    rec = calibrate(t, acc, gyr, gravity=9.80665, init_s=30.0).to_record()
    g = rec["gyroscope"]
    return {
        "gyro_scale_err": float(np.abs(np.asarray(g["scale"]) - intr.gyro_scale).max()),
        "gyro_mis_err": float(np.abs(np.asarray(g["misalignment"]) - intr.gyro_misalignment).max()),
    }


RATE = 200.0


def main() -> int:
    global RATE
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=150.0)
    ap.add_argument("--rate", type=float, default=200.0)
    ap.add_argument("--corrupt", type=float, default=0.01)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--compare-index", action="store_true", help="also without the arrival clock")
    args = ap.parse_args()
    RATE = args.rate
    intr, clean_lines, chunks, emit, fate = make_stream(
        args.seconds, args.rate, args.corrupt, args.seed
    )
    read_t = reads(emit, args.seed)
    good = np.flatnonzero((fate == 0) | (fate == 4))  # true indices of the intact samples
    true_lost = int(np.count_nonzero((fate != 0) & (fate != 4)))
    figures: dict[str, float] = {
        "rate_hz": args.rate,
        "seconds": args.seconds,
        "lines": int(fate.size),
        "corrupted": int(np.count_nonzero(fate)),
        "true_lost": true_lost,
        "lost_whole_unseen": int(np.count_nonzero(fate == 5)),
    }
    dt = 1.0 / args.rate
    clean = run_decoder(clean_lines, emit, read_t, "auto")
    errs_clean = fit_errors(clean[0], clean[1], clean[2], intr)
    figures.update({f"clean_{k}": v for k, v in errs_clean.items()})
    for clock in ("auto", "index") if args.compare_index else ("auto",):
        t, acc, gyr, lost, state = run_decoder(chunks, emit, read_t, clock)
        assert t.size == good.size, (t.size, good.size)
        # the device's own clock: sample index × its period (what a perfect station stamps)
        err = (t - good * dt) / dt  # samples
        errs = fit_errors(t, acc, gyr, intr)
        p = f"{clock}_"
        figures.update(
            {
                p + "lost_counted": int(lost),
                p + "clock_error_end_samples": float(err[-1]),
                p + "clock_error_max_samples": float(np.abs(err).max()),
                p + "inferred_lost": int(state.get("inferred_lost", 0)),
                p + "gyro_scale_err": errs["gyro_scale_err"],
                p + "gyro_mis_err": errs["gyro_mis_err"],
                p + "scale_ratio": errs["gyro_scale_err"] / errs_clean["gyro_scale_err"],
                p + "mis_ratio": errs["gyro_mis_err"] / errs_clean["gyro_mis_err"],
            }
        )
        print(
            f"clock={clock}: lost counted {lost} of {true_lost} "
            f"({state.get('inferred_lost', 0)} found by the arrival clock); clock error at the "
            f"end {err[-1]:+.2f} samples (worst {np.abs(err).max():.2f}); gyro scale error "
            f"{errs['gyro_scale_err']:.2e} ({figures[p + 'scale_ratio']:.2f}x clean), "
            f"misalignment {errs['gyro_mis_err']:.2e} ({figures[p + 'mis_ratio']:.2f}x clean)"
        )
    print(
        f"clean: gyro scale error {errs_clean['gyro_scale_err']:.2e}, misalignment "
        f"{errs_clean['gyro_mis_err']:.2e}"
    )
    print(json.dumps({"benchmark": "serial_clock", **figures}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
