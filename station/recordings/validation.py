"""Checks and repairs a raw recording before the engine sees it.

In order: shapes, NaN/inf rows (dropped with a warning when few, refused when
many), timestamps that go backwards (refused, with the line), a quantised
clock (repeated timestamps at a steady rate: re-timed from the sample index),
irregular timestamps (refused when many), dropped samples (a few bridged by
linear interpolation, a long gap refused or the longest part kept).

Everything is vectorised over samples. Line numbers in messages are those of
the file: ``first_line`` is the 1-based line of data row 0.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from station.numeric import median
from station.recordings.errors import (
    InvalidRows,
    IrregularTime,
    LongGap,
    NonMonotonicTime,
    TimeUnitError,
    TooShort,
)

MIN_SAMPLES = 10
QUANTISED_MIN_REPEATS = 0.05  # share of repeated stamps above which the clock is coarse
MAX_STEP_S = 0.1  # slower than 10 Hz is no IMU stream: the time unit is wrong


@dataclass(frozen=True)
class ValidationPolicy:
    """How forgiving the validation is.

    Attributes:
        max_invalid_fraction: share of rows with NaN/inf that may be dropped (0..1).
        max_bridge_samples: longest run of missing samples bridged by interpolation.
        max_bridged_fraction: share of all samples that may be interpolated.
        max_irregular_fraction: share of sample intervals off the nominal step
            (by more than half a step, and not a whole number of steps) tolerated.
        long_gap: ``refuse`` a gap longer than ``max_bridge_samples``, or keep the
            ``longest`` gap-free part with a warning.
    """

    max_invalid_fraction: float = 0.01
    max_bridge_samples: int = 10
    max_bridged_fraction: float = 0.01
    max_irregular_fraction: float = 0.01
    long_gap: Literal["refuse", "longest"] = "refuse"


@dataclass
class Prepared:
    """Validated arrays (shapes as :class:`station.recordings.model.Recording`)."""

    t: np.ndarray
    accel: np.ndarray
    gyro: np.ndarray
    temp: np.ndarray | None
    warnings: list[str] = field(default_factory=list)
    report: dict[str, Any] = field(default_factory=dict)


def _lines(rows: np.ndarray, first_line: int, limit: int = 5) -> str:
    """'line 7, 9 and 12' / 'lines 7, 9, 12, … (40 in all)' for original row indices."""
    shown = ", ".join(str(int(r) + first_line) for r in rows[:limit])
    word = "line" if len(rows) == 1 else "lines"
    more = f", … ({len(rows)} in all)" if len(rows) > limit else ""
    return f"{word} {shown}{more}"


def _fmt_step(dt: float) -> str:
    return f"{dt * 1e3:.4g} ms" if dt < 1 else f"{dt:.4g} s"


def _check_shapes(
    t: np.ndarray, accel: np.ndarray, gyro: np.ndarray, temp: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
    t = np.asarray(t, dtype=np.float64).reshape(-1)
    accel = np.asarray(accel, dtype=np.float64)
    gyro = np.asarray(gyro, dtype=np.float64)
    n = t.shape[0]
    for name, arr in (("accel", accel), ("gyro", gyro)):
        if arr.shape != (n, 3):
            raise TooShort(f"{name} has shape {arr.shape}, expected ({n}, 3) to match {n} times")
    if temp is not None:
        temp = np.asarray(temp, dtype=np.float64).reshape(-1)
        if temp.shape != (n,):
            raise TooShort(f"temp has {temp.shape[0]} values, expected {n}")
    if n < MIN_SAMPLES:
        raise TooShort(
            f"the recording has {n} samples; at least {MIN_SAMPLES} are needed",
            hint="record the initial still period and the poses",
        )
    return t, accel, gyro, temp


def _nonfinite_rows(t: np.ndarray, accel: np.ndarray, gyro: np.ndarray) -> np.ndarray:
    """(n,) bool: rows with a NaN/inf anywhere. A row sum is non-finite if any entry
    is (or on overflow), so the exact per-entry check runs on those rows only:
    reductions along a 3-wide axis are slow, whole-column additions are not."""
    with np.errstate(over="ignore", invalid="ignore"):
        total = t + accel[:, 0] + accel[:, 1] + accel[:, 2] + gyro[:, 0] + gyro[:, 1] + gyro[:, 2]
    bad = ~np.isfinite(total)
    cand = np.flatnonzero(bad)
    if cand.size:
        exact = ~(
            np.isfinite(t[cand])
            & np.isfinite(accel[cand]).all(axis=1)
            & np.isfinite(gyro[cand]).all(axis=1)
        )
        bad[cand] = exact  # huge finite values that only overflowed the sum stay
    return bad


def _drop_invalid(
    t, accel, gyro, temp, rows, policy, first_line, warnings, report
):  # arrays as in preprocess
    bad = _nonfinite_rows(t, accel, gyro)
    n_bad = int(bad.sum())
    report["dropped_invalid_rows"] = n_bad
    if n_bad:
        where = np.flatnonzero(bad)
        share = n_bad / t.shape[0]
        if share > policy.max_invalid_fraction:
            raise InvalidRows(
                f"{n_bad} of {t.shape[0]} rows ({share:.1%}) hold NaN or infinite values "
                f"({_lines(rows[where], first_line, 3)}); at most "
                f"{policy.max_invalid_fraction:.1%} can be dropped",
                hint="check the sensor or logger; this recording cannot be trusted",
            )
        warnings.append(
            f"dropped {n_bad} row(s) with NaN or infinite values ({_lines(rows[where], first_line)})"
        )
        keep = ~bad
        t, accel, gyro, rows = t[keep], accel[keep], gyro[keep], rows[keep]
        temp = temp[keep] if temp is not None else None
    if temp is not None:
        bad_temp = ~np.isfinite(temp)
        if bad_temp.all():
            temp = None  # an empty column (a device without a sensor): nothing to report
        elif bad_temp.any():
            good = np.flatnonzero(~bad_temp)
            temp = temp.copy()
            temp[bad_temp] = np.interp(np.flatnonzero(bad_temp), good, temp[good])
            warnings.append(f"interpolated {int(bad_temp.sum())} missing temperature value(s)")
    return t, accel, gyro, temp, rows


def _drop_duplicates(t, accel, gyro, temp, rows, first_line, warnings, report):
    """Rows repeated exactly (same time and values) are logger artefacts: drop them."""
    rep = np.flatnonzero(np.diff(t) == 0) + 1  # rows stamped like the previous one (few)
    same = (accel[rep] == accel[rep - 1]).all(axis=1) & (gyro[rep] == gyro[rep - 1]).all(axis=1)
    dup = rep[same]
    report["dropped_duplicate_rows"] = int(dup.size)
    if dup.size:
        warnings.append(
            f"dropped {len(dup)} exactly repeated row(s) ({_lines(rows[dup], first_line)})"
        )
        keep = np.ones(t.shape[0], bool)
        keep[dup] = False
        t, accel, gyro, rows = t[keep], accel[keep], gyro[keep], rows[keep]
        temp = temp[keep] if temp is not None else None
    return t, accel, gyro, temp, rows


def _classify(
    dt: np.ndarray, step: float, max_bridge: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per sample interval (n-1,): irregular (bool), bridgeable missing samples (int),
    long gap (bool: more than ``max_bridge`` samples lost, whatever its exact length)."""
    ratio = dt / step
    steps = np.rint(ratio).astype(np.int64)
    long_gap = ratio >= max_bridge + 1.5
    gap = (ratio >= 1.5) & ~long_gap
    clean = np.abs(ratio - steps) <= 0.25  # a whole number of steps: samples were lost
    irregular = (ratio < 0.5) | (gap & ~clean)
    missing = np.where(gap & clean, steps - 1, 0)
    return irregular, missing, long_gap


def _retime_quantised(t, rows, first_line, warnings, report):
    """Repeated timestamps at a steady rate: the clock ticks coarser than the samples.

    Fit t = a + b·k over the sample index k; if every stamp lies within one clock
    tick of that line the rate is steady and the line is the better clock.
    """
    dt = np.diff(t)
    repeats = int((dt == 0).sum())
    k = np.arange(t.shape[0], dtype=np.float64)
    km, tm = k.mean(), t.mean()
    slope = float(((k - km) * (t - tm)).sum() / ((k - km) ** 2).sum())
    fit = tm + slope * (k - km)
    tick = float(median(dt[dt > 0])) if (dt > 0).any() else 0.0
    worst = float(np.abs(t - fit).max())
    if slope <= 0 or tick <= 0 or worst > 1.01 * tick + 1e-9:
        first = np.flatnonzero(dt == 0)[0] + 1
        raise IrregularTime(
            f"{repeats} sample(s) repeat the previous timestamp (first at line "
            f"{int(rows[first]) + first_line}) and the samples do not follow a steady rate "
            f"(up to {_fmt_step(worst)} off)",
            hint="the logger's clock is too coarse or samples were lost; log a finer timestamp",
        )
    warnings.append(
        f"{repeats} of {t.shape[0]} timestamps repeat (clock ticks of {_fmt_step(tick)}) at a "
        f"steady {1 / slope:.6g} Hz: re-timed from the sample index"
    )
    report["retimed"] = {"rate_hz": 1 / slope, "clock_tick_s": tick, "repeated": repeats}
    return fit


def _keep_longest(t, accel, gyro, temp, rows, long_at, first_line, warnings):
    """Split at the long gaps (interval indices ``long_at``) and keep the longest part."""
    bounds = np.concatenate([[0], long_at + 1, [t.shape[0]]])
    lengths = np.diff(bounds)
    best = int(np.argmax(lengths))
    i0, i1 = int(bounds[best]), int(bounds[best + 1])
    warnings.append(
        f"{len(long_at)} long gap(s) split the recording into {len(lengths)} parts: kept the "
        f"longest, lines {int(rows[i0]) + first_line}–{int(rows[i1 - 1]) + first_line} "
        f"(t = {t[i0]:.3f}–{t[i1 - 1]:.3f} s)"
    )
    sl = slice(i0, i1)
    return t[sl], accel[sl], gyro[sl], (temp[sl] if temp is not None else None), rows[sl]


def _bridge(t, accel, gyro, temp, steps):
    """Insert ``steps[i] - 1`` linearly interpolated samples in interval i (vectorised)."""
    n = t.shape[0]
    idx = np.repeat(np.arange(n - 1), steps)  # interval of each output sample
    starts = np.concatenate([[0], np.cumsum(steps)[:-1]])
    j = np.arange(idx.shape[0]) - np.repeat(starts, steps)  # position inside the interval
    frac = j / steps[idx]

    def lerp(x: np.ndarray) -> np.ndarray:
        x0, x1 = x[idx], x[idx + 1]
        f = frac if x.ndim == 1 else frac[:, None]
        return np.concatenate([x0 + f * (x1 - x0), x[-1:]])

    return lerp(t), lerp(accel), lerp(gyro), (lerp(temp) if temp is not None else None)


def preprocess(
    t: np.ndarray,
    accel: np.ndarray,
    gyro: np.ndarray,
    temp: np.ndarray | None = None,
    *,
    policy: ValidationPolicy | None = None,
    first_line: int = 1,
) -> Prepared:
    """Validate and repair one recording.

    Args:
        t: (n,) seconds, device clock.
        accel: (n, 3) raw accelerometer units.
        gyro: (n, 3) raw gyroscope units.
        temp: (n,) °C or None.
        policy: thresholds (defaults: :class:`ValidationPolicy`).
        first_line: file line number of row 0, for messages.

    Returns:
        :class:`Prepared` with strictly increasing ``t``, warnings and a report.

    Raises:
        RecordingError subclasses (one-line reason) when the recording cannot be used.
    """
    policy = policy or ValidationPolicy()
    warnings: list[str] = []
    report: dict[str, Any] = {"input_samples": int(np.asarray(t).shape[0])}
    t, accel, gyro, temp = _check_shapes(t, accel, gyro, temp)
    rows = np.arange(t.shape[0])  # original row of every kept sample, for messages

    t, accel, gyro, temp, rows = _drop_invalid(
        t, accel, gyro, temp, rows, policy, first_line, warnings, report
    )
    if t.shape[0] < MIN_SAMPLES:
        raise TooShort(f"only {t.shape[0]} valid samples are left; at least {MIN_SAMPLES} needed")

    dt = np.diff(t)
    back = np.flatnonzero(dt < 0)
    if back.size:
        i = int(back[0]) + 1
        raise NonMonotonicTime(
            f"timestamps go backwards at line {int(rows[i]) + first_line} "
            f"(t = {t[i]:.6g} s after {t[i - 1]:.6g} s"
            + (f"; {back.size} places in all)" if back.size > 1 else ")"),
            hint="a device reset or a merged log; split the recording at that line",
        )

    report["retimed"] = None
    report["dropped_duplicate_rows"] = 0
    if (np.diff(t) == 0).mean() < QUANTISED_MIN_REPEATS:
        # rare repeats are logger artefacts; under a coarse clock, identical rows
        # can be real samples (a quiet sensor's integer counts) and must stay
        t, accel, gyro, temp, rows = _drop_duplicates(
            t, accel, gyro, temp, rows, first_line, warnings, report
        )
    if (np.diff(t) == 0).any():
        t = _retime_quantised(t, rows, first_line, warnings, report)

    dt = np.diff(t)
    step = float(median(dt))
    irregular, missing, long_gap = _classify(dt, step, policy.max_bridge_samples)
    n_irr = int(irregular.sum())
    report["nominal_step_s"] = step
    if step > MAX_STEP_S:
        raise TimeUnitError(
            f"the sample step is {step:.4g} s ({1 / step:.3g} Hz): too slow for an IMU; "
            "are the timestamps in milliseconds or microseconds?",
            hint="t must be in seconds; give the unit with --time-unit ms|us|ns",
        )
    report["irregular_intervals"] = n_irr
    if n_irr:
        where = np.flatnonzero(irregular) + 1
        share = n_irr / dt.shape[0]
        text = (
            f"{n_irr} of {dt.shape[0]} sample intervals ({share:.1%}) are off the nominal "
            f"{_fmt_step(step)} step by more than half a step ({_lines(rows[where], first_line, 3)})"
        )
        if share > policy.max_irregular_fraction:
            raise IrregularTime(
                f"irregular timestamps: {text}",
                hint="the recording needs a steady sample rate stamped by the device clock",
            )
        warnings.append(f"{text}: kept as stamped")

    long_at = np.flatnonzero(long_gap)
    report["long_gaps"] = int(long_at.size)
    if long_at.size:
        i = int(long_at[np.argmax(dt[long_at])])
        if policy.long_gap != "longest":
            lost = int(np.rint(dt[i] / step)) - 1
            raise LongGap(
                f"a gap of {dt[i]:.4g} s ({lost} missing samples) at t = {t[i]:.4f} s "
                f"(line {int(rows[i + 1]) + first_line}); at most {policy.max_bridge_samples} "
                f"missing samples are bridged"
                + (f"; {long_at.size} long gaps in all" if long_at.size > 1 else ""),
                hint="split the recording there, or keep its longest part (--long-gap longest)",
            )
        t, accel, gyro, temp, rows = _keep_longest(
            t, accel, gyro, temp, rows, long_at, first_line, warnings
        )
        if t.shape[0] < MIN_SAMPLES:
            raise TooShort(f"the longest part between gaps has only {t.shape[0]} samples")
        _, missing, _ = _classify(np.diff(t), step, policy.max_bridge_samples)

    n_missing = int(missing.sum())
    report["bridged_gaps"] = int((missing > 0).sum())
    report["bridged_samples"] = n_missing
    if n_missing:
        share = n_missing / (t.shape[0] + n_missing)
        where = np.flatnonzero(missing)
        if share > policy.max_bridged_fraction:
            raise LongGap(
                f"{n_missing} samples ({share:.1%}) are missing in {where.size} gaps "
                f"({_lines(rows[where + 1], first_line, 3)}); at most "
                f"{policy.max_bridged_fraction:.1%} can be bridged",
                hint="the link or logger lost too many samples; record again",
            )
        times = ", ".join(f"{t[i]:.3f}" for i in where[:5]) + (", …" if where.size > 5 else "")
        warnings.append(
            f"bridged {where.size} gap(s) ({n_missing} missing sample(s)) by linear "
            f"interpolation at t = {times} s"
        )
        t, accel, gyro, temp = _bridge(t, accel, gyro, temp, missing + 1)
    report["output_samples"] = int(t.shape[0])
    return Prepared(t, accel, gyro, temp, warnings, report)
