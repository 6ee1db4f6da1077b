"""How many independent samples a still stretch really holds (non-white noise).

A sensor resampled or held to a faster common rate (accelerometer at 100 Hz
streamed at 200 Hz by repeating or interpolating its samples, a FIFO read at a
higher rate) repeats its noise: n samples then carry the information of
``n / τ`` independent ones, and a mean's variance is ``τ σ² / n``, not
``σ² / n``. Counting every sample would make every ``std`` optimistic by √τ.

``τ`` is the integrated autocorrelation time of the noise,
``τ = 1 + 2 Σ_{k≥1} ρ_k`` (ρ_k the autocorrelation at lag k samples), estimated
on the initial still period, each axis detrended (a slow drift of the bias is
not short-lag correlation and is left out), summed up to the automatic window
of Sokal (the smallest lag W with W ≥ c·τ(W), c = 5): short lags only, where
resampling and holding put their correlation. White noise gives τ = 1 (an
estimate within 3 standard errors of 1 is taken as 1, and the estimate is
never below 1: the engine is never more optimistic than with white noise); samples each held twice give τ ≈ 2; linear interpolation
to twice the native rate gives τ ≈ 2 as well.
"""

from __future__ import annotations

import numpy as np

#: Sokal's window constant: sum ρ_k up to the first lag W ≥ SOKAL_C · τ(W)
SOKAL_C = 5.0
#: standard errors of τ̂ above 1 needed to take the noise as correlated
SIGNIFICANCE = 3.0
#: the largest lag examined, samples (resampling ratios of up to ~10)
MAX_LAG = 64


def integrated_autocorrelation(x: np.ndarray, max_lag: int = MAX_LAG) -> np.ndarray:
    """τ (d,) per column of x (n, d) (any units), ≥ 1; see the module docstring.

    Loops over lags (≤ ``max_lag``), each vectorised over samples and axes.
    Returns ones when x has fewer than 20 samples or no variance.
    """
    x = np.asarray(x, float)
    if x.ndim == 1:
        x = x[:, None]
    n, d = x.shape
    if n < 20:
        return np.ones(d)
    # remove a linear trend per axis: bias drift is not short-lag correlation
    s = np.arange(n, dtype=float)
    s -= s.mean()
    y = x - x.mean(axis=0)
    y = y - np.outer(s, (s @ y) / (s @ s))
    var = np.einsum("ij,ij->j", y, y) / n
    ok = var > 0
    lags = min(max_lag, n // 10)
    rho = np.zeros((lags, d))
    for k in range(1, lags + 1):  # lags, not samples
        rho[k - 1] = np.einsum("ij,ij->j", y[k:], y[:-k]) / n / np.where(ok, var, 1.0)
    tau_w = 1.0 + 2.0 * np.cumsum(rho, axis=0)  # τ(W) for W = 1..lags
    w = np.arange(1, lags + 1)[:, None]
    stop = w >= SOKAL_C * tau_w
    # first W that satisfies the window rule (the largest lag when none does)
    first = np.where(stop.any(axis=0), np.argmax(stop, axis=0), lags - 1)
    tau = tau_w[first, np.arange(d)]
    # Sokal's standard error of τ̂ at window W: an excess within SIGNIFICANCE of
    # them is white noise's estimation scatter, not correlation (so white noise
    # keeps τ = 1 exactly, whatever the last bits of the samples)
    se = np.sqrt(2.0 * (2.0 * (first + 1) + 1.0) / n) * np.maximum(tau, 1.0)
    tau = np.where(tau - 1.0 > SIGNIFICANCE * se, tau, 1.0)
    return np.where(ok, tau, 1.0)


def inflation(x: np.ndarray, max_lag: int = MAX_LAG) -> dict:
    """Record block for one sensor's still samples x (n, 3): per-axis τ, their
    mean (the factor the fit uses: noise of a mean = τ σ² / n), and the effective
    number of independent samples of the stretch."""
    tau = integrated_autocorrelation(x, max_lag)
    factor = float(np.mean(tau))
    return {
        "tau": tau.tolist(),
        "factor": factor,
        "samples": len(x),
        "effective_samples": float(len(x) / factor),
    }
