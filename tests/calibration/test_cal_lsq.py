"""The numpy Levenberg–Marquardt that replaced scipy.optimize in the engine."""

from __future__ import annotations

import subprocess
import sys

import numpy as np

from station.calibration.lsq import cholesky_solve, inverse_lower, levenberg_marquardt


def test_rosenbrock_converges_to_the_minimum() -> None:
    def fun(x: np.ndarray) -> np.ndarray:
        return np.array([10.0 * (x[1] - x[0] ** 2), 1.0 - x[0]])

    def jac(x: np.ndarray) -> np.ndarray:
        return np.array([[-20.0 * x[0], 10.0], [-1.0, 0.0]])

    sol = levenberg_marquardt(fun, np.array([-1.2, 1.0]), jac)
    assert sol.converged
    np.testing.assert_allclose(sol.x, [1.0, 1.0], atol=1e-8)


def test_badly_scaled_linear_problem_matches_lstsq() -> None:
    # columns 10⁷ apart, as ADC-count biases against 1/413 scales
    rng = np.random.default_rng(3)
    a = rng.normal(size=(40, 4)) * np.array([1e-4, 1.0, 1e3, 1e3])
    b = rng.normal(size=40)
    sol = levenberg_marquardt(lambda x: a @ x - b, np.zeros(4), lambda x: a)
    ref = np.linalg.lstsq(a, b, rcond=None)[0]
    r = a @ ref - b
    assert sol.cost <= 0.5 * (r @ r) * (1 + 1e-10)
    # parameters within 1e-4 of their standard error: far below any statistical effect
    std = np.sqrt(np.diag(np.linalg.inv(a.T @ a)) * (r @ r) / (40 - 4))
    assert np.all(np.abs(sol.x - ref) < 1e-4 * std)


def test_cholesky_helpers() -> None:
    rng = np.random.default_rng(4)
    m = rng.normal(size=(6, 6))
    c = m @ m.T + 6 * np.eye(6)
    chol = np.linalg.cholesky(c)
    b = rng.normal(size=6)
    np.testing.assert_allclose(cholesky_solve(chol, b), np.linalg.solve(c, b), rtol=1e-10)
    wh = inverse_lower(chol)
    np.testing.assert_allclose(wh @ c @ wh.T, np.eye(6), atol=1e-10)


def test_engine_import_does_not_load_scipy() -> None:
    code = "import sys, station.calibration; print('scipy' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
