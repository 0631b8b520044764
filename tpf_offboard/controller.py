"""Transverse feedback linearization (Sec. IV): coordinates (17), decoupling matrix (15),
feedback (18) and the linear controllers (20)-(22).

The design model is the dynamically extended paper model (9) with state x = (x1..x18, z1, z2):
the controller owns the thrust integrators z1 (thrust [N]) and z2 (thrust rate [N/s]) and its
inputs are (tau1, tau2, tau3 [N m], u_d [N/s^2]). All Lie derivatives are built once with casadi
(``jtimes`` along the drift f, ``cse=True``) into a single Function.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

import casadi as ca
import numpy as np

from tpf_offboard import state as S
from tpf_offboard.gains import chain_gains
from tpf_offboard.models import paper_extended_rhs
from tpf_offboard.params import VehicleParams
from tpf_offboard.paths import Path
from tpf_offboard.shaping import Transition, duration_for, ramp_duration_for


class RefMode(StrEnum):
    """Which eta reference of G3 is enforced (eq. 21)."""

    SPEED = "speed"  # eta2 -> speed, k1 = 0
    STOP = "stop"  # eta1 -> a point on the path
    ACCELERATION = "acceleration"  # eta3 -> acceleration, k1 = k2 = 0


#: the shaped references start from the chain's value and its first JET - 1 derivatives (rate
#: and acceleration); the higher ones are mostly sensor noise, which the reference must not copy
JET = 3

#: number of eta states under feedback for each mode (the rest have zero gain)
ETA_ORDER = {RefMode.STOP: 6, RefMode.SPEED: 5, RefMode.ACCELERATION: 4}


@dataclass(frozen=True)
class Reference:
    """Targets along the path (units of the path's along coordinate) and for the heading."""

    mode: RefMode = RefMode.SPEED
    speed: float = 1.0  # along-units/s (m/s for arc-length paths)
    stop_at: float = 0.0  # along-units
    acceleration: float = 0.0  # along-units/s^2
    heading_rad: float = 0.0


@dataclass(frozen=True)
class Poles:
    """Closed-loop poles of each chain [1/s]; eta has as many poles as its mode's order."""

    xi: tuple[float, ...] = (-2.0, -2.5, -3.0, -3.5, -4.0, -4.5)
    zeta: tuple[float, ...] = (-2.0, -2.5, -3.0, -3.5, -4.0, -4.5)
    eta: tuple[float, ...] = (-2.0, -2.5, -3.0, -3.5, -4.0)
    mu: tuple[float, ...] = (-3.0, -4.0)


@dataclass(frozen=True)
class Shaping:
    """Smooth transitions of the chain references (see :mod:`tpf_offboard.shaping`): the approach
    to the path (xi, zeta from their initial values to 0), the speed ramp and the move to a stop
    point, each as fast as ``max_accel_mps2`` allows but no faster than ``min_duration_s``."""

    enabled: bool = True
    max_accel_mps2: float = 1.0
    min_duration_s: float = 2.0


@dataclass(frozen=True)
class Guards:
    """Where the controller refuses to act (and why)."""

    max_condition: float = 1e8  # of the decoupling matrix D
    max_tilt_rad: float = math.radians(80.0)  # |roll|, |pitch|
    min_thrust_n: float = 0.1


@dataclass(frozen=True)
class Coordinates:
    """Transverse coordinates (17) and the terms of the feedback (18) at one state."""

    xi: np.ndarray  # (6,)
    zeta: np.ndarray  # (6,)
    eta: np.ndarray  # (6,)
    mu: np.ndarray  # (2,)
    lf_r: np.ndarray  # (4,) L_f^6 alpha_1..3, L_f^2 alpha_4
    decoupling: np.ndarray  # (4, 4) rows as in eq. (15), columns (tau1, tau2, tau3, u_d)

    @property
    def condition(self) -> float:
        return float(np.linalg.cond(self.decoupling))


@dataclass(frozen=True)
class Command:
    """One control step's output, saturated. World z-up, body FLU frames."""

    thrust_n: float  # to apply over the coming period
    torque_nm: np.ndarray  # (3,) body frame
    thrust_rate_n_s: float
    u_d: float  # (N/s^2) thrust acceleration input of the dynamic extension
    saturated: bool
    coords: Coordinates


class ControllerRefusal(RuntimeError):
    """The controller cannot act at this state (near a singularity); the message says why."""


@dataclass(frozen=True)
class LieChains:
    """Symbolic Lie derivatives along the drift f of the extended model (9).

    ``h[k]`` = L_f^k (alpha1, alpha2, alpha3) for k = 0..6 (3-vectors), ``m[k]`` = L_f^k alpha4
    for k = 0..2 with alpha4 = psi; ``G`` (20x4) holds the input fields g1..g4 as columns.
    """

    x: ca.SX
    f: ca.SX
    G: ca.SX
    h: tuple[ca.SX, ...]
    m: tuple[ca.SX, ...]


def lie_chains(path: Path, params: VehicleParams) -> LieChains:
    x = ca.SX.sym("x", S.N_EXTENDED)
    v = ca.SX.sym("v", S.N_INPUT)
    rhs = paper_extended_rhs(x, v, params)
    f = ca.substitute(rhs, v, ca.DM.zeros(S.N_INPUT))
    G = ca.jacobian(rhs, v)  # control-affine: columns g1..g4
    y = x[S.LOAD_POS]
    h = [ca.vertcat(path.s(y), path.along(y))]
    for _ in range(6):
        h.append(ca.jtimes(h[-1], x, f))
    m = [x[S.YAW]]
    for _ in range(2):
        m.append(ca.jtimes(m[-1], x, f))
    return LieChains(x=x, f=f, G=G, h=tuple(h), m=tuple(m))


def build_transverse_function(path: Path, params: VehicleParams) -> ca.Function:
    """casadi Function ``x[20] -> (xi[6], zeta[6], eta[6], mu[2], lf_r[4], D[4x4])``."""
    lc = lie_chains(path, params)
    h, m, x = lc.h, lc.m, lc.x
    xi = ca.vertcat(*(c[0] for c in h[:6]))
    zeta = ca.vertcat(*(c[1] for c in h[:6]))
    eta = ca.vertcat(*(c[2] for c in h[:6]))
    mu = ca.vertcat(m[0], m[1])
    lf_r = ca.vertcat(h[6], m[2])
    D = ca.vertcat(ca.jacobian(h[5], x) @ lc.G, ca.jacobian(m[1], x) @ lc.G)
    return ca.Function(
        "transverse",
        [x],
        [xi, zeta, eta, mu, lf_r, D],
        ["x"],
        ["xi", "zeta", "eta", "mu", "lf_r", "D"],
        {"cse": True},
    )


def _wrap(a: float, period: float) -> float:
    return (a + 0.5 * period) % period - 0.5 * period


@dataclass
class SaturationCounters:
    thrust: int = 0
    torque: int = 0
    steps: int = 0


@dataclass
class TransverseController:
    """The dynamic feedback of Problem 1: call :meth:`step` once per control period.

    ``step`` takes the plant state (18, world z-up) and returns the saturated :class:`Command`
    to hold over the next ``dt_s``; it advances the controller's own states (z1, z2 and the
    optional integrators).
    """

    path: Path
    params: VehicleParams  # the design (nominal) parameters
    reference: Reference = field(default_factory=Reference)
    poles: Poles = field(default_factory=Poles)
    guards: Guards = field(default_factory=Guards)
    shaping: Shaping = field(default_factory=Shaping)
    integral: bool = False
    integral_poles: tuple[float, float] = (-1.0, -1.0)  # extra pole of the xi and zeta chains
    dt_s: float = 0.005
    #: how :meth:`step` evaluates the law: "compiled" (the whole law as C, see
    #: :mod:`tpf_offboard.control_law`), "casadi" (the same Function on casadi's virtual
    #: machine), "numpy" (coordinates from casadi, the rest in numpy), or "auto" (compiled where
    #: a C compiler is available, else numpy with a logged warning)
    backend: str = "auto"

    def __post_init__(self) -> None:
        self.transverse = build_transverse_function(self.path, self.params)
        order = ETA_ORDER[self.reference.mode]
        if len(self.poles.eta) != order:
            raise ValueError(
                f"eta needs {order} poles in mode {self.reference.mode.value}, "
                f"got {len(self.poles.eta)}"
            )
        self._k_eta = np.zeros(6)
        self._k_eta[6 - order :] = chain_gains(self.poles.eta)
        self._k_mu = chain_gains(self.poles.mu)
        if self.integral:
            kx = chain_gains((*self.poles.xi, self.integral_poles[0]))
            kz = chain_gains((*self.poles.zeta, self.integral_poles[1]))
            self._ki = np.array([kx[0], kz[0]])
            self._k_xi, self._k_zeta = kx[1:], kz[1:]
        else:
            self._ki = np.zeros(2)
            self._k_xi, self._k_zeta = chain_gains(self.poles.xi), chain_gains(self.poles.zeta)
        self.counters = SaturationCounters()
        self._law = _make_law(self)
        self.reset()

    def reset(self, thrust_n: float | None = None) -> None:
        """Start the dynamic extension at ``thrust_n`` (default: hover) with zero rate."""
        self.z = np.array([self.params.hover_thrust_n if thrust_n is None else thrust_n, 0.0])
        self.integrators = np.zeros(2)
        self._x20 = np.zeros(S.N_EXTENDED)
        self.t_s = 0.0
        self._transitions: tuple[Transition, Transition, Transition] | None = None

    def _plan(self, c: Coordinates) -> tuple[Transition, Transition, Transition]:
        """Reference transitions from the state at the first step after :meth:`reset`, each
        starting from the chain's current derivatives (no error at the hand-over)."""
        sh, ref = self.shaping, self.reference
        on = sh.enabled
        off = math.hypot(c.xi[0], c.zeta[0])
        t_app = duration_for(off, sh.max_accel_mps2, sh.min_duration_s) if on else 0.0
        xi = Transition(float(c.xi[0]), 0.0, 0.0, t_app, tuple(c.xi[1:JET]))
        zeta = Transition(float(c.zeta[0]), 0.0, 0.0, t_app, tuple(c.zeta[1:JET]))
        if ref.mode is RefMode.SPEED:
            change = ref.speed - float(c.eta[1])
            t_eta = ramp_duration_for(change, sh.max_accel_mps2, sh.min_duration_s) if on else 0
            eta = Transition(float(c.eta[1]), ref.speed, 0.0, t_eta, tuple(c.eta[2 : JET + 1]))
        elif ref.mode is RefMode.STOP:
            start = float(c.eta[0])
            delta = ref.stop_at - start
            if self.path.along_period is not None:
                delta = _wrap(delta, self.path.along_period)
            t_eta = duration_for(delta, sh.max_accel_mps2, sh.min_duration_s) if on else 0.0
            eta = Transition(start, start + delta, 0.0, t_eta, tuple(c.eta[1:JET]))
        else:
            eta = Transition(ref.acceleration, ref.acceleration, 0.0, 0.0)
        return xi, zeta, eta

    def planned_offset(self) -> float:
        """Where the shaped approach wants the payload now: hypot of the xi and zeta references
        (about metres from the path; 0 once the approach is over or before the first step)."""
        if self._transitions is None:
            return 0.0
        tx, tz, _ = self._transitions
        return math.hypot(float(tx.at(self.t_s)[0]), float(tz.at(self.t_s)[0]))

    def _eta_feedback(self, eta: np.ndarray, r: np.ndarray) -> float:
        """v_eta of eq. (21) with the reference r = (r, r', ..., r^(6)) of the shaped target."""
        mode = self.reference.mode
        ref = np.zeros(6)
        n = ETA_ORDER[mode]  # the last n eta states track r, r', ...; r^(n) is the feedforward
        ref[6 - n:], ff = r[:n], r[n]
        e = eta - ref
        if mode is RefMode.STOP and self.path.along_period is not None:
            e[0] = _wrap(float(e[0]), self.path.along_period)
        return float(ff - self._k_eta @ e)

    def coordinates(self, x20: np.ndarray) -> Coordinates:
        out = self.transverse(x20)
        return Coordinates(
            xi=np.asarray(out[0]).ravel(),
            zeta=np.asarray(out[1]).ravel(),
            eta=np.asarray(out[2]).ravel(),
            mu=np.asarray(out[3]).ravel(),
            lf_r=np.asarray(out[4]).ravel(),
            decoupling=np.asarray(out[5]),
        )

    def step(self, x18: np.ndarray) -> Command:
        g = self.guards
        x = self._x20
        x[: S.N_PLANT] = x18
        x[S.THRUST], x[S.THRUST_RATE] = self.z
        if not np.all(np.isfinite(x)):
            raise ControllerRefusal("state estimate is not finite")
        tilt = max(abs(x[S.ROLL]), abs(x[S.PITCH]))
        if tilt > g.max_tilt_rad:
            raise ControllerRefusal(
                f"|roll| or |pitch| = {math.degrees(tilt):.1f} deg exceeds "
                f"{math.degrees(g.max_tilt_rad):.1f} deg (Euler singularity at 90 deg)"
            )
        if self._law is not None:
            return self._step_law(x)
        c = self.coordinates(x)
        cond = c.condition
        if not math.isfinite(cond) or cond > g.max_condition:
            raise ControllerRefusal(
                f"decoupling matrix D is near singular (condition number {cond:.3g} > "
                f"{g.max_condition:.3g})"
            )
        if self._transitions is None:
            self._transitions = self._plan(c)
        tx, tz, te = self._transitions
        rx, rz = tx.at(self.t_s), tz.at(self.t_s)
        self._e1 = np.array([c.xi[0] - rx[0], c.zeta[0] - rz[0]])
        v = np.empty(4)
        v[0] = rx[6] - self._k_xi @ (c.xi - rx[:6]) - self._ki[0] * self.integrators[0]
        v[1] = rz[6] - self._k_zeta @ (c.zeta - rz[:6]) - self._ki[1] * self.integrators[1]
        v[2] = self._eta_feedback(c.eta, te.at(self.t_s))
        mu_err = np.array([_wrap(c.mu[0] - self.reference.heading_rad, 2 * math.pi), c.mu[1]])
        v[3] = -self._k_mu @ mu_err
        u = np.linalg.solve(c.decoupling, v - c.lf_r)
        if not np.all(np.isfinite(u)):
            raise ControllerRefusal("feedback (18) produced a non-finite input")
        return self._apply(u, c)

    def _step_law(self, x: np.ndarray) -> Command:
        """:meth:`step` after the state guards, through the one-Function law."""
        from tpf_offboard import control_law as L

        law = self._law
        assert law is not None
        buf = law.inputs[0]
        buf[L.P_X] = x
        buf[L.P_T] = self.t_s
        buf[L.P_INTEGRATORS] = self.integrators
        if self._transitions is None:
            law.call()
            self._check_condition(law.outputs[0], L)
            self._transitions = self._plan(_law_coordinates(law.outputs[0].copy(), L))
            buf[L.P_TRANSITIONS] = np.concatenate([L.transition_params(tr)
                                                   for tr in self._transitions])
        law.call()
        y = law.outputs[0].copy()
        c = self._check_condition(y, L)
        if not np.all(np.isfinite(y[L.Y_U])):
            raise ControllerRefusal("feedback (18) produced a non-finite input")
        self.counters.steps += 1
        sat_torque, sat_thrust = bool(y[L.Y_SAT_TORQUE]), bool(y[L.Y_SAT_THRUST])
        z2 = float(self.z[1])
        self.z = y[L.Y_Z]
        self._e1 = y[L.Y_E1]
        self.integrators += self.dt_s * self._e1
        self.t_s += self.dt_s
        self.counters.torque += sat_torque
        self.counters.thrust += sat_thrust
        return Command(thrust_n=float(y[L.Y_THRUST]), torque_nm=y[L.Y_TORQUE],
                       thrust_rate_n_s=z2, u_d=float(y[L.Y_U][3]),
                       saturated=sat_torque or sat_thrust, coords=c)

    def _check_condition(self, y: np.ndarray, L: Any) -> Coordinates:
        c = _law_coordinates(y, L)
        if not float(y[L.Y_COND_BOUND]) <= self.guards.max_condition:
            cond = c.condition  # the bound is loose: the exact 2-norm condition number decides
            if not math.isfinite(cond) or cond > self.guards.max_condition:
                raise ControllerRefusal(
                    f"decoupling matrix D is near singular (condition number {cond:.3g} > "
                    f"{self.guards.max_condition:.3g})"
                )
        return c

    def _apply(self, u: np.ndarray, c: Coordinates) -> Command:
        p, dt = self.params, self.dt_s
        self.counters.steps += 1
        torque = np.clip(u[:3], -p.max_torque_nm, p.max_torque_nm)
        sat_torque = bool(np.any(torque != u[:3]))
        ud = float(u[3])
        z1, z2 = self.z
        thrust = z1 + z2 * dt / 2 + ud * dt * dt / 6  # mean thrust over the period
        z1n = z1 + z2 * dt + ud * dt * dt / 2
        z2n = z2 + ud * dt
        lo, hi = self.guards.min_thrust_n, p.max_thrust_n
        sat_thrust = not (lo <= z1n <= hi)
        if sat_thrust:
            z1n = min(max(z1n, lo), hi)
            z2n = 0.0
        thrust = min(max(thrust, lo), hi)
        self.z = np.array([z1n, z2n])
        self.integrators += dt * self._e1
        self.t_s += dt
        self.counters.torque += sat_torque
        self.counters.thrust += sat_thrust
        return Command(
            thrust_n=thrust,
            torque_nm=torque,
            thrust_rate_n_s=z2,
            u_d=ud,
            saturated=sat_torque or sat_thrust,
            coords=c,
        )


def _law_coordinates(y: np.ndarray, L: Any) -> Coordinates:
    return Coordinates(xi=y[L.Y_XI], zeta=y[L.Y_ZETA], eta=y[L.Y_ETA], mu=y[L.Y_MU],
                       lf_r=y[L.Y_LF_R], decoupling=y[L.Y_D].reshape(4, 4, order="F"))


def _make_law(ctrl: TransverseController) -> Any:
    """The law evaluator of ``ctrl.backend`` (None: the numpy path)."""
    if ctrl.backend == "numpy":
        return None
    if ctrl.backend not in ("auto", "compiled", "casadi"):
        raise ValueError(f"backend {ctrl.backend!r}: expected auto, compiled, casadi or numpy")
    from tpf_offboard import compiled, control_law

    fn = control_law.build_control_law(ctrl)
    if ctrl.backend == "casadi":
        return control_law.VMFunction(fn)
    if ctrl.backend == "compiled":
        return compiled.CompiledFunction(fn)
    return compiled.try_compile(fn, "control law")
