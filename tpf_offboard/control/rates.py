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

from tpf_offboard.core.params import VehicleParams


def gyroscopic_torque_nm(rate_flu_rad_s: np.ndarray,
                         inertia_kg_m2: np.ndarray) -> np.ndarray:
    """``Omega x (J Omega)`` [N m] for a diagonal inertia, body FLU, on floats (np.cross of two
    3-vectors costs more than the rest of the conversion together).

    Parameters
    ----------
    rate_flu_rad_s : numpy.ndarray, shape (3,)
        Body rate [rad/s], FLU.
    inertia_kg_m2 : numpy.ndarray, shape (3,)
        The inertia's diagonal [kg m^2].

    Returns
    -------
    numpy.ndarray, shape (3,)
        The torque [N m], body FLU.
    """
    wx, wy, wz = (float(v) for v in rate_flu_rad_s)
    jx, jy, jz = (float(v) for v in inertia_kg_m2)
    return np.array(((jz - jy) * wy * wz, (jx - jz) * wz * wx, (jy - jx) * wx * wy))


class TorqueToRate:
    """``rate_sp = Omega + lead * J^-1 (tau - Omega x J Omega)`` (body FLU, rad/s), clipped; and
    the other way, the torque the rate loop applies for a setpoint (:meth:`torque_for`).

    Parameters
    ----------
    params : VehicleParams
        The vehicle (inertia [kg m^2], torque limit [N m]).
    rate_p : sequence of float, length 3
        The vehicle's rate-loop P gains (roll, pitch, yaw), per unit of the torque limit.
    max_rate_rad_s : float
        The rate setpoint's clip [rad/s].
    """

    def __init__(
        self,
        params: VehicleParams,
        rate_p: Sequence[float],
        max_rate_rad_s: float = 6.0,
    ) -> None:
        self.J = np.asarray(params.inertia_kg_m2, dtype=float)
        #: the rate loop's torque per rad/s of rate error [N m s]
        self.gain_nm_s = params.max_torque_nm * np.asarray(rate_p, dtype=float)
        self.lead_s = self.J / self.gain_nm_s
        self.max_rate_rad_s = max_rate_rad_s

    def __call__(self, rate_flu_rad_s: np.ndarray, torque_flu_nm: np.ndarray) -> np.ndarray:
        """Body-rate setpoint [rad/s, FLU] (3,) that makes the vehicle's rate loop apply about
        ``torque_flu_nm`` [N m] (3,): the rate the torque would reach after the loop's lead time,
        from the current rate ``rate_flu_rad_s`` [rad/s] (3,), clipped to the rate range.

        Parameters
        ----------
        rate_flu_rad_s : numpy.ndarray, shape (3,)
            Body rate [rad/s], FLU.
        torque_flu_nm : numpy.ndarray, shape (3,)
            The wanted torque [N m], body FLU.

        Returns
        -------
        numpy.ndarray, shape (3,)
            The rate setpoint [rad/s], body FLU.
        """
        w = rate_flu_rad_s
        acc = (torque_flu_nm - gyroscopic_torque_nm(w, self.J)) / self.J
        return np.clip(w + self.lead_s * acc, -self.max_rate_rad_s, self.max_rate_rad_s)

    def torque_for(self, rate_flu_rad_s: np.ndarray, rate_sp_flu_rad_s: np.ndarray) -> np.ndarray:
        """Torque [N m] the vehicle's rate loop applies for the setpoint at the current rate
        (what the plant applies in torque mode; the estimator's input model in rate mode).

        Parameters
        ----------
        rate_flu_rad_s : numpy.ndarray, shape (3,)
            Body rate [rad/s], FLU.
        rate_sp_flu_rad_s : numpy.ndarray, shape (3,)
            Rate setpoint [rad/s], FLU.

        Returns
        -------
        numpy.ndarray, shape (3,)
            The torque [N m], body FLU.
        """
        return np.asarray(self.gain_nm_s * (rate_sp_flu_rad_s - rate_flu_rad_s)
                          + gyroscopic_torque_nm(rate_flu_rad_s, self.J))
