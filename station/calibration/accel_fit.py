"""Accelerometer fit on static intervals, from per-interval sufficient statistics.

Noise model: each static sample is ``Ta Ka (a_i + b) = g u_k + n_i`` with white
noise ``n_i ~ N(0, σ² I)`` in m/s² and an unknown gravity direction ``u_k`` per
interval (two angles, a nuisance parameter). Maximising the likelihood over
``u_k`` leaves, per interval k with n_k samples of raw mean ``ā_k``,

    e_k = sqrt(n_k) · (|Ta Ka (ā_k + b)| − g)          (m/s²)

so the fit minimises Σ_k e_k² over the 9 intrinsics. Why this residual and not
the seed's per-sample ``|g|² − |r_i|²``: it is the maximum-likelihood cost for
this noise model, so its covariance reaches the Cramér–Rao bound (the
per-sample squared-norm residual weights poses by ``|r|`` and treats tangential
noise as radial); it needs only the interval means, so the cost is
O(intervals), not O(samples); and ``sqrt(n_k)`` weights each pose by the
information it holds (all samples are used). The within-interval scatter
(sum of outer products of deviations) gives the per-sample noise level and the
per-sample residual RMS without another pass over the samples.

Uncertainty: ``cov = s² (JᵀJ)⁻¹`` with ``s²`` the larger of the within-interval
radial noise variance and the between-interval residual variance
``Σ e_k² / (K − p)`` (the latter catches model errors and coloured noise).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from station.calibration.errors import FitFailedError, TooFewPosesError
from station.calibration.lsq import levenberg_marquardt
from station.calibration.model import accel_dr_dtheta, accel_matrix, accel_params_from_matrix
from station.numeric import median

FULL = np.arange(9)
_IU = np.triu_indices(3)
SCALE_BIAS = np.arange(3, 9)


@dataclass
class IntervalStats:
    """Sufficient statistics of K static intervals.

    n: (K,) samples; mean: (K, 3) raw mean; scatter: (K, 3, 3) raw
    Σ (a_i − ā)(a_i − ā)ᵀ.
    """

    n: np.ndarray
    mean: np.ndarray
    scatter: np.ndarray

    def subset(self, keep: np.ndarray) -> IntervalStats:
        return IntervalStats(self.n[keep], self.mean[keep], self.scatter[keep])

    def __len__(self) -> int:
        return int(self.n.shape[0])


class CumulativeSums:
    """Prefix sums of an (n, 3) signal and its outer products: any interval's
    :class:`IntervalStats` in O(1). Values are taken relative to the first
    sample so float64 keeps the variance digits even for raw ADC counts."""

    def __init__(self, x: np.ndarray) -> None:
        self.ref = x[0].copy()
        d = x.T - self.ref[:, None]  # component-first: contiguous cumulative sums
        n = d.shape[1]
        iu = np.triu_indices(3)
        self.c1 = np.zeros((3, n + 1))
        np.cumsum(d, axis=1, out=self.c1[:, 1:])
        self.c2 = np.zeros((6, n + 1))
        np.cumsum(d[iu[0]] * d[iu[1]], axis=1, out=self.c2[:, 1:])

    def stats(self, starts: np.ndarray, ends: np.ndarray) -> IntervalStats:
        """Statistics of samples [starts[k], ends[k]) for each k."""
        n = (ends - starts).astype(float)
        s1 = (self.c1[:, ends] - self.c1[:, starts]).T
        s2 = (self.c2[:, ends] - self.c2[:, starts]).T
        mean_d = s1 / n[:, None]
        iu = _IU
        sc = np.zeros((len(n), 3, 3))
        sc[:, iu[0], iu[1]] = s2 - n[:, None] * mean_d[:, iu[0]] * mean_d[:, iu[1]]
        sc[:, iu[1], iu[0]] = sc[:, iu[0], iu[1]]
        return IntervalStats(n, mean_d + self.ref, sc)


def exact_stats(x: np.ndarray, starts: np.ndarray, ends: np.ndarray) -> IntervalStats:
    """Two-pass (exactly centred) statistics of samples [starts[k], ends[k]) of x (n, 3)."""
    lens = ends - starts
    offs = np.cumsum(lens) - lens
    idx = np.arange(int(lens.sum())) + np.repeat(starts - offs, lens)
    seg = np.repeat(np.arange(len(starts)), lens)
    n = lens.astype(float)
    xs = np.ascontiguousarray(x.T)[:, idx]  # (3, N) component-first
    mean = np.add.reduceat(xs, offs, axis=1) / n
    d = xs - mean[:, seg]
    iu = np.triu_indices(3)
    s2 = np.add.reduceat(d[iu[0]] * d[iu[1]], offs, axis=1).T
    sc = np.zeros((len(n), 3, 3))
    sc[:, iu[0], iu[1]] = s2
    sc[:, iu[1], iu[0]] = s2
    return IntervalStats(n, mean.T, sc)


# ---------------------------------------------------------------- residual/Jacobian
def interval_residuals(theta: np.ndarray, st: IntervalStats, gravity: float) -> np.ndarray:
    """e_k = sqrt(n_k) (|Ta Ka (ā_k + b)| − g), shape (K,), m/s²."""
    r = (st.mean + theta[6:9]) @ accel_matrix(theta).T
    return np.sqrt(st.n) * (np.linalg.norm(r, axis=1) - gravity)


def interval_jacobian(theta: np.ndarray, st: IntervalStats, gravity: float) -> np.ndarray:
    """∂e_k/∂theta (K, 9): sqrt(n_k) u_kᵀ ∂r_k/∂theta with u_k = r_k/|r_k|."""
    v = st.mean + theta[6:9]
    r = v @ accel_matrix(theta).T
    u = r / np.linalg.norm(r, axis=1, keepdims=True)
    return np.sqrt(st.n)[:, None] * np.einsum("ki,kij->kj", u, accel_dr_dtheta(theta, v))


def radial_scatter(theta: np.ndarray, st: IntervalStats) -> np.ndarray:
    """Σ_i (u_kᵀ(r_i − r̄_k))² per interval (K,), m²/s⁴: within-interval radial spread."""
    m = accel_matrix(theta)
    r = (st.mean + theta[6:9]) @ m.T
    u = r / np.linalg.norm(r, axis=1, keepdims=True)
    w = u @ m  # (K, 3): u_kᵀ M
    return np.einsum("ki,kij,kj->k", w, st.scatter, w)


def per_residual_cost(theta: np.ndarray, st: IntervalStats, gravity: float) -> float:
    """Mean squared radial deviation per static sample, m²/s⁴ (first-order in the
    sample's deviation from its interval mean): the detector's sweep cost."""
    e = interval_residuals(theta, st, gravity)
    return float((np.sum(radial_scatter(theta, st)) + e @ e) / np.sum(st.n))


# ----------------------------------------------------------------- initial guess
def _quadric_fit(
    x: np.ndarray, w: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray] | None:
    """Ellipsoid ``(x − c)ᵀ A (x − c) = 1`` through points x (k, 3) by linear least
    squares (smallest singular vector of the quadric design matrix). None if the
    result is not an ellipsoid."""
    d = np.column_stack(
        [
            x[:, 0] ** 2,
            x[:, 1] ** 2,
            x[:, 2] ** 2,
            2 * x[:, 0] * x[:, 1],
            2 * x[:, 0] * x[:, 2],
            2 * x[:, 1] * x[:, 2],
            2 * x[:, 0],
            2 * x[:, 1],
            2 * x[:, 2],
            np.ones(len(x)),
        ]
    )
    if w is not None:
        d = d * w[:, None]
    _, _, vt = np.linalg.svd(d, full_matrices=False)
    p = vt[-1]
    a = np.array([[p[0], p[3], p[4]], [p[3], p[1], p[5]], [p[4], p[5], p[2]]])
    if np.trace(a) < 0:
        a, p = -a, -p
    try:
        c = -np.linalg.solve(a, p[6:9])
    except np.linalg.LinAlgError:
        return None
    scale = c @ a @ c - p[9]
    if not np.isfinite(scale) or scale <= 0:
        return None
    a = a / scale
    if np.any(np.linalg.eigvalsh(a) <= 0):
        return None
    return a, c


def initial_guess(means: np.ndarray, gravity: float) -> np.ndarray:
    """Starting point (9,) for any raw units, from the interval means (K, 3).

    The means lie on the ellipsoid ``|M (a − c)| = g``; an ellipsoid fit in
    normalised coordinates (centred and divided by the spread, so ADC counts
    around 32768 and data in g or m/s² all look alike) gives ``A = MᵀM/g²``, and
    its Cholesky factor is the upper-triangular ``M = Ta Ka`` exactly. When the
    poses cannot define an ellipsoid (too few, or all in one plane) a sphere
    around the mean of the poses is used instead.
    """
    center0 = means.mean(axis=0)
    spread = float(median(np.linalg.norm(means - center0, axis=1)))
    if not np.isfinite(spread) or spread <= 0:
        spread = 1.0
    x = (means - center0) / spread
    q = _quadric_fit(x) if len(x) >= 9 else None
    if q is not None:
        a, c = q
        u_up = np.linalg.cholesky(a).T  # A = Uᵀ U, U upper triangular, positive diagonal
        m = gravity * u_up / spread
        bias = -(center0 + spread * c)
    else:
        r = float(np.mean(np.linalg.norm(x, axis=1))) * spread
        m = np.eye(3) * (gravity / r)
        bias = -center0
    return accel_params_from_matrix(m, bias)


# ---------------------------------------------------------------------- the fit
@dataclass
class WeakPrior:
    """Weak Gaussian prior rows ``w (θ − θ₀)/τ`` that only pin directions the poses
    cannot observe (all poses in one plane, too few poses): ``τ`` is 0.1 rad of
    misalignment, 20 % of scale, 1 g of bias (raw); ``w`` the per-sample noise, so
    against a well-spread set of poses the prior weighs ~10⁻⁶ of the data."""

    theta0: np.ndarray
    weight: np.ndarray

    @classmethod
    def around(cls, theta0: np.ndarray, st: IntervalStats, gravity: float) -> WeakPrior:
        s = np.abs(theta0[3:6])
        tau = np.concatenate([np.full(3, 0.1), 0.2 * s, gravity / s])
        within = float(np.sum(radial_scatter(theta0, st)) / max(np.sum(st.n - 1), 1))
        sigma = math.sqrt(max(within, (1e-6 * gravity) ** 2))
        return cls(theta0.copy(), sigma / tau)

    def residuals(self, theta: np.ndarray) -> np.ndarray:
        return self.weight * (theta - self.theta0)


def quick_fit(theta0: np.ndarray, st: IntervalStats, gravity: float, iters: int = 8) -> np.ndarray:
    """A few damped Gauss–Newton steps (9 parameters, numpy only): the detector's
    sweep fits many candidate interval sets from a warm start, where scipy's
    per-call overhead would dominate. The final fit uses :func:`fit_accel`."""
    th = np.asarray(theta0, float).copy()
    prior = WeakPrior.around(th, st, gravity)

    def res(x: np.ndarray) -> np.ndarray:
        return np.concatenate([interval_residuals(x, st, gravity), prior.residuals(x)])

    e = res(th)
    cost = float(e @ e)
    lam = 1e-6
    for _ in range(iters):  # iterations, not samples
        j = np.vstack([interval_jacobian(th, st, gravity), np.diag(prior.weight)])
        norm = np.linalg.norm(j, axis=0)
        norm = np.where(norm > 0, norm, 1.0)
        js = j / norm
        a = js.T @ js
        g = js.T @ e
        while True:
            step = -np.linalg.solve(a + lam * np.diag(np.diag(a) + 1e-12), g) / norm
            th_new = th + step
            e_new = res(th_new)
            c_new = float(e_new @ e_new)
            if c_new <= cost or lam > 1e6:
                break
            lam *= 10.0
        if c_new > cost:
            break
        done = cost - c_new <= 1e-7 * max(cost, 1e-300)  # ~1e-3 sigma of the parameters
        th, e, cost = th_new, e_new, c_new
        lam = max(lam / 10.0, 1e-9)
        if done:
            break
    return th


@dataclass
class AccelFit:
    """Result of :func:`fit_accel`. theta/std (9,) DESIGN order; cov (9, 9);
    residuals (K,) e_k of every interval (outliers included) at theta;
    outlier (K,) bool; sigma: per-sample radial noise, m/s²."""

    theta: np.ndarray
    cov: np.ndarray
    std: np.ndarray
    residuals: np.ndarray
    outlier: np.ndarray
    sigma: float
    scale_factor: float
    jacobian: np.ndarray
    free: np.ndarray
    nfev: int = 0
    info: dict = field(default_factory=dict)


def _solve(
    theta0: np.ndarray, st: IntervalStats, gravity: float, free: np.ndarray, prior: WeakPrior
) -> tuple[np.ndarray, int]:
    base = theta0.copy()
    pj = np.diag(prior.weight)[:, free]

    def fun(x: np.ndarray) -> np.ndarray:
        th = base.copy()
        th[free] = x
        return np.concatenate([interval_residuals(th, st, gravity), prior.residuals(th)])

    def jac(x: np.ndarray) -> np.ndarray:
        th = base.copy()
        th[free] = x
        return np.vstack([interval_jacobian(th, st, gravity)[:, free], pj])

    sol = levenberg_marquardt(fun, theta0[free], jac, xtol=1e-12, ftol=1e-12)
    th = base.copy()
    th[free] = sol.x
    return th, int(sol.nfev)


def covariance(jac: np.ndarray, s2: float) -> np.ndarray:
    """s² (JᵀJ)⁻¹ computed with column scaling (ADC-count biases and 1/413
    scales differ by 10⁷); an unobservable direction gets a huge, finite variance."""
    norm = np.linalg.norm(jac, axis=0)
    norm = np.where(norm > 0, norm, 1.0)
    js = jac / norm
    info = js.T @ js
    ridge = 1e-12 * max(np.trace(info), 1e-300)
    inv = np.linalg.inv(info + ridge * np.eye(info.shape[0]))
    return s2 * inv / np.outer(norm, norm)


def fit_accel(
    st: IntervalStats,
    gravity: float,
    theta0: np.ndarray | None = None,
    model: str = "full",
    robust: bool = True,
    outlier_sigma: float = 5.0,
    max_outlier_fraction: float = 0.2,
    inflation: float = 1.0,
    exclude: np.ndarray | None = None,
    held: np.ndarray | None = None,
) -> AccelFit:
    """Levenberg–Marquardt fit of the accelerometer intrinsics on interval statistics.

    ``model``: ``full`` (9 parameters) or ``scale_bias`` (misalignment fixed at 0).
    With ``robust``, intervals whose normalised residual exceeds
    ``outlier_sigma`` (a bumped or drifting pose) are dropped one at a time,
    worst first, and the fit repeated; they are reported in ``outlier``.
    ``inflation`` (≥ 1): the integrated autocorrelation time τ of the noise
    (:mod:`effective_samples`): an interval of n samples holds n/τ independent
    ones, so the noise of its mean is τ × the within-interval variance / n.
    ``exclude`` (K,) bool: intervals left out from the start (e.g. saturated),
    reported in ``outlier``. ``held``: indices of parameters kept at their starting
    value (misalignment at 0) besides the model's: the observability policy holds
    only what the poses cannot determine.
    """
    free = FULL if model == "full" else SCALE_BIAS
    if held is not None and len(held):
        free = np.array([i for i in free if i not in {int(h) for h in held}], dtype=int)
    tau = max(float(inflation), 1.0)
    k = len(st)
    if k < len(free):
        raise TooFewPosesError(k, len(free))
    th = initial_guess(st.mean, gravity) if theta0 is None else np.asarray(theta0, float).copy()
    if model != "full":
        th[0:3] = 0.0
    held_mis = [i for i in range(3) if i not in free]
    th[held_mis] = 0.0
    prior = WeakPrior.around(th, st, gravity)
    keep = np.ones(k, dtype=bool) if exclude is None else ~np.asarray(exclude, bool)
    nfev = 0
    max_out = int(max_outlier_fraction * k) + int(k - keep.sum())
    while True:
        sub = st.subset(keep)
        th, nf = _solve(th, sub, gravity, free, prior)
        nfev += nf
        e = interval_residuals(th, st, gravity)
        dof = max(int(keep.sum()) - len(free), 1)
        within = tau * float(np.sum(radial_scatter(th, sub)) / max(np.sum(sub.n - 1), 1))
        between = float(e[keep] @ e[keep] / dof)
        if not robust or (~keep).sum() >= max_out or keep.sum() <= len(free) + 1:
            break
        # robust spread of e: the white-noise level, or the MAD when model errors dominate
        mad = 1.4826 * float(median(np.abs(e[keep] - median(e[keep]))))
        scale = max(np.sqrt(within), mad, 1e-300)
        z = np.where(keep, np.abs(e) / scale, 0.0)
        worst = int(np.argmax(z))
        if z[worst] <= outlier_sigma:
            break
        keep[worst] = False
    if not np.all(np.isfinite(th)) or np.any(th[3:6] <= 0):
        raise FitFailedError(
            "the accelerometer fit did not converge to a physical solution",
            hint="check that the recording has still poses spread over many orientations",
        )
    jac_full = interval_jacobian(th, st.subset(keep), gravity)
    s2 = max(within, between)
    cov = np.zeros((9, 9))
    jp = np.vstack([jac_full, np.diag(prior.weight * math.sqrt(s2 / max(within, 1e-300)))])
    cov[np.ix_(free, free)] = covariance(jp[:, free], s2)
    return AccelFit(
        theta=th,
        cov=cov,
        std=np.sqrt(np.diag(cov)),
        residuals=e,
        outlier=~keep,
        sigma=float(np.sqrt(within / tau)),
        scale_factor=float(np.sqrt(s2)),
        jacobian=jac_full,
        free=free,
        nfev=nfev,
        info={"within_var": within, "between_var": between, "dof": dof, "inflation": tau},
    )


# ------------------------------------------------------------ information / bound
def fisher_information_accel(
    gravity_dirs: np.ndarray,
    params: np.ndarray,
    n_samples_per_pose: np.ndarray | float,
    noise_std: float,
    gravity: float = 9.80665,
) -> np.ndarray:
    """Fisher information (9, 9) of the accelerometer intrinsics for poses.

    gravity_dirs: (m, 3) body-frame gravity directions (what the accelerometer
    reads at rest, any length); params: (9,) intrinsics in DESIGN order (the
    current estimate); n_samples_per_pose: (m,) or scalar; noise_std: white
    noise per sample in m/s² (isotropic, after calibration). The unknown true
    direction of each pose is a nuisance parameter: the Schur complement that
    eliminates its two angles keeps only the radial derivative, so this is
    Σ_k n_k/σ² j_k j_kᵀ with j_k = ∂|Ta Ka (a_k + b)|/∂theta at the raw mean
    a_k of that pose. Its inverse is the Cramér–Rao bound of the 9 parameters.
    """
    u = np.asarray(gravity_dirs, float)
    u = u / np.linalg.norm(u, axis=1, keepdims=True)
    theta = np.asarray(params, float)
    n = np.broadcast_to(np.asarray(n_samples_per_pose, float), (len(u),))
    m = accel_matrix(theta)
    v = np.linalg.solve(m, (gravity * u).T).T  # a + b of each pose, raw
    j = np.einsum("ki,kij->kj", u, accel_dr_dtheta(theta, v))
    return (j * (n / noise_std**2)[:, None]).T @ j


def cramer_rao_std(
    gravity_dirs: np.ndarray,
    params: np.ndarray,
    n_samples_per_pose: np.ndarray | float,
    noise_std: float,
    gravity: float = 9.80665,
) -> np.ndarray:
    """1-sigma Cramér–Rao bound (9,) of the accelerometer intrinsics (see
    :func:`fisher_information_accel`)."""
    info = fisher_information_accel(gravity_dirs, params, n_samples_per_pose, noise_std, gravity)
    return np.sqrt(np.diag(np.linalg.inv(info)))
