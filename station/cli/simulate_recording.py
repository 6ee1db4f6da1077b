"""``station simulate recording``: a simulated calibration session with known truth.

An initial still period, N poses spread over the sphere with smooth rotations
between them, white noise, optional bumps; written as CSV, an imu_tk pair or a
session recording, with the true intrinsics in a JSON file. Optional sensor
quirks (a coarse clock, jitter, dropped samples, sensors at their own native rates
held or interpolated to the common one, saturation, bias drift, a still start
shorter than declared) exercise the recording validation and the engine.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from station.errors import InputError


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "recording",
        help="write a simulated calibration recording and its truth",
        description="Simulate a calibration session (initial still period, poses over the "
        "sphere, smooth rotations, noise) through a sensor with known intrinsics, and write "
        "the recording and the truth (JSON). Real-sensor quirks: --clock-tick, --jitter, "
        "--drop, --acc-native-hz/--gyro-native-hz with --resample, --acc-range/--gyro-range, "
        "--gyro-bias-walk, --still-s.",
    )
    parser.add_argument(
        "--seed",
        type=int,
        default=0,
        metavar="N",
        help="random seed: intrinsics, poses, noise (default: %(default)s)",
    )
    parser.add_argument(
        "--output",
        "-o",
        required=True,
        metavar="REC.csv",
        help="recording to write (the accelerometer file with --format imutk)",
    )
    parser.add_argument(
        "--truth",
        metavar="TRUTH.json",
        default=None,
        help="write the true intrinsics, poses and hold times here (default: not written)",
    )
    parser.add_argument(
        "--poses",
        type=int,
        default=30,
        metavar="N",
        help="number of still poses after the initial still period (default: %(default)s)",
    )
    parser.add_argument(
        "--rate",
        type=float,
        default=100.0,
        metavar="HZ",
        help="sample rate, Hz (default: %(default)s)",
    )
    parser.add_argument(
        "--init-s",
        type=float,
        default=30.0,
        metavar="S",
        help="initial still period, s (default: %(default)s)",
    )
    parser.add_argument(
        "--hold-s",
        type=float,
        nargs=2,
        default=(3.0, 5.0),
        metavar=("MIN", "MAX"),
        help="each pose is held for a random time in [MIN, MAX] s (default: 3 5)",
    )
    parser.add_argument(
        "--units",
        choices=("si", "g", "counts"),
        default="si",
        help="raw units: si (m/s², rad/s), g (g, deg/s) or counts "
        "(16-bit ADC with a 32768 offset) (default: %(default)s)",
    )
    parser.add_argument(
        "--round", action="store_true", help="round the raw values to integers (an ADC's counts)"
    )
    parser.add_argument(
        "--bumps",
        type=int,
        default=0,
        metavar="N",
        help="poses disturbed by a short knock (default: %(default)s)",
    )
    parser.add_argument(
        "--acc-noise",
        type=float,
        default=0.01,
        metavar="STD",
        help="accelerometer white noise per sample, m/s² (default: %(default)s)",
    )
    parser.add_argument(
        "--gyro-noise",
        type=float,
        default=0.002,
        metavar="STD",
        help="gyroscope white noise per sample, rad/s (default: %(default)s)",
    )
    parser.add_argument(
        "--gravity",
        type=float,
        default=9.80665,
        metavar="G",
        help="gravity of the simulated site, m/s² (default: %(default)s)",
    )
    parser.add_argument(
        "--format",
        choices=("csv", "imutk", "imurec"),
        default=None,
        help="csv (t,ax,ay,az,gx,gy,gz,temp), imutk (two files t x y z) or "
        "imurec (session recording) (default: imurec for a .imurec output, else csv)",
    )
    parser.add_argument(
        "--gyro-output",
        metavar="GYRO_FILE",
        default=None,
        help="gyroscope file of an imu_tk pair (default: the output name "
        "with 'acc' replaced by 'gyro', or with '_gyro' added)",
    )
    parser.add_argument("--no-temp", action="store_true", help="leave out the temperature column")
    parser.add_argument(
        "--clock-tick",
        type=float,
        default=0.0,
        metavar="S",
        help="stamp times in steps of S s (a coarse device clock; 0 = exact) "
        "(default: %(default)s)",
    )
    parser.add_argument(
        "--drop",
        type=int,
        default=0,
        metavar="N",
        help="drop N isolated samples (a lossy link) (default: %(default)s)",
    )
    parser.add_argument(
        "--jitter",
        type=float,
        default=0.0,
        metavar="S",
        help="jitter each timestamp by this RMS, s (clipped at ±0.4 periods) "
        "(default: %(default)s)",
    )
    parser.add_argument(
        "--acc-native-hz",
        type=float,
        default=0.0,
        metavar="HZ",
        help="the accelerometer's own sample rate, brought to --rate by --resample "
        "(0 = --rate) (default: %(default)s)",
    )
    parser.add_argument(
        "--gyro-native-hz",
        type=float,
        default=0.0,
        metavar="HZ",
        help="the gyroscope's own sample rate (0 = --rate) (default: %(default)s)",
    )
    parser.add_argument(
        "--resample",
        choices=("hold", "linear"),
        default="hold",
        help="how native samples reach --rate: hold (repeat the latest) or linear "
        "(interpolate) (default: %(default)s)",
    )
    parser.add_argument(
        "--acc-range",
        type=float,
        default=0.0,
        metavar="RAW",
        help="clip raw accelerometer values to ±RAW (saturation; 0 = none) (default: %(default)s)",
    )
    parser.add_argument(
        "--gyro-range",
        type=float,
        default=0.0,
        metavar="RAW",
        help="clip raw gyroscope values to ±RAW (0 = none) (default: %(default)s)",
    )
    parser.add_argument(
        "--gyro-bias-walk",
        type=float,
        default=0.0,
        metavar="W",
        help="gyro bias random walk, rad/s/√s (slow drift) (default: %(default)s)",
    )
    parser.add_argument(
        "--still-s",
        type=float,
        default=None,
        metavar="S",
        help="how long the device really stays still at the start (default: --init-s); "
        "shorter simulates a session that moves before the declared still period ends",
    )
    parser.set_defaults(func=run)


def _gyro_path(acc: Path) -> Path:
    if "acc" in acc.name:
        return acc.with_name(acc.name.replace("acc", "gyro", 1))
    return acc.with_name(f"{acc.stem}_gyro{acc.suffix}")


def _check(args: argparse.Namespace) -> None:
    checks = [
        (args.poses >= 0, f"--poses {args.poses} must be 0 or more"),
        (math.isfinite(args.rate) and args.rate > 0, f"--rate {args.rate:g} must be positive, Hz"),
        (args.init_s > 0, f"--init-s {args.init_s:g} must be positive, s"),
        (0 < args.hold_s[0] <= args.hold_s[1], "--hold-s needs 0 < MIN <= MAX"),
        (args.acc_noise >= 0 and args.gyro_noise >= 0, "noise levels must be 0 or more"),
        (0 <= args.bumps <= args.poses, f"--bumps {args.bumps} must be between 0 and --poses"),
        (args.gravity > 0, "--gravity must be positive, m/s²"),
        (args.clock_tick >= 0, "--clock-tick must be 0 or more, s"),
        (args.drop >= 0, "--drop must be 0 or more"),
        (args.jitter >= 0, "--jitter must be 0 or more, s"),
        (
            args.acc_native_hz >= 0 and args.gyro_native_hz >= 0,
            "native rates must be 0 or more, Hz",
        ),
        (args.acc_range >= 0 and args.gyro_range >= 0, "ranges must be 0 or more"),
        (args.gyro_bias_walk >= 0, "--gyro-bias-walk must be 0 or more"),
        (args.still_s is None or args.still_s > 0, "--still-s must be positive, s"),
    ]
    for ok, message in checks:
        if not ok:
            raise InputError(message)


def run(args: argparse.Namespace) -> int:
    _check(args)
    import numpy as np

    from drivers.simulated.physics import RecordingConfig, simulate_recording, stream_quirks
    from station.recordings import RecordingWriter, write_csv, write_imutk_pair

    cfg = RecordingConfig(
        seed=args.seed,
        poses=args.poses,
        rate_hz=args.rate,
        hold_s=tuple(args.hold_s),
        acc_noise=args.acc_noise,
        gyro_noise=args.gyro_noise,
        units=args.units,
        gravity=args.gravity,
        bumps=args.bumps,
        init_still_s=args.still_s if args.still_s is not None else args.init_s,
        acc_native_hz=args.acc_native_hz,
        gyro_native_hz=args.gyro_native_hz,
        resample=args.resample,
        acc_range=args.acc_range,
        gyro_range=args.gyro_range,
        gyro_bias_walk=args.gyro_bias_walk,
    )
    sim = simulate_recording(cfg)
    t, accel, gyro, temp = sim.t, sim.accel, sim.gyro, sim.temp
    if args.round:
        accel, gyro = np.rint(accel), np.rint(gyro)
    if args.drop * 3 > t.shape[0]:
        raise InputError(f"--drop {args.drop} is too many for {t.shape[0]} samples")
    # link and clock quirks after rounding (as a device would stamp and lose samples)
    t, accel, gyro, temp, quirks = stream_quirks(
        t, accel, gyro, temp, seed=args.seed, rate_hz=args.rate, drop=args.drop,
        clock_tick_s=args.clock_tick, jitter_s=args.jitter,
    )  # fmt: skip
    if args.no_temp:
        temp = None

    out = Path(args.output)
    if args.format is None:
        args.format = "imurec" if out.suffix == ".imurec" else "csv"
    files = [out]
    try:
        if args.format == "csv":
            write_csv(out, t, accel, gyro, temp)
        elif args.format == "imutk":
            gyro_out = Path(args.gyro_output) if args.gyro_output else _gyro_path(out)
            write_imutk_pair(out, gyro_out, t, accel, gyro)
            files.append(gyro_out)
        else:
            meta = {"simulated": True, "seed": args.seed, "units": args.units, "rate_hz": args.rate}
            out.unlink(missing_ok=True)  # like the text formats: overwrite, never append
            with RecordingWriter(out, meta) as w:
                w.append(t, accel, gyro, temp)
        if args.truth:
            truth = sim.truth_json()
            truth["recording"] = {
                "files": [str(f) for f in files],
                "format": args.format,
                "samples": int(t.shape[0]),
                "rounded": bool(args.round),
                **quirks,
            }
            Path(args.truth).write_text(json.dumps(truth, indent=2) + "\n", encoding="utf-8")
    except OSError as exc:
        raise InputError(
            f"cannot write {exc.filename or out}: {exc.strerror or exc}",
            hint="check that the folder exists and is writable",
        ) from None
    print(
        f"wrote {' + '.join(str(f) for f in files)}: {t.shape[0]} samples, "
        f"{sim.t[-1]:.1f} s at {args.rate:g} Hz, {args.poses} poses, units {args.units}"
        + (f"; truth in {args.truth}" if args.truth else "")
    )
    return 0
