"""Frame conversions between MAVLink/PX4 (world NED, body FRD) and the internal frames (world
ENU z-up, body FLU z-up) of :mod:`tpf_offboard.state`. This module is the only place they live.

* world vectors (positions [m], velocities [m/s], forces [N]): NED (n, e, d) <-> ENU (e, n, -d);
* body vectors (rates [rad/s], torques [N m], specific force [m/s^2]): FRD (x, y, z) <-> FLU
  (x, -y, -z);
* yaw [rad]: yaw_enu = pi/2 - yaw_ned (and back, the same formula), wrapped to (-pi, pi];
* attitude: rotation matrices R (body -> world), ZYX Euler (roll, pitch, yaw) and quaternions.
  MAVLink quaternions are **w-first** ``(w, x, y, z)``; every quaternion here is w-first too.
  ``q_enu_flu = q(ned->enu) * q_ned_frd * q(frd->flu)``.

All functions take and return numpy arrays (shape (3,), (4,) or (3, 3)) or floats; each
conversion is its own inverse where the name says ``<->`` (both directions are provided under
explicit names so that call sites read in the direction they mean).
"""

from __future__ import annotations

import functools
import math
from typing import Any, Final

import numpy as np
from numpy.typing import ArrayLike, NDArray

Vec = NDArray[np.float64]

#: world NED -> ENU (a proper rotation: 180 deg about (1, 1, 0)/sqrt 2); its own inverse
R_ENU_NED: Final = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
#: body FRD -> FLU (180 deg about x); its own inverse
R_FLU_FRD: Final = np.diag([1.0, -1.0, -1.0])
_S = math.sqrt(0.5)
#: quaternion (w, x, y, z) of R_ENU_NED and of R_FLU_FRD
Q_ENU_NED: Final = np.array([0.0, _S, _S, 0.0])
Q_FLU_FRD: Final = np.array([0.0, 1.0, 0.0, 0.0])


def _vec3(v: ArrayLike) -> Vec:
    a = np.asarray(v, dtype=float)
    if a.shape != (3,):
        raise ValueError(f"expected a 3-vector, got shape {a.shape}")
    return a


# --- world vectors ------------------------------------------------------------------------


def ned_to_enu(v_ned: ArrayLike) -> Vec:
    """World vector NED (north, east, down) -> ENU (east, north, up)."""
    v = _vec3(v_ned)
    return np.array([v[1], v[0], -v[2]])


def enu_to_ned(v_enu: ArrayLike) -> Vec:
    """World vector ENU (east, north, up) -> NED (north, east, down)."""
    v = _vec3(v_enu)
    return np.array([v[1], v[0], -v[2]])


# --- body vectors -------------------------------------------------------------------------


def frd_to_flu(v_frd: ArrayLike) -> Vec:
    """Body vector FRD (forward, right, down) -> FLU (forward, left, up); e.g. rates (p, -q, -r)."""
    v = _vec3(v_frd)
    return np.array([v[0], -v[1], -v[2]])


def flu_to_frd(v_flu: ArrayLike) -> Vec:
    """Body vector FLU -> FRD."""
    v = _vec3(v_flu)
    return np.array([v[0], -v[1], -v[2]])


# --- yaw ----------------------------------------------------------------------------------


def wrap_pi(a_rad: float) -> float:
    """Angle wrapped to (-pi, pi]."""
    w = math.remainder(a_rad, 2.0 * math.pi)
    return math.pi if w == -math.pi else w


def yaw_ned_to_enu(yaw_ned_rad: float) -> float:
    """Heading from north, clockwise (NED) -> from east, counter-clockwise (ENU) [rad]."""
    return wrap_pi(math.pi / 2.0 - yaw_ned_rad)


def yaw_enu_to_ned(yaw_enu_rad: float) -> float:
    """Heading ENU -> NED [rad]."""
    return wrap_pi(math.pi / 2.0 - yaw_enu_rad)


# --- rotations, Euler angles and quaternions (frame-free helpers) --------------------------


def euler_zyx_to_rotation(roll_rad: float, pitch_rad: float, yaw_rad: float) -> Vec:
    """R = Rz(yaw) Ry(pitch) Rx(roll) (body -> world), 3x3: the model's own
    :func:`tpf_offboard.models.rotation_zyx`, evaluated numerically."""
    return np.asarray(_rotation_fn()(roll_rad, pitch_rad, yaw_rad))


@functools.cache
def _rotation_fn() -> Any:
    import casadi as ca

    from tpf_offboard.models import rotation_zyx

    r, p, y = ca.SX.sym("roll"), ca.SX.sym("pitch"), ca.SX.sym("yaw")
    return ca.Function("R", [r, p, y], [rotation_zyx(r, p, y)], {"cse": True})


def rotation_to_euler_zyx(r: ArrayLike) -> Vec:
    """(roll, pitch, yaw) [rad] of R = Rz Ry Rx; pitch in [-pi/2, pi/2]."""
    m = np.asarray(r, dtype=float)
    pitch = -math.asin(max(-1.0, min(1.0, m[2, 0])))
    roll = math.atan2(m[2, 1], m[2, 2])
    yaw = math.atan2(m[1, 0], m[0, 0])
    return np.array([roll, pitch, yaw])


def quat_multiply(a: ArrayLike, b: ArrayLike) -> Vec:
    """Hamilton product a * b of w-first quaternions."""
    aw, ax, ay, az = np.asarray(a, dtype=float)
    bw, bx, by, bz = np.asarray(b, dtype=float)
    return np.array(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    )


def quat_normalize(q: ArrayLike) -> Vec:
    """Unit quaternion with w >= 0 (the same rotation)."""
    a = np.asarray(q, dtype=float)
    n = float(np.linalg.norm(a))
    if not math.isfinite(n) or n < 1e-12:
        raise ValueError(f"quaternion {a.tolist()} has no direction")
    a = a / n
    return -a if a[0] < 0 else a


def quat_to_rotation(q: ArrayLike) -> Vec:
    """Rotation matrix (3x3) of a w-first quaternion (normalized first)."""
    w, x, y, z = quat_normalize(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def rotation_to_quat(r: ArrayLike) -> Vec:
    """w-first unit quaternion (w >= 0) of a rotation matrix (Shepperd's method)."""
    m = np.asarray(r, dtype=float)
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = 2.0 * math.sqrt(1.0 + tr)
        q = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = [(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s]
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = [(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s]
    else:
        s = 2.0 * math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = [(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s]
    return quat_normalize(q)


# --- attitude between the frame conventions ------------------------------------------------


def rotation_enu_flu_to_ned_frd(r_enu_flu: ArrayLike) -> Vec:
    """Body->world rotation FLU->ENU  ->  FRD->NED (3x3)."""
    return R_ENU_NED @ np.asarray(r_enu_flu, dtype=float) @ R_FLU_FRD


def rotation_ned_frd_to_enu_flu(r_ned_frd: ArrayLike) -> Vec:
    """Body->world rotation FRD->NED  ->  FLU->ENU (3x3)."""
    return R_ENU_NED @ np.asarray(r_ned_frd, dtype=float) @ R_FLU_FRD


def quat_ned_frd_to_enu_flu(q_ned_frd: ArrayLike) -> Vec:
    """w-first quaternion FRD->NED (MAVLink ATTITUDE_QUATERNION) -> FLU->ENU."""
    return quat_normalize(quat_multiply(quat_multiply(Q_ENU_NED, q_ned_frd), Q_FLU_FRD))


def quat_enu_flu_to_ned_frd(q_enu_flu: ArrayLike) -> Vec:
    """w-first quaternion FLU->ENU -> FRD->NED (what MAVLink carries)."""
    return quat_normalize(quat_multiply(quat_multiply(Q_ENU_NED, q_enu_flu), Q_FLU_FRD))


def euler_enu_flu_to_ned_frd(euler_enu_flu_rad: ArrayLike) -> Vec:
    """ZYX Euler (roll, pitch, yaw) of FLU->ENU -> of FRD->NED (as in MAVLink ATTITUDE) [rad].

    For small tilts this is (roll, -pitch, pi/2 - yaw)."""
    e = _vec3(euler_enu_flu_rad)
    r = rotation_enu_flu_to_ned_frd(euler_zyx_to_rotation(e[0], e[1], e[2]))
    return rotation_to_euler_zyx(r)


def euler_ned_frd_to_enu_flu(euler_ned_frd_rad: ArrayLike) -> Vec:
    """ZYX Euler of FRD->NED (MAVLink) -> of FLU->ENU (internal state x13..x15) [rad]."""
    e = _vec3(euler_ned_frd_rad)
    r = rotation_ned_frd_to_enu_flu(euler_zyx_to_rotation(e[0], e[1], e[2]))
    return rotation_to_euler_zyx(r)


def quat_enu_flu_from_euler(euler_enu_flu_rad: ArrayLike) -> Vec:
    """w-first quaternion of the internal ZYX Euler angles (FLU->ENU)."""
    e = _vec3(euler_enu_flu_rad)
    return rotation_to_quat(euler_zyx_to_rotation(e[0], e[1], e[2]))


def euler_enu_flu_from_quat_ned_frd(q_ned_frd: ArrayLike) -> Vec:
    """Internal ZYX Euler (FLU->ENU) [rad] from a MAVLink w-first quaternion (FRD->NED)."""
    return rotation_to_euler_zyx(rotation_ned_frd_to_enu_flu(quat_to_rotation(q_ned_frd)))


def quat_ned_frd_from_euler_enu_flu(euler_enu_flu_rad: ArrayLike) -> Vec:
    """MAVLink w-first quaternion (FRD->NED) from the internal ZYX Euler angles (FLU->ENU)."""
    e = _vec3(euler_enu_flu_rad)
    r = rotation_enu_flu_to_ned_frd(euler_zyx_to_rotation(e[0], e[1], e[2]))
    return rotation_to_quat(r)
