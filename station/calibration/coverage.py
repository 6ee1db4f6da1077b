"""Pose coverage and next-best-pose guidance for the multi-position method (pure numpy).

The accelerometer cost of DESIGN section 2 only sees the *norm* of the
calibrated specific force, ``e = |Ta Ka (a + ba)| - g``, so the unknown true
gravity direction of each pose drops out and the 9 intrinsics
``[a_yz, a_zy, a_zx, s_x, s_y, s_z, b_x, b_y, b_z]`` are the only parameters.
For a pose with body-frame gravity direction ``u`` (unit vector, the
direction the accelerometer reads at rest), ``r = Ta Ka (a + b) = g u`` and

    de/db_j   = (u^T Ta Ka)_j
    de/ds_j   = (u^T Ta)_j (a + b)_j
    de/da_yz  = -u_x s_y (a + b)_y
    de/da_zy  = +u_x s_z (a + b)_z
    de/da_zx  = -u_y s_z (a + b)_z

With ``n`` samples of white noise ``sigma`` (raw units) averaged per pose the
pose adds ``n / sigma^2 * J^T J`` to the Fisher information.

* :func:`accel_jacobian` / :func:`fisher_information` — the above, vectorised over poses.
* :func:`coverage` — D-efficiency of the poses so far against a uniform sphere
  (1.0 = as informative per pose as poses spread evenly over the sphere; 0 with
  fewer than 9 poses or all poses in one plane) and the least determined parameter.
* :func:`choose_next` / :func:`next_best_direction` — the candidate gravity
  direction to prompt next (soft-worst 1σ + D-optimal increment, optionally per
  second of the operator's turn, the first poses planned as a set by
  :func:`plan_design`), ties decided by :func:`pick_deterministic`.
* :func:`predicted_std`, :func:`group_std`, :func:`hold_time_needed`,
  :func:`warmup_time_needed` — stop when good enough; holds and warm-up sized
  by the measured noise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: parameter names in DESIGN section 2 order (covariance rows of the accel fit)
ACCEL_PARAMETERS: tuple[str, ...] = (
    "accelerometer.misalignment.a_yz",
    "accelerometer.misalignment.a_zy",
    "accelerometer.misalignment.a_zx",
    "accelerometer.scale.s_x",
    "accelerometer.scale.s_y",
    "accelerometer.scale.s_z",
    "accelerometer.bias.b_x",
    "accelerometer.bias.b_y",
    "accelerometer.bias.b_z",
)

#: prior 1-sigma of each parameter for a MEMS accelerometer with SI raw units
#: (misalignment rad, relative scale, bias m/s²); only used to compare parameters
#: of different units with each other and to regularise before 9 poses exist.
DEFAULT_PRIOR_STD = np.array([0.05, 0.05, 0.05, 0.1, 0.1, 0.1, 1.0, 1.0, 1.0])


def fibonacci_sphere(n: int) -> np.ndarray:
    """(n, 3) unit vectors spread evenly over the sphere (deterministic lattice)."""
    if n < 1:
        raise ValueError("fibonacci_sphere needs n >= 1")
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    r = np.sqrt(np.clip(1.0 - z * z, 0.0, None))
    phi = i * math.pi * (3.0 - math.sqrt(5.0))
    return np.column_stack([r * np.cos(phi), r * np.sin(phi), z])


def _unit_rows(v: np.ndarray) -> np.ndarray:
    v = np.atleast_2d(np.asarray(v, dtype=float))
    if v.shape[-1] != 3:
        raise ValueError(f"directions must have shape (m, 3), not {v.shape}")
    norm = np.linalg.norm(v, axis=1, keepdims=True)
    if np.any(norm < 1e-12):
        raise ValueError("a gravity direction has zero length")
    return v / norm


def accel_jacobian(
    gravity_dirs: np.ndarray,
    misalignment: np.ndarray | None = None,
    scale: np.ndarray | None = None,
    gravity: float = 9.80665,
) -> np.ndarray:
    """Jacobian of the norm residual at each pose.

    The bias does not appear: J depends on the raw reading only through
    ``a + b``, which is fixed by the pose (``Ta Ka (a + b) = g u``).

    Args:
        gravity_dirs: (m, 3) body-frame gravity directions (normalised here).
        misalignment, scale: (3,) current estimate (DESIGN section 2
            convention; default zeros and ones, i.e. raw in SI units).
        gravity: local g, m/s².

    Returns:
        (m, 9) d e / d theta in the order of :data:`ACCEL_PARAMETERS`.
    """
    u = _unit_rows(gravity_dirs)
    mis = np.zeros(3) if misalignment is None else np.asarray(misalignment, float)
    s = np.ones(3) if scale is None else np.asarray(scale, float)
    a_yz, a_zy, a_zx = mis
    t = np.array([[1.0, -a_yz, a_zy], [0.0, 1.0, -a_zx], [0.0, 0.0, 1.0]])
    tk = t * s[None, :]
    # a + b for the raw reading that the current model maps to g u
    apb = np.linalg.solve(tk, (gravity * u).T).T  # (m, 3)
    ut = u @ t  # (m, 3)
    jac = np.empty((u.shape[0], 9))
    jac[:, 0] = -u[:, 0] * s[1] * apb[:, 1]
    jac[:, 1] = u[:, 0] * s[2] * apb[:, 2]
    jac[:, 2] = -u[:, 1] * s[2] * apb[:, 2]
    jac[:, 3:6] = ut * apb
    jac[:, 6:9] = u @ tk
    return jac


def fisher_information(
    gravity_dirs: np.ndarray,
    samples_per_pose: np.ndarray | float = 300.0,
    noise_std: float = 0.01,
    **model: object,
) -> np.ndarray:
    """(9, 9) Fisher information of the accel intrinsics from static poses.

    ``samples_per_pose``: scalar or (m,) samples averaged per pose;
    ``noise_std``: white noise per sample and axis (raw units); ``model``:
    keyword arguments of :func:`accel_jacobian`.
    """
    dirs = np.atleast_2d(np.asarray(gravity_dirs, float))
    if dirs.size == 0:
        return np.zeros((9, 9))
    jac = accel_jacobian(dirs, **model)  # type: ignore[arg-type]
    w = np.broadcast_to(np.asarray(samples_per_pose, float), (jac.shape[0],)) / noise_std**2
    return (jac * w[:, None]).T @ jac


@dataclass(frozen=True)
class Coverage:
    """How well the poses so far determine the accelerometer model.

    ``score``: D-efficiency against poses spread uniformly over the sphere, in
    [0, 1]; ``worst_parameter``: name of the parameter with the largest
    prior-normalised posterior std; ``normalised_std``: (9,) those stds
    (1.0 = nothing learnt beyond the prior).
    """

    score: float
    worst_parameter: str
    normalised_std: np.ndarray

    def as_dict(self) -> dict[str, object]:
        return {"score": round(self.score, 4), "worst_parameter": self.worst_parameter}


_UNIFORM_CACHE: dict[float, float] = {}


def _uniform_logdet(gravity: float) -> float:
    """log det of the per-pose information of a uniform sphere design (unit weights)."""
    if gravity not in _UNIFORM_CACHE:
        jac = accel_jacobian(fibonacci_sphere(2000), gravity=gravity)
        sign, logdet = np.linalg.slogdet(jac.T @ jac / jac.shape[0])
        _UNIFORM_CACHE[gravity] = float(logdet) if sign > 0 else -math.inf
    return _UNIFORM_CACHE[gravity]


def _normalised_information(
    gravity_dirs: np.ndarray,
    samples_per_pose: np.ndarray | float,
    noise_std: float,
    prior_std: np.ndarray,
    gravity: float,
) -> np.ndarray:
    fisher = fisher_information(gravity_dirs, samples_per_pose, noise_std, gravity=gravity)
    return fisher * np.outer(prior_std, prior_std)


def coverage(
    gravity_dirs: np.ndarray,
    samples_per_pose: np.ndarray | float = 300.0,
    noise_std: float = 0.01,
    prior_std: np.ndarray = DEFAULT_PRIOR_STD,
    gravity: float = 9.80665,
) -> Coverage:
    """Coverage of the poses so far; see :class:`Coverage`. ``gravity_dirs``: (m, 3)."""
    dirs = np.asarray(gravity_dirs, float).reshape(-1, 3)
    prior_std = np.asarray(prior_std, float)
    score = 0.0
    if dirs.shape[0] >= 9:
        jac = accel_jacobian(dirs, gravity=gravity)
        sign, logdet = np.linalg.slogdet(jac.T @ jac / dirs.shape[0])
        if sign > 0:
            score = float(min(1.0, math.exp((logdet - _uniform_logdet(gravity)) / 9.0)))
    info = _normalised_information(dirs, samples_per_pose, noise_std, prior_std, gravity)
    cov = np.linalg.inv(info + np.eye(9))
    nstd = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    return Coverage(score, ACCEL_PARAMETERS[int(np.argmax(nstd))], nstd)


def angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angles (degrees) between rows of ``a`` (m, 3) and rows of ``b`` (k, 3): (m, k)."""
    cos = np.clip(_unit_rows(a) @ _unit_rows(b).T, -1.0, 1.0)
    return np.degrees(np.arccos(cos))


#: relative tolerance below which two candidates' criteria count as equal: far above
#: the rounding of any BLAS (~1e-12 here), far below a difference that matters
DECISION_RTOL = 1e-6


def pick_deterministic(
    primary: np.ndarray, *secondary: np.ndarray, rtol: float = DECISION_RTOL
) -> int:
    """Index of the smallest ``primary`` with ties decided without floating-point noise.

    Candidates within ``rtol`` (relative to the spread of scale, at least 1e-300)
    of the best primary value count as equal; among them each ``secondary`` key
    (same length, smaller is better) filters the same way in turn; the lowest
    index of what is left wins. So a decision can only flip when a value sits
    within ~1e-12 of a tolerance boundary, never between two candidates whose
    criteria differ by rounding.

    Args:
        primary: (k,) finite criterion, smaller is better.
        secondary: (k,) further criteria, smaller is better.
    Returns:
        index into the arrays.
    """
    keep = np.arange(np.asarray(primary).shape[0])
    if keep.size == 0:
        raise ValueError("no candidates to choose from")
    for key in (primary, *secondary):
        vals = np.asarray(key, float)[keep]
        best = float(vals.min())
        tol = rtol * max(abs(best), float(np.abs(vals).max()) * 1e-3, 1e-300)
        keep = keep[vals <= best + tol]
        if keep.size == 1:
            break
    return int(keep[0])


def posterior_covariance(
    gravity_dirs: np.ndarray,
    samples_per_pose: np.ndarray | float = 300.0,
    noise_std: float = 0.01,
    prior_std: np.ndarray = DEFAULT_PRIOR_STD,
    gravity: float = 9.80665,
) -> np.ndarray:
    """(9, 9) covariance of the accel intrinsics (physical units) after the poses.

    A proper Gaussian prior of std ``prior_std`` (9,) makes it finite from the
    first pose: ``C = diag(p) (I + diag(p) F diag(p))^-1 diag(p)``.
    """
    prior_std = np.asarray(prior_std, float)
    dirs = np.asarray(gravity_dirs, float).reshape(-1, 3)
    info = _normalised_information(dirs, samples_per_pose, noise_std, prior_std, gravity)
    ncov = _spd_inverse(info + np.eye(9))
    return ncov * np.outer(prior_std, prior_std)


def _spd_inverse(m: np.ndarray) -> np.ndarray:
    """Inverse of a symmetric positive definite matrix, symmetric to the last bit."""
    m = 0.5 * (m + m.T)
    inv = np.linalg.inv(m)
    return 0.5 * (inv + inv.T)


def _candidate_variances(
    ncov: np.ndarray, jac_n: np.ndarray, weight: float
) -> tuple[np.ndarray, np.ndarray]:
    """Normalised posterior variances (k, 9) after adding each candidate, and the
    D-optimal increment log(1 + w j^T C j) (k,) (rank-1 Sherman–Morrison, all at once)."""
    cj = jac_n @ ncov  # (k, 9)
    quad = np.clip(np.einsum("ij,ij->i", jac_n, cj), 0.0, None)
    new_var = np.diag(ncov)[None, :] - cj * cj / (1.0 / weight + quad)[:, None]
    return np.clip(new_var, 0.0, None), np.log1p(weight * quad)


def _soft_worst(var: np.ndarray, scale2: np.ndarray, p: float) -> np.ndarray:
    """log of the p-norm of var / scale² over the last axis: a smooth "worst parameter"
    (p = 4 weighs the worst ~3x more than a plain sum; max would flip between parameters)."""
    r = var / scale2
    top = r.max(axis=-1, keepdims=True)
    top = np.where(top > 0, top, 1.0)
    return (np.log(top[..., 0]) + np.log(((r / top) ** p).sum(axis=-1)) / p) * 0.5


def _allowed(cand: np.ndarray, dirs: np.ndarray, min_separation_deg: float) -> np.ndarray:
    """(k,) candidates at least ``min_separation_deg`` from every row of ``dirs``."""
    if dirs.shape[0] == 0:
        return np.ones(cand.shape[0], bool)
    # 1e-9° slack: a candidate exactly at the separation stays allowed on any machine
    return angle_deg(cand, dirs).min(axis=1) >= min_separation_deg - 1e-9


def plan_design(
    gravity_dirs: np.ndarray,
    candidates: np.ndarray,
    size: int,
    *,
    min_separation_deg: float = 20.0,
    samples_per_pose: float = 300.0,
    noise_std: float = 0.01,
    prior_std: np.ndarray = DEFAULT_PRIOR_STD,
    target_std: np.ndarray | None = None,
    gravity: float = 9.80665,
    p: float = 4.0,
    d_weight: float = 0.5,
    max_passes: int = 8,
) -> np.ndarray:
    """Indices of candidates that best complete the poses so far to ``size`` poses.

    The design criterion is the one :func:`choose_next` reduces, for the whole
    set: ``0.5 log ||var / t²||_4 - d_weight · log det(I + F_n) / 18``. A greedy
    start, then exchanges (Fedorov): each planned pose is replaced by the
    candidate that lowers the criterion most, while any does by more than
    :data:`DECISION_RTOL`; ties go to the lower index. Planned poses keep
    ``min_separation_deg`` from the poses so far and from each other.

    Returns:
        (j,) int indices into ``candidates``, j <= size - len(gravity_dirs)
        (fewer when too few candidates are allowed), in planning order.
    """
    dirs = np.asarray(gravity_dirs, float).reshape(-1, 3)
    cand = _unit_rows(candidates)
    prior_std = np.asarray(prior_std, float)
    tgt = prior_std if target_std is None else np.asarray(target_std, float)
    scale2 = (tgt / prior_std) ** 2
    w = samples_per_pose / noise_std**2
    jac_n = accel_jacobian(cand, gravity=gravity) * prior_std[None, :]
    info0 = _normalised_information(dirs, samples_per_pose, noise_std, prior_std, gravity)
    info0 = info0 + np.eye(9)
    sep_ok = angle_deg(cand, cand) >= min_separation_deg - 1e-9  # (k, k)
    free = _allowed(cand, dirs, min_separation_deg)

    def totals(base: np.ndarray, idx: np.ndarray) -> np.ndarray:
        # criterion of base + each candidate idx (rank-1, all at once)
        ncov = _spd_inverse(base)
        new_var, d_gain = _candidate_variances(ncov, jac_n[idx], w)
        logdet = np.linalg.slogdet(base)[1]
        return _soft_worst(new_var, scale2, p) - d_weight * (logdet + d_gain) / 18.0

    def available(chosen: list[int], skip: int | None = None) -> np.ndarray:
        ok = free.copy()
        for k, c in enumerate(chosen):
            if k != skip:
                ok &= sep_ok[c]
                ok[c] = False
        return np.flatnonzero(ok)

    chosen: list[int] = []
    info = info0.copy()
    for _ in range(max(0, size - dirs.shape[0])):
        idx = available(chosen)
        if idx.size == 0:
            break
        c = int(idx[pick_deterministic(totals(info, idx))])
        chosen.append(c)
        info = info + w * np.outer(jac_n[c], jac_n[c])
    if not chosen:
        return np.zeros(0, int)
    current = float(totals(info - w * np.outer(jac_n[chosen[0]], jac_n[chosen[0]]),
                           np.array([chosen[0]]))[0])  # fmt: skip
    for _ in range(max_passes):
        improved = False
        for k in range(len(chosen)):
            base = info - w * np.outer(jac_n[chosen[k]], jac_n[chosen[k]])
            idx = available(chosen, skip=k)
            if idx.size == 0:
                continue
            vals = totals(base, idx)
            j = pick_deterministic(vals)
            if vals[j] < current - DECISION_RTOL * max(abs(current), 1.0):
                chosen[k] = int(idx[j])
                info = base + w * np.outer(jac_n[chosen[k]], jac_n[chosen[k]])
                current = float(vals[j])
                improved = True
        if not improved:
            break
    return np.array(chosen, int)


#: a pose this close to a planned one counts as that planned pose (degrees)
PLAN_MATCH_DEG = 10.0


def _planned_rest(dirs: np.ndarray, cand: np.ndarray, horizon: int, **kwargs: object) -> np.ndarray:
    """The planned poses still to take (indices into ``cand``).

    The plan is made from the first pose alone and kept while every later pose
    matches a planned one (within :data:`PLAN_MATCH_DEG`): re-planning at every
    step from a different partial set lands in other local optima and loses
    what the first plan had. A pose off the plan re-plans from all poses so far.
    Stateless, so the same poses always give the same answer.
    """
    plan = plan_design(dirs[:1], cand, horizon, **kwargs)  # type: ignore[arg-type]
    later = dirs[1:]
    if later.shape[0] and plan.size:
        ang = angle_deg(later, cand[plan])  # (m-1, j)
        if np.all(ang.min(axis=1) <= PLAN_MATCH_DEG):
            return plan[ang.min(axis=0) > PLAN_MATCH_DEG]
        return plan_design(dirs, cand, horizon, **kwargs)  # type: ignore[arg-type]
    if later.shape[0]:
        return plan_design(dirs, cand, horizon, **kwargs)  # type: ignore[arg-type]
    return plan


def choose_next(
    gravity_dirs: np.ndarray,
    candidates: np.ndarray,
    *,
    current: np.ndarray | None = None,
    min_separation_deg: float = 20.0,
    samples_per_pose: float = 300.0,
    noise_std: float = 0.01,
    prior_std: np.ndarray = DEFAULT_PRIOR_STD,
    target_std: np.ndarray | None = None,
    gravity: float = 9.80665,
    turn_rate_deg_s: float | None = None,
    pose_overhead_s: float = 5.0,
    horizon: int | None = None,
    p: float = 4.0,
    d_weight: float = 0.5,
) -> int | None:
    """Index of the candidate gravity direction to prompt next (None: none is allowed).

    Criterion (smaller is better), well defined from the first pose because the
    prior ``prior_std`` is proper: the log soft-worst std
    ``0.5 log ||var_i / t_i^2||_p`` of the 9 accelerometer parameters after
    adding the candidate, ``t = target_std`` (9,) (default: the prior, i.e.
    prior-normalised), minus ``d_weight`` × the D-optimal increment
    ``log(1 + w j^T C j) / 18`` (keeps the design well conditioned for every
    parameter, not only the worst). With ``turn_rate_deg_s`` the information is
    weighed against the time the pose costs: the criterion becomes minus the
    reduction per second, ``-(before - after) / (pose_overhead_s + turn / rate)``,
    the turn being the shortest rotation from ``current``. With ``horizon``
    (poses) and fewer poses so far, the choice is limited to the poses of
    :func:`plan_design` for that count, so that the first ``horizon`` poses
    form a good set together (a greedy choice alone is myopic), the order
    among them still chosen as above. Ties (see :func:`pick_deterministic`) go
    to the larger D-optimal increment, then the smaller turn, then the lower
    candidate index, so the choice does not depend on rounding.

    Args:
        gravity_dirs: (m, 3) accepted poses' gravity directions (m may be 0).
        candidates: (k, 3) directions to choose from (normalised here); those
            closer than ``min_separation_deg`` to an accepted pose are excluded.
        current: (3,) present gravity direction (default: the last pose).
        samples_per_pose: samples averaged per pose; noise_std: white noise per
            sample (m/s²); gravity: m/s².
        pose_overhead_s: seconds a pose costs besides the turn (react, settle, hold).
    """
    dirs = np.asarray(gravity_dirs, float).reshape(-1, 3)
    cand = _unit_rows(candidates)
    prior_std = np.asarray(prior_std, float)
    tgt = prior_std if target_std is None else np.asarray(target_std, float)
    scale2 = (tgt / prior_std) ** 2  # targets in prior-normalised units
    idx = np.flatnonzero(_allowed(cand, dirs, min_separation_deg))
    if idx.size == 0:
        return None
    if horizon is not None and dirs.shape[0] < horizon:
        planned = _planned_rest(
            dirs, cand, horizon, min_separation_deg=min_separation_deg,
            samples_per_pose=samples_per_pose, noise_std=noise_std, prior_std=prior_std,
            target_std=target_std, gravity=gravity, p=p, d_weight=d_weight,
        )  # fmt: skip
        planned = planned[np.isin(planned, idx)]
        if planned.size:
            idx = np.sort(planned)
    info = _normalised_information(dirs, samples_per_pose, noise_std, prior_std, gravity)
    ncov = _spd_inverse(info + np.eye(9))
    jac_n = accel_jacobian(cand[idx], gravity=gravity) * prior_std[None, :]
    new_var, d_gain = _candidate_variances(ncov, jac_n, samples_per_pose / noise_std**2)
    after = _soft_worst(new_var, scale2, p)
    if current is None and dirs.shape[0]:
        current = dirs[-1]
    turn = np.zeros(idx.size)
    if current is not None:
        turn = angle_deg(cand[idx], np.asarray(current, float).reshape(1, 3))[:, 0]
    crit = after - d_weight * d_gain / 18.0
    if turn_rate_deg_s is not None:
        before = float(_soft_worst(np.diag(ncov)[None, :], scale2, p)[0])
        crit = -(before - crit) / (pose_overhead_s + turn / turn_rate_deg_s)
    return int(idx[pick_deterministic(crit, -d_gain, turn)])


def next_best_direction(
    gravity_dirs: np.ndarray,
    *,
    current: np.ndarray | None = None,
    min_separation_deg: float = 20.0,
    candidates: np.ndarray | None = None,
    samples_per_pose: float = 300.0,
    noise_std: float = 0.01,
    prior_std: np.ndarray = DEFAULT_PRIOR_STD,
    gravity: float = 9.80665,
    target_std: np.ndarray | None = None,
    turn_rate_deg_s: float | None = None,
) -> np.ndarray:
    """The gravity direction (3,) to prompt next (see :func:`choose_next`).

    Candidates (default: 1000 directions evenly over the sphere) at least
    ``min_separation_deg`` + 5° from every earlier pose when any is, else at
    least ``min_separation_deg``, else all.
    """
    dirs = np.asarray(gravity_dirs, float).reshape(-1, 3)
    cand = fibonacci_sphere(1000) if candidates is None else _unit_rows(candidates)
    kwargs = dict(
        current=current,
        samples_per_pose=samples_per_pose,
        noise_std=noise_std,
        prior_std=prior_std,
        gravity=gravity,
        target_std=target_std,
        turn_rate_deg_s=turn_rate_deg_s,
    )
    for sep in (min_separation_deg + 5.0, min_separation_deg, 0.0):
        i = choose_next(dirs, cand, min_separation_deg=sep, **kwargs)  # type: ignore[arg-type]
        if i is not None:
            return cand[i].copy()
    raise AssertionError("unreachable: separation 0 allows every candidate")


def rotation_vectors(path: np.ndarray) -> np.ndarray:
    """Shortest rotation vectors (m-1, 3) between consecutive gravity directions (m, 3), rad."""
    p = _unit_rows(path)
    if p.shape[0] < 2:
        return np.zeros((0, 3))
    a, b = p[:-1], p[1:]
    axis = np.cross(a, b)
    sin = np.linalg.norm(axis, axis=1)
    ang = np.arctan2(sin, np.einsum("ij,ij->i", a, b))
    return axis / np.where(sin > 1e-12, sin, 1.0)[:, None] * ang[:, None]


# ------------------------------------------------------------------ stop when good enough
#: parameter groups of the accelerometer model (indices into :data:`ACCEL_PARAMETERS`)
ACCEL_GROUPS: dict[str, tuple[int, int, int]] = {
    "misalignment": (0, 1, 2),  # rad
    "scale": (3, 4, 5),  # relative (1 = 100 %)
    "bias": (6, 7, 8),  # m/s² (raw units)
}


def predicted_std(
    gravity_dirs: np.ndarray,
    samples_per_pose: np.ndarray | float = 300.0,
    noise_std: float = 0.01,
    prior_std: np.ndarray = DEFAULT_PRIOR_STD,
    gravity: float = 9.80665,
) -> np.ndarray:
    """(9,) predicted 1σ of the accelerometer parameters from static poses.

    ``gravity_dirs``: (m, 3) poses so far; ``samples_per_pose``: scalar or (m,)
    samples averaged per pose; ``noise_std``: white noise per sample and axis
    (m/s², as measured in the warm-up). Units per :data:`ACCEL_GROUPS`. With
    fewer than 9 well-spread poses some entries stay near the prior.
    """
    cov = posterior_covariance(gravity_dirs, samples_per_pose, noise_std, prior_std, gravity)
    return np.sqrt(np.clip(np.diag(cov), 0.0, None))


def group_std(std: np.ndarray) -> dict[str, float]:
    """The worst (largest) 1σ of each group of :data:`ACCEL_GROUPS` from a (9,) std."""
    std = np.asarray(std, float)
    return {name: float(std[list(idx)].max()) for name, idx in ACCEL_GROUPS.items()}


def target_vector(target_std: dict[str, float]) -> np.ndarray:
    """(9,) per-parameter target 1σ from ``{group: 1σ}`` (absent groups: no target, inf)."""
    unknown = set(target_std) - set(ACCEL_GROUPS) - {"gyro_bias"}
    if unknown:
        raise ValueError(f"unknown parameter groups {sorted(unknown)}")
    out = np.full(9, np.inf)
    for name, idx in ACCEL_GROUPS.items():
        if name in target_std:
            value = float(target_std[name])
            if not value > 0:
                raise ValueError(f"target 1σ of {name} must be > 0, not {value}")
            out[list(idx)] = value
    return out


def target_ratio(std: np.ndarray, target_std: dict[str, float]) -> float:
    """max over parameters of predicted 1σ / target 1σ (<= 1: the target is reached)."""
    return float(np.max(np.asarray(std, float) / target_vector(target_std)))


#: the detector needs a static interval of min_interval_s (1.5 s) after trimming up to
#: 0.25 s at both ends (station.calibration.static_detection.DetectorConfig)
MIN_HOLD_S = 2.0


def hold_time_needed(
    poses: int,
    noise_std: float,
    rate_hz: float,
    target_std: dict[str, float],
    *,
    hold_min_s: float = MIN_HOLD_S,
    hold_max_s: float = 10.0,
    extra_still_s: float = 0.0,
    prior_std: np.ndarray = DEFAULT_PRIOR_STD,
    gravity: float = 9.80665,
) -> float:
    """Seconds to hold each pose so that ``poses`` well-spread poses reach ``target_std``.

    With white noise the variance of every parameter falls as 1 / (samples per
    pose) once the design is full rank (the prior is then negligible), so the
    hold scales with ``(predicted 1σ / target)²``; a few poses more cost more
    time (reaction, turn, settling) than a longer hold, hence "fewest poses,
    hold as long as the noise needs". The design is the Fibonacci sphere of
    ``poses`` points (>= 9), a stand-in for the plan's spread poses.

    Args:
        poses: planned number of poses; noise_std: accel white noise per
            sample, m/s²; rate_hz: sample rate; target_std: ``{group: 1σ}``;
            extra_still_s: still time each pose has besides the hold (the
            fit uses the whole still interval: the time until stillness is
            seen and the operator's reaction to the next prompt; measure it as
            the mean still interval minus the hold of the poses so far).
    Returns:
        the hold, s, within [hold_min_s, hold_max_s].
    """
    if poses < 9:
        raise ValueError("hold_time_needed: the accelerometer model needs at least 9 poses")
    if not (noise_std > 0 and rate_hz > 0):
        raise ValueError("hold_time_needed: noise_std and rate_hz must be > 0")
    ref_s = 1.0
    std = predicted_std(fibonacci_sphere(poses), ref_s * rate_hz, noise_std, prior_std, gravity)
    need = ref_s * target_ratio(std, target_std) ** 2 - max(0.0, extra_still_s)
    return float(min(max(need, hold_min_s), hold_max_s))


def warmup_time_needed(
    rate_hz: float,
    *,
    gyro_noise_std: np.ndarray | float | None = None,
    target_gyro_bias_std: float | None = None,
    noise_rel_precision: float = 0.1,
    warmup_min_s: float = 5.0,
    warmup_max_s: float = 60.0,
) -> float:
    """Seconds of still warm-up the measured noise needs (at least ``warmup_min_s``).

    Two needs: the still variance that sets the detector's threshold, known to
    ``noise_rel_precision`` (relative std of a variance from n samples is
    sqrt(2 / n)); and, with ``target_gyro_bias_std`` (rad/s), the gyro bias of
    the still period to that 1σ: ``n = (gyro noise per sample / target)²``.
    Call it again as the noise estimate improves; the warm-up may end once the
    elapsed still time reaches the answer.

    Args:
        rate_hz: sample rate; gyro_noise_std: (3,) or scalar gyro white noise per
            sample, rad/s (measured so far).
    Returns:
        seconds within [warmup_min_s, warmup_max_s].
    """
    if not rate_hz > 0:
        raise ValueError("warmup_time_needed: rate_hz must be > 0")
    n = 2.0 / noise_rel_precision**2
    if target_gyro_bias_std is not None and gyro_noise_std is not None:
        worst = float(np.max(np.asarray(gyro_noise_std, float)))
        n = max(n, (worst / target_gyro_bias_std) ** 2)
    return float(min(max(n / rate_hz, warmup_min_s), warmup_max_s))
