"""Quality checks of a calibration: plain-language flags for the operator.

Each flag is ``{"code", "severity": "info"|"warning"|"error", "message"}``.
"""

from __future__ import annotations

import math

import numpy as np

from station.calibration.errors import CalibrationError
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

# ------------------------------------------------------------------ observability
#: What the poses must determine for a parameter group to be fitted rather than held
#: at nominal: the fit's own 1σ, in natural units, must not exceed the spread the
#: parameter has a priori (what holding it at nominal costs). A group whose 1σ is
#: larger is better held: its fitted value would be mostly noise, and a weakly seen
#: misalignment leaks into the scales (the issue's six-face session: 12 % in one
#: scale). Natural units: misalignment rad; scale relative to itself; bias in g
#: (accelerometer) of raw offset. The limits sit 5–20× below the weak priors of the
#: fits (0.1 rad, 20 %, 1 g), so the priors never decide, and far above any
#: floating-point effect, so another BLAS takes the same decision.
SPREAD_MISALIGNMENT = 0.01  # rad: MEMS axes are typically within ~0.5° of orthogonal
SPREAD_SCALE = 0.02  # relative: MEMS scale factors are typically within ~2 % of nominal
SPREAD_ACCEL_BIAS_G = 0.05  # g: MEMS accelerometer offsets are typically within ~50 mg
#: a pose "has an axis near vertical" when the axis is within this angle of gravity
NEAR_VERTICAL_DEG = 30.0


class PoseCoverageError(CalibrationError):
    """The poses cannot determine even the smallest model (per-axis scale and bias)
    of the accelerometer, e.g. every pose in one plane. ``missing`` names the axes
    that never pointed near vertical (``["x"]``), ``parameters`` the undetermined ones."""

    code = "pose_coverage"

    def __init__(
        self, message: str, *, hint: str, missing: list[str], parameters: list[str]
    ) -> None:
        super().__init__(message, hint=hint)
        self.missing = list(missing)
        self.parameters = list(parameters)


def accel_natural_std(theta: np.ndarray, std: np.ndarray, gravity: float) -> np.ndarray:
    """1σ (9,) of the accelerometer parameters in natural units: misalignment rad,
    scale relative, bias in g of raw offset (DESIGN order)."""
    s = np.abs(theta[3:6])
    return np.concatenate([std[0:3], std[3:6] / s, std[6:9] * s / gravity])


def gyro_natural_std(theta: np.ndarray, std: np.ndarray) -> np.ndarray:
    """1σ (9,) of the gyro misalignment (rad) and scale (relative), DESIGN order."""
    return np.concatenate([std[0:6], std[6:9] / np.abs(theta[6:9])])


def undetermined(
    nat_std: np.ndarray, free: np.ndarray, n_mis: int, bias_limit: float | None
) -> dict[str, list[int]]:
    """Parameter indices whose natural 1σ exceeds the a-priori spread, per group
    (``misalignment`` / ``scale`` / ``bias``), among the ``free`` ones. A non-finite
    1σ (a singular fit) counts as undetermined. Groups with none are left out."""
    limits = np.concatenate(
        [
            np.full(n_mis, SPREAD_MISALIGNMENT),
            np.full(3, SPREAD_SCALE),
            np.full(3, np.inf if bias_limit is None else bias_limit),
        ]
    )[: len(nat_std)]
    out: dict[str, list[int]] = {}
    for i in free:
        i = int(i)
        if i >= len(nat_std):
            continue
        if not (np.isfinite(nat_std[i]) and nat_std[i] <= limits[i]):
            group = "misalignment" if i < n_mis else ("scale" if i < n_mis + 3 else "bias")
            out.setdefault(group, []).append(i)
    return out


def pose_axis_coverage(u: np.ndarray) -> np.ndarray:
    """(3, 2) smallest angle, degrees, between gravity and +axis / −axis over the
    poses u (K, 3) (unit gravity directions, body frame): 0 = a pose had that
    axis exactly vertical (pointing down along gravity for +, up for −)."""
    c = np.clip(u, -1.0, 1.0)
    return np.degrees(np.arccos(np.stack([c.max(axis=0), (-c).max(axis=0)], axis=1)))


def missing_axes(u: np.ndarray, axes: list[int]) -> list[str]:
    """Names ("+x", "−z", ...) of the axis directions among ``axes`` that no pose had
    within NEAR_VERTICAL_DEG of vertical."""
    cov = pose_axis_coverage(u)
    out = []
    for a in axes:
        for j, sign in enumerate("+-"):
            if cov[a, j] > NEAR_VERTICAL_DEG:
                out.append(f"{sign}{AXES[a]}")
    return out


def near_faces(u: np.ndarray, tol_deg: float = 10.0) -> bool:
    """True when every pose u (K, 3) is within tol_deg of one of the six faces
    (an axis along gravity): such poses cannot show the accelerometer misalignment,
    which enters |a| through products of two axes' readings."""
    return bool(np.all(np.max(np.abs(u), axis=1) >= math.cos(math.radians(tol_deg))))


#: the pair of axes whose readings each accelerometer misalignment multiplies
#: (∂|a|/∂a_yz ∝ u_x u_y, ∂/∂a_zy ∝ u_x u_z, ∂/∂a_zx ∝ u_y u_z)
ACCEL_MISALIGNMENT_AXES = {"a_yz": "x and y", "a_zy": "x and z", "a_zx": "y and z"}


#: the fits' weak priors (accel_fit.WeakPrior, gyro_fit): a 1σ near these is the
#: prior's, not the data's — the data did not bound the parameter at all
PRIOR_STD = {"misalignment": 0.1, "scale": 0.2, "bias": 1.0}


def fmt_std(value: float, kind: str) -> str:
    """'±3.4°' / '±5.5 %' / '±0.12 g' for a natural-unit 1σ of group ``kind``;
    'unbounded' when the data do not bound it (1σ over half the weak prior's)."""
    if not np.isfinite(value) or value > 0.5 * PRIOR_STD.get(kind, np.inf):
        return "unbounded"
    if kind == "misalignment":
        return f"±{math.degrees(value):.2g}°"
    if kind == "scale":
        return f"±{100 * value:.2g} %"
    return f"±{value:.2g} g"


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
