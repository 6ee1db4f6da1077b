"""Motions between static intervals and their integration (the gyroscope fit's first step).

Every motion's steps flattened component-first (:class:`Motions`,
:func:`build_motions`) and integrated all at once with the second-order Magnus
step and a segmented quaternion prefix product, with the Jacobian of each
motion's rotation (:func:`preintegrate`). The method is described in
:mod:`station.calibration.gyro_fit`'s docstring ("Integration", "Jacobian").
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from station.calibration.errors import NoMotionError
from station.calibration.model import gyro_basis, gyro_matrix
from station.calibration.rotations import (
    qexp_t,
    qmatrix_t,
    segment_prefix,
    segment_product,
)


@dataclass
class Motions:
    """Steps of every motion, flattened, component-first. Motion k goes from
    the last sample of static interval ``src[k]`` to the first sample of
    interval ``dst[k]``.

    w0, w1: (3, N) raw rate at both ends of each step; dt: (N,) s;
    lengths: (M,) steps per motion; src, dst: (M,) interval indices.
    static_sum: (U, 3) raw sum and static_n: (U,) sample count of the gyro over
    each used static interval (the device is still there, so they measure −bias);
    None when unknown. Motion k runs from used interval k to used interval k + 1.
    static_t: (U,) s, the centre time of each used interval (where its mean
    measures the bias); frac0, frac1: (N,) where each step's two samples lie
    between the centres of the motion's two intervals (0 at the first, 1 at the
    second): the weights of the linear-in-time bias interpolation.
    """

    w0: np.ndarray
    w1: np.ndarray
    dt: np.ndarray
    lengths: np.ndarray
    src: np.ndarray
    dst: np.ndarray
    static_sum: np.ndarray | None = None
    static_n: np.ndarray | None = None
    static_t: np.ndarray | None = None
    frac0: np.ndarray | None = None
    frac1: np.ndarray | None = None

    @property
    def offsets(self) -> np.ndarray:
        return np.cumsum(self.lengths) - self.lengths

    def durations(self) -> np.ndarray:
        """(M,) s."""
        return np.add.reduceat(self.dt, self.offsets)


def build_motions(
    t: np.ndarray, gyro: np.ndarray, starts: np.ndarray, ends: np.ndarray, use: np.ndarray
) -> Motions:
    """Motions between consecutive *used* static intervals (``use`` (K,) bool).

    Intervals are samples [starts[k], ends[k]); integration runs from sample
    ends[a] − 1 to starts[b] (both included as step ends).
    """
    idx = np.flatnonzero(use)
    if len(idx) < 2:
        raise NoMotionError(
            "fewer than two usable static poses: no motion to fit the gyroscope on",
            hint="record several still poses with rotations between them",
        )
    src, dst = idx[:-1], idx[1:]
    first = ends[src] - 1
    lengths = starts[dst] - first
    seg_first = np.repeat(first - (np.cumsum(lengths) - lengths), lengths)
    steps = np.arange(int(lengths.sum())) + seg_first
    g_t = np.ascontiguousarray(gyro.T)
    # gyro sum over each used interval: reduceat over [start, end) pairs (even entries)
    bounds = np.column_stack([starts[idx], ends[idx]]).ravel()
    if bounds[-1] >= gyro.shape[0]:
        bounds = bounds[:-1]  # the last interval runs to the end of the recording
    st_sum = np.add.reduceat(gyro, bounds, axis=0)[0::2]
    n_st = (ends[idx] - starts[idx]).astype(float)
    centre = 0.5 * (t[starts[idx]] + t[ends[idx] - 1])
    c_src = np.repeat(centre[:-1], lengths)
    span = np.repeat(np.diff(centre), lengths)
    return Motions(
        w0=g_t[:, steps],
        w1=g_t[:, steps + 1],
        dt=t[steps + 1] - t[steps],
        lengths=lengths,
        src=src,
        dst=dst,
        static_sum=st_sum,
        static_n=n_st,
        static_t=centre,
        frac0=(t[steps] - c_src) / span,
        frac1=(t[steps + 1] - c_src) / span,
    )


@dataclass
class Preintegration:
    """rot: (M, 3, 3) rotation of each motion (end body frame to start body
    frame); jac: (M, 3, 12) ∂(rotation vector of R, right perturbation)/∂θ, or None
    (its bias columns: a common shift of the bias). With interpolated biases,
    jac_src / jac_dst (M, 3, 3): ∂/∂ the bias of the motion's first / second
    static interval (their sum is jac's bias columns)."""

    rot: np.ndarray
    jac: np.ndarray | None
    jac_src: np.ndarray | None = None
    jac_dst: np.ndarray | None = None


def preintegrate(
    theta: np.ndarray,
    mo: Motions,
    with_jacobian: bool = True,
    biases: np.ndarray | None = None,
) -> Preintegration:
    """Integrate every motion at gyro parameters theta (12,). See module docstring.

    biases: None (the bias is theta[9:12] throughout), or (U, 3) raw, the bias
    at each used static interval's centre: the bias during motion k is then
    linear in time between biases[k] and biases[k + 1] (``mo.frac0/frac1``), and
    theta[9:12] is not used."""
    m = gyro_matrix(theta)
    dt = mo.dt
    if biases is None:
        b = theta[9:12, None]
        om0 = m @ (mo.w0 + b)  # (3, N) rad/s
        om1 = m @ (mo.w1 + b)
        fm = None
    else:
        b_src = np.repeat(biases[:-1].T, mo.lengths, axis=1)  # (3, N)
        b_step = np.repeat((biases[1:] - biases[:-1]).T, mo.lengths, axis=1)
        b0 = b_src + mo.frac0 * b_step
        b1 = b_src + mo.frac1 * b_step
        om0 = m @ (mo.w0 + b0)
        om1 = m @ (mo.w1 + b1)
        b = 0.5 * (b0 + b1)
        fm = 0.5 * (mo.frac0 + mo.frac1)
    cone = np.cross(om0, om1, axis=0) * (dt * dt / 12.0)
    phi = 0.5 * (om0 + om1) * dt + cone
    q = qexp_t(phi)
    nm = len(mo.lengths)
    if not with_jacobian:
        return Preintegration(qmatrix_t(segment_product(q, mo.lengths)).T.reshape(nm, 3, 3), None)
    p = qmatrix_t(segment_prefix(q, mo.lengths))  # (9, N) prefix rotations P_i, row-major
    offs = mo.offsets
    rot = p[:, offs + mo.lengths - 1].T.reshape(nm, 3, 3)
    # C_i J_r(φ_i) = Rᵀ P_i J_r(φ_i) ≈ Rᵀ P_{i−½} ≈ Rᵀ (P_{i−1} + P_i)/2 (second order)
    w = p.copy()
    w[:, 1:] += p[:, :-1]
    w[:, offs] = p[:, offs] + np.eye(3).reshape(9, 1)
    w *= 0.5 * dt
    v = 0.5 * (mo.w0 + mo.w1) + b  # raw; the rate is linear in it
    rt = np.transpose(rot, (0, 2, 1))
    basis = gyro_basis(theta)
    jac = np.zeros((nm, 3, 12))
    for c_ax in range(3):  # three raw axes, not samples
        s_c = np.add.reduceat(w * v[c_ax], offs, axis=1).T.reshape(nm, 3, 3)
        jac += (rt @ s_c) @ basis[c_ax]
    jac[:, :, 9:12] = (rt @ np.add.reduceat(w, offs, axis=1).T.reshape(nm, 3, 3)) @ m
    if fm is None:
        return Preintegration(rot, jac)
    # the bias at a step is (1 − f) b_src + f b_dst, f its midpoint's fraction
    jac_dst = (rt @ np.add.reduceat(w * fm, offs, axis=1).T.reshape(nm, 3, 3)) @ m
    return Preintegration(rot, jac, jac[:, :, 9:12] - jac_dst, jac_dst)
