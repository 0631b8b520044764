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
    """Discrete PID at the physics rate; :meth:`update` gives torque [N m], body FLU."""

    def __init__(self, gains: RateGains, max_torque_nm: float, dt_s: float) -> None:
        self.set_gains(gains)
        self.max_torque_nm = max_torque_nm
        self.dt_s = dt_s
        self._integral = np.zeros(3)
        self._last_rate: np.ndarray | None = None

    def set_gains(self, gains: RateGains) -> None:
        self.gains = gains
        self._p = np.asarray(gains.p, dtype=float)
        self._i = np.asarray(gains.i, dtype=float)
        self._d = np.asarray(gains.d, dtype=float)
        self._ff = np.asarray(gains.ff, dtype=float)
        self._lim = np.asarray(gains.int_limit, dtype=float)

    def reset(self) -> None:
        self._integral[:] = 0.0
        self._last_rate = None

    def update(
        self, rate_sp_flu_rad_s: np.ndarray, rate_flu_rad_s: np.ndarray, freeze_integral: bool
    ) -> np.ndarray:
        """Torque [N m] (FLU, 3) for a rate setpoint and the measured rate (FLU) [rad/s]."""
        e = rate_sp_flu_rad_s - rate_flu_rad_s
        if self._last_rate is None:
            rate_dot = np.zeros(3)
        else:
            rate_dot = (rate_flu_rad_s - self._last_rate) / self.dt_s
        self._last_rate = rate_flu_rad_s.copy()
        out = self._p * e + self._integral - self._d * rate_dot + self._ff * rate_sp_flu_rad_s
        if not freeze_integral:
            self._integral = np.clip(self._integral + self._i * e * self.dt_s,
                                     -self._lim, self._lim)
        return np.clip(out, -1.0, 1.0) * self.max_torque_nm
