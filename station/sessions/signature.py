"""A device's reading signature: telling the same unit from another of its kind after a
reconnect, when the device cannot say who it is.

A plain CSV serial IMU, a DBC IMU without a serial signal or a MAVLink vehicle without a
UID is known only by where it is connected (``DeviceInfo.identity_source == "port"``):
another unit of the same type on that port has the same identity. What differs is how
each unit reads gravity. From the poses accepted so far, a quick fit of scale and offset
and misalignment (``|T (a - b)| = g``, 9 parameters) predicts what the same unit reads
still in any orientation: ``g`` within its fit residual (the misalignment and noise the
quick model leaves, typically 0.005–0.02 m/s²). Another unit misses by the unit-to-unit
spread of offsets and scales along gravity (for the simulated parts, 1σ about
0.25 m/s²), unless that happens to cancel in the orientation it is held in.

Units: accelerations m/s² (the raw readings the session records), ``g`` m/s².
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

#: poses the fit needs (9 parameters and a few to see its residual): fewer leave the
#: prediction too loose to tell units apart (scale and offset alone leave the
#: misalignment's 0.1 m/s² in |a|), so a session with fewer is accepted by its port
MIN_POSES = 12
#: the same unit reads within this many fit residuals (plus the still second's noise)
K_SIGMA = 5.0
#: and never needs to be closer than this (a near-perfect fit of few poses is optimistic)
FLOOR = 0.03  # m/s²


@dataclass(frozen=True)
class ReadingSignature:
    """The unit's correction ``T`` (3, 3) (diagonal: scale only; lower triangular: scale
    and misalignment) and offset ``b`` (3,) m/s², and the RMS residual (m/s²) of the
    ``poses`` it was fitted on."""

    matrix: np.ndarray
    offset: np.ndarray
    residual: float
    poses: int
    #: (p, p) inverse of JᵀJ at the fit (the prediction's leverage), p = 9
    jtj_inv: np.ndarray

    def _jacobian_row(self, accel_mean: np.ndarray) -> np.ndarray:
        rows, cols = np.tril_indices(3)
        d = np.asarray(accel_mean, float) - self.offset
        c = self.matrix @ d
        u = c / max(float(np.linalg.norm(c)), 1e-12)
        return np.concatenate([u[rows] * d[cols], -(u @ self.matrix)])

    def error(self, accel_mean: np.ndarray, g: float) -> float:
        """|corrected mean| − g (m/s²) of a still mean reading (3,) m/s²."""
        a = self.matrix @ (np.asarray(accel_mean, float) - self.offset)
        return float(np.linalg.norm(a) - g)

    def limit(self, accel_mean: np.ndarray, noise_of_mean: float = 0.0) -> float:
        """The largest |error| the same unit shows (m/s²) at this reading: the fit's
        residual, more where the poses extrapolate (leverage), and the reading's noise."""
        j = self._jacobian_row(accel_mean)
        lever = float(j @ self.jtj_inv @ j)
        sd = math.sqrt(self.residual**2 * (1.0 + lever) + noise_of_mean**2)
        return K_SIGMA * sd + FLOOR

    def check(self, accel_mean: np.ndarray, g: float, noise_of_mean: float = 0.0) -> dict[str, Any]:
        """``{"ok", "error", "limit", "poses"}`` for a still mean reading of the unit back."""
        err, lim = self.error(accel_mean, g), self.limit(accel_mean, noise_of_mean)
        return {"ok": abs(err) <= lim, "error": err, "limit": lim, "poses": self.poses}


def fit_signature(pose_means: np.ndarray, g: float) -> ReadingSignature | None:
    """The signature of one unit from its still poses' mean readings ``(k, 3)`` m/s², or
    None when they cannot determine it (fewer than :data:`MIN_POSES`, or orientations
    that leave a term undetermined: all poses about one axis, say).

    The model is the accelerometer's own: a lower triangular matrix (scale and
    misalignment) and an offset, ``|T (a − b)| = g`` (whatever rotation is left out).
    Gauss-Newton from the ideal sensor: a few steps."""
    a = np.asarray(pose_means, float)
    if a.ndim != 2 or a.shape[1] != 3 or a.shape[0] < MIN_POSES or not np.isfinite(a).all():
        return None
    rows, cols = np.tril_indices(3)
    npar = len(rows) + 3
    x = np.concatenate([np.where(rows == cols, 1.0, 0.0), np.zeros(3)])
    jac = np.zeros((0, npar))
    for _ in range(30):
        t, b = _matrix(x, rows, cols), x[-3:]
        d = a - b
        c = d @ t.T
        n = np.linalg.norm(c, axis=1)
        if np.any(n < 1e-9):
            return None
        r = n - g
        u = c / n[:, None]
        # d|c|/dT[i, j] = u_i d_j ; d|c|/db = -T^T u
        jac = np.hstack([u[:, rows] * d[:, cols], -(u @ t)])
        sv = np.linalg.svd(jac, compute_uv=False)
        if sv[-1] <= 1e-6 * sv[0]:
            return None  # the poses do not determine every term
        step = np.linalg.lstsq(jac, -r, rcond=None)[0]
        x = x + step
        if np.max(np.abs(step)) < 1e-10:
            break
    t, b = _matrix(x, rows, cols), x[-3:]
    r = np.linalg.norm((a - b) @ t.T, axis=1) - g
    if not np.all(np.isfinite(r)) or np.any(np.diag(t) <= 0):
        return None
    dof = a.shape[0] - npar
    jtj_inv = np.linalg.inv(jac.T @ jac)
    res = float(math.sqrt(np.sum(r * r) / dof))
    return ReadingSignature(t, b, res, int(a.shape[0]), jtj_inv)


def _matrix(x: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    t = np.zeros((3, 3))
    t[rows, cols] = x[: len(rows)]
    return t
