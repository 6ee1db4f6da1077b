"""Sensor noise from a still period: overlapping Allan deviation and its coefficients.

For a rate signal y (n, 3) sampled every dt, with θ_j = dt Σ_{i<j} y_i, the
overlapping Allan variance at τ = m dt is

    σ²(τ) = Σ_j (θ_{j+2m} − 2θ_{j+m} + θ_j)² / (2 τ² (n − 2m + 1))

(IEEE Std 952 / 1554). Vectorised over j and the three axes; one pass per τ
on a log-spaced grid (a few dozen τ values, not samples).

* random walk coefficient N (velocity random walk of an accelerometer in
  m/s/√s, angle random walk of a gyroscope in rad/√s): σ(τ)·√τ on the
  τ^−1/2 slope, estimated as the median of σ(τ)√τ over τ ≤ 1 s (or the
  shortest τ values when fewer exist). For white noise of std s per sample,
  N = s·√dt.
* bias instability B (m/s², rad/s): the minimum of σ(τ) divided by
  √(2 ln2/π) ≈ 0.664 (the flat floor of the curve). With a short still period
  the floor may not be reached: then it is an upper bound (``bias_instability_bound``).
"""

from __future__ import annotations

import math

import numpy as np

from station.numeric import median, unique_sorted_ints

BI_FACTOR = math.sqrt(2.0 * math.log(2.0) / math.pi)  # ≈ 0.6643


def allan_deviation(
    y: np.ndarray, dt: float, taus_per_decade: int = 8
) -> tuple[np.ndarray, np.ndarray]:
    """Overlapping Allan deviation of y (n, 3) (any units) sampled every dt s.

    Returns tau (T,) s and adev (T, 3) in y's units; τ from dt to n·dt/3.
    """
    y = np.asarray(y, float)
    if y.ndim == 1:
        y = y[:, None]
    n = y.shape[0]
    if n < 6:
        return np.empty(0), np.empty((0, y.shape[1]))
    theta = np.zeros((n + 1, y.shape[1]))
    np.cumsum((y - y.mean(axis=0)) * dt, axis=0, out=theta[1:])  # mean removed: precision only
    m_max = n // 3
    ms = unique_sorted_ints(
        np.round(
            np.logspace(0, math.log10(m_max), max(2, int(taus_per_decade * math.log10(m_max)) + 1))
        ).astype(int)
    )
    adev = np.empty((len(ms), y.shape[1]))
    for k, m in enumerate(ms):  # one vectorised pass per τ
        d = theta[2 * m :] - 2.0 * theta[m:-m] + theta[: -2 * m]
        tau = m * dt
        adev[k] = np.sqrt(np.sum(d * d, axis=0) / (2.0 * tau * tau * d.shape[0]))
    return ms * dt, adev


def noise_coefficients(tau: np.ndarray, adev: np.ndarray) -> dict[str, np.ndarray | bool]:
    """Random-walk coefficient (3,) and bias instability (3,) from an Allan curve."""
    if len(tau) == 0:
        nan = np.full(adev.shape[1], np.nan)
        return {"random_walk": nan, "bias_instability": nan, "floor_reached": False}
    short = tau <= 1.0
    if short.sum() < 3:
        short = np.arange(len(tau)) < max(3, len(tau) // 3)
    rw = median(adev[short] * np.sqrt(tau[short])[:, None], axis=0)
    i_min = np.argmin(adev, axis=0)
    floor_reached = bool(np.all(i_min < len(tau) - 1))
    bi = adev[i_min, np.arange(adev.shape[1])] / BI_FACTOR
    return {"random_walk": rw, "bias_instability": bi, "floor_reached": floor_reached}


def noise_report(y: np.ndarray, dt: float, kind: str) -> dict:
    """Record block for one sensor: y (n, 3) calibrated SI samples of a still period.

    kind: ``accelerometer`` (velocity random walk, m/s/√s; bias instability m/s²) or
    ``gyroscope`` (angle random walk, rad/√s; bias instability rad/s).
    """
    tau, adev = allan_deviation(y, dt)
    c = noise_coefficients(tau, adev)
    rw_name = "velocity_random_walk" if kind == "accelerometer" else "angle_random_walk"
    return {
        rw_name: np.asarray(c["random_walk"]).tolist(),
        "bias_instability": np.asarray(c["bias_instability"]).tolist(),
        "bias_instability_bound": not c["floor_reached"],
        "white_noise_std": np.std(y, axis=0).tolist() if len(y) else [],
        "allan": {"tau_s": tau.tolist(), "adev": adev.tolist()},
    }
