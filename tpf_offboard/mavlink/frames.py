"""Frame conversions between MAVLink/PX4 (world NED, body FRD) and the internal frames (world
ENU z-up, body FLU z-up) of :mod:`tpf_offboard.core.state`. This module is the only place they live.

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

from tpf_offboard.core.rotations import (
    Mat3,
    Quat,
    euler_of_rows,
    quat_multiply,
    quat_normalize,
    quat_normalized,
    quat_of_rows,
    quat_product,
    quat_to_rotation,
    rotation_to_euler_zyx,
    rotation_zyx_rows,
    wrap_pi,
)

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
    """World vector NED (north, east, down) -> ENU (east, north, up).

    Parameters
    ----------
    v_ned : array_like, shape (3,)
        A world vector in NED (any unit: m, m/s, N).

    Returns
    -------
    numpy.ndarray, shape (3,)
        The same vector in ENU, same unit.
    """
    v = _vec3(v_ned)
    return np.array([v[1], v[0], -v[2]])


def ned_to_enu_floats(v_ned: Sequence[float]) -> tuple[float, float, float]:
    """:func:`ned_to_enu` of three floats, as floats (the telemetry path; no array).

    Parameters
    ----------
    v_ned : sequence of float, length 3
        A world vector in NED (any unit).

    Returns
    -------
    tuple of 3 float
        The vector in ENU, same unit.
    """
    return (float(v_ned[1]), float(v_ned[0]), -float(v_ned[2]))


def enu_to_ned(v_enu: ArrayLike) -> Vec:
    """World vector ENU (east, north, up) -> NED (north, east, down).

    Parameters
    ----------
    v_enu : array_like, shape (3,)
        A world vector in ENU (any unit).

    Returns
    -------
    numpy.ndarray, shape (3,)
        The same vector in NED, same unit.
    """
    v = _vec3(v_enu)
    return np.array([v[1], v[0], -v[2]])


# --- body vectors -------------------------------------------------------------------------


def frd_to_flu(v_frd: ArrayLike) -> Vec:
    """Body vector FRD (forward, right, down) -> FLU (forward, left, up); e.g. rates (p, -q, -r).

    Parameters
    ----------
    v_frd : array_like, shape (3,)
        A body vector in FRD (any unit: rad/s, m/s^2, N m).

    Returns
    -------
    numpy.ndarray, shape (3,)
        The same vector in FLU, same unit.
    """
    v = _vec3(v_frd)
    return np.array([v[0], -v[1], -v[2]])


def frd_to_flu_floats(v_frd: Sequence[float]) -> tuple[float, float, float]:
    """:func:`frd_to_flu` of three floats, as floats (the telemetry path; no array).

    Parameters
    ----------
    v_frd : sequence of float, length 3
        A body vector in FRD (any unit: rad/s, N m, m/s^2).

    Returns
    -------
    tuple of 3 float
        The vector in FLU, same unit.
    """
    return (float(v_frd[0]), -float(v_frd[1]), -float(v_frd[2]))


def flu_to_frd(v_flu: ArrayLike) -> Vec:
    """Body vector FLU -> FRD.

    Parameters
    ----------
    v_flu : array_like, shape (3,)
        A body vector in FLU (any unit).

    Returns
    -------
    numpy.ndarray, shape (3,)
        The same vector in FRD, same unit.
    """
    v = _vec3(v_flu)
    return np.array([v[0], -v[1], -v[2]])


# --- yaw ----------------------------------------------------------------------------------


def yaw_ned_to_enu(yaw_ned_rad: float) -> float:
    """Heading from north, clockwise (NED) -> from east, counter-clockwise (ENU).

    Parameters
    ----------
    yaw_ned_rad : float
        Heading in NED [rad].

    Returns
    -------
    float
        Heading in ENU [rad], wrapped to [-pi, pi).
    """
    return wrap_pi(math.pi / 2.0 - yaw_ned_rad)


def yaw_enu_to_ned(yaw_enu_rad: float) -> float:
    """Heading ENU -> NED.

    Parameters
    ----------
    yaw_enu_rad : float
        Heading in ENU, from east counter-clockwise [rad].

    Returns
    -------
    float
        Heading in NED, from north clockwise [rad], wrapped to [-pi, pi).
    """
    return wrap_pi(math.pi / 2.0 - yaw_enu_rad)


def _ned_frd_rows(r: Mat3) -> Mat3:
    """``R_ENU_NED @ r @ R_FLU_FRD`` for a body->world rotation FLU->ENU (or FRD->NED: the map
    is its own inverse): rows 0 and 1 swapped, row 2 negated, columns 1 and 2 negated."""
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = r
    return ((r10, -r11, -r12), (r00, -r01, -r02), (-r20, r21, r22))


# --- attitude between the frame conventions ------------------------------------------------


def rotation_enu_flu_to_ned_frd(r_enu_flu: ArrayLike) -> Vec:
    """Body->world rotation FLU->ENU  ->  FRD->NED.

    Parameters
    ----------
    r_enu_flu : array_like, shape (3, 3)
        Rotation matrix taking FLU body vectors to ENU world vectors.

    Returns
    -------
    numpy.ndarray, shape (3, 3)
        Rotation matrix taking FRD body vectors to NED world vectors.
    """
    return R_ENU_NED @ np.asarray(r_enu_flu, dtype=float) @ R_FLU_FRD


def rotation_ned_frd_to_enu_flu(r_ned_frd: ArrayLike) -> Vec:
    """Body->world rotation FRD->NED  ->  FLU->ENU.

    Parameters
    ----------
    r_ned_frd : array_like, shape (3, 3)
        Rotation matrix taking FRD body vectors to NED world vectors.

    Returns
    -------
    numpy.ndarray, shape (3, 3)
        Rotation matrix taking FLU body vectors to ENU world vectors.
    """
    return R_ENU_NED @ np.asarray(r_ned_frd, dtype=float) @ R_FLU_FRD


def quat_ned_frd_to_enu_flu(q_ned_frd: ArrayLike) -> Vec:
    """w-first quaternion FRD->NED (MAVLink ATTITUDE_QUATERNION) -> FLU->ENU.

    Parameters
    ----------
    q_ned_frd : array_like, shape (4,)
        Unit quaternion (w, x, y, z) of the body FRD -> world NED rotation.

    Returns
    -------
    numpy.ndarray, shape (4,)
        Unit quaternion (w, x, y, z) of the body FLU -> world ENU rotation.
    """
    return quat_normalize(quat_multiply(quat_multiply(Q_ENU_NED, q_ned_frd), Q_FLU_FRD))


def quat_ned_frd_to_enu_flu_floats(w: float, x: float, y: float, z: float) -> Quat:
    """:func:`quat_ned_frd_to_enu_flu` on floats (the companion's telemetry path): the same
    operations, the same results.

    Parameters
    ----------
    w, x, y, z : float
        The MAVLink quaternion (w first), body FRD -> world NED.

    Returns
    -------
    Quat
        The unit quaternion (w, x, y, z), body FLU -> world ENU.
    """
    return quat_normalized(*quat_product(quat_product(_Q_ENU_NED, (w, x, y, z)), _Q_FLU_FRD))


def quat_enu_flu_to_ned_frd(q_enu_flu: ArrayLike) -> Vec:
    """w-first quaternion FLU->ENU -> FRD->NED (what MAVLink carries).

    Parameters
    ----------
    q_enu_flu : array_like, shape (4,)
        Unit quaternion (w, x, y, z) of the body FLU -> world ENU rotation.

    Returns
    -------
    numpy.ndarray, shape (4,)
        Unit quaternion (w, x, y, z) of the body FRD -> world NED rotation.
    """
    return quat_normalize(quat_multiply(quat_multiply(Q_ENU_NED, q_enu_flu), Q_FLU_FRD))


def euler_ned_frd_of_enu_flu(roll_rad: float, pitch_rad: float,
                             yaw_rad: float) -> tuple[float, float, float]:
    """ZYX Euler (roll, pitch, yaw) of FLU->ENU -> of FRD->NED [rad], as floats (the plant's
    ATTITUDE).

    Parameters
    ----------
    roll_rad, pitch_rad, yaw_rad : float
        ZYX Euler angles [rad] of body FLU -> world ENU.

    Returns
    -------
    tuple of 3 float
        Roll, pitch, yaw [rad] of body FRD -> world NED (yaw wrapped to (-pi, pi]).
    """
    return euler_of_rows(_ned_frd_rows(rotation_zyx_rows(roll_rad, pitch_rad, yaw_rad)))


def quat_ned_frd_of_euler_enu_flu(roll_rad: float, pitch_rad: float, yaw_rad: float) -> Quat:
    """MAVLink w-first quaternion (FRD->NED) of the internal ZYX Euler angles (FLU->ENU) [rad],
    as floats (the plant's ATTITUDE_QUATERNION and mocap ODOMETRY).

    Parameters
    ----------
    roll_rad, pitch_rad, yaw_rad : float
        ZYX Euler angles [rad] of body FLU -> world ENU.

    Returns
    -------
    Quat
        The unit quaternion (w, x, y, z), body FRD -> world NED.
    """
    return quat_of_rows(_ned_frd_rows(rotation_zyx_rows(roll_rad, pitch_rad, yaw_rad)))


def euler_enu_flu_to_ned_frd(euler_enu_flu_rad: ArrayLike) -> Vec:
    """ZYX Euler (roll, pitch, yaw) of FLU->ENU -> of FRD->NED (as in MAVLink ATTITUDE).

    For small tilts this is (roll, -pitch, pi/2 - yaw).

    Parameters
    ----------
    euler_enu_flu_rad : array_like, shape (3,)
        Internal ZYX Euler angles (roll, pitch, yaw) of FLU->ENU [rad].

    Returns
    -------
    numpy.ndarray, shape (3,)
        ZYX Euler angles of FRD->NED [rad].
    """
    e = _vec3(euler_enu_flu_rad).tolist()
    return np.array(euler_ned_frd_of_enu_flu(e[0], e[1], e[2]))


def euler_ned_frd_to_enu_flu(euler_ned_frd_rad: ArrayLike) -> Vec:
    """ZYX Euler of FRD->NED (MAVLink) -> of FLU->ENU (internal state x13..x15).

    Parameters
    ----------
    euler_ned_frd_rad : array_like, shape (3,)
        ZYX Euler angles (roll, pitch, yaw) of FRD->NED [rad].

    Returns
    -------
    numpy.ndarray, shape (3,)
        Internal ZYX Euler angles of FLU->ENU [rad].
    """
    e = _vec3(euler_ned_frd_rad).tolist()
    return np.array(euler_of_rows(_ned_frd_rows(rotation_zyx_rows(e[0], e[1], e[2]))))


def quat_enu_flu_from_euler(euler_enu_flu_rad: ArrayLike) -> Vec:
    """w-first quaternion of the internal ZYX Euler angles (FLU->ENU).

    Parameters
    ----------
    euler_enu_flu_rad : array_like, shape (3,)
        ZYX Euler angles (roll, pitch, yaw) of FLU->ENU [rad].

    Returns
    -------
    numpy.ndarray, shape (4,)
        Unit quaternion (w, x, y, z) of the same rotation.
    """
    e = _vec3(euler_enu_flu_rad).tolist()
    return np.array(quat_of_rows(rotation_zyx_rows(e[0], e[1], e[2])))


def euler_enu_flu_from_quat_ned_frd(q_ned_frd: ArrayLike) -> Vec:
    """Internal ZYX Euler (FLU->ENU) from a MAVLink w-first quaternion (FRD->NED).

    Parameters
    ----------
    q_ned_frd : array_like, shape (4,)
        Unit quaternion (w, x, y, z) of FRD->NED.

    Returns
    -------
    numpy.ndarray, shape (3,)
        ZYX Euler angles (roll, pitch, yaw) of FLU->ENU [rad].
    """
    return rotation_to_euler_zyx(rotation_ned_frd_to_enu_flu(quat_to_rotation(q_ned_frd)))


def quat_ned_frd_from_euler_enu_flu(euler_enu_flu_rad: ArrayLike) -> Vec:
    """MAVLink w-first quaternion (FRD->NED) from the internal ZYX Euler angles (FLU->ENU).

    Parameters
    ----------
    euler_enu_flu_rad : array_like, shape (3,)
        ZYX Euler angles (roll, pitch, yaw) of FLU->ENU [rad].

    Returns
    -------
    numpy.ndarray, shape (4,)
        Unit quaternion (w, x, y, z) of FRD->NED.
    """
    e = _vec3(euler_enu_flu_rad).tolist()
    return np.array(quat_ned_frd_of_euler_enu_flu(e[0], e[1], e[2]))
