"""The estimator's inputs: one frozen dataclass per sensor sample and the commanded input, all in
the internal frames (world z-up ENU, body FLU, w-first quaternions body FLU -> world) and on the
vehicle's clock. The MAVLink adapter (:mod:`tpf_offboard.companion.adapter`) builds them; NED/FRD
never reach this package."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Final, TypeAlias

import numpy as np

from tpf_offboard.core import state as S

Vec3: TypeAlias = tuple[float, float, float]
Quat: TypeAlias = tuple[float, float, float, float]


@dataclass(frozen=True)
class QuadPoseSample:
    """Motion capture of the vehicle at ``t_s`` [s, vehicle clock].

    ``pos_m`` world z-up [m]; attitude either ``quat_wxyz`` (w-first, body FLU -> world) or
    ``euler_zyx_rad`` (roll, pitch, yaw) or neither (position only).
    """

    t_s: float
    pos_m: Vec3
    quat_wxyz: Quat | None = None
    euler_zyx_rad: Vec3 | None = None


@dataclass(frozen=True)
class PayloadPositionSample:
    """Motion capture of the payload: ``pos_m`` world z-up [m] at ``t_s`` [s]."""

    t_s: float
    pos_m: Vec3


@dataclass(frozen=True)
class AttitudeSample:
    """Autopilot attitude: w-first unit quaternion body FLU -> world z-up, at ``t_s`` [s]."""

    t_s: float
    quat_wxyz: Quat


@dataclass(frozen=True)
class GyroSample:
    """Body rates in the body FLU frame [rad/s] at ``t_s`` [s]."""

    t_s: float
    rate_flu_rad_s: Vec3


@dataclass(frozen=True)
class AccelSample:
    """Accelerometer of the vehicle: specific force (acceleration minus gravity, i.e.
    ``R^T (a_q + g e3)``) in the body FLU frame [m/s^2] at ``t_s`` [s]."""

    t_s: float
    specific_force_flu_m_s2: Vec3


@dataclass(frozen=True)
class InputSample:
    """Commanded input from ``t_s`` [s] on (zero-order hold): thrust [N] along +b3 and the body
    FLU torque [N m]."""

    t_s: float
    thrust_n: float
    torque_nm: Vec3


Sample: TypeAlias = (
    QuadPoseSample | PayloadPositionSample | AttitudeSample | GyroSample | AccelSample
    | InputSample
)


#: the measurements (everything but the input)
Measurement: TypeAlias = (
    QuadPoseSample | PayloadPositionSample | AttitudeSample | GyroSample | AccelSample
)
#: samples with equal timestamps are processed in this order of kinds, so that the result does
#: not depend on the order of arrival (the cable projection is nonlinear)
ORDER: Final[dict[type, int]] = {
    QuadPoseSample: 0, PayloadPositionSample: 1, AttitudeSample: 2, GyroSample: 3,
    AccelSample: 4,
}


def quat_wxyz_to_euler_zyx(q_wxyz: Quat | np.ndarray) -> np.ndarray:
    """(roll, pitch, yaw) [rad] of R = Rz(yaw) Ry(pitch) Rx(roll) from a w-first quaternion
    (normalised here); pitch in [-pi/2, pi/2], roll and yaw in (-pi, pi].

    Parameters
    ----------
    q_wxyz : Quat or numpy.ndarray, shape (4,)
        Quaternion (w, x, y, z), body FLU -> world ENU; any non-zero norm.

    Returns
    -------
    numpy.ndarray, shape (3,)
        Roll, pitch, yaw [rad].
    """
    w, x, y, z = (float(c) for c in q_wxyz)
    n = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return np.array([roll, pitch, yaw])


def finite(*values: object) -> bool:
    """Whether every number in ``values`` is finite (None entries are skipped).

    Parameters
    ----------
    *values : object
        Floats, tuples of floats, arrays or None.

    Returns
    -------
    bool
        True if all are finite.
    """
    for v in values:
        if v is None:
            continue
        if isinstance(v, tuple):
            # the samples' usual form: a tuple of floats is checked 10x faster in pure Python
            try:
                if not all(map(math.isfinite, v)):
                    return False
                continue
            except TypeError:
                pass
        arr = np.asarray(v, dtype=float)
        if not np.all(np.isfinite(arr)):
            return False
    return True


def is_finite(s: Sample) -> bool:
    """Whether every number of ``s`` is finite (and its quaternion, if any, not zero).

    Parameters
    ----------
    s : Sample
        A measurement or an input sample.

    Returns
    -------
    bool
        True if it may reach the filter.
    """
    if not math.isfinite(float(s.t_s)):
        return False
    if isinstance(s, QuadPoseSample):
        if not finite(s.pos_m, s.quat_wxyz, s.euler_zyx_rad):
            return False
        return s.quat_wxyz is None or math.hypot(*s.quat_wxyz) > 1e-6
    if isinstance(s, PayloadPositionSample):
        return finite(s.pos_m)
    if isinstance(s, AttitudeSample):
        return finite(s.quat_wxyz) and math.hypot(*s.quat_wxyz) > 1e-6
    if isinstance(s, GyroSample):
        return finite(s.rate_flu_rad_s)
    if isinstance(s, AccelSample):
        return finite(s.specific_force_flu_m_s2)
    return finite(s.thrust_n, s.torque_nm)


def input_vector(s: InputSample) -> np.ndarray:
    """The model input u (4,): body FLU torque [N m] and thrust [N], laid out as in
    :mod:`tpf_offboard.core.state`.

    Parameters
    ----------
    s : InputSample
        A commanded input.

    Returns
    -------
    numpy.ndarray, shape (4,)
        The model input u.
    """
    u = np.empty(S.N_INPUT)
    u[S.TORQUE] = s.torque_nm
    u[S.U_THRUST] = s.thrust_n
    return u
