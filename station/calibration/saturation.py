"""Samples stuck at the end of a sensor's range (saturated), as a mask.

A saturated axis reads its rail value while the true value is beyond it: a
still pose with an axis clipped has the wrong norm, a motion with a clipped
rate integrates to the wrong rotation. The rail is recognised as in the
quality flags: the extreme value of an axis occurs at least ``min_count``
times and more often than the value just inside it (noise does not pile up
at one value). Samples next to a clipped one are masked too (``dilate``): a
resampled stream interpolates between clipped and unclipped samples.
"""

from __future__ import annotations

import numpy as np


def rails(x: np.ndarray, min_count: int = 5) -> list[tuple[int, float]]:
    """(axis, rail value) of every axis end of x (n, 3) where samples pile up."""
    out = []
    for ax in range(x.shape[1]):  # three axes, two ends
        col = x[:, ax]
        for val in (col.max(), col.min()):
            at = int(np.count_nonzero(col == val))
            if at < min_count:
                continue
            inside = col[col != val]
            if len(inside) == 0:
                continue  # a constant axis: no range seen, nothing to call saturated
            nxt = inside.max() if val == col.max() else inside.min()
            if at > np.count_nonzero(col == nxt):
                out.append((ax, float(val)))
    return out


def saturated_mask(x: np.ndarray, min_count: int = 5, dilate: int = 2) -> np.ndarray:
    """(n,) bool: samples of x (n, 3) with any axis at a rail (and ``dilate`` samples
    either side)."""
    x = np.asarray(x, float)
    mask = np.zeros(x.shape[0], dtype=bool)
    for ax, val in rails(x, min_count):
        mask |= x[:, ax] == val
    if dilate > 0 and mask.any():
        c = np.concatenate([[0], np.cumsum(mask)])
        i = np.arange(x.shape[0])
        lo = np.clip(i - dilate, 0, x.shape[0])
        hi = np.clip(i + dilate + 1, 0, x.shape[0])
        mask = (c[hi] - c[lo]) > 0
    return mask
