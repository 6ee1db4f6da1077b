"""Quality checks of a calibration: plain-language flags for the operator.

Each flag is ``{"code", "severity": "info"|"warning"|"error", "message"}``.
"""

from __future__ import annotations

import numpy as np

from station.calibration.model import ACCEL_MISALIGNMENT_NAMES, AXES, GYRO_MISALIGNMENT_NAMES

ACCEL_NAMES = [
    *(f"misalignment {n}" for n in ACCEL_MISALIGNMENT_NAMES),
    *(f"scale {a}" for a in AXES),
    *(f"bias {a}" for a in AXES),
]
GYRO_NAMES = [
    *(f"misalignment {n}" for n in GYRO_MISALIGNMENT_NAMES),
    *(f"scale {a}" for a in AXES),
    *(f"bias {a}" for a in AXES),
]

#: a direction of parameter space is unobservable when the natural-unit
#: Jacobian's singular value along it is below this fraction of the well-spread value
UNOBSERVABLE_SV = 1e-3
RECOMMENDED_POSES = 15


def flag(code: str, severity: str, message: str) -> dict:
    return {"code": code, "severity": severity, "message": message}


def saturated_axes(x: np.ndarray, min_count: int = 5) -> list[tuple[int, str, int]]:
    """Axes of x (n, 3) with samples stuck at a rail: the extreme value occurs at
    least ``min_count`` times and more often than every value just inside it (a
    pile-up at the end of the range, which noise alone does not make).

    Returns [(axis, "max"|"min", count)]."""
    out = []
    for ax in range(x.shape[1]):  # three axes
        col = x[:, ax]
        for end, val in (("max", col.max()), ("min", col.min())):
            at = int(np.count_nonzero(col == val))
            if at < min_count:
                continue
            inside = col[col != val]
            if len(inside) == 0:
                out.append((ax, end, at))
                continue
            nxt = inside.max() if end == "max" else inside.min()
            if at > np.count_nonzero(col == nxt):
                out.append((ax, end, at))
    return out


def unobservable(jac_nat: np.ndarray, names: list[str]) -> list[str]:
    """Names of parameters involved in near-null directions of a natural-unit
    Jacobian (columns already scaled so that O(1) is a well-determined value)."""
    if jac_nat.shape[0] < jac_nat.shape[1]:
        return list(names)
    _, sv, vt = np.linalg.svd(jac_nat, full_matrices=False)
    weak = sv < UNOBSERVABLE_SV * max(sv[0], 1e-300)
    bad: list[str] = []
    for row in vt[weak]:
        for i in np.flatnonzero(np.abs(row) > 0.3):
            if names[i] not in bad:
                bad.append(names[i])
    return bad


def accel_natural_jacobian(
    jac: np.ndarray, theta: np.ndarray, n_total: float, gravity: float
) -> np.ndarray:
    """Accel Jacobian (K, 9) in natural units: misalignment per rad, scale per
    relative change, bias per 1 g of raw offset; normalised by g·sqrt(N)."""
    s = theta[3:6]
    unit = np.concatenate([np.ones(3), s, gravity / s])
    return jac * unit[None, :] / (gravity * np.sqrt(n_total))


def gyro_natural_jacobian(jac: np.ndarray, theta: np.ndarray, dt_motion: float) -> np.ndarray:
    """Gyro Jacobian (rows, 12) in natural units: misalignment per rad, scale per
    relative change, bias per (1 rad / motion duration) of raw rate."""
    s = theta[6:9]
    unit = np.concatenate([np.ones(6), s, 1.0 / (s * max(dt_motion, 1e-9))])
    j = jac * unit[None, :]
    return j / max(np.sqrt(np.sum(j * j) / j.shape[1]), 1e-300)


def gyro_still_rates(
    gyro: np.ndarray, starts: np.ndarray, ends: np.ndarray, theta_g: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Calibrated mean rate (K, 3) rad/s of each static interval [starts, ends) —
    what the bias error is while the device is still — and each interval's length (K,)."""
    from station.calibration.model import gyro_matrix

    lens = ends - starts
    c = np.zeros((3, gyro.shape[0] + 1))
    np.cumsum(gyro.T - gyro[0][:, None], axis=1, out=c[:, 1:])
    means = ((c[:, ends] - c[:, starts]) / lens).T + gyro[0]
    return (means + theta_g[9:12]) @ gyro_matrix(theta_g).T, lens


def bias_drift(
    rates: np.ndarray, durations: np.ndarray, tau: np.ndarray, adev: np.ndarray
) -> tuple[float, float]:
    """Largest still-interval rate (rad/s) and the reduced χ² of all of them against
    the stability of the initial still period: a mean over τ seconds scatters by
    about the Allan deviation σ(τ) (so coloured noise is allowed for); ≈ 1 when
    the bias stays what it was. tau (T,), adev (T, 3): the still period's Allan curve."""
    lt = np.log(tau)
    x = np.log(np.clip(durations, tau[0], tau[-1]))
    se = np.exp(np.column_stack([np.interp(x, lt, np.log(adev[:, a])) for a in range(3)]))
    chi2 = float(np.sum((rates / se) ** 2) / rates.size)
    return float(np.max(np.linalg.norm(rates, axis=1))), chi2
