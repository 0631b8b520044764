"""PX4-like body-rate PID (mc_rate_control): rate setpoint -> torque.

PX4's rate controller outputs a torque normalized to [-1, 1]; here that is scaled by the
vehicle's torque limit, so the gains keep PX4's meaning (normalized torque per rad/s):
``tau = max_torque * (P e + I int(e) - D d(rate)/dt + FF rate_sp)``, with the derivative on the
measurement (no setpoint kick) and the integral clamped to +-``int_limit`` and frozen while
landed. The loop is the same in FLU and FRD (both error and output flip sign on y and z), so it
runs directly on the internal FLU body rates.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class RateGains:
    """Per-axis (roll, pitch, yaw) gains, PX4 units (normalized torque per rad/s etc.).

    Defaults are stiffer than PX4's generic airframe (MC_ROLLRATE_P 0.15): the QDrone's small
    inertia (0.01 kg m^2) and 0.8 N m limit give a roll-rate bandwidth of about 28 rad/s."""

    p: Vec3 = (0.5, 0.5, 0.6)
    i: Vec3 = (0.5, 0.5, 0.3)
    d: Vec3 = (0.005, 0.005, 0.0)
    ff: Vec3 = (0.0, 0.0, 0.0)
    int_limit: Vec3 = (0.3, 0.3, 0.3)


class RatePid:
    """Discrete PID at the physics rate; :meth:`update` gives torque [N m], body FLU.

    It runs every physics step, so the three axes are python floats (cheaper than numpy for
    3-vectors), with numpy's operations (clip = min of max) in the vector form's order."""

    def __init__(self, gains: RateGains, max_torque_nm: float, dt_s: float) -> None:
        self.set_gains(gains)
        self.max_torque_nm = max_torque_nm
        self.dt_s = dt_s
        self._integral: Vec3 = (0.0, 0.0, 0.0)
        self._last_rate: Vec3 | None = None

    def set_gains(self, gains: RateGains) -> None:
        self.gains = gains
        self._p = _floats(gains.p)
        self._i = _floats(gains.i)
        self._d = _floats(gains.d)
        self._ff = _floats(gains.ff)
        self._lim = _floats(gains.int_limit)
        self._parameters = [*self._p, *self._i, *self._d, *self._ff, *self._lim]

    def reset(self) -> None:
        self._integral = (0.0, 0.0, 0.0)
        self._last_rate = None

    def update(
        self, rate_sp_flu_rad_s: np.ndarray, rate_flu_rad_s: np.ndarray, freeze_integral: bool
    ) -> np.ndarray:
        """Torque [N m] (FLU, 3) for a rate setpoint and the measured rate (FLU) [rad/s]."""
        s0, s1, s2 = _floats(rate_sp_flu_rad_s)
        r0, r1, r2 = rate = _floats(rate_flu_rad_s)
        e0, e1, e2 = s0 - r0, s1 - r1, s2 - r2
        last = self._last_rate
        dt = self.dt_s
        if last is None:
            d0 = d1 = d2 = 0.0
        else:
            d0, d1, d2 = (r0 - last[0]) / dt, (r1 - last[1]) / dt, (r2 - last[2]) / dt
        self._last_rate = rate
        kp, kd, kff, i = self._p, self._d, self._ff, self._integral
        o0 = kp[0] * e0 + i[0] - kd[0] * d0 + kff[0] * s0
        o1 = kp[1] * e1 + i[1] - kd[1] * d1 + kff[1] * s1
        o2 = kp[2] * e2 + i[2] - kd[2] * d2 + kff[2] * s2
        if not freeze_integral:
            ki, lim = self._i, self._lim
            self._integral = (min(max(i[0] + ki[0] * e0 * dt, -lim[0]), lim[0]),
                              min(max(i[1] + ki[1] * e1 * dt, -lim[1]), lim[1]),
                              min(max(i[2] + ki[2] * e2 * dt, -lim[2]), lim[2]))
        m = self.max_torque_nm
        return np.array((min(max(o0, -1.0), 1.0) * m, min(max(o1, -1.0), 1.0) * m,
                         min(max(o2, -1.0), 1.0) * m))


    # --- the same loop as a casadi expression (compiled into the vehicle's fused step) -----

    #: length of :meth:`parameters`: gains p, i, d, ff, int_limit (3 each)
    N_PARAMETERS = 15
    #: length of :meth:`state`: integral (3), last rate (3), whether there is a last rate
    N_STATE = 7

    def parameters(self) -> list[float]:
        """The gains as the parameter vector of :meth:`expression` (not to be modified)."""
        return self._parameters

    def state(self) -> list[float]:
        """The loop's memory as the state vector of :meth:`expression`."""
        last = self._last_rate
        return [*self._integral, *(last or (0.0, 0.0, 0.0)), 0.0 if last is None else 1.0]

    def set_state(self, integral: Vec3, last_rate: Vec3) -> None:
        """Memory after an update evaluated elsewhere (by :meth:`expression`)."""
        self._integral = integral
        self._last_rate = last_rate

    def expression(
        self, rate_sp: ca.SX, rate: ca.SX, freeze_integral: ca.SX, params: ca.SX, state: ca.SX
    ) -> tuple[ca.SX, ca.SX]:
        """:meth:`update` as casadi expressions, the same operations in the same order:
        (torque [N m] FLU (3), new integral (3)) for the rate setpoint and rate FLU [rad/s] (3
        each), ``freeze_integral`` (0/1), :meth:`parameters` and :meth:`state`."""
        kp, ki, kd, kff, lim = (params[3 * k:3 * k + 3] for k in range(5))
        integral, last, has_last = state[0:3], state[3:6], state[6]
        dt = self.dt_s
        e = rate_sp - rate
        rate_dot = ca.if_else(has_last, (rate - last) / dt, ca.SX.zeros(3))
        out = kp * e + integral - kd * rate_dot + kff * rate_sp
        updated = ca.fmin(ca.fmax(integral + ki * e * dt, -lim), lim)
        new_integral = ca.if_else(freeze_integral, integral, updated)
        torque = ca.fmin(ca.fmax(out, -1.0), 1.0) * self.max_torque_nm
        return torque, new_integral


def _floats(v: np.ndarray | tuple[float, ...]) -> Vec3:
    """A 3-vector as a tuple of python floats."""
    a, b, c = np.asarray(v, dtype=float).tolist()
    return (a, b, c)
