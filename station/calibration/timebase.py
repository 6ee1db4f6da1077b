"""Device clocks as real sensors stamp them: coarse ticks, jitter, dropped samples.

The engine integrates the gyro over each motion with the time steps of the
stamps, so a clock that ticks coarser than the samples (stamps repeat: 200 Hz
samples in 10 ms ticks) or stamps jittered by interrupt latency would put that
error straight into the integrated rotation. :func:`regularise` puts the
samples back on the regular grid the sensor sampled them on:

* **repeated stamps** (≥ 5 % of the steps are zero; a coarse tick): the rate is
  steady, so the row index is the better clock — ``t = a + T·i`` by least
  squares on the stamps, kept only when every stamp lies within one tick of it.
* **jitter** (no repeats, stamps scatter around a regular grid by more than
  5 % of a period): each sample's grid index is ``round((t − a)/T)`` (a dropped
  sample makes the index jump by 2), ``a`` and ``T`` by least squares, kept when
  every stamp lies within half a period of its grid point and the indices
  increase. Assumes the sensor samples regularly and the stamps carry the
  noise (the common case: stamps taken in an interrupt after the sample).
* a clock whose stamps scatter below 5 % of a period (the Xsens recording's
  0.26 ms at 100 Hz is 2.6 %: a gyro integration error far below its noise) is
  returned unchanged, so
  regular recordings see the very same numbers (dropped samples are then
  reported as ``gaps``, the stamps kept).

Anything else (backwards steps, irregular rates) is left for the validation
to refuse with its own message.
"""

from __future__ import annotations

import numpy as np

from station.numeric import median

#: share of zero steps above which the clock is taken as coarser than the samples
REPEAT_SHARE = 0.05
#: stamps scattering less than this share of a period around the grid are exact
EXACT_SHARE = 0.05


def _line(idx: np.ndarray, t: np.ndarray) -> tuple[float, float]:
    """Least-squares a, T of t ≈ a + T·idx (centred: keeps precision on long epochs)."""
    i_c = idx - idx.mean()
    t_c = t - t.mean()
    period = float(i_c @ t_c / (i_c @ i_c))
    return float(t.mean() - period * idx.mean()), period


#: samples per block of the grid-index search (the period estimate must stay
#: within a small share of a period over one block)
BLOCK = 256
#: lag of the pairs whose median span gives the first period estimate (short:
#: few of its windows hold a dropped sample)
LAG = 32


def _grid_indices(t: np.ndarray, t0: float) -> np.ndarray | None:
    """Grid index (n,) of each jittered stamp, dropped samples as jumps.

    Single steps cannot tell a dropped sample from jitter (a step of 1.6 periods
    is either), but the period can be found robustly — the median over all
    pairs ``LAG`` samples apart of their span / LAG, which few drops move —
    and then each stamp's index is its rounded distance, in periods, from the
    previous block's fitted grid point: block by block (a loop over blocks, each
    vectorised), so the period's small error never accumulates beyond one block.
    None when the stamps do not fit a grid (indices would not increase).
    """
    n = t.shape[0]
    lag = min(LAG, n - 1)
    period = float(median((t[lag:] - t[:-lag]) / lag))
    if not period > 0 or abs(period / t0 - 1.0) > 0.5:
        period = t0
    idx = np.empty(n)
    idx[0] = 0.0
    # the first anchor from a line through the first samples (a stamp alone carries
    # its jitter; drops are rare enough that the first LAG samples hold none)
    head = min(LAG, n)
    a0, _ = _line(np.arange(head, dtype=float), t[:head])
    anchor_t, anchor_i = a0, 0.0
    for b0 in range(1, n, BLOCK):  # blocks, not samples
        b1 = min(b0 + BLOCK, n)
        blk = anchor_i + np.rint((t[b0:b1] - anchor_t) / period)
        idx[b0:b1] = blk
        # the next anchor: this block's last sample on the line fitted to the block
        lo = max(b0 - BLOCK, 0)
        a, per = _line(idx[lo:b1], t[lo:b1])
        if per > 0:
            period = per
        anchor_i = float(idx[b1 - 1])
        anchor_t = a + period * anchor_i
    # second pass: each block re-rounded against the line fitted to it and its
    # neighbours with the first pass's indices (a few of which may be one off
    # where the jitter nearly reached half a period: they barely move that line)
    out = idx.copy()
    for b0 in range(0, n, BLOCK):  # blocks, not samples
        b1 = min(b0 + BLOCK, n)
        lo, hi = max(b0 - BLOCK, 0), min(b1 + BLOCK, n)
        a, per = _line(idx[lo:hi], t[lo:hi])
        if per > 0:
            out[b0:b1] = np.rint((t[b0:b1] - a) / per)
    if np.any(np.diff(out) <= 0):
        return None
    return out


def regularise(t: np.ndarray) -> tuple[np.ndarray, dict | None]:
    """Stamps t (n,) s → (regular stamps (n,) s, what was done or None).

    The dict: ``kind`` (``coarse_tick`` | ``jitter`` | ``gaps``), ``rate_hz``, ``tick_s`` or
    ``jitter_s`` (RMS of the stamps about the grid), ``dropped`` (samples missing
    from the grid), ``message`` (one line for a warning flag).
    """
    t = np.asarray(t, float)
    n = t.shape[0]
    if n < 10:
        return t, None
    dt = np.diff(t)
    if np.any(dt < 0) or not np.all(np.isfinite(t)):
        return t, None
    pos = dt[dt > 0]
    if len(pos) == 0:
        return t, None
    t0 = float(median(pos))
    zero = dt == 0
    if not zero.any() and float(np.max(np.abs(dt - t0))) <= EXACT_SHARE * t0:
        return t, None  # an exact clock (the common case): nothing to do, O(n)
    zero_share = float(np.mean(zero))
    if zero_share >= REPEAT_SHARE:
        idx = np.arange(n, dtype=float)
        a, period = _line(idx, t)
        grid = a + period * idx
        tick = float(median(pos))
        if period <= 0 or np.max(np.abs(t - grid)) > 1.01 * tick + 1e-9:
            return t, None
        return grid, {
            "kind": "coarse_tick",
            "rate_hz": 1.0 / period,
            "tick_s": tick,
            "repeated": int(np.count_nonzero(dt == 0)),
            "dropped": 0,
            "message": f"{int(np.count_nonzero(dt == 0))} of {n} timestamps repeat (a clock "
            f"tick of {tick * 1e3:.3g} ms for samples at {1.0 / period:.6g} Hz): re-timed "
            "from the sample index",
        }
    if float(np.max(dt)) < 1.5 * t0:
        # no gap: the row index is the grid index; stamps that scatter less than
        # EXACT_SHARE of a period about that line are exact (the common case), O(n)
        idx0 = np.arange(n, dtype=float)
        a0, p0 = _line(idx0, t)
        r0 = t - (a0 + p0 * idx0)
        if p0 > 0 and float(np.sqrt(np.mean(r0 * r0))) <= EXACT_SHARE * p0:
            return t, None
    idx = _grid_indices(t, t0)
    if idx is None:
        return t, None
    a, period = _line(idx, t)
    grid = a + period * idx
    resid = t - grid
    rms = float(np.sqrt(np.mean(resid * resid)))
    dropped = int(idx[-1] - idx[0] + 1 - n)
    if rms <= EXACT_SHARE * period:
        if dropped <= 0:
            return t, None
        # an exact clock with gaps: the stamps stay (the gyro integrates over the gap)
        return t, {
            "kind": "gaps",
            "rate_hz": 1.0 / period,
            "dropped": dropped,
            "message": f"{dropped} samples are missing (gaps in a steady {1.0 / period:.6g} Hz "
            "clock): the motions are integrated across the gaps",
        }
    if np.any(np.diff(idx) <= 0) or np.max(np.abs(resid)) >= 0.5 * period:
        return t, None
    return grid, {
        "kind": "jitter",
        "rate_hz": 1.0 / period,
        "jitter_s": rms,
        "dropped": dropped,
        "message": f"the timestamps jitter by {rms * 1e3:.3g} ms RMS about a steady "
        f"{1.0 / period:.6g} Hz clock: samples put back on that grid"
        + (f" ({dropped} dropped samples kept as gaps)" if dropped else ""),
    }
