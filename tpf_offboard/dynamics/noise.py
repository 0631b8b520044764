"""Sensor noise levels of the offline closed loop (Sec. V of the paper)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tpf_offboard.core import state as S


@dataclass(frozen=True)
class Noise:
    """Standard deviations of the additive white noise on what the controller sees."""

    position_m: float = 0.001
    velocity_m_s: float = 0.005
    angle_rad: float = float(np.radians(0.2))
    rate_rad_s: float = 0.01

    def sigma_vector(self) -> np.ndarray:
        """The noise std of each plant state entry.

        Returns
        -------
        numpy.ndarray, shape (18,)
            Positions [m], velocities [m/s], Euler angles [rad], body rates [rad/s], in the
            :mod:`tpf_offboard.core.state` layout.
        """
        sig = np.empty(S.N_PLANT)
        sig[S.LOAD_POS] = sig[S.QUAD_POS] = self.position_m
        sig[S.LOAD_VEL] = sig[S.QUAD_VEL] = self.velocity_m_s
        sig[S.EULER] = self.angle_rad
        sig[S.RATE] = self.rate_rad_s
        return sig


NO_NOISE = Noise(0.0, 0.0, 0.0, 0.0)
