"""``station calibrate ACC_FILE [GYRO_FILE]``: fit a recording offline, print and write the record.

One file: a CSV (``t,ax,ay,az,gx,gy,gz[,temp]``; also tab- or
whitespace-separated, or without a time column given ``--rate``) or a session
recording (``.imurec``); two files: an imu_tk pair (accelerometer, gyroscope).
Progress goes to stderr, the summary (or with ``--json`` the record) to stdout.

Exit codes (station.cli): 0 success; 2 bad input or a refused fit (one line on
stderr); 3 the fit ran but the record has error-level quality flags — it is
then not written to ``--output`` unless ``--accept-flags`` is given.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Any

from station.errors import InputError, StationError

DEFAULT_GRAVITY = 9.80665
GRAVITY_RANGE = (9.70, 9.90)  # m/s²: Earth's surface spans about 9.76–9.84
PROGRESS_MIN_SAMPLES = 500_000  # show progress on recordings at least this long
PROGRESS_MIN_BYTES = 50e6  # ... and on reading files at least this large


DEFAULT_INIT_S = 30.0
GYRO_BIAS_CHOICES = ("pooled", "interpolated", "auto")  # FitOptions.gyro_bias


def _env_gravity() -> float | None:
    """STATION_GRAVITY, m/s², or None when unset; InputError when not a number."""
    text = os.environ.get("STATION_GRAVITY")
    if not text:
        return None
    try:
        return float(text)
    except ValueError:
        raise InputError(f"STATION_GRAVITY={text!r} is not a number (m/s²)") from None


def _metadata_number(metadata: dict[str, Any], key: str) -> float | None:
    value = metadata.get(key)
    return float(value) if isinstance(value, (int, float)) and math.isfinite(value) else None


def _check_gravity(g: float, origin: str) -> None:
    lo, hi = GRAVITY_RANGE
    if not (math.isfinite(g) and lo <= g <= hi):
        raise InputError(
            f"{origin} {g:g} is not a local gravity in m/s²",
            hint=f"give the local value, {lo}–{hi} m/s² (standard: {DEFAULT_GRAVITY})",
        )


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "calibrate",
        help="fit the IMU model to a recording and write the calibration record",
        description="Fit Tedaldi's multi-position model (accelerometer and gyroscope "
        "misalignment, scale and bias) to a recording: an initial still period, then "
        "still poses with rotations between them. Prints a summary and writes the "
        "calibration record (JSON). When the poses cannot determine a parameter group "
        "(e.g. misalignment from six face-on poses) the largest model they do determine "
        "is fitted and the summary and record say which parameters were held.",
        epilog="exit codes:\n"
        "  0  success (warnings may have been printed)\n"
        "  2  bad arguments or input, or a refused fit (one line on stderr with the reason\n"
        "     and what to do, e.g. which poses to add)\n"
        "  3  the fit ran but the record has error-level quality flags: the record is not\n"
        "     written to --output (give --accept-flags to write it anyway and exit 0)\n"
        "  130 interrupted",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "acc_file",
        metavar="ACC_FILE",
        help="CSV recording (header t,ax,ay,az,gx,gy,gz[,temp]; t in s; commas, tabs or "
        "spaces; no t column with --rate), a session recording (.imurec), or the "
        "accelerometer file of an imu_tk pair",
    )
    parser.add_argument(
        "gyro_file",
        metavar="GYRO_FILE",
        nargs="?",
        help="the gyroscope file of an imu_tk pair (whitespace-separated t x y z)",
    )
    parser.add_argument(
        "--gravity",
        type=float,
        default=None,
        metavar="G",
        help="local gravity, m/s² (default: a session recording's own value, else "
        f"STATION_GRAVITY, else standard gravity {DEFAULT_GRAVITY})",
    )
    parser.add_argument(
        "--init-s",
        type=float,
        default=None,
        metavar="S",
        help="length of the initial still period at the start of the recording, s "
        f"(default: a session recording's own value, else {DEFAULT_INIT_S:g})",
    )
    parser.add_argument(
        "--output",
        "-o",
        metavar="OUT.json",
        default=None,
        help="write the calibration record (JSON) to this file (default: not written)",
    )
    parser.add_argument(
        "--accel-model",
        choices=("full", "scale_bias"),
        default="full",
        help="accelerometer model: full (misalignment, scale, bias) or scale_bias "
        "(misalignment fixed at 0) (default: %(default)s)",
    )
    parser.add_argument(
        "--gyro-model",
        choices=("full", "scale_bias", "bias"),
        default="full",
        help="gyroscope model: full, scale_bias, or bias (T = I, scale from the units) "
        "(default: %(default)s)",
    )
    parser.add_argument(
        "--gyro-bias",
        choices=GYRO_BIAS_CHOICES,
        default="pooled",
        help="gyroscope bias over the session: pooled (one constant bias, measured by "
        "all still poses together), interpolated (the bias may drift: during each "
        "motion it is linear in time between the biases measured at the still poses "
        "before and after it, so the drift does not leak into misalignment and scale; "
        "the record's gyroscope bias is then the initial still period's and "
        "gyroscope.bias_series holds every pose's), or auto (pooled, refitted as "
        "interpolated when the gyro_bias_drift flag is raised) (default: %(default)s)",
    )
    parser.add_argument(
        "--rate",
        type=float,
        default=None,
        metavar="HZ",
        help="sample rate, Hz, of a recording without a time column (required then; the "
        "samples are taken as evenly spaced)",
    )
    parser.add_argument(
        "--accept-flags",
        action="store_true",
        help="write the record and exit 0 even when it has error-level quality flags "
        "(default: such a record is not written and the exit code is 3)",
    )
    parser.add_argument(
        "--json",
        action="store_true",
        help="print the record (JSON) on stdout instead of the summary",
    )
    parser.add_argument(
        "--quiet", "-q", action="store_true", help="no summary and no progress (errors only)"
    )
    parser.add_argument(
        "--time-unit",
        choices=("s", "ms", "us", "ns"),
        default="s",
        help="unit of the file's timestamps (default: %(default)s; Unix epoch "
        "milliseconds/microseconds/nanoseconds are recognised and converted, with a "
        "warning, and a column named time_ms, t_us, ... says its own unit)",
    )
    parser.add_argument(
        "--long-gap",
        choices=("refuse", "longest"),
        default="refuse",
        help="a gap in the timestamps longer than --max-bridge samples: refuse the "
        "recording, or keep its longest gap-free part (default: %(default)s)",
    )
    parser.add_argument(
        "--max-bridge",
        type=int,
        default=10,
        metavar="N",
        help="longest run of dropped samples bridged by linear interpolation, in samples "
        "(default: %(default)s)",
    )
    parser.add_argument(
        "--max-invalid",
        type=float,
        default=0.01,
        metavar="FRACTION",
        help="share of rows with NaN/inf values that may be dropped, 0–1; more is refused "
        "(default: %(default)s)",
    )
    parser.set_defaults(func=run)


class _Progress:
    """Stage progress on stderr: a rewritten line on a terminal, else a line per stage."""

    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled
        self.tty = sys.stderr.isatty()
        self.stage: str | None = None
        self.shown = -1

    def __call__(self, stage: str, fraction: float) -> None:
        if not self.enabled:
            return
        pct = int(max(0.0, min(1.0, float(fraction))) * 100)
        if self.tty:
            if stage != self.stage or pct != self.shown:
                sys.stderr.write(f"\rstation calibrate: {stage} {pct:3d}%\x1b[K")
                sys.stderr.flush()
        elif stage != self.stage:
            sys.stderr.write(f"station calibrate: {stage}…\n")
            sys.stderr.flush()
        self.stage, self.shown = stage, pct

    def done(self) -> None:
        if self.enabled and self.tty and self.stage is not None:
            sys.stderr.write("\r\x1b[K")
            sys.stderr.flush()


def _jsonable(obj: Any) -> Any:
    """Numpy scalars/arrays → Python; NaN/inf → None (strict JSON)."""
    import numpy as np

    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        return _jsonable(obj.item())
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def _write_record(path: str, record: dict[str, Any]) -> None:
    """Write atomically: a crash never leaves half a record."""
    out = Path(path)
    text = json.dumps(record, indent=2, allow_nan=False) + "\n"
    tmp = out.with_name(f".{out.name}.tmp")
    try:
        tmp.write_text(text, encoding="utf-8")
        os.replace(tmp, out)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise InputError(
            f"cannot write the record to {out}: {exc.strerror or exc}",
            hint="check that the folder exists and is writable",
        ) from None


def _gyro_bias_line(record: dict[str, Any]) -> str | None:
    """One summary line on the interpolated gyro bias (None with the pooled one)."""
    gyro = record.get("gyroscope") or {}
    if gyro.get("bias_model") != "interpolated":
        return None
    poses = len((gyro.get("bias_series") or {}).get("bias") or [])
    drift = gyro.get("bias_drift_range") or []
    chosen = " (auto: drift seen)" if gyro.get("bias_model_requested") == "auto" else ""
    rng = ", ".join(f"{x:.4g}" for x in drift)
    return (
        f"Gyro bias interpolated between {poses} still poses{chosen}; drift range "
        f"(max − min, raw units) x/y/z: {rng}; bias shown is the initial still period's"
    )


def _check_args(args: argparse.Namespace) -> None:
    env = _env_gravity()
    if args.gravity is not None:
        _check_gravity(args.gravity, "--gravity")
    elif env is not None:
        _check_gravity(env, "STATION_GRAVITY")
    if args.init_s is not None and not (math.isfinite(args.init_s) and args.init_s > 0):
        raise InputError(f"--init-s {args.init_s:g} must be a positive number of seconds")
    if args.rate is not None and not (math.isfinite(args.rate) and args.rate > 0):
        raise InputError(f"--rate {args.rate:g} must be a positive number of Hz")
    if args.max_bridge < 0:
        raise InputError(f"--max-bridge {args.max_bridge} must be 0 or more samples")
    if not (0 <= args.max_invalid <= 1):
        raise InputError(f"--max-invalid {args.max_invalid:g} must be a share between 0 and 1")
    if args.output:
        folder = Path(args.output).resolve().parent
        if not folder.is_dir():  # fail before a long fit, not after
            raise InputError(
                f"cannot write the record to {args.output}: folder {folder} does not exist"
            )
        if Path(args.output).is_dir():
            raise InputError(f"--output {args.output} is a folder; give a file name")
        inputs = [Path(f).resolve() for f in (args.acc_file, args.gyro_file) if f]
        if Path(args.output).resolve() in inputs:
            raise InputError(f"--output {args.output} would overwrite the recording")


def run(args: argparse.Namespace) -> int:
    _check_args(args)
    from station.recordings import ValidationPolicy, load_recording

    started = time.perf_counter()
    policy = ValidationPolicy(
        max_invalid_fraction=args.max_invalid,
        max_bridge_samples=args.max_bridge,
        long_gap=args.long_gap,
    )
    source = (args.acc_file, args.gyro_file) if args.gyro_file else args.acc_file
    files = [args.acc_file] + ([args.gyro_file] if args.gyro_file else [])
    big = sum(Path(f).stat().st_size for f in files if Path(f).is_file()) > PROGRESS_MIN_BYTES
    show = not args.quiet
    reading = _Progress(show and big)
    reading("read", 0.0)
    try:
        rec = load_recording(
            source, policy=policy, time_unit=args.time_unit, progress=reading, rate_hz=args.rate
        )
    finally:
        reading.done()
    t_read = time.perf_counter() - started

    # defaults: what the session that wrote the recording used, else the station's
    gravity = args.gravity
    if gravity is None:
        gravity = _metadata_number(rec.metadata, "gravity")
        if gravity is not None:
            _check_gravity(gravity, "the recording's gravity")
        else:
            gravity = _env_gravity() or DEFAULT_GRAVITY
    init_s = args.init_s
    if init_s is None:
        init_s = _metadata_number(rec.metadata, "init_s")
        if init_s is None or init_s <= 0:
            init_s = DEFAULT_INIT_S
    if init_s >= rec.duration_s:
        raise InputError(
            f"--init-s {init_s:g} s is not shorter than the recording ({rec.duration_s:.3g} s)",
            hint="the recording needs the initial still period followed by poses",
        )
    from station.calibration import FitOptions, calibrate
    from station.calibration.errors import CalibrationError
    from station.record_summary import format_summary

    progress = _Progress(show and len(rec) >= PROGRESS_MIN_SAMPLES)
    try:
        result = calibrate(
            rec.t,
            rec.accel,
            rec.gyro,
            gravity=gravity,
            init_s=init_s,
            options=FitOptions(
                accel_model=args.accel_model,
                gyro_model=args.gyro_model,
                gyro_bias=args.gyro_bias,
            ),
            progress=progress,
        )
        record = dict(result.to_record())
    except (StationError, CalibrationError, KeyboardInterrupt):
        raise
    except Exception as exc:  # an engine bug must still end in one line, not a traceback
        raise StationError(
            f"the fit failed unexpectedly ({type(exc).__name__}: {exc})".replace("\n", " "),
            hint="please report this together with the recording",
        ) from exc
    finally:
        progress.done()
    timings = dict(record.get("timings_s") or {})
    timings["read"] = t_read
    timings["wall"] = time.perf_counter() - started
    record["timings_s"] = timings
    record["input"] = {
        "files": [str(f) for f in files],
        "format": rec.format,
        "duration_s": rec.duration_s,
        "warnings": list(rec.warnings),
        "preprocessing": rec.report,
    }
    if rec.metadata:
        record["input"]["metadata"] = rec.metadata
    errors = [
        f for f in (record.get("quality") or {}).get("flags", []) if f.get("severity") == "error"
    ]
    refused = bool(errors) and not args.accept_flags
    record.setdefault("quality", {})["error_flags_accepted"] = bool(errors) and args.accept_flags
    record = _jsonable(record)

    if args.output and not refused:
        _write_record(args.output, record)
    if args.json:
        print(json.dumps(record, indent=2, allow_nan=False))
    elif show:
        print(format_summary(record))
        bias_line = _gyro_bias_line(record)
        if bias_line:
            print(bias_line)
        if refused:
            print(
                f"Record NOT written{' to ' + args.output if args.output else ''}: "
                f"{len(errors)} error-level quality flag(s) above; fix the recording as they "
                "say, or give --accept-flags to write it anyway"
            )
        else:
            print(
                f"Record written to {args.output}"
                if args.output
                else "Record not written (give --output OUT.json, or --json to print it)"
            )
    if refused:
        codes = ", ".join(sorted({str(f.get("code")) for f in errors}))
        print(
            f"station calibrate: the record has error-level quality flags ({codes}); "
            "exit 3 (--accept-flags writes it anyway)",
            file=sys.stderr,
        )
        from station.cli import EXIT_FLAGGED

        return EXIT_FLAGGED
    return 0
