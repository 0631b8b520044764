"""Torque -> body-rate setpoint for rate mode (SET_ATTITUDE_TARGET).

The transverse controller commands torques; PX4 takes body rates. Its rate loop applies about
``tau = max_torque * P * (rate_sp - rate)`` (MC_ROLLRATE_P etc., normalized torque per rad/s), i.e.
a first-order lag of time constant ``J / (max_torque * P)`` per axis. To get the commanded angular
acceleration ``J^-1 (tau - Omega x J Omega)`` out of it, the setpoint leads the current rate by
that acceleration times the lag.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from tpf_offboard.params import VehicleParams


class TorqueToRate:
    """``rate_sp = Omega + lead * J^-1 (tau - Omega x J Omega)`` (body FLU, rad/s), clipped."""

    def __init__(
        self,
        params: VehicleParams,
        rate_p: Sequence[float],
        max_rate_rad_s: float = 6.0,
    ) -> None:
        self.J = np.asarray(params.inertia_kg_m2, dtype=float)
        self.lead_s = self.J / (params.max_torque_nm * np.asarray(rate_p, dtype=float))
        self.max_rate_rad_s = max_rate_rad_s

    def __call__(self, rate_flu_rad_s: np.ndarray, torque_flu_nm: np.ndarray) -> np.ndarray:
        w = rate_flu_rad_s
        wx, wy, wz = (float(v) for v in w)
        jx, jy, jz = (float(v) for v in self.J)
        # Omega x J Omega on floats (np.cross costs more than the rest of this together)
        gyro = ((jz - jy) * wy * wz, (jx - jz) * wz * wx, (jy - jx) * wx * wy)
        acc = (torque_flu_nm - gyro) / self.J
        return np.clip(w + self.lead_s * acc, -self.max_rate_rad_s, self.max_rate_rad_s)
