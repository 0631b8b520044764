"""Rotations, ZYX Euler angles and w-first quaternions on floats and numpy arrays: frame-free
helpers shared by the control layer, the MAVLink adapter (:mod:`tpf_offboard.mavlink.frames`) and
the plant. R maps body to world (z-up world and body, as in the paper).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

Vec = NDArray[np.float64]


def wrap_pi(a_rad: float) -> float:
    """Angle wrapped to (-pi, pi].

    Parameters
    ----------
    a_rad : float
        Angle [rad].

    Returns
    -------
    float
        The same direction [rad] in (-pi, pi].
    """
    w = math.remainder(a_rad, 2.0 * math.pi)
    return math.pi if w == -math.pi else w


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
    :func:`tpf_offboard.dynamics.models.rotation_zyx`.

    Parameters
    ----------
    roll_rad, pitch_rad, yaw_rad : float
        ZYX Euler angles [rad].

    Returns
    -------
    Mat3
        R as three rows of three floats.
    """
    cf, sf = math.cos(roll_rad), math.sin(roll_rad)
    ct, st = math.cos(pitch_rad), math.sin(pitch_rad)
    cp, sp = math.cos(yaw_rad), math.sin(yaw_rad)
    return (
        (cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf),
        (sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf),
        (-st, ct * sf, ct * cf),
    )


def euler_zyx_to_rotation(roll_rad: float, pitch_rad: float, yaw_rad: float) -> Vec:
    """R = Rz(yaw) Ry(pitch) Rx(roll) (body -> world): :func:`rotation_zyx_rows` as an array.

    Parameters
    ----------
    roll_rad, pitch_rad, yaw_rad : float
        ZYX Euler angles [rad].

    Returns
    -------
    numpy.ndarray, shape (3, 3)
        R.
    """
    return np.array(rotation_zyx_rows(float(roll_rad), float(pitch_rad), float(yaw_rad)))



def euler_of_rows(m: Mat3) -> tuple[float, float, float]:
    """ZYX Euler angles of a rotation given as rows.

    Parameters
    ----------
    m : Mat3
        Rows of R = Rz Ry Rx (body -> world).

    Returns
    -------
    (float, float, float)
        (roll, pitch, yaw) [rad]; pitch in [-pi/2, pi/2].
    """
    pitch = -math.asin(max(-1.0, min(1.0, m[2][0])))
    roll = math.atan2(m[2][1], m[2][2])
    yaw = math.atan2(m[1][0], m[0][0])
    return (roll, pitch, yaw)


def quat_normalized(w: float, x: float, y: float, z: float) -> Quat:
    """Unit quaternion with w >= 0 (the same rotation).

    Parameters
    ----------
    w, x, y, z : float
        A w-first quaternion (any non-zero length).

    Returns
    -------
    Quat
        (w, x, y, z), unit length, w >= 0.

    Raises
    ------
    ValueError
        A zero or non-finite quaternion.
    """
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not math.isfinite(n) or n < 1e-12:
        raise ValueError(f"quaternion {[w, x, y, z]} has no direction")
    w, x, y, z = w / n, x / n, y / n, z / n
    return (-w, -x, -y, -z) if w < 0 else (w, x, y, z)


def quat_of_rows(m: Mat3) -> Quat:
    """w-first unit quaternion of rows of a rotation matrix (Shepperd's method).

    Parameters
    ----------
    m : Mat3
        Rows of R (body -> world).

    Returns
    -------
    Quat
        (w, x, y, z), w >= 0.
    """
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = m
    tr = m00 + m11 + m22
    if tr > 0:
        s = 2.0 * math.sqrt(1.0 + tr)
        return quat_normalized(0.25 * s, (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s)
    if m00 > m11 and m00 > m22:
        s = 2.0 * math.sqrt(1.0 + m00 - m11 - m22)
        return quat_normalized((m21 - m12) / s, 0.25 * s, (m01 + m10) / s, (m02 + m20) / s)
    if m11 > m22:
        s = 2.0 * math.sqrt(1.0 + m11 - m00 - m22)
        return quat_normalized((m02 - m20) / s, (m01 + m10) / s, 0.25 * s, (m12 + m21) / s)
    s = 2.0 * math.sqrt(1.0 + m22 - m00 - m11)
    return quat_normalized((m10 - m01) / s, (m02 + m20) / s, (m12 + m21) / s, 0.25 * s)


def rows_of(r: ArrayLike) -> Mat3:
    """A 3x3 array as rows of python floats (for the scalar cores).

    Parameters
    ----------
    r : array_like, shape (3, 3)
        The matrix.

    Returns
    -------
    Mat3
        Its rows.

    Raises
    ------
    ValueError
        ``r`` is not 3x3.
    """
    m = np.asarray(r, dtype=float)
    if m.shape != (3, 3):
        raise ValueError(f"expected a 3x3 matrix, got shape {m.shape}")
    (a, b, c), (d, e, f), (g, h, i) = m.tolist()
    return ((a, b, c), (d, e, f), (g, h, i))


def rotation_to_euler_zyx(r: ArrayLike) -> Vec:
    """ZYX Euler angles of R = Rz Ry Rx.

    Parameters
    ----------
    r : array_like, shape (3, 3)
        R (body -> world).

    Returns
    -------
    numpy.ndarray, shape (3,)
        (roll, pitch, yaw) [rad]; pitch in [-pi/2, pi/2].
    """
    return np.array(euler_of_rows(rows_of(r)))


def quat_product(a: Quat, b: Quat) -> Quat:
    """Hamilton product a * b of w-first quaternions (tuples of floats).

    Parameters
    ----------
    a, b : Quat
        (w, x, y, z).

    Returns
    -------
    Quat
        a * b (rotation b first, then a).
    """
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw)


def quat_multiply(a: ArrayLike, b: ArrayLike) -> Vec:
    """Hamilton product a * b of w-first quaternions.

    Parameters
    ----------
    a, b : array_like, shape (4,)
        (w, x, y, z).

    Returns
    -------
    numpy.ndarray, shape (4,)
        a * b.
    """
    aw, ax, ay, az = np.asarray(a, dtype=float).tolist()
    bw, bx, by, bz = np.asarray(b, dtype=float).tolist()
    return np.array(quat_product((aw, ax, ay, az), (bw, bx, by, bz)))


def quat_normalize(q: ArrayLike) -> Vec:
    """Unit quaternion with w >= 0 (the same rotation).

    Parameters
    ----------
    q : array_like, shape (4,)
        (w, x, y, z), any non-zero length.

    Returns
    -------
    numpy.ndarray, shape (4,)
        The unit quaternion.

    Raises
    ------
    ValueError
        Wrong shape, zero or non-finite.
    """
    a = np.asarray(q, dtype=float)
    if a.shape != (4,):
        raise ValueError(f"expected a quaternion (4,), got shape {a.shape}")
    w, x, y, z = a.tolist()
    return np.array(quat_normalized(w, x, y, z))


def quat_to_rotation(q: ArrayLike) -> Vec:
    """Rotation matrix of a w-first quaternion (normalized first).

    Parameters
    ----------
    q : array_like, shape (4,)
        (w, x, y, z) of the body -> world rotation.

    Returns
    -------
    numpy.ndarray, shape (3, 3)
        R.
    """
    w, x, y, z = quat_normalize(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def rotation_to_quat(r: ArrayLike) -> Vec:
    """w-first unit quaternion of a rotation matrix (Shepperd's method).

    Parameters
    ----------
    r : array_like, shape (3, 3)
        R (body -> world).

    Returns
    -------
    numpy.ndarray, shape (4,)
        (w, x, y, z), w >= 0.
    """
    return np.array(quat_of_rows(rows_of(r)))
