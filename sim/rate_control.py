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

    def reset(self) -> None:
        self._integral = (0.0, 0.0, 0.0)
        self._last_rate = None

    def update(
        self, rate_sp_flu_rad_s: np.ndarray, rate_flu_rad_s: np.ndarray, freeze_integral: bool
    ) -> np.ndarray:
        """Torque [N m] (FLU, 3) for a rate setpoint and the measured rate (FLU) [rad/s]."""
        sp = _floats(rate_sp_flu_rad_s)
        rate = _floats(rate_flu_rad_s)
        e = (sp[0] - rate[0], sp[1] - rate[1], sp[2] - rate[2])
        last = self._last_rate
        dt = self.dt_s
        if last is None:
            rate_dot = (0.0, 0.0, 0.0)
        else:
            rate_dot = ((rate[0] - last[0]) / dt, (rate[1] - last[1]) / dt,
                        (rate[2] - last[2]) / dt)
        self._last_rate = rate
        kp, ki, kd, kff, lim, integral = self._p, self._i, self._d, self._ff, self._lim, \
            self._integral
        out = [kp[k] * e[k] + integral[k] - kd[k] * rate_dot[k] + kff[k] * sp[k]
               for k in range(3)]
        if not freeze_integral:
            i0, i1, i2 = (min(max(integral[k] + ki[k] * e[k] * dt, -lim[k]), lim[k])
                          for k in range(3))
            self._integral = (i0, i1, i2)
        m = self.max_torque_nm
        return np.array([min(max(o, -1.0), 1.0) * m for o in out])


def _floats(v: np.ndarray | tuple[float, ...]) -> Vec3:
    """A 3-vector as a tuple of python floats."""
    a, b, c = np.asarray(v, dtype=float).tolist()
    return (a, b, c)
