"""The two offboard setpoint kinds, decoded from MAVLink and validated.

* rate mode, SET_ATTITUDE_TARGET (82) with ``type_mask = 128`` (attitude ignored): body rates
  [rad/s] in FRD and ``thrust`` 0..1 of the vehicle's maximum thrust;
* torque mode, SET_ACTUATOR_CONTROL_TARGET (139), ``group_mlx = 0``: controls 0..2 = roll, pitch,
  yaw torque (FRD, PX4's sign convention) normalized by the torque limit, -1..1; control 3 =
  thrust 0..1 of the maximum thrust; controls 4..7 ignored (must be finite). PX4 v1.14 dropped
  this message: it is this project's contract with its plant (and older firmware).

Anything else (NaN, infinity, values out of range, other masks or groups) is rejected with a
reason, never integrated.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Final, Literal

import numpy as np

from tpf_offboard.core.params import VehicleParams
from tpf_offboard.mavlink.frames import frd_to_flu

#: largest body rate a setpoint may ask for [rad/s] (beyond any quadrotor's authority)
MAX_RATE_RAD_S: Final = 20.0
RATE_TYPE_MASK: Final = 128

SetpointKind = Literal["rates", "torque"]


@dataclass(frozen=True)
class Setpoint:
    """A validated setpoint in internal units: body FLU, SI."""

    kind: SetpointKind
    thrust_n: float
    rate_sp_flu_rad_s: np.ndarray | None = None
    torque_flu_nm: np.ndarray | None = None


class SetpointRejected(ValueError):
    """``reason`` is a short counter key; ``str()`` the one-line explanation.

    Parameters
    ----------
    reason : str
        The counter key (``type_mask``, ``group``, ``non_finite``, ``out_of_range``).
    message : str
        One line saying what was wrong.
    """

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(message)
        self.reason = reason


def _finite(values: list[float], what: str) -> None:
    if not all(math.isfinite(v) for v in values):
        raise SetpointRejected("non_finite", f"{what}: NaN or infinite value in {values}")


def decode_attitude_target(msg: Any, p: VehicleParams) -> Setpoint:
    """SET_ATTITUDE_TARGET -> rate Setpoint (raises :class:`SetpointRejected`).

    Parameters
    ----------
    msg : pymavlink message
        SET_ATTITUDE_TARGET (body rates FRD [rad/s], thrust 0..1).
    p : VehicleParams
        The vehicle (its maximum thrust [N]).

    Returns
    -------
    Setpoint
        Kind ``rates``: body rates FLU [rad/s] and thrust [N].
    """
    if msg.type_mask != RATE_TYPE_MASK:
        raise SetpointRejected(
            "type_mask", f"SET_ATTITUDE_TARGET: type_mask {msg.type_mask} unsupported, only 128 "
            "(body rates + thrust, attitude ignored)")
    rates = [float(msg.body_roll_rate), float(msg.body_pitch_rate), float(msg.body_yaw_rate)]
    thrust = float(msg.thrust)
    _finite([*rates, thrust], "SET_ATTITUDE_TARGET")
    if not 0.0 <= thrust <= 1.0:
        raise SetpointRejected("out_of_range",
                               f"SET_ATTITUDE_TARGET: thrust {thrust:g} outside 0..1")
    if max(abs(r) for r in rates) > MAX_RATE_RAD_S:
        raise SetpointRejected("out_of_range", f"SET_ATTITUDE_TARGET: body rate {rates} beyond "
                               f"{MAX_RATE_RAD_S:g} rad/s")
    return Setpoint("rates", thrust * p.max_thrust_n, rate_sp_flu_rad_s=frd_to_flu(rates))


def decode_actuator_target(msg: Any, p: VehicleParams) -> Setpoint:
    """SET_ACTUATOR_CONTROL_TARGET -> torque Setpoint (raises :class:`SetpointRejected`).

    Parameters
    ----------
    msg : pymavlink message
        SET_ACTUATOR_CONTROL_TARGET (torques FRD -1..1, thrust 0..1).
    p : VehicleParams
        The vehicle (its maximum thrust [N] and torque [N m]).

    Returns
    -------
    Setpoint
        Kind ``torque``: body torque FLU [N m] and thrust [N].
    """
    if msg.group_mlx != 0:
        raise SetpointRejected("group", f"SET_ACTUATOR_CONTROL_TARGET: group {msg.group_mlx} "
                               "unsupported, only 0 (torque + thrust)")
    c = [float(v) for v in msg.controls]
    _finite(c, "SET_ACTUATOR_CONTROL_TARGET")
    if max(abs(v) for v in c[:3]) > 1.0 or not 0.0 <= c[3] <= 1.0:
        raise SetpointRejected("out_of_range", f"SET_ACTUATOR_CONTROL_TARGET: controls {c[:4]} "
                               "outside -1..1 (torques) or 0..1 (thrust)")
    torque = frd_to_flu(c[:3]) * p.max_torque_nm
    return Setpoint("torque", c[3] * p.max_thrust_n, torque_flu_nm=torque)
