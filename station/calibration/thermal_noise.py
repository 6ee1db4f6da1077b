"""The noise model of the thermal fit: white noise per block plus a random-walk drift,
and the drift intensity pooled over the IMUs of one board.

Pure numpy/scipy, no project imports (DESIGN section 1).

One record holds little information on a slow drift: its restricted likelihood in the
intensity ``q`` is often as flat near ``q = 0`` for a drifting sensor as for a still
one, so one record alone gives 1σ bands that are conservative without drift (RMS of
error/σ about 0.57 over 32 seeds) to be honest with it. The IMUs of one board (or the
units of one fixture run, the same part in the same ramp) share the drift's kind:
their likelihoods multiply (:func:`pooled_drift_intensity`), which is what a serious
estimate of one intensity from several records does. Only sensors of the same kind
are pooled: white noise within :data:`POOL_WHITE_RATIO` of each other
(:func:`pool_groups`); a board with two different parts pools each part alone.

Units: ``tb`` s (block mid times), block means in raw units; ``white`` is the white
variance of a block mean (raw units²); ``q`` the random walk's variance rate (raw
units² per s), so ``sqrt(q)`` is the drift intensity in raw units/√s.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy import linalg

PRIOR_POWER = 0.5  # prior density of q ∝ q^-1/2: uniform in the drift intensity sqrt(q)
#: sensors whose mean white block variance differs by more than this factor (a factor
#: 2 in noise density) are taken for different parts and not pooled
POOL_WHITE_RATIO = 4.0
# grid of q over 1e-6..1e4 x (white per block / record length), log spaced
_GRID = np.linspace(math.log(1e-6), math.log(1e4), 61)


@dataclass
class DriftEvidence:
    """What one sensor's record says about the drift (three axes, one intensity).

    ``white`` (3,) white variance of a block mean per axis; ``parts`` per axis the
    group means rotated into the eigenbasis of the random walk's covariance
    (``xt`` (g, p), ``yt`` (g,), white variance of a group mean), ``lam`` (g,) its
    eigenvalues; ``scale`` white per block / record length (raw units² per s), the
    natural unit of ``q``. ``parts`` is None where the record cannot tell drift from
    the fitted terms (too few groups, or terms not determined)."""

    white: np.ndarray
    parts: list[tuple[np.ndarray, np.ndarray, float]] | None
    lam: np.ndarray
    scale: float

    def nll(self, q: float) -> float:
        """-2 log restricted likelihood of ``q`` (up to a constant); 0 without parts."""
        if self.parts is None:
            return 0.0
        total = 0.0
        for xt, yt, white in self.parts:
            ev = white + q * self.lam
            wi = 1.0 / ev
            a = (xt * wi[:, None]).T @ xt
            try:
                ca = np.linalg.cholesky(a)
            except np.linalg.LinAlgError:
                return 1e300
            # with the factor just computed (an LU solve can call a matrix singular that
            # Cholesky accepted, at the last bits)
            bhat = linalg.cho_solve((ca, True), (xt * wi[:, None]).T @ yt)
            r = yt - xt @ bhat
            total += float(
                np.sum(np.log(ev)) + 2 * np.sum(np.log(np.diag(ca))) + np.sum(wi * r * r)
            )
        return total


def drift_evidence(
    xs: Sequence[np.ndarray], ys: Sequence[np.ndarray], tb: np.ndarray, target: int = 200
) -> DriftEvidence:
    """The evidence of one sensor: design ``xs[a]`` (m, p) and block means ``ys[a]`` (m,)
    per axis, block mid times ``tb`` (m,) s.

    White: from neighbouring blocks' differences (thousands of degrees of freedom).
    Drift: restricted maximum likelihood of ``y = X b + white + random walk`` on
    consecutive groups of blocks (about ``target``): REML accounts for what the fitted
    terms absorb of the drift, which a variogram of residuals does not."""
    order = np.argsort(tb, kind="stable")
    m = len(tb)
    k = max(1, m // target)
    g = m // k
    tg = tb[order][: g * k].reshape(g, k).mean(axis=1) - tb.min()
    # the drift's covariance min(t_i, t_j) is the same matrix for every q: diagonalise it
    # once, then every likelihood evaluation is O(g p^2)
    lam, vec = np.linalg.eigh(np.minimum(tg[:, None], tg[None, :]))
    lam = np.maximum(lam, 0.0)
    sw = np.zeros(len(ys))
    parts = []
    for a, (x, y) in enumerate(zip(xs, ys, strict=True)):
        yo = y[order]
        d = np.diff((y - x @ np.linalg.lstsq(x, y, rcond=None)[0])[order])  # no pose jumps
        sw[a] = max(0.5 * float(np.mean(d * d)), 1e-300)
        xg = x[order][: g * k].reshape(g, k, x.shape[1]).mean(axis=1)
        yg = yo[: g * k].reshape(g, k).mean(axis=1)
        parts.append((vec.T @ xg, vec.T @ yg, sw[a] / k))
    span = max(float(tg.max()), 1e-9)
    scale = float(np.mean(sw)) / span
    if any(g < xt.shape[1] + 2 or np.linalg.matrix_rank(xt) < xt.shape[1] for xt, _, _ in parts):
        # fewer groups than the REML needs (a short record, or poses missed): the drift
        # cannot be told from the fitted terms by this record
        return DriftEvidence(sw, None, lam, scale)
    return DriftEvidence(sw, parts, lam, scale)


def pooled_drift_intensity(evidence: Sequence[DriftEvidence]) -> float:
    """Posterior mean of the one ``q`` the records share (raw units² per s); 0 when no
    record can tell drift from its fitted terms (the white bands then stand).

    The likelihoods multiply. ``q`` is poorly determined by one record, so its
    posterior mean under a prior uniform in ``sqrt(q)`` is used rather than the single
    best value, which is often 0 and then makes the bands far too narrow (a log-uniform
    prior left RMS error/σ at 1.4–1.6 over 32 seeds). The covariance is linear in
    ``q``, so the posterior mean of ``q`` gives the posterior mean of the covariance."""
    informative = [e for e in evidence if e.parts is not None]
    if not informative:
        return 0.0
    scale = float(np.mean([e.scale for e in informative]))
    ll = np.array([-0.5 * sum(e.nll(scale * math.exp(v)) for e in informative) for v in _GRID])
    post = np.exp(ll - ll.max() + PRIOR_POWER * (_GRID - _GRID.max()))
    post /= post.sum()
    return float(np.sum(post * scale * np.exp(_GRID)))


def pool_groups(
    evidence: Sequence[DriftEvidence], ratio: float = POOL_WHITE_RATIO
) -> list[list[int]]:
    """Indices of ``evidence`` grouped into sensors of one kind: sorted by mean white
    variance, a group takes the next sensor while it is within ``ratio`` of the group's
    quietest. Deterministic (ties kept in input order)."""
    level = np.array([float(np.mean(e.white)) for e in evidence])
    groups: list[list[int]] = []
    base = 0.0
    for i in np.argsort(level, kind="stable").tolist():
        if groups and level[i] <= ratio * base:
            groups[-1].append(i)
        else:
            groups.append([i])
            base = level[i]
    return [sorted(g) for g in groups]
