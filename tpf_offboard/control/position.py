"""A simple position controller (hold and land): the plant's autopilot uses it when not in
OFFBOARD (PX4's position mode), the companion for take-off, lift and putting the payload down:
position -> acceleration -> tilt -> body-rate setpoint + thrust, feeding the rate loop.

It knows the total mass (it plays PX4's hover-thrust estimate) but nothing of the payload's
swing: gains are soft so that the pendulum (sqrt(g/L)) is not excited. World frame ENU z-up,
body FLU, as the state of :mod:`tpf_offboard.core.state`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tpf_offboard.core import state as S
from tpf_offboard.core.params import VehicleParams
from tpf_offboard.core.rotations import Mat3, rotation_zyx_rows


@dataclass(frozen=True)
class PositionGains:
    """The position loop's gains (horizontal PD [1/s^2, 1/s], vertical P-PI [1/s, 1/s^2])."""

    kp_xy: float = 1.0  # 1/s^2
    kd_xy: float = 1.8  # 1/s
    kp_z: float = 1.0  # 1/s, position error -> vertical speed setpoint
    kv_z: float = 3.0  # 1/s, vertical speed error -> acceleration
    ki_z: float = 1.5  # 1/s^2, integral of the vertical speed error (hover-thrust adaptation)
    #: 1/s^3, integral of the horizontal position error: a steady wind on the vehicle and the
    #: payload leaves the PD an offset of F / (m kp) (0.21 m in 3 m/s, the lift's timeout). 0:
    #: none (the plant's position mode); s^3 + kd s^2 + kp s + ki is stable for ki < kd kp
    ki_xy: float = 0.0
    #: the horizontal integral runs only within this distance of the target [m] (it would wind
    #: up over a take-off's or a lift's long move) ...
    integrate_within_m: float = 0.3
    #: ... and is held within this acceleration [m/s^2]
    max_int_xy_m_s2: float = 1.5
    #: 1/s, swing damping where the caller asks for it (:meth:`PositionController.update`'s
    #: ``damp_swing``): the vehicle accelerates with the payload's horizontal velocity
    #: relative to it, which damps the pendulum (relative offset r: r'' = -(g/L) r - k r').
    #: 0: none (the plant's position mode)
    k_swing_xy: float = 0.0
    max_climb_m_s: float = 1.0
    k_att: float = 6.0  # rad/s per rad of attitude error (PX4 MC_ROLL_P 6.5)
    k_yaw: float = 2.0
    max_tilt_rad: float = math.radians(25.0)
    max_accel_m_s2: float = 3.0
    max_rate_rad_s: float = 3.0


@dataclass(frozen=True)
class PositionCommand:
    """Thrust [N] and body-rate setpoint [rad/s, body FLU] for the rate loop."""

    thrust_n: float
    rate_sp_flu_rad_s: np.ndarray


class PositionController:
    """Holds ``target_m`` (world ENU) or, with ``descend_m_s``, descends at that speed.

    Parameters
    ----------
    params : VehicleParams
        The vehicle (total mass [kg] for the hover thrust, limits).
    gains : PositionGains, optional
        The loop's gains (default: soft ones that leave the pendulum alone).
    """

    def __init__(self, params: VehicleParams, gains: PositionGains | None = None) -> None:
        self.params = params
        self.gains = gains or PositionGains()
        self.target_m = np.zeros(3)
        self.yaw_rad = 0.0
        self.descend_m_s: float | None = None
        self._int_z = 0.0
        self._int_x = 0.0
        self._int_y = 0.0

    def reset(self) -> None:
        """Forget the integrals."""
        self._int_z = 0.0
        self._int_x = 0.0
        self._int_y = 0.0

    def hold(self, target_m: np.ndarray, yaw_rad: float) -> None:
        """Hold a position.

        Parameters
        ----------
        target_m : numpy.ndarray, shape (3,)
            The vehicle's position target [m], world ENU.
        yaw_rad : float
            The heading [rad].
        """
        self.target_m = np.asarray(target_m, dtype=float).copy()
        self.yaw_rad = yaw_rad
        self.descend_m_s = None

    def land(self, target_m: np.ndarray, yaw_rad: float, speed_m_s: float) -> None:
        """Descend at ``speed_m_s`` above ``target_m`` (its height is ignored).

        Parameters
        ----------
        target_m : numpy.ndarray, shape (3,)
            The horizontal position target [m], world ENU.
        yaw_rad : float
            The heading [rad].
        speed_m_s : float
            The descent speed [m/s].
        """
        self.hold(target_m, yaw_rad)
        self.descend_m_s = speed_m_s

    def update(self, x18: np.ndarray, dt_s: float, damp_swing: bool = False) -> PositionCommand:
        """One period of position hold (or of the descent of :meth:`land`).

        Parameters
        ----------
        x18 : numpy.ndarray, shape (18,)
            The state (:mod:`tpf_offboard.core.state`, world ENU z-up, body FLU).
        dt_s : float
            Time since the last call [s] (for the vertical integral).
        damp_swing : bool, optional
            Add the swing damping of ``gains.k_swing_xy`` (the cable taut, the payload
            hanging: the companion's damping phase).

        Returns
        -------
        PositionCommand
            Thrust [N] and body-rate setpoint [rad/s, body FLU].
        """
        # plain floats: numpy's per-call overhead on 3-vectors is most of the cost here, and the
        # companion runs this every control period of take-off, lift and landing
        g = self.gains
        p = self.params
        px, py, pz, vx, vy, vz, roll, pitch, yaw = (
            float(v) for v in x18[_POS_VEL_EULER])
        tx, ty, tz = (float(v) for v in self.target_m)
        ex, ey = tx - px, ty - py
        if g.ki_xy > 0.0 and math.hypot(ex, ey) < g.integrate_within_m:
            mi = g.max_int_xy_m_s2
            self._int_x = min(max(self._int_x + g.ki_xy * ex * dt_s, -mi), mi)
            self._int_y = min(max(self._int_y + g.ki_xy * ey * dt_s, -mi), mi)
        ax = g.kp_xy * ex - g.kd_xy * vx + self._int_x
        ay = g.kp_xy * ey - g.kd_xy * vy + self._int_y
        if damp_swing and g.k_swing_xy > 0.0:
            ax += g.k_swing_xy * (float(x18[S.LOAD_VEL.start]) - vx)
            ay += g.k_swing_xy * (float(x18[S.LOAD_VEL.start + 1]) - vy)
        if self.descend_m_s is None:
            vz_sp = min(max(g.kp_z * (tz - pz), -g.max_climb_m_s), g.max_climb_m_s)
        else:
            vz_sp = -self.descend_m_s
        ev = vz_sp - vz
        self._int_z = min(max(self._int_z + g.ki_z * ev * dt_s, -3.0), 3.0)
        az = g.kv_z * ev + self._int_z
        am = g.max_accel_m_s2
        m = p.total_mass_kg
        fx = m * min(max(ax, -am), am)
        fy = m * min(max(ay, -am), am)
        fz = m * (min(max(az, -am), am) + p.gravity_m_s2)
        # limit the tilt of the thrust direction
        horiz = math.hypot(fx, fy)
        max_h = fz * math.tan(g.max_tilt_rad)
        if horiz > max_h > 0:
            fx *= max_h / horiz
            fy *= max_h / horiz
        fn = math.sqrt(fx * fx + fy * fy + fz * fz)
        b3 = (fx / fn, fy / fn, fz / fn)
        R = rotation_zyx_rows(roll, pitch, yaw)
        thrust = fx * R[0][2] + fy * R[1][2] + fz * R[2][2]
        c = (math.cos(self.yaw_rad), math.sin(self.yaw_rad), 0.0)
        b2 = _cross(b3, c)
        n2 = math.sqrt(b2[0] ** 2 + b2[1] ** 2 + b2[2] ** 2)
        b2 = (b2[0] / n2, b2[1] / n2, b2[2] / n2)
        b1 = _cross(b2, b3)
        # columns of the desired attitude Rd: b1, b2, b3; e_R = vee(Rd^T R - R^T Rd) / 2
        Rd = ((b1[0], b2[0], b3[0]), (b1[1], b2[1], b3[1]), (b1[2], b2[2], b3[2]))

        def rtr(a: Mat3, b: Mat3, i: int, j: int) -> float:
            return a[0][i] * b[0][j] + a[1][i] * b[1][j] + a[2][i] * b[2][j]

        e = (0.5 * (rtr(Rd, R, 2, 1) - rtr(R, Rd, 2, 1)),
             0.5 * (rtr(Rd, R, 0, 2) - rtr(R, Rd, 0, 2)),
             0.5 * (rtr(Rd, R, 1, 0) - rtr(R, Rd, 1, 0)))
        mr = g.max_rate_rad_s
        rate = np.array([min(max(-k * ei, -mr), mr)
                         for k, ei in zip((g.k_att, g.k_att, g.k_yaw), e, strict=True)])
        thrust = min(max(thrust, 0.0), p.max_thrust_n)
        return PositionCommand(thrust, rate)


_POS_VEL_EULER = np.r_[np.arange(S.QUAD_POS.start, S.QUAD_POS.stop),
                       np.arange(S.QUAD_VEL.start, S.QUAD_VEL.stop),
                       np.arange(S.EULER.start, S.EULER.stop)]


def _cross(a: tuple[float, float, float], b: tuple[float, float, float]
           ) -> tuple[float, float, float]:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])
