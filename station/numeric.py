"""Small numeric helpers shared by the readers and the engine.

:func:`median` (and :func:`quantile`, :func:`unique_sorted_ints`) exist for start-up time: ``np.median`` (and ``np.percentile``)
import ``numpy.ma`` on their first call (numpy's NaN check asks whether the array
is masked; ``np.unique`` too), a noticeable share of a whole ``station calibrate``
process. These partition or sort instead; same results as numpy's (NaN in, NaN
out for the median).
"""

from __future__ import annotations

import numpy as np


def median(x: np.ndarray | list, axis: int | None = None) -> np.ndarray | float:
    """Median of ``x`` (over all values, or along ``axis``), as ``np.median``."""
    a = np.asarray(x, dtype=float)
    if axis is None:
        a = a.reshape(-1)
        axis = 0
    n = a.shape[axis]
    if n == 0:
        return np.full(np.delete(a.shape, axis), np.nan) if a.ndim > 1 else float("nan")
    k = n // 2
    kth = [k - 1, k] if n % 2 == 0 else [k]
    p = np.partition(a, kth, axis=axis)
    mid = np.take(p, k, axis=axis)
    if n % 2 == 0:
        mid = 0.5 * (mid + np.take(p, k - 1, axis=axis))
    nan = np.isnan(a).any(axis=axis)
    if np.any(nan):
        mid = np.where(nan, np.nan, mid)
    return float(mid) if np.ndim(mid) == 0 else mid


def quantile(x: np.ndarray | list, q: float | list[float], axis: int | None = None) -> np.ndarray:
    """``np.quantile(x, q, axis)`` (linear interpolation, numpy's default method)
    without importing ``numpy.ma``; q a number or a list, as numpy shapes the result."""
    a = np.asarray(x, dtype=float)
    if axis is None:
        a = a.reshape(-1)
        axis = 0
    a = np.moveaxis(a, axis, 0)
    n = a.shape[0]
    qs = np.atleast_1d(np.asarray(q, dtype=float))
    pos = qs * (n - 1)
    lo = np.floor(pos).astype(int)
    hi = np.minimum(lo + 1, n - 1)
    p = np.partition(a, sorted({*lo.tolist(), *hi.tolist()}), axis=0)
    frac = (pos - lo).reshape((-1,) + (1,) * (a.ndim - 1))
    out = p[lo] + (p[hi] - p[lo]) * frac
    return out[0] if np.ndim(q) == 0 else out


def unique_sorted_ints(x: np.ndarray) -> np.ndarray:
    """Sorted distinct values of an integer array (``np.unique`` without ``numpy.ma``)."""
    s = np.sort(np.asarray(x).reshape(-1))
    return s[np.concatenate([[True], s[1:] != s[:-1]])] if len(s) else s
