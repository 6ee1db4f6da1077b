"""Small dense least-squares helpers in numpy (the engine's problems have 3–12 parameters).

Why not scipy: importing ``scipy.optimize`` alone takes ~0.65 s, more than the
whole Xsens fit; ``station calibrate`` must start and finish in well under a
second. These problems are tiny (≤ 12 parameters, ≤ a few hundred residuals),
so a textbook Levenberg–Marquardt on the analytic Jacobians, with Jacobian
column scaling (MINPACK's ``x_scale="jac"``), needs no more than that.

* :func:`levenberg_marquardt` — minimise ``|f(x)|²`` given ``f`` and its Jacobian.
* :func:`cholesky_solve`, :func:`inverse_lower` — replacements for
  ``scipy.linalg.cho_solve`` / ``solve_triangular(L, I)``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

Vector = np.ndarray


@dataclass
class LsqResult:
    """x: the minimiser (n,); cost: ½|f(x)|²; nfev: residual evaluations; njev: Jacobians."""

    x: np.ndarray
    cost: float
    nfev: int
    njev: int
    converged: bool


def levenberg_marquardt(
    fun: Callable[[Vector], Vector],
    x0: Vector,
    jac: Callable[[Vector], np.ndarray],
    xtol: float = 1e-12,
    ftol: float = 1e-12,
    max_iter: int = 100,
) -> LsqResult:
    """Minimise ``|fun(x)|²`` by Levenberg–Marquardt with scaled columns.

    fun: x (n,) → residuals (m,); jac: x (n,) → (m, n). Each step solves
    ``(JsᵀJs + λ diag(JsᵀJs)) δs = −Jsᵀ f`` with ``Js = J / d`` (d the running
    maximum of J's column norms, as MINPACK's internal scaling), so parameters in
    wildly different units (ADC-count biases, 1/413 scales) are treated alike.
    Stops when a full Gauss–Newton step could lower the cost by less than
    ``ftol`` of it (the linearised gain), when no downhill step is left, or when
    the scaled step is below ``xtol`` times the scaled parameters (plus ``xtol``).
    """
    x = np.asarray(x0, float).copy()
    f = np.asarray(fun(x), float)
    cost = float(f @ f)
    nfev, njev = 1, 0
    d = None
    lam = 1e-3
    converged = False
    for _ in range(max_iter):  # iterations, not samples
        j = np.asarray(jac(x), float)
        njev += 1
        norm = np.linalg.norm(j, axis=0)
        d = norm if d is None else np.maximum(d, norm)
        d = np.where(d > 0, d, 1.0)
        js = j / d
        a = js.T @ js
        g = js.T @ f
        if not np.all(np.isfinite(a)) or not np.all(np.isfinite(g)):
            break
        diag = np.diag(a) + 1e-300
        try:  # what a full Gauss–Newton step could still gain (linear model)
            gain = float(g @ np.linalg.solve(a + 1e-14 * np.diag(diag), g))
        except np.linalg.LinAlgError:
            gain = np.inf
        if gain <= ftol * max(cost, 1e-300):
            converged = True
            break
        accepted = False
        while lam < 1e16:
            try:
                ds = -np.linalg.solve(a + lam * np.diag(diag), g)
            except np.linalg.LinAlgError:
                lam *= 10.0
                continue
            step = ds / d
            x_new = x + step
            f_new = np.asarray(fun(x_new), float)
            nfev += 1
            c_new = float(f_new @ f_new)
            if np.isfinite(c_new) and c_new <= cost:
                accepted = True
                break
            lam *= 10.0
        if not accepted:
            converged = True  # no downhill step left: at the minimum to working precision
            break
        small_step = np.linalg.norm(ds) <= xtol * (xtol + np.linalg.norm(x * d))
        x, f, cost = x_new, f_new, c_new
        lam = max(lam / 10.0, 1e-12)
        if small_step:
            converged = True
            break
    return LsqResult(x=x, cost=0.5 * cost, nfev=nfev, njev=njev, converged=converged)


def inverse_lower(chol: np.ndarray) -> np.ndarray:
    """L⁻¹ (n, n) of a lower-triangular Cholesky factor (the whitener of a covariance)."""
    n = chol.shape[0]
    return np.linalg.solve(chol, np.eye(n))


def cholesky_solve(chol: np.ndarray, b: np.ndarray) -> np.ndarray:
    """x with (L Lᵀ) x = b, L lower triangular (chol); b (n,) or (n, k)."""
    y = np.linalg.solve(chol, b)
    return np.linalg.solve(chol.T, y)
