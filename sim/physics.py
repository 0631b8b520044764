"""Fixed-step RK4 integration of the models of :mod:`tpf_offboard.models`.

The rigid cable is hybrid: taut (constraint tension) while that tension is >= 0; slack (free
flight of the payload) when it would go negative; re-taut with an inelastic jerk that removes the
relative radial velocity when the distance reaches L again. After every taut step the state is put
back on the constraint keeping the centre of mass and the momentum.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import casadi as ca
import numpy as np

from tpf_offboard import state as S
from tpf_offboard.models import build_model_functions
from tpf_offboard.params import VehicleParams

PlantModel = Literal["paper", "rigid"]


def _rk4(f: ca.Function, n_extra: int, name: str, dt: float) -> ca.Function:
    """One RK4 step of ``f(x, u, *extra)`` (first output) built as a single casadi Function."""
    x = ca.SX.sym("x", S.N_PLANT)
    u = ca.SX.sym("u", S.N_INPUT)
    extra = [ca.SX.sym(f"e{i}", 3) for i in range(n_extra)]

    def rhs(xx: ca.SX) -> ca.SX:
        return f(xx, u, *extra)[0] if f.n_out() > 1 else f(xx, u, *extra)

    k1 = rhs(x)
    k2 = rhs(x + dt / 2 * k1)
    k3 = rhs(x + dt / 2 * k2)
    k4 = rhs(x + dt * k3)
    xn = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return ca.Function(name, [x, u, *extra], [xn], {"cse": True})


@dataclass
class CounterSet:
    slack_events: int = 0
    retaut_events: int = 0
    steps: int = 0


@dataclass
class CablePlant:
    """The true vehicle + payload, integrated with a fixed step ``dt_s``.

    ``state`` is the 18-vector of :mod:`tpf_offboard.state` (world z-up). ``step(u)`` advances by
    one ``dt_s`` with input ``u = (tau1, tau2, tau3 [N m], u_t [N])`` held constant.
    """

    params: VehicleParams
    model: PlantModel = "rigid"
    dt_s: float = 0.001
    state: np.ndarray = field(default_factory=lambda: np.zeros(S.N_PLANT))
    t_s: float = 0.0
    taut: bool = True
    tension_n: float = 0.0
    counters: CounterSet = field(default_factory=CounterSet)

    def __post_init__(self) -> None:
        fns = build_model_functions(self.params)
        self._rigid = fns.rigid
        self._step_paper = _rk4(fns.paper, 0, "rk4_paper", self.dt_s)
        self._step_rigid = _rk4(fns.rigid, 2, "rk4_rigid", self.dt_s)
        self._step_slack = _rk4(fns.slack, 2, "rk4_slack", self.dt_s)
        self._zero3 = np.zeros(3)
        self.state = np.asarray(self.state, dtype=float).copy()
        if self.model == "rigid":
            self.taut = bool(self.cable_distance_m() >= self.params.cable_length_m - 1e-9)

    def cable_distance_m(self) -> float:
        return float(np.linalg.norm(self.state[S.LOAD_POS] - self.state[S.QUAD_POS]))

    def step(
        self,
        u: np.ndarray,
        force_load_n: np.ndarray | None = None,
        force_quad_n: np.ndarray | None = None,
    ) -> None:
        fl = self._zero3 if force_load_n is None else force_load_n
        fq = self._zero3 if force_quad_n is None else force_quad_n
        x = self.state
        if self.model == "paper":
            self.tension_n = self.params.hover_tension_n
            xn = np.asarray(self._step_paper(x, u)).ravel()
        else:
            if self.taut:
                tension = float(self._rigid(x, u, fl, fq)[1])
                if tension < 0.0:
                    self.taut = False
                    self.counters.slack_events += 1
            if self.taut:
                self.tension_n = tension
                xn = self._project(np.asarray(self._step_rigid(x, u, fl, fq)).ravel())
            else:
                self.tension_n = 0.0
                xn = np.asarray(self._step_slack(x, u, fl, fq)).ravel()
                if np.linalg.norm(xn[S.LOAD_POS] - xn[S.QUAD_POS]) >= self.params.cable_length_m:
                    xn = self._project(xn)  # inelastic jerk: radial relative velocity removed
                    self.taut = True
                    self.counters.retaut_events += 1
        self.state = xn
        self.t_s += self.dt_s
        self.counters.steps += 1

    def _project(self, x: np.ndarray) -> np.ndarray:
        """Put (x_l, x_q, v_l, v_q) back on |x_l - x_q| = L, no radial relative velocity,
        keeping the centre of mass and the total momentum."""
        ml, mq, L = self.params.payload_mass_kg, self.params.quad_mass_kg, self.params.cable_length_m
        m = ml + mq
        xl, xq = x[S.LOAD_POS], x[S.QUAD_POS]
        vl, vq = x[S.LOAD_VEL], x[S.QUAD_VEL]
        d = xl - xq
        rho = d / np.linalg.norm(d)
        c = (ml * xl + mq * xq) / m
        vc = (ml * vl + mq * vq) / m
        w = vl - vq
        w = w - np.dot(w, rho) * rho
        out = x.copy()
        out[S.LOAD_POS] = c + (mq / m) * L * rho
        out[S.QUAD_POS] = c - (ml / m) * L * rho
        out[S.LOAD_VEL] = vc + (mq / m) * w
        out[S.QUAD_VEL] = vc - (ml / m) * w
        return out
