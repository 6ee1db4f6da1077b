"""The sensor model of DESIGN section 2 (Tedaldi et al., ICRA 2014), as plain numpy.

``a_body = Ta Ka (a_raw + ba)``, ``w_body = Tg Kg (w_raw + bg)``. Parameter
vectors, everywhere in this package, follow DESIGN's order:

* accelerometer ``theta_a`` (9,) = ``[a_yz, a_zy, a_zx, s_x, s_y, s_z, b_x, b_y, b_z]``
* gyroscope ``theta_g`` (12,) = ``[g_yz, g_zy, g_xz, g_zx, g_xy, g_yx, s_x, s_y, s_z,
  b_x, b_y, b_z]``

Scales map raw units to m/s² (rad/s); biases are in raw units. ``Ta Ka`` is
upper triangular with a positive diagonal, and every such matrix is one
``Ta Ka`` (the scales are its diagonal), which the initial guess uses.
"""

from __future__ import annotations

import numpy as np

ACCEL_MISALIGNMENT_NAMES = ("a_yz", "a_zy", "a_zx")
GYRO_MISALIGNMENT_NAMES = ("g_yz", "g_zy", "g_xz", "g_zx", "g_xy", "g_yx")
AXES = ("x", "y", "z")


def accel_t(mis: np.ndarray) -> np.ndarray:
    """Ta (3, 3) from ``[a_yz, a_zy, a_zx]``."""
    a_yz, a_zy, a_zx = mis
    return np.array([[1.0, -a_yz, a_zy], [0.0, 1.0, -a_zx], [0.0, 0.0, 1.0]])


def gyro_t(mis: np.ndarray) -> np.ndarray:
    """Tg (3, 3) from ``[g_yz, g_zy, g_xz, g_zx, g_xy, g_yx]``."""
    g_yz, g_zy, g_xz, g_zx, g_xy, g_yx = mis
    return np.array([[1.0, -g_yz, g_zy], [g_xz, 1.0, -g_zx], [-g_xy, g_yx, 1.0]])


def accel_matrix(theta: np.ndarray) -> np.ndarray:
    """Ta Ka (3, 3) from the 9 accelerometer parameters."""
    return accel_t(theta[0:3]) * theta[3:6][None, :]


def gyro_matrix(theta: np.ndarray) -> np.ndarray:
    """Tg Kg (3, 3) from the 12 gyroscope parameters."""
    return gyro_t(theta[0:6]) * theta[6:9][None, :]


def accel_params_from_matrix(m: np.ndarray, bias: np.ndarray) -> np.ndarray:
    """Inverse of :func:`accel_matrix` for an upper-triangular ``m`` (3, 3) with positive diagonal."""
    s = np.diag(m).copy()
    t = m / s[None, :]
    return np.array([-t[0, 1], t[0, 2], -t[1, 2], *s, *bias], dtype=float)


def accel_dr_dtheta(theta: np.ndarray, v: np.ndarray) -> np.ndarray:
    """∂r/∂theta_a (k, 3, 9) of ``r = Ta Ka v`` with ``v = a + b`` (k, 3) raw.

    Derived from r_x = w_x − a_yz w_y + a_zy w_z, r_y = w_y − a_zx w_z, r_z = w_z
    with w = Ka v; ∂r/∂s_j = Ta[:, j] v_j and ∂r/∂b_j = (Ta Ka)[:, j].
    """
    t = accel_t(theta[0:3])
    s = theta[3:6]
    w = v * s
    k = v.shape[0]
    d = np.zeros((k, 3, 9))
    d[:, 0, 0] = -w[:, 1]
    d[:, 0, 1] = w[:, 2]
    d[:, 1, 2] = -w[:, 2]
    d[:, :, 3:6] = t[None, :, :] * v[:, None, :]
    d[:, :, 6:9] = (t * s[None, :])[None, :, :]
    return d


def gyro_basis(theta: np.ndarray) -> np.ndarray:
    """A_c (3, 3, 12): ∂ω/∂theta_g = Σ_c v_c A_c[c] for ω = Tg Kg v, v = w + b (raw).

    ω is linear in v, so its Jacobian is too; ``A_c[c]`` is the Jacobian at v = e_c.
    The bias columns are constant (Tg Kg); they are returned for c-independent use
    in ``A_c[:, :, 9:12]`` as zeros, see :func:`gyro_domega_dbias`.
    """
    t = gyro_t(theta[0:6])
    s = theta[6:9]
    a = np.zeros((3, 3, 12))
    for c in range(3):  # three basis vectors, not samples
        w = np.zeros(3)
        w[c] = s[c]
        a[c, 0, 0] = -w[1]
        a[c, 0, 1] = w[2]
        a[c, 1, 2] = w[0]
        a[c, 1, 3] = -w[2]
        a[c, 2, 4] = -w[0]
        a[c, 2, 5] = w[1]
        a[c, :, 6 + c] = t[:, c]
    return a


def gyro_domega_dbias(theta: np.ndarray) -> np.ndarray:
    """∂ω/∂b (3, 3) = Tg Kg."""
    return gyro_matrix(theta)
