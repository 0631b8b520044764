"""External forces on the two bodies: wind with drag, and scripted pushes.

All vectors are in the world frame z-up (ENU); forces in N, velocities in m/s. The forces are
evaluated at the start of a physics step and held over it (they enter the taut-cable tension
through :class:`tpf_offboard.dynamics.plant.CablePlant.step`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import casadi as ca
import numpy as np

from tpf_offboard.core import state as S

Body = Literal["load", "quad"]
Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class Push:
    """A constant force ``force_n`` (world, N) on one body from ``start_s`` for ``duration_s``."""

    body: Body
    start_s: float
    duration_s: float
    force_n: Vec3

    @classmethod
    def parse(cls, text: str) -> Push:
        """``BODY:START_S:DURATION_S:FX,FY,FZ`` (e.g. ``load:10:2:0.5,0,0``)."""
        parts = text.split(":")
        if len(parts) != 4 or parts[0] not in ("load", "quad"):
            raise ValueError(f"push {text!r}: expected load|quad:START_S:DURATION_S:FX,FY,FZ")
        try:
            start, dur = float(parts[1]), float(parts[2])
            f = tuple(float(v) for v in parts[3].split(","))
        except ValueError:
            raise ValueError(f"push {text!r}: START_S, DURATION_S and FX,FY,FZ must be numbers"
                             ) from None
        if len(f) != 3 or not all(math.isfinite(v) for v in (start, dur, *f)) or dur < 0:
            raise ValueError(f"push {text!r}: need three finite force components and a "
                             "non-negative duration")
        body: Body = "load" if parts[0] == "load" else "quad"
        return cls(body, start, dur, (f[0], f[1], f[2]))

    def active(self, t_s: float) -> bool:
        return self.start_s <= t_s < self.start_s + self.duration_s


@dataclass(frozen=True)
class WindConfig:
    """Steady wind plus gusts (a first-order Gauss-Markov process per axis) and quadratic drag
    ``F = -c |v_rel| v_rel`` with ``v_rel = v_body - v_wind``."""

    steady_m_s: Vec3 = (0.0, 0.0, 0.0)
    gust_std_m_s: float = 0.0
    gust_time_constant_s: float = 2.0
    #: 0.5 rho C_d A [N s^2/m^2]: a small quadrotor about 0.02, a 0.13 kg ball about 0.003
    quad_drag_n_s2_m2: float = 0.02
    load_drag_n_s2_m2: float = 0.003


@dataclass
class Disturbances:
    """Forces on (load, quad) at a time and state; gusts advance with :meth:`forces`."""

    wind: WindConfig = field(default_factory=WindConfig)
    pushes: tuple[Push, ...] = ()
    dt_s: float = 0.001
    seed: int = 0

    def __post_init__(self) -> None:
        self._rng = np.random.default_rng(self.seed)
        self._gust = np.zeros(3)
        self._steady = np.asarray(self.wind.steady_m_s, dtype=float)
        tau = self.wind.gust_time_constant_s
        self._a = math.exp(-self.dt_s / tau) if tau > 0 else 0.0
        self._b = self.wind.gust_std_m_s * math.sqrt(1.0 - self._a**2)
        self._f_load = np.zeros(3)
        self._f_quad = np.zeros(3)
        self._drag = self.wind.quad_drag_n_s2_m2 > 0 or self.wind.load_drag_n_s2_m2 > 0
        #: the wind as floats while there are no gusts (it never changes then)
        self._steady_wind: list[float] | None = (
            self._steady.tolist() if self._b <= 0 else None)

    @property
    def wind_m_s(self) -> np.ndarray:
        """The current wind vector (steady + gust) [m/s]."""
        return self._steady + self._gust

    def wind_and_pushes(self, t_s: float) -> tuple[list[float], list[float], list[float]] | None:
        """For :meth:`drag_expression`: (wind [m/s], push on the load [N], push on the quad [N])
        for this step, advancing the gusts by dt as :meth:`forces` does; None (nothing
        advanced) while two pushes act on one body (:meth:`forces` adds them one by one)."""
        pl, pq = [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]
        n_load = n_quad = 0
        for p in self.pushes:
            if p.active(t_s):
                if p.body == "load":
                    n_load += 1
                    pl = list(p.force_n)
                else:
                    n_quad += 1
                    pq = list(p.force_n)
        if n_load > 1 or n_quad > 1:
            return None
        if self._steady_wind is not None:
            return self._steady_wind, pl, pq
        self._gust = self._a * self._gust + self._b * self._rng.standard_normal(3)
        return (self._steady + self._gust).tolist(), pl, pq

    def drag_expression(
        self, v_load: ca.SX, v_quad: ca.SX, wind: ca.SX, push_load: ca.SX, push_quad: ca.SX
    ) -> tuple[ca.SX, ca.SX]:
        """:meth:`forces` as casadi expressions of the two velocities, the wind and the pushes
        (all world, 3 each; :meth:`wind_and_pushes`): (force on the load, force on the quad)
        [N], the same operations in the same order (to the sign of a zero)."""
        out = []
        for v, c, push in ((v_load, self.wind.load_drag_n_s2_m2, push_load),
                           (v_quad, self.wind.quad_drag_n_s2_m2, push_quad)):
            r = v - wind
            k = c * ca.sqrt(r[0] * r[0] + r[1] * r[1] + r[2] * r[2])
            out.append(-(k * r) + push if self._drag else push)
        return out[0], out[1]

    def forces(self, t_s: float, x18: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(force on the load, force on the quad) [N] for this step; advances the gusts by dt.

        The two arrays are this object's, overwritten by the next call. Called every physics
        step, so the drag is computed on python floats (numpy's operations, same order)."""
        fl = self._f_load
        fq = self._f_quad
        if self._b > 0:
            self._gust = self._a * self._gust + self._b * self._rng.standard_normal(3)
        elif not self._drag and not self.pushes:
            # no gusts, no drag, no pushes: nothing ever acts
            fl[:] = 0.0
            fq[:] = 0.0
            return fl, fq
        if self._drag:
            wind = self._steady_wind
            w0, w1, w2 = (self._steady + self._gust).tolist() if wind is None else wind
            vl = x18[S.LOAD_VEL].tolist()
            vq = x18[S.QUAD_VEL].tolist()
            l0, l1, l2 = vl[0] - w0, vl[1] - w1, vl[2] - w2
            q0, q1, q2 = vq[0] - w0, vq[1] - w1, vq[2] - w2
            cl = self.wind.load_drag_n_s2_m2 * math.sqrt(l0 * l0 + l1 * l1 + l2 * l2)
            cq = self.wind.quad_drag_n_s2_m2 * math.sqrt(q0 * q0 + q1 * q1 + q2 * q2)
            # 0.0 - f rather than -f: a zero force stays +0.0, as numpy's in-place subtraction
            fl[:] = (0.0 - cl * l0, 0.0 - cl * l1, 0.0 - cl * l2)
            fq[:] = (0.0 - cq * q0, 0.0 - cq * q1, 0.0 - cq * q2)
        else:
            fl[:] = 0.0
            fq[:] = 0.0
        for p in self.pushes:
            if p.active(t_s):
                (fl if p.body == "load" else fq)[:] += p.force_n
        return fl, fq
