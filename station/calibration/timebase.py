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
  1 % of a period): each sample's grid index is ``round((t − a)/T)`` (a dropped
  sample makes the index jump by 2), ``a`` and ``T`` by least squares, kept when
  every stamp lies within half a period of its grid point and the indices
  increase. Assumes the sensor samples regularly and the stamps carry the
  noise (the common case: stamps taken in an interrupt after the sample).
* an exact clock (scatter below 1 % of a period) is returned unchanged, so
  regular recordings see the very same numbers.

Anything else (backwards steps, irregular rates) is left for the validation
to refuse with its own message.
"""

from __future__ import annotations

import numpy as np

#: share of zero steps above which the clock is taken as coarser than the samples
REPEAT_SHARE = 0.05
#: stamps scattering less than this share of a period around the grid are exact
EXACT_SHARE = 0.01


def _line(idx: np.ndarray, t: np.ndarray) -> tuple[float, float]:
    """Least-squares a, T of t ≈ a + T·idx (centred: keeps precision on long epochs)."""
    i_c = idx - idx.mean()
    t_c = t - t.mean()
    period = float(i_c @ t_c / (i_c @ i_c))
    return float(t.mean() - period * idx.mean()), period


def regularise(t: np.ndarray) -> tuple[np.ndarray, dict | None]:
    """Stamps t (n,) s → (regular stamps (n,) s, what was done or None).

    The dict: ``kind`` (``coarse_tick`` | ``jitter``), ``rate_hz``, ``tick_s`` or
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
    t0 = float(np.median(pos))
    zero = dt == 0
    if not zero.any() and float(np.max(np.abs(dt - t0))) <= EXACT_SHARE * t0:
        return t, None  # an exact clock (the common case): nothing to do, O(n)
    zero_share = float(np.mean(zero))
    if zero_share >= REPEAT_SHARE:
        idx = np.arange(n, dtype=float)
        a, period = _line(idx, t)
        grid = a + period * idx
        tick = float(np.median(pos))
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
    # first grid indices from the local steps (a dropped sample: a step of ~2),
    # then refined against the fitted line
    idx = np.concatenate([[0.0], np.cumsum(np.maximum(np.rint(dt / t0), 1.0))])
    for _ in range(2):  # two refinements, not samples
        a, period = _line(idx, t)
        if period <= 0:
            return t, None
        idx = np.rint((t - a) / period)
    a, period = _line(idx, t)
    grid = a + period * idx
    resid = t - grid
    rms = float(np.sqrt(np.mean(resid * resid)))
    if rms <= EXACT_SHARE * period:
        return t, None
    if np.any(np.diff(idx) <= 0) or np.max(np.abs(resid)) >= 0.5 * period:
        return t, None
    dropped = int(idx[-1] - idx[0] + 1 - n)
    return grid, {
        "kind": "jitter",
        "rate_hz": 1.0 / period,
        "jitter_s": rms,
        "dropped": dropped,
        "message": f"the timestamps jitter by {rms * 1e3:.3g} ms RMS about a steady "
        f"{1.0 / period:.6g} Hz clock: samples put back on that grid"
        + (f" ({dropped} dropped samples kept as gaps)" if dropped else ""),
    }
