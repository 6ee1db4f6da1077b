"""Quaternion and SO(3) helpers, vectorised over leading axes.

Quaternions are Hamilton, scalar first: ``q = [w, x, y, z]``; ``qmul(a, b)``
is the rotation ``a`` followed (in the body frame) by ``b``, i.e. the matrix
product ``R(a) R(b)``.
"""

from __future__ import annotations

import numpy as np


def qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of (..., 4) arrays."""
    aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = aw * bw - ax * bx - ay * by - az * bz
    out[..., 1] = aw * bx + ax * bw + ay * bz - az * by
    out[..., 2] = aw * by - ax * bz + ay * bw + az * bx
    out[..., 3] = aw * bz + ax * by - ay * bx + az * bw
    return out


def qexp(phi: np.ndarray) -> np.ndarray:
    """Unit quaternion (..., 4) of rotation vectors phi (..., 3), rad."""
    ang = np.linalg.norm(phi, axis=-1)
    half = 0.5 * ang
    # sin(θ/2)/θ with its series near 0 (θ²/48 term keeps 1e-16 accuracy for θ < 1e-4)
    small = ang < 1e-4
    k = np.where(small, 0.5 - ang * ang / 48.0, np.sin(half) / np.where(small, 1.0, ang))
    out = np.empty((*phi.shape[:-1], 4))
    out[..., 0] = np.cos(half)
    out[..., 1:] = phi * k[..., None]
    return out


def qmatrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of unit quaternions (..., 4)."""
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    m = np.empty((*q.shape[:-1], 3, 3))
    m[..., 0, 0] = 1 - 2 * (y * y + z * z)
    m[..., 0, 1] = 2 * (x * y - w * z)
    m[..., 0, 2] = 2 * (x * z + w * y)
    m[..., 1, 0] = 2 * (x * y + w * z)
    m[..., 1, 1] = 1 - 2 * (x * x + z * z)
    m[..., 1, 2] = 2 * (y * z - w * x)
    m[..., 2, 0] = 2 * (x * z - w * y)
    m[..., 2, 1] = 2 * (y * z + w * x)
    m[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return m


def skew(v: np.ndarray) -> np.ndarray:
    """[v]× (..., 3, 3) of vectors (..., 3)."""
    s = np.zeros((*v.shape[:-1], 3, 3))
    s[..., 0, 1] = -v[..., 2]
    s[..., 0, 2] = v[..., 1]
    s[..., 1, 0] = v[..., 2]
    s[..., 1, 2] = -v[..., 0]
    s[..., 2, 0] = -v[..., 1]
    s[..., 2, 1] = v[..., 0]
    return s


def so3_exp(phi: np.ndarray) -> np.ndarray:
    """Rodrigues: rotation matrices (..., 3, 3) of rotation vectors (..., 3)."""
    return qmatrix(qexp(phi))


def right_jacobian(phi: np.ndarray) -> np.ndarray:
    """Right Jacobian of SO(3) (..., 3, 3): Exp(φ + δ) ≈ Exp(φ) Exp(J_r(φ) δ)."""
    ang = np.linalg.norm(phi, axis=-1)
    small = ang < 1e-3
    a2 = np.where(small, 1.0, ang * ang)
    ang_s = np.where(small, 1.0, ang)
    c1 = np.where(small, 0.5 - ang * ang / 24.0, (1.0 - np.cos(ang)) / a2)
    c2 = np.where(small, 1.0 / 6.0 - ang * ang / 120.0, (ang - np.sin(ang)) / (a2 * ang_s))
    k = skew(phi)
    eye = np.broadcast_to(np.eye(3), k.shape)
    return eye - c1[..., None, None] * k + c2[..., None, None] * (k @ k)


def qexp_t(phi: np.ndarray) -> np.ndarray:
    """Component-first :func:`qexp`: rotation vectors (3, N) → quaternions (4, N)."""
    ang = np.sqrt(phi[0] * phi[0] + phi[1] * phi[1] + phi[2] * phi[2])
    half = 0.5 * ang
    small = ang < 1e-4
    k = np.sin(half)
    np.divide(k, ang, out=k, where=~small)
    k[small] = 0.5 - ang[small] ** 2 / 48.0
    out = np.empty((4, phi.shape[1]))
    out[0] = np.cos(half)
    out[1:] = phi * k
    return out


def qmatrix_t(q: np.ndarray) -> np.ndarray:
    """Component-first :func:`qmatrix`: quaternions (4, N) → row-major matrices (9, N)."""
    w, x, y, z = q
    out = np.empty((9, q.shape[1]))
    xx, yy, zz = x * x, y * y, z * z
    np.subtract(1.0, 2.0 * (yy + zz), out=out[0])
    np.subtract(1.0, 2.0 * (xx + zz), out=out[4])
    np.subtract(1.0, 2.0 * (xx + yy), out=out[8])
    xy, wz = x * y, w * z
    np.multiply(xy - wz, 2.0, out=out[1])
    np.multiply(xy + wz, 2.0, out=out[3])
    xz, wy = x * z, w * y
    np.multiply(xz + wy, 2.0, out=out[2])
    np.multiply(xz - wy, 2.0, out=out[6])
    yz, wx = y * z, w * x
    np.multiply(yz - wx, 2.0, out=out[5])
    np.multiply(yz + wx, 2.0, out=out[7])
    return out


def _qmul_t(a: np.ndarray, b: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """Hamilton product of component-first (4, ...) arrays (contiguous rows: faster)."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    if out is None:
        out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    w = aw * bw - ax * bx - ay * by - az * bz
    x = aw * bx + ax * bw + ay * bz - az * by
    y = aw * by - ax * bz + ay * bw + az * bx
    out[3] = aw * bz + ax * by - ay * bx + az * bw
    out[0], out[1], out[2] = w, x, y
    return out


def _hillis_steele(q: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """In-place inclusive segmented scan of (4, N) quaternions; ⌈log2 L⌉ passes."""
    n = q.shape[1]
    pos = np.arange(n) - np.repeat(np.cumsum(lengths) - lengths, lengths)
    d = 1
    longest = int(lengths.max()) if len(lengths) else 0
    while d < longest:
        ok = pos[d:] >= d  # element i - d belongs to the same segment
        prod = _qmul_t(q[:, :-d], q[:, d:])
        q[:, d:] = np.where(ok[None, :], prod, q[:, d:])
        d *= 2
    return q


BLOCK = 16


def segment_prefix(q: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """Inclusive prefix products of component-first quaternions (4, N) within
    consecutive segments; returns (4, N).

    ``lengths`` (K,) sum to N. Element i of the result is ``q[s] ⊗ … ⊗ q[i]``
    with s the start of i's segment. Blocked parallel scan: every segment is
    padded with identities to a multiple of ``BLOCK`` samples; the blocks are
    scanned in ``BLOCK − 1`` passes vectorised over all blocks, the block
    totals by a Hillis–Steele scan over blocks (⌈log2⌉ passes), and one final
    product combines them. O(N) work, a constant number of Python-level
    passes (no loop over samples).
    """
    lengths = np.asarray(lengths, dtype=np.int64)
    nb_seg = -(-lengths // BLOCK)  # blocks per segment
    padded_len = nb_seg * BLOCK
    off_old = np.cumsum(lengths) - lengths
    off_new = np.cumsum(padded_len) - padded_len
    dest = np.arange(q.shape[1]) + np.repeat(off_new - off_old, lengths)
    nb = int(nb_seg.sum())
    blk = np.zeros((4, nb * BLOCK))
    blk[0] = 1.0
    blk[:, dest] = q
    # (4, BLOCK, nb): position-within-block major, so every pass reads contiguous rows
    blk = np.ascontiguousarray(blk.reshape(4, nb, BLOCK).transpose(0, 2, 1))
    for j in range(1, BLOCK):  # positions within a block, each pass over all blocks
        _qmul_t(blk[:, j - 1], blk[:, j], out=blk[:, j])
    tot = _hillis_steele(blk[:, BLOCK - 1].copy(), nb_seg)
    # exclusive block prefix: the identity for a segment's first block
    first_blk = np.cumsum(nb_seg) - nb_seg
    excl = np.empty_like(tot)
    excl[:, 1:] = tot[:, :-1]
    excl[:, first_blk] = np.array([1.0, 0.0, 0.0, 0.0])[:, None]
    _qmul_t(excl[:, None, :], blk, out=blk)
    out = blk.transpose(0, 2, 1).reshape(4, nb * BLOCK)[:, dest]
    out /= np.sqrt(np.sum(out * out, axis=0))
    return out


def segment_product(q: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """Product ``q[s] ⊗ … ⊗ q[e−1]`` (4, K) of each segment of component-first
    quaternions (4, N).

    A pairwise tree reduction: each pass pads odd segments with the identity
    and multiplies neighbours, halving every segment; ⌈log2(max length)⌉
    passes and O(N) work in total.
    """
    cur = q
    lens = np.asarray(lengths, dtype=np.int64).copy()
    while lens.max(initial=1) > 1:
        new = lens + (lens & 1)
        off_old = np.cumsum(lens) - lens
        off_new = np.cumsum(new) - new
        padded = np.zeros((4, int(new.sum())))
        padded[0] = 1.0
        dest = np.arange(cur.shape[1]) + np.repeat(off_new - off_old, lens)
        padded[:, dest] = cur
        cur = _qmul_t(padded[:, 0::2], padded[:, 1::2])
        lens = new // 2
    return cur / np.sqrt(np.sum(cur * cur, axis=0))
