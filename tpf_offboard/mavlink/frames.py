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

import math
from collections.abc import Sequence
from typing import Final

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
_Q_ENU_NED: Final = (0.0, _S, _S, 0.0)
_Q_FLU_FRD: Final = (0.0, 1.0, 0.0, 0.0)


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


def ned_to_enu_floats(v_ned: Sequence[float]) -> tuple[float, float, float]:
    """:func:`ned_to_enu` of three floats, as floats (the telemetry path; no array)."""
    return (float(v_ned[1]), float(v_ned[0]), -float(v_ned[2]))


def enu_to_ned(v_enu: ArrayLike) -> Vec:
    """World vector ENU (east, north, up) -> NED (north, east, down)."""
    v = _vec3(v_enu)
    return np.array([v[1], v[0], -v[2]])


# --- body vectors -------------------------------------------------------------------------


def frd_to_flu(v_frd: ArrayLike) -> Vec:
    """Body vector FRD (forward, right, down) -> FLU (forward, left, up); e.g. rates (p, -q, -r)."""
    v = _vec3(v_frd)
    return np.array([v[0], -v[1], -v[2]])


def frd_to_flu_floats(v_frd: Sequence[float]) -> tuple[float, float, float]:
    """:func:`frd_to_flu` of three floats, as floats (the telemetry path; no array)."""
    return (float(v_frd[0]), -float(v_frd[1]), -float(v_frd[2]))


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
#
# The plant builds attitude telemetry at 250 Hz and its position loop needs R at 250 Hz, so the
# scalar cores below work on python floats and tuples (several times cheaper than numpy for 3x3s,
# and far cheaper than evaluating a casadi Function); the array functions wrap them. The
# operations are those of the matrix forms in the same order, so the results are the same.

#: a 3x3 matrix as rows of python floats
Mat3 = tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float, float]]
Quat = tuple[float, float, float, float]


def rotation_zyx_rows(roll_rad: float, pitch_rad: float, yaw_rad: float) -> Mat3:
    """R = Rz(yaw) Ry(pitch) Rx(roll) (body -> world) as rows of floats: the same products as
    :func:`tpf_offboard.models.rotation_zyx`."""
    cf, sf = math.cos(roll_rad), math.sin(roll_rad)
    ct, st = math.cos(pitch_rad), math.sin(pitch_rad)
    cp, sp = math.cos(yaw_rad), math.sin(yaw_rad)
    return (
        (cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf),
        (sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf),
        (-st, ct * sf, ct * cf),
    )


def euler_zyx_to_rotation(roll_rad: float, pitch_rad: float, yaw_rad: float) -> Vec:
    """R = Rz(yaw) Ry(pitch) Rx(roll) (body -> world), 3x3: the model's own
    :func:`tpf_offboard.models.rotation_zyx`, evaluated numerically."""
    return np.array(rotation_zyx_rows(float(roll_rad), float(pitch_rad), float(yaw_rad)))


def _ned_frd_rows(r: Mat3) -> Mat3:
    """``R_ENU_NED @ r @ R_FLU_FRD`` for a body->world rotation FLU->ENU (or FRD->NED: the map
    is its own inverse): rows 0 and 1 swapped, row 2 negated, columns 1 and 2 negated."""
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = r
    return ((r10, -r11, -r12), (r00, -r01, -r02), (-r20, r21, r22))


def _euler_of_rows(m: Mat3) -> tuple[float, float, float]:
    """(roll, pitch, yaw) [rad] of rows of R = Rz Ry Rx; pitch in [-pi/2, pi/2]."""
    pitch = -math.asin(max(-1.0, min(1.0, m[2][0])))
    roll = math.atan2(m[2][1], m[2][2])
    yaw = math.atan2(m[1][0], m[0][0])
    return (roll, pitch, yaw)


def _quat_normalized(w: float, x: float, y: float, z: float) -> Quat:
    """Unit quaternion with w >= 0 (the same rotation)."""
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not math.isfinite(n) or n < 1e-12:
        raise ValueError(f"quaternion {[w, x, y, z]} has no direction")
    w, x, y, z = w / n, x / n, y / n, z / n
    return (-w, -x, -y, -z) if w < 0 else (w, x, y, z)


def _quat_of_rows(m: Mat3) -> Quat:
    """w-first unit quaternion (w >= 0) of rows of a rotation matrix (Shepperd's method)."""
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = m
    tr = m00 + m11 + m22
    if tr > 0:
        s = 2.0 * math.sqrt(1.0 + tr)
        return _quat_normalized(0.25 * s, (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s)
    if m00 > m11 and m00 > m22:
        s = 2.0 * math.sqrt(1.0 + m00 - m11 - m22)
        return _quat_normalized((m21 - m12) / s, 0.25 * s, (m01 + m10) / s, (m02 + m20) / s)
    if m11 > m22:
        s = 2.0 * math.sqrt(1.0 + m11 - m00 - m22)
        return _quat_normalized((m02 - m20) / s, (m01 + m10) / s, 0.25 * s, (m12 + m21) / s)
    s = 2.0 * math.sqrt(1.0 + m22 - m00 - m11)
    return _quat_normalized((m10 - m01) / s, (m02 + m20) / s, (m12 + m21) / s, 0.25 * s)


def _rows(r: ArrayLike) -> Mat3:
    m = np.asarray(r, dtype=float)
    if m.shape != (3, 3):
        raise ValueError(f"expected a 3x3 matrix, got shape {m.shape}")
    (a, b, c), (d, e, f), (g, h, i) = m.tolist()
    return ((a, b, c), (d, e, f), (g, h, i))


def rotation_to_euler_zyx(r: ArrayLike) -> Vec:
    """(roll, pitch, yaw) [rad] of R = Rz Ry Rx; pitch in [-pi/2, pi/2]."""
    return np.array(_euler_of_rows(_rows(r)))


def _quat_product(a: Quat, b: Quat) -> Quat:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw)


def quat_multiply(a: ArrayLike, b: ArrayLike) -> Vec:
    """Hamilton product a * b of w-first quaternions."""
    aw, ax, ay, az = np.asarray(a, dtype=float).tolist()
    bw, bx, by, bz = np.asarray(b, dtype=float).tolist()
    return np.array(_quat_product((aw, ax, ay, az), (bw, bx, by, bz)))


def quat_normalize(q: ArrayLike) -> Vec:
    """Unit quaternion with w >= 0 (the same rotation)."""
    a = np.asarray(q, dtype=float)
    if a.shape != (4,):
        raise ValueError(f"expected a quaternion (4,), got shape {a.shape}")
    w, x, y, z = a.tolist()
    return np.array(_quat_normalized(w, x, y, z))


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
    return np.array(_quat_of_rows(_rows(r)))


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


def quat_ned_frd_to_enu_flu_floats(w: float, x: float, y: float, z: float) -> Quat:
    """:func:`quat_ned_frd_to_enu_flu` on floats (the companion's telemetry path): the same
    operations, the same results."""
    return _quat_normalized(*_quat_product(_quat_product(_Q_ENU_NED, (w, x, y, z)), _Q_FLU_FRD))


def quat_enu_flu_to_ned_frd(q_enu_flu: ArrayLike) -> Vec:
    """w-first quaternion FLU->ENU -> FRD->NED (what MAVLink carries)."""
    return quat_normalize(quat_multiply(quat_multiply(Q_ENU_NED, q_enu_flu), Q_FLU_FRD))


def euler_ned_frd_of_enu_flu(roll_rad: float, pitch_rad: float,
                             yaw_rad: float) -> tuple[float, float, float]:
    """ZYX Euler (roll, pitch, yaw) of FLU->ENU -> of FRD->NED [rad], as floats (the plant's
    ATTITUDE)."""
    return _euler_of_rows(_ned_frd_rows(rotation_zyx_rows(roll_rad, pitch_rad, yaw_rad)))


def quat_ned_frd_of_euler_enu_flu(roll_rad: float, pitch_rad: float, yaw_rad: float) -> Quat:
    """MAVLink w-first quaternion (FRD->NED) of the internal ZYX Euler angles (FLU->ENU) [rad],
    as floats (the plant's ATTITUDE_QUATERNION and mocap ODOMETRY)."""
    return _quat_of_rows(_ned_frd_rows(rotation_zyx_rows(roll_rad, pitch_rad, yaw_rad)))


def euler_enu_flu_to_ned_frd(euler_enu_flu_rad: ArrayLike) -> Vec:
    """ZYX Euler (roll, pitch, yaw) of FLU->ENU -> of FRD->NED (as in MAVLink ATTITUDE) [rad].

    For small tilts this is (roll, -pitch, pi/2 - yaw)."""
    e = _vec3(euler_enu_flu_rad).tolist()
    return np.array(euler_ned_frd_of_enu_flu(e[0], e[1], e[2]))


def euler_ned_frd_to_enu_flu(euler_ned_frd_rad: ArrayLike) -> Vec:
    """ZYX Euler of FRD->NED (MAVLink) -> of FLU->ENU (internal state x13..x15) [rad]."""
    e = _vec3(euler_ned_frd_rad).tolist()
    return np.array(_euler_of_rows(_ned_frd_rows(rotation_zyx_rows(e[0], e[1], e[2]))))


def quat_enu_flu_from_euler(euler_enu_flu_rad: ArrayLike) -> Vec:
    """w-first quaternion of the internal ZYX Euler angles (FLU->ENU)."""
    e = _vec3(euler_enu_flu_rad).tolist()
    return np.array(_quat_of_rows(rotation_zyx_rows(e[0], e[1], e[2])))


def euler_enu_flu_from_quat_ned_frd(q_ned_frd: ArrayLike) -> Vec:
    """Internal ZYX Euler (FLU->ENU) [rad] from a MAVLink w-first quaternion (FRD->NED)."""
    return rotation_to_euler_zyx(rotation_ned_frd_to_enu_flu(quat_to_rotation(q_ned_frd)))


def quat_ned_frd_from_euler_enu_flu(euler_enu_flu_rad: ArrayLike) -> Vec:
    """MAVLink w-first quaternion (FRD->NED) from the internal ZYX Euler angles (FLU->ENU)."""
    e = _vec3(euler_enu_flu_rad).tolist()
    return np.array(quat_ned_frd_of_euler_enu_flu(e[0], e[1], e[2]))
