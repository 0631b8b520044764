"""A simple position controller (hold and land): the plant's autopilot uses it when not in
OFFBOARD (PX4's position mode), the companion for take-off, lift and putting the payload down:
position -> acceleration -> tilt -> body-rate setpoint + thrust, feeding the rate loop.

It knows the total mass (it plays PX4's hover-thrust estimate) but nothing of the payload's
swing: gains are soft so that the pendulum (sqrt(g/L)) is not excited. World frame ENU z-up,
body FLU, as the state of :mod:`tpf_offboard.state`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tpf_offboard import state as S
from tpf_offboard.mavlink.frames import euler_zyx_to_rotation
from tpf_offboard.params import VehicleParams


@dataclass(frozen=True)
class PositionGains:
    kp_xy: float = 1.0  # 1/s^2
    kd_xy: float = 1.8  # 1/s
    kp_z: float = 1.0  # 1/s, position error -> vertical speed setpoint
    kv_z: float = 3.0  # 1/s, vertical speed error -> acceleration
    ki_z: float = 1.5  # 1/s^2, integral of the vertical speed error (hover-thrust adaptation)
    max_climb_m_s: float = 1.0
    k_att: float = 6.0  # rad/s per rad of attitude error (PX4 MC_ROLL_P 6.5)
    k_yaw: float = 2.0
    max_tilt_rad: float = math.radians(25.0)
    max_accel_m_s2: float = 3.0
    max_rate_rad_s: float = 3.0


@dataclass(frozen=True)
class PositionCommand:
    thrust_n: float
    rate_sp_flu_rad_s: np.ndarray


class PositionController:
    """Holds ``target_m`` (world ENU) or, with ``descend_m_s``, descends at that speed."""

    def __init__(self, params: VehicleParams, gains: PositionGains | None = None) -> None:
        self.params = params
        self.gains = gains or PositionGains()
        self.target_m = np.zeros(3)
        self.yaw_rad = 0.0
        self.descend_m_s: float | None = None
        self._int_z = 0.0

    def reset(self) -> None:
        self._int_z = 0.0

    def hold(self, target_m: np.ndarray, yaw_rad: float) -> None:
        self.target_m = np.asarray(target_m, dtype=float).copy()
        self.yaw_rad = yaw_rad
        self.descend_m_s = None

    def land(self, target_m: np.ndarray, yaw_rad: float, speed_m_s: float) -> None:
        self.hold(target_m, yaw_rad)
        self.descend_m_s = speed_m_s

    def update(self, x18: np.ndarray, dt_s: float) -> PositionCommand:
        """Thrust [N] and body-rate setpoint (FLU) [rad/s] for the true state; ``dt_s`` is the
        time since the last call (for the vertical integral)."""
        g = self.gains
        p = self.params
        pos, vel = x18[S.QUAD_POS], x18[S.QUAD_VEL]
        err = self.target_m - pos
        a = np.empty(3)
        a[:2] = g.kp_xy * err[:2] - g.kd_xy * vel[:2]
        if self.descend_m_s is None:
            vz_sp = min(max(g.kp_z * err[2], -g.max_climb_m_s), g.max_climb_m_s)
        else:
            vz_sp = -self.descend_m_s
        ev = vz_sp - vel[2]
        self._int_z = min(max(self._int_z + g.ki_z * ev * dt_s, -3.0), 3.0)
        a[2] = g.kv_z * ev + self._int_z
        a = np.clip(a, -g.max_accel_m_s2, g.max_accel_m_s2)
        f = p.total_mass_kg * (a + np.array([0.0, 0.0, p.gravity_m_s2]))
        # limit the tilt of the thrust direction
        horiz = math.hypot(f[0], f[1])
        max_h = f[2] * math.tan(g.max_tilt_rad)
        if horiz > max_h > 0:
            f[:2] *= max_h / horiz
        b3d = f / np.linalg.norm(f)
        R = euler_zyx_to_rotation(x18[S.ROLL], x18[S.PITCH], x18[S.YAW])
        thrust = float(np.dot(f, R[:, 2]))
        c = np.array([math.cos(self.yaw_rad), math.sin(self.yaw_rad), 0.0])
        b2d = np.cross(b3d, c)
        b2d /= np.linalg.norm(b2d)
        Rd = np.column_stack([np.cross(b2d, b3d), b2d, b3d])
        e_mat = Rd.T @ R - R.T @ Rd
        e_r = 0.5 * np.array([e_mat[2, 1], e_mat[0, 2], e_mat[1, 0]])
        rate = -np.array([g.k_att, g.k_att, g.k_yaw]) * e_r
        rate = np.clip(rate, -g.max_rate_rad_s, g.max_rate_rad_s)
        thrust = min(max(thrust, 0.0), p.max_thrust_n)
        return PositionCommand(thrust, rate)
