"""Rotations of fixture runs as quaternions (DESIGN section 12, docs/contracts.md "Fixture runs").

Convention, everywhere in the station's API: **scalar-first Hamilton**
quaternions ``[w, x, y, z]`` (``i² = j² = k² = ijk = −1``), unit length,
``w ≥ 0``; ``q`` acts on a vector actively as ``v' = q ⊗ v ⊗ q*``, the same
as the rotation matrix ``R(q)`` in ``v' = R(q) @ v``.

* A slot rotation ``q_slot`` maps the device's body coordinates to fixture
  coordinates, ``v_fixture = R(q_slot) @ v_body`` (equivalently: the
  orientation of the body in the fixture frame).
* A prompt's ``rotation`` is the motion the fixture must make, expressed in the
  fixture's own (moving) frame at the current pose: with ``R_wf`` the fixture's
  orientation (world-from-fixture), ``R_wf_target = R_wf_now @ R(q)`` — the
  post-multiplied, tool-frame relative rotation of robot controllers. It is the
  shortest such rotation (no turn about the vertical: gravity cannot see it),
  so in the fixture frame ``R(q) @ g_target = g_now`` for the gravity
  directions (specific force, "up") the prompt gives.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from station.sessions.errors import BadRequest


def quat_to_matrix(q: Any) -> np.ndarray:
    """(3, 3) rotation matrix of a ``[w, x, y, z]`` (normalised first)."""
    w, x, y, z = _unit_quat(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_to_quat(m: Any) -> list[float]:
    """``[w, x, y, z]`` (w ≥ 0) of a (3, 3) rotation matrix (Shepperd's method)."""
    r = np.asarray(m, float).reshape(3, 3)
    tr = float(np.trace(r))
    # take the largest of the four candidates: well conditioned for every rotation
    cands = [tr, r[0, 0], r[1, 1], r[2, 2]]
    k = int(np.argmax(cands))
    if k == 0:
        s = math.sqrt(1.0 + tr) * 2
        q = [0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s]
    elif k == 1:
        s = math.sqrt(max(1e-300, 1.0 + r[0, 0] - r[1, 1] - r[2, 2])) * 2
        q = [(r[2, 1] - r[1, 2]) / s, 0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s]
    elif k == 2:
        s = math.sqrt(max(1e-300, 1.0 + r[1, 1] - r[0, 0] - r[2, 2])) * 2
        q = [(r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s]
    else:
        s = math.sqrt(max(1e-300, 1.0 + r[2, 2] - r[0, 0] - r[1, 1])) * 2
        q = [(r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s]
    return [float(v) for v in _unit_quat(q)]


def _unit_quat(q: Any) -> np.ndarray:
    arr = np.asarray(q, float).reshape(4)
    n = float(np.linalg.norm(arr))
    if not math.isfinite(n) or n < 1e-9:
        raise ValueError("a quaternion must be four finite numbers, not all zero")
    arr = arr / n
    return -arr if arr[0] < 0 else arr


def rotation_between(g_now: Any, g_target: Any) -> dict[str, Any]:
    """The prompt's ``rotation`` (module docstring) taking the fixture from gravity
    ``g_now`` to ``g_target`` (unit vectors (3,), fixture frame).

    Returns ``{"quaternion": [w, x, y, z], "axis": [x, y, z] (unit, fixture frame),
    "angle_deg": 0..180}``. Half-turns (gravity reversed) pick the axis
    perpendicular to ``g_now`` nearest the fixture's x (else y) axis, so the
    choice does not depend on rounding.
    """
    a = np.asarray(g_target, float).reshape(3)
    b = np.asarray(g_now, float).reshape(3)
    a = a / (np.linalg.norm(a) or 1.0)
    b = b / (np.linalg.norm(b) or 1.0)
    # R(q) @ a == b: about a × b by the angle between them
    cross = np.cross(a, b)
    sin = float(np.linalg.norm(cross))
    cos = float(np.clip(a @ b, -1.0, 1.0))
    angle = math.atan2(sin, cos)
    if sin > 1e-6:
        axis = cross / sin
    elif cos > 0:
        axis = np.array([1.0, 0.0, 0.0])  # no motion: any axis, angle 0
        angle = 0.0
    else:
        ref = np.array([1.0, 0.0, 0.0]) if abs(b[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        axis = ref - b * (ref @ b)
        axis /= np.linalg.norm(axis)
        angle = math.pi
    half = angle / 2
    quat = [math.cos(half), *(axis * math.sin(half))]
    return {
        "quaternion": [round(float(v), 9) for v in quat],
        "axis": [round(float(v), 9) for v in axis],
        "angle_deg": round(math.degrees(angle), 6),
    }


def parse_rotation(value: Any, where: str) -> np.ndarray:
    """A slot rotation from a plan or request: ``[w, x, y, z]`` or a 3×3 matrix
    (rows); returns the (3, 3) body → fixture matrix. Raises BadRequest."""
    try:
        arr = np.asarray(value, float)
    except (TypeError, ValueError):
        arr = np.empty(0)
    if arr.shape == (4,):
        try:
            return quat_to_matrix(arr)
        except ValueError:
            pass
    elif (
        arr.shape == (3, 3)
        and np.all(np.isfinite(arr))
        and np.allclose(arr @ arr.T, np.eye(3), atol=1e-4)
        and np.linalg.det(arr) > 0
    ):
        u, _, vt = np.linalg.svd(arr)  # re-orthonormalise rounded matrices
        return u @ vt
    raise BadRequest(
        f"{where} must be a rotation: a quaternion [w, x, y, z] (scalar first) "
        f"or a 3×3 rotation matrix, not {value!r}",
        hint="e.g. [1, 0, 0, 0] for a device mounted upright in the fixture frame",
    )
