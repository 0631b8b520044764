"""Fixed-step RK4 integration of the models of :mod:`tpf_offboard.dynamics.models`.

The rigid cable is hybrid: taut (constraint tension) while that tension is >= 0; slack (free
flight of the payload) when it would go negative; re-taut with an inelastic jerk that removes the
relative radial velocity when the distance reaches L again. After every taut step the state is put
back on the constraint keeping the centre of mass and the momentum.

Options (all off by default, so that the offline simulation sees the bare model):

* ``ground_z_m``: a floor at that height (world z-up) for both bodies. Contact is inelastic with
  full friction: a body that reaches the floor stops there; the vehicle is held level while it
  rests. A payload resting on the floor under a taut cable is an anchor for the vehicle (tension
  from the vehicle's own constraint); it lifts off when the cable's pull exceeds its weight.
* ``motor_time_constant_s``: first-order lag of the thrust and the three torques.
* ``saturate``: clamp thrust to [0, max_thrust_n] and each torque to +-max_torque_nm.

External forces (world frame [N], held over one step) enter the taut tension consistently
(docs/model.md), also a force on the vehicle, which enters through ``rho . F_q / m_q``.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Literal, cast

import casadi as ca
import numpy as np

from tpf_offboard.core import state as S
from tpf_offboard.core.compiled import PackedCall, fast_call
from tpf_offboard.core.params import VehicleParams
from tpf_offboard.dynamics.integrate import rk4_step
from tpf_offboard.dynamics.models import (
    cable_projection,
    cable_rhs,
    paper_rhs,
    project_on_cable,
    rigid_tension,
    rotation_zyx,
)

PlantModel = Literal["paper", "rigid"]

def _rk4(
    rhs: ca.Function,
    name: str,
    dt: float,
    n_extra: int,
    extra_out: ca.Function | None = None,
    post: Callable[[ca.SX], ca.SX] | None = None,
    n_params: int = 0,
) -> ca.Function:
    """One RK4 step ``(x, u, *forces) -> xn`` (and ``extra_out(x, u, *forces)`` evaluated at the
    start of the step, e.g. the tension) built as a single casadi Function; ``post`` maps the
    RK4 result (e.g. the cable projection after a taut step, so that it runs in the same
    compiled call). ``n_params`` > 0: ``rhs`` takes a last input of that many run-time
    parameters, and so does the step."""
    x = ca.SX.sym("x", S.N_PLANT)
    u = ca.SX.sym("u", S.N_INPUT)
    extra = [ca.SX.sym(f"f{i}", 3) for i in range(n_extra)]
    if n_params:
        extra.append(ca.SX.sym("params", n_params))
    xn, _ = rk4_step(lambda xx: rhs(xx, u, *extra), x, dt)
    outs = [xn if post is None else post(xn)]
    if extra_out is not None:
        outs.append(extra_out(x, u, *extra))
    return ca.Function(name, [x, u, *extra], outs, {"cse": True})


def _sx(e: object) -> ca.SX:
    """The models are typed ``SX | MX``; everything built here is SX."""
    return cast(ca.SX, e)


#: the plant parameters the paper step takes at run time (:func:`paper_parameters`), so that one
#: compiled library serves every perturbation of them
PAPER_PARAMETERS = ("quad_mass_kg", "payload_mass_kg", "cable_length_m", "gravity_m_s2",
                    "inertia_x_kg_m2", "inertia_y_kg_m2", "inertia_z_kg_m2")


def paper_parameters(p: VehicleParams) -> np.ndarray:
    """The values of :data:`PAPER_PARAMETERS` of ``p``.

    Parameters
    ----------
    p : VehicleParams
        The vehicle.

    Returns
    -------
    numpy.ndarray, shape (7,)
        Quad mass, payload mass [kg], cable length [m], gravity [m/s^2], inertia x, y, z [kg m^2].
    """
    return np.array([p.quad_mass_kg, p.payload_mass_kg, p.cable_length_m, p.gravity_m_s2,
                     *p.inertia_kg_m2], dtype=float)


def paper_forced_rhs() -> ca.Function:
    """The paper model's right-hand side with the external forces and run-time parameters.

    ``models.paper_rhs`` of symbolic masses, length, gravity and inertia: the same operations in
    the same order as the ``paper`` of numeric parameters, so the same results to the last bit
    (tests/test_sim_physics.py).

    Returns
    -------
    casadi.Function
        ``(x[18], u[4], f_load[3], f_quad[3], params[7]) -> xdot[18]``; forces [N] world ENU,
        ``params`` as :func:`paper_parameters`.
    """
    x = ca.SX.sym("x", S.N_PLANT)
    u = ca.SX.sym("u", S.N_INPUT)
    fl = ca.SX.sym("f_load", 3)
    fq = ca.SX.sym("f_quad", 3)
    prm = ca.SX.sym("params", len(PAPER_PARAMETERS))
    mq, ml, L, g = (cast(float, prm[i]) for i in range(4))
    jx, jy, jz = (cast(float, prm[i]) for i in range(4, 7))
    sym = VehicleParams(quad_mass_kg=mq, payload_mass_kg=ml, cable_length_m=L, gravity_m_s2=g,
                        inertia_kg_m2=(jx, jy, jz))
    xdot = _sx(paper_rhs(x, u, sym))
    xdot[S.LOAD_VEL] += fl / ml
    xdot[S.QUAD_VEL] += fq / mq
    return ca.Function("paper_forced_parametric", [x, u, fl, fq, prm], [xdot], {"cse": True})


def paper_step_function(dt: float) -> ca.Function:
    """One RK4 step of the paper model with run-time parameters.

    Parameters
    ----------
    dt : float
        Step [s].

    Returns
    -------
    casadi.Function
        ``(x[18], u[4], f_load[3], f_quad[3], params[7]) -> xn[18]`` (as :func:`paper_forced_rhs`).
    """
    return _rk4(paper_forced_rhs(), "rk4_paper_parametric", dt, 2, n_params=len(PAPER_PARAMETERS))


def held_steps_function(step: ca.Function, n: int) -> ca.Function:
    """``n`` successive calls of ``step`` unrolled into one Function.

    Parameters
    ----------
    step : casadi.Function
        ``(x, *held) -> xn``.
    n : int
        Number of steps (>= 1).

    Returns
    -------
    casadi.Function
        ``(x, *held) -> (x after n steps, x after n - 1 steps)``.
    """
    args = step.sx_in()
    xn = prev = args[0]
    for _ in range(n):
        prev, xn = xn, step(xn, *args[1:])
    return ca.Function(f"{step.name()}_held{n}", args, [xn, prev], {"cse": True})


def _plant_functions(p: VehicleParams) -> dict[str, ca.Function]:
    """The right-hand sides of the plant's modes, each a casadi Function of
    ``(x[18], u[4], f_load[3], f_quad[3])``."""
    x = ca.SX.sym("x", S.N_PLANT)
    u = ca.SX.sym("u", S.N_INPUT)
    fl = ca.SX.sym("f_load", 3)
    fq = ca.SX.sym("f_quad", 3)
    ml, mq, L, g = p.payload_mass_kg, p.quad_mass_kg, p.cable_length_m, p.gravity_m_s2
    opts = {"cse": True}
    t_rigid = _sx(rigid_tension(x, u, p, fl, fq))
    # payload resting on the floor: only the vehicle moves, on a sphere about the payload
    d = x[S.LOAD_POS] - x[S.QUAD_POS]
    rho = d / ca.norm_2(d)
    euler = x[S.EULER]
    f_thrust = u[S.U_THRUST] * _sx(rotation_zyx(euler[0], euler[1], euler[2]))[:, 2]
    vq = x[S.QUAD_VEL]
    t_anchor = mq * ca.dot(vq, vq) / L - ca.dot(rho, f_thrust + fq) + mq * g * rho[2]
    anchored = _sx(cable_rhs(x, u, p, t_anchor, fl, fq))
    anchored[S.LOAD_POS] = 0
    anchored[S.LOAD_VEL] = 0
    paper = _sx(paper_rhs(x, u, p))
    paper[S.LOAD_VEL] += fl / ml
    paper[S.QUAD_VEL] += fq / mq
    args = [x, u, fl, fq]
    return {
        "paper": ca.Function("paper_forced", args, [paper], opts),
        "rigid": ca.Function("rigid_taut", args, [_sx(cable_rhs(x, u, p, t_rigid, fl, fq))],
                             opts),
        "rigid_tension": ca.Function("rigid_tension", args, [t_rigid], opts),
        "slack": ca.Function("slack", args, [_sx(cable_rhs(x, u, p, ca.SX(0), fl, fq))], opts),
        "anchored": ca.Function("anchored", args, [anchored], opts),
        "anchored_tension": ca.Function("anchored_tension", args, [t_anchor], opts),
    }


#: the parameters of :func:`actuation_expression`: the lag's coefficient per step
#: (1 - exp(-dt / tau)), the torque limit [N m] and the thrust limit [N]
N_ACTUATION_PARAMETERS = 3


def actuation_expression(
    u: ca.SX, applied: ca.SX, params: ca.SX, saturate: bool, lagged: bool
) -> tuple[ca.SX, ca.SX]:
    """The input that acts over a step: the one source of the actuators' arithmetic.

    Parameters
    ----------
    u : casadi.SX, shape (4,)
        Commanded (tau1, tau2, tau3 [N m] body FLU, thrust [N]).
    applied : casadi.SX, shape (4,)
        The input that acted over the previous step (the motor lag's state), same layout.
    params : casadi.SX, shape (N_ACTUATION_PARAMETERS,)
        Lag coefficient per step (1 - exp(-dt / tau)), torque limit [N m], thrust limit [N].
    saturate : bool
        Clamp each torque to +-limit and the thrust to [0, limit] first.
    lagged : bool
        Then move from ``applied`` towards the (clamped) command by the lag coefficient (a
        first-order lag); False: the command acts at once.

    Returns
    -------
    (casadi.SX, casadi.SX)
        The acting input (4, layout of ``u``) and 1 if the clamp changed the command, else 0.
    """
    parts = [u[k] for k in range(S.N_INPUT)]
    saturated = ca.SX(0)
    if saturate:
        lim, thrust_max = params[1], params[2]
        bounds = [(-lim, lim)] * 3 + [(ca.SX(0.0), thrust_max)]
        clamped = [ca.fmin(ca.fmax(c, lo), hi) for c, (lo, hi) in zip(parts, bounds,
                                                                        strict=True)]
        for c, sat in zip(parts, clamped, strict=True):
            saturated = ca.logic_or(saturated, sat != c)
        parts = clamped
    if lagged:
        alpha = params[0]
        parts = [applied[k] + alpha * (c - applied[k]) for k, c in enumerate(parts)]
    return ca.vertcat(*parts), saturated


@functools.cache
def actuation_function(saturate: bool, lagged: bool) -> ca.Function:
    """:func:`actuation_expression` as one Function (built once per process and options, cse=True).

    Parameters
    ----------
    saturate, lagged : bool
        As in :func:`actuation_expression`.

    Returns
    -------
    casadi.Function
        ``(u[4], applied[4], params[3]) -> (applied input[4], saturated[1])``.
    """
    u, applied = ca.SX.sym("u", S.N_INPUT), ca.SX.sym("applied", S.N_INPUT)
    params = ca.SX.sym("params", N_ACTUATION_PARAMETERS)
    args = [u, applied, params]
    ua, saturated = actuation_expression(u, applied, params, saturate, lagged)
    return ca.Function(f"actuation_s{int(saturate)}_l{int(lagged)}", args, [ua, saturated],
                       ["u", "applied", "params"], ["applied_input", "saturated"],
                       {"cse": True})


@functools.cache
def _actuation_call(saturate: bool, lagged: bool, compiled: bool) -> PackedCall:
    return PackedCall(actuation_function(saturate, lagged), "plant actuation", compiled)


@dataclass
class CounterSet:
    """The plant's event counts: cable slack and re-taut, lift-off, touchdown, steps, saturated
    steps."""

    slack_events: int = 0
    retaut_events: int = 0
    steps: int = 0
    liftoff_events: int = 0
    touchdown_events: int = 0
    saturated_steps: int = 0


@dataclass
class CablePlant:
    """The true vehicle + payload, integrated with a fixed step ``dt_s``.

    ``state`` is the 18-vector of :mod:`tpf_offboard.core.state` (world z-up). ``step(u)``
    advances by
    one ``dt_s`` with input ``u = (tau1, tau2, tau3 [N m], u_t [N])`` held constant (after the
    optional saturation and motor lag; ``applied_input`` is what acted).
    """

    params: VehicleParams
    model: PlantModel = "rigid"
    dt_s: float = 0.001
    state: np.ndarray = field(default_factory=lambda: np.zeros(S.N_PLANT))
    t_s: float = 0.0
    taut: bool = True
    tension_n: float = 0.0
    counters: CounterSet = field(default_factory=CounterSet)
    ground_z_m: float | None = None
    motor_time_constant_s: float = 0.0
    saturate: bool = False
    #: integrate with the RK4 steps compiled to C (tpf_offboard.core.compiled) where a C compiler is
    #: available (each step Function is compiled at its first use, cached by its source)
    compiled: bool = True

    def __post_init__(self) -> None:
        dt = self.dt_s
        # the paper step takes the parameters at run time: one compiled library (cached by its
        # source) serves every perturbation of them
        self._paper_params = paper_parameters(self.params)
        self._step_paper = paper_step_function(dt)
        if self.compiled:
            self._step_paper = fast_call(self._step_paper, "plant RK4 (paper)")
        #: the held steps of :meth:`step_held`, by their number (built at their first use)
        self._held: dict[int, Any] = {}
        self._taut_step_function: ca.Function | None = None
        if self.model == "rigid":
            self._build_rigid()
        self._zero3 = np.zeros(3)
        self.state = np.asarray(self.state, dtype=float).copy()
        #: input that acted during the last step (after saturation and lag)
        self.applied_input = np.zeros(S.N_INPUT)
        #: the last commanded input was clamped by the saturation
        self.saturated = False
        # (state before, state after) the last step, for quad_accel_m_s2
        self._last_step: tuple[np.ndarray, np.ndarray] | None = None
        self.load_grounded = False
        self.quad_grounded = False
        self._lag_alpha = (
            1.0 - math.exp(-dt / self.motor_time_constant_s)
            if self.motor_time_constant_s > 0.0 else 1.0
        )
        self._actuation_parameters = [self._lag_alpha, float(self.params.max_torque_nm),
                                      float(self.params.max_thrust_n)]
        self._actuation = (_actuation_call(self.saturate, self.lagged, self.compiled)
                           if self.saturate or self.lagged else None)
        if self.model == "rigid":
            self.taut = bool(self.cable_distance_m() >= self.params.cable_length_m - 1e-9)
        if self.ground_z_m is not None:
            z0 = self.ground_z_m + 1e-9
            self.load_grounded = bool(self.state[S.LOAD_POS][2] <= z0)
            self.quad_grounded = bool(self.state[S.QUAD_POS][2] <= z0)

    def _build_rigid(self) -> None:
        """The steps of the rigid cable's modes (only a rigid plant uses them)."""
        fns = _plant_functions(self.params)
        dt = self.dt_s
        # the taut step ends on the constraint: RK4, then the projection (keeping the centre of
        # mass and the momentum), in one Function; the tension is the one at the step's start
        L = self.params.cable_length_m
        self._step_rigid = _rk4(fns["rigid"], "rk4_rigid_projected", dt, 2,
                                fns["rigid_tension"],
                                lambda xn: cable_projection(xn, self.params, L))
        self._taut_step_function = self._step_rigid
        self._step_slack = _rk4(fns["slack"], "rk4_slack", dt, 2)
        self._step_anchored = _rk4(fns["anchored"], "rk4_anchored", dt, 2,
                                   fns["anchored_tension"])
        if self.compiled:
            self._step_rigid = fast_call(self._step_rigid, "plant RK4 (rigid)")
            self._step_slack = fast_call(self._step_slack, "plant RK4 (slack)")
            self._step_anchored = fast_call(self._step_anchored, "plant RK4 (anchored)")

    @property
    def taut_step_function(self) -> ca.Function:
        """The taut step ``(x, u, f_load, f_quad) -> (xn projected, tension)`` as a casadi
        Function, to be composed into larger compiled steps (the vehicle's fused step)."""
        if self._taut_step_function is None:
            self._build_rigid()
        assert self._taut_step_function is not None
        return self._taut_step_function

    @property
    def quad_accel_m_s2(self) -> np.ndarray:
        """Vehicle acceleration over the last step [m/s^2], world z-up (for an accelerometer);
        zero before the first step. Computed on demand: the IMU samples it every few steps."""
        if self._last_step is None:
            return np.zeros(3)
        x, xn = self._last_step
        return (xn[S.QUAD_VEL] - x[S.QUAD_VEL]) / self.dt_s

    def cable_distance_m(self) -> float:
        """Distance [m] between the payload and the vehicle (L when the rigid cable is taut)."""
        return float(np.linalg.norm(self.state[S.LOAD_POS] - self.state[S.QUAD_POS]))

    def reset_actuators(self, u: np.ndarray) -> None:
        """Set the motor-lag state (e.g. to the hover input of a start in the air).

        Parameters
        ----------
        u : numpy.ndarray, shape (4,)
            Torques [N m] body FLU and thrust [N] taken to be acting.
        """
        self.applied_input = np.asarray(u, dtype=float).copy()

    def _actuate(self, u: np.ndarray) -> np.ndarray:
        """The input that acts over this step (:func:`actuation_expression`): ``u`` saturated
        (if enabled) and lagged (if a motor time constant is set)."""
        if self._actuation is None:  # neither: the input as it comes, a new array
            self.applied_input = np.array(u, dtype=float)
            return self.applied_input
        out = self._actuation([*np.asarray(u, dtype=float).tolist(),
                               *self.applied_input.tolist(), *self._actuation_parameters])
        if self.saturate:
            self.saturated = bool(out[S.N_INPUT])
            self.counters.saturated_steps += int(self.saturated)
        # a new array every step: samples taken earlier may hold views of the previous one
        self.applied_input = out[:S.N_INPUT].copy()
        return self.applied_input

    def step(
        self,
        u: np.ndarray,
        force_load_n: np.ndarray | None = None,
        force_quad_n: np.ndarray | None = None,
    ) -> None:
        """Advance the plant by ``dt_s``.

        Parameters
        ----------
        u : numpy.ndarray, shape (4,)
            Commanded (tau1, tau2, tau3 [N m] body FLU, thrust [N]), held over the step; the
            plant saturates it and lags it through its motor model.
        force_load_n, force_quad_n : numpy.ndarray, shape (3,), optional
            External forces [N] (world ENU) on the payload and on the vehicle over the step.
        """
        fl = self._zero3 if force_load_n is None else force_load_n
        fq = self._zero3 if force_quad_n is None else force_quad_n
        self._advance(self._actuate(u), fl, fq, None)

    def step_held(
        self,
        u: np.ndarray,
        n: int,
        force_load_n: np.ndarray | None = None,
        force_quad_n: np.ndarray | None = None,
    ) -> None:
        """``n`` steps with ``u`` and the forces held.

        The same as ``n`` calls of :meth:`step` (the same states to the last bit), in one compiled
        call where nothing acts between the steps (the paper model without floor, saturation or
        motor lag), else step by step.

        Parameters
        ----------
        u : numpy.ndarray, shape (4,)
            Commanded torques [N m] body FLU and thrust [N].
        n : int
            Number of steps of ``dt_s``.
        force_load_n, force_quad_n : numpy.ndarray, shape (3,), optional
            External forces [N] world ENU, held over the ``n`` steps.
        """
        if n < 2 or not self._holds_steps():
            for _ in range(n):
                self.step(u, force_load_n, force_quad_n)
            return
        fn = self._held.get(n)
        if fn is None:
            fn = fast_call(held_steps_function(paper_step_function(self.dt_s), n),
                           f"plant RK4 (paper, {n} held steps)")
            self._held[n] = fn
        fl = self._zero3 if force_load_n is None else force_load_n
        fq = self._zero3 if force_quad_n is None else force_quad_n
        ua = self._actuate(u)  # neither saturation nor lag: the input as it comes
        xn, prev = fn(self.state, ua, fl, fq, self._paper_params)
        self.tension_n = self.params.hover_tension_n
        self._last_step = (prev, xn)
        self.state = xn
        for _ in range(n):  # the same sum as n steps'
            self.t_s += self.dt_s
        self.counters.steps += n

    def _holds_steps(self) -> bool:
        """Nothing acts between steps of a held input: :meth:`step_held` may fuse them."""
        return (self.model == "paper" and self.compiled and self.ground_z_m is None
                and not self.saturate and self._lag_alpha >= 1.0)

    def step_evaluated(
        self,
        applied_input: np.ndarray,
        saturated: bool,
        force_load_n: np.ndarray,
        force_quad_n: np.ndarray,
        evaluated: tuple[np.ndarray, float] | None,
    ) -> None:
        """The same step as :meth:`step` for an actuation evaluated by the caller (e.g. in one
        compiled call with the rate loop: :func:`actuation_expression`).

        Parameters
        ----------
        applied_input : numpy.ndarray, shape (4,)
            The input that acts (tau FLU [N m], thrust [N]), after saturation and lag.
        saturated : bool
            The saturation clamped the command.
        force_load_n, force_quad_n : numpy.ndarray, shape (3,)
            External forces [N], world ENU, held over the step.
        evaluated : (numpy.ndarray, float) or None
            The step's RK4 evaluated by the caller too: for a rigid cable that is taut over an
            airborne payload (:meth:`taut_free`) the taut step (next state (18) projected on
            the cable, tension [N]: :attr:`taut_step_function`), for the paper model its step
            (next state, tension ignored: :func:`paper_step_function`); None: the plant
            evaluates its step. The hybrid logic (slack, floor) is :meth:`step`'s.
        """
        if self.saturate:
            self.saturated = saturated
            self.counters.saturated_steps += int(saturated)
        self.applied_input = applied_input
        self._advance(applied_input, force_load_n, force_quad_n, evaluated)

    def taut_free(self) -> bool:
        """The rigid cable is taut and the payload airborne: a step starts with the taut RK4."""
        return self.model == "rigid" and self.taut and not self.load_grounded

    @property
    def lagged(self) -> bool:
        """A motor time constant is set: the input reaches its command through a lag."""
        return self._lag_alpha < 1.0

    def actuation_parameters(self) -> list[float]:
        """The ``params`` of :func:`actuation_expression` for this plant (not to be modified).

        Returns
        -------
        list of float
            Lag coefficient per step, torque limit [N m], thrust limit [N].
        """
        return self._actuation_parameters

    def actuation_expression(
        self, u: ca.SX, applied_input: ca.SX, params: ca.SX
    ) -> tuple[ca.SX, ca.SX]:
        """:func:`actuation_expression` with this plant's options (saturation, lag).

        Parameters
        ----------
        u : casadi.SX, shape (4,)
            Commanded torques [N m] body FLU and thrust [N].
        applied_input : casadi.SX, shape (4,)
            The input that acted over the previous step.
        params : casadi.SX, shape (3,)
            :meth:`actuation_parameters`.

        Returns
        -------
        (casadi.SX, casadi.SX)
            Applied input (4) and saturated (0/1).
        """
        ua, saturated = actuation_function(self.saturate, self.lagged)(u, applied_input, params)
        return ua, saturated

    def _advance(
        self,
        ua: np.ndarray,
        fl: np.ndarray,
        fq: np.ndarray,
        taut: tuple[np.ndarray, float] | None,
    ) -> None:
        """One step with the acting input ``ua``; ``taut``: the step's first RK4 (taut for a
        rigid cable, the paper model's), if evaluated (:meth:`step_evaluated`)."""
        x = self.state
        if self.model == "paper":
            self.tension_n = self.params.hover_tension_n
            xn = (np.asarray(self._step_paper(x, ua, fl, fq, self._paper_params)).ravel()
                  if taut is None else taut[0])
            if self.ground_z_m is not None:
                xn = self._ground_load_free(xn)
        else:
            xn = self._step_rigid_hybrid(x, ua, fl, fq, taut)
        if self.ground_z_m is not None:
            xn = self._ground_quad(xn)
        # both arrays stay as they are (each step makes a new state), so the acceleration can
        # be computed from them later
        self._last_step = (x, xn)
        self.state = xn
        self.t_s += self.dt_s
        self.counters.steps += 1

    def _step_rigid_hybrid(
        self,
        x: np.ndarray,
        u: np.ndarray,
        fl: np.ndarray,
        fq: np.ndarray,
        taut: tuple[np.ndarray, float] | None = None,
    ) -> np.ndarray:
        p = self.params
        xn: np.ndarray | None = None
        if self.taut and self.load_grounded:
            # lift-off iff the free-payload (taut) dynamics would accelerate it upwards
            out = self._step_rigid(x, u, fl, fq)
            tension = float(out[1])
            rho = (x[S.LOAD_POS] - x[S.QUAD_POS]) / self.cable_distance_m()
            lift_n = fl[2] - tension * rho[2] - p.payload_mass_kg * p.gravity_m_s2
            if tension >= 0.0 and lift_n > 0.0:
                self.load_grounded = False
                self.counters.liftoff_events += 1
                self.tension_n = tension
                xn = np.asarray(out[0]).ravel()  # projected already
            else:
                out = self._step_anchored(x, u, fl, fq)
                tension = float(out[1])
                if tension < 0.0:
                    self._go_slack()
                else:
                    self.tension_n = tension
                    xn = self._project_anchored(np.asarray(out[0]).ravel())
        if xn is None and self.taut and not self.load_grounded:
            if taut is None:
                out = self._step_rigid(x, u, fl, fq)
                xt, tension = np.asarray(out[0]).ravel(), float(out[1])
            else:
                xt, tension = taut
            if tension < 0.0:
                self._go_slack()
            else:
                self.tension_n = tension
                xn = xt  # projected already
        if xn is None:
            self.tension_n = 0.0
            xn = np.asarray(self._step_slack(x, u, fl, fq)).ravel()
            if self.load_grounded:
                xn[S.LOAD_POS] = x[S.LOAD_POS]
                xn[S.LOAD_VEL] = 0.0
            if np.linalg.norm(xn[S.LOAD_POS] - xn[S.QUAD_POS]) >= p.cable_length_m:
                # inelastic jerk: radial relative velocity removed
                xn = self._project_anchored(xn) if self.load_grounded else self._project(xn)
                self.taut = True
                self.counters.retaut_events += 1
        if self.ground_z_m is not None and not self.load_grounded:
            zl = xn[S.LOAD_POS.start + 2]
            if zl < self.ground_z_m:
                xn[S.LOAD_POS.start + 2] = self.ground_z_m
                xn[S.LOAD_VEL] = 0.0
                self.load_grounded = True
                self.counters.touchdown_events += 1
                if self.taut:
                    xn = self._project_anchored(xn)
        return xn

    def _go_slack(self) -> None:
        self.taut = False
        self.counters.slack_events += 1

    def _ground_load_free(self, xn: np.ndarray) -> np.ndarray:
        """Floor for the payload of the paper model (its spring never goes slack)."""
        assert self.ground_z_m is not None
        if xn[S.LOAD_POS][2] < self.ground_z_m:
            xn[S.LOAD_POS.start + 2] = self.ground_z_m
            xn[S.LOAD_VEL] = 0.0
            self.counters.touchdown_events += int(not self.load_grounded)
            self.load_grounded = True
        elif xn[S.LOAD_POS][2] > self.ground_z_m:
            self.counters.liftoff_events += int(self.load_grounded)
            self.load_grounded = False
        return xn

    def _ground_quad(self, xn: np.ndarray) -> np.ndarray:
        """Floor for the vehicle: it stops and rests level (yaw kept)."""
        assert self.ground_z_m is not None
        zq = xn[S.QUAD_POS.start + 2]
        if zq < self.ground_z_m:
            xn[S.QUAD_POS.start + 2] = self.ground_z_m
            xn[S.QUAD_VEL] = 0.0
            xn[S.ROLL] = 0.0
            xn[S.PITCH] = 0.0
            xn[S.RATE] = 0.0
            self.quad_grounded = True
            if self.model == "rigid" and self.taut:
                d = np.linalg.norm(xn[S.LOAD_POS] - xn[S.QUAD_POS])
                if d < self.params.cable_length_m - 1e-6:
                    self._go_slack()
        elif zq > self.ground_z_m:
            self.quad_grounded = False
        return xn

    def _project(self, x: np.ndarray) -> np.ndarray:
        return project_on_cable(x, self.params)

    def _project_anchored(self, x: np.ndarray) -> np.ndarray:
        """The same with the payload held by the floor: only the vehicle moves (onto the sphere
        of radius L about the payload, its radial velocity removed)."""
        L = self.params.cable_length_m
        xl = x[S.LOAD_POS]
        d = xl - x[S.QUAD_POS]
        rho = d / np.linalg.norm(d)
        vq = x[S.QUAD_VEL]
        out = x.copy()
        out[S.LOAD_VEL] = 0.0
        out[S.QUAD_POS] = xl - L * rho
        out[S.QUAD_VEL] = vq - np.dot(vq, rho) * rho
        return out


def ground_state(
    p: VehicleParams,
    load_xy_m: tuple[float, float],
    yaw_rad: float = 0.0,
    ground_z_m: float = 0.0,
    offset_fraction: float = 0.5,
) -> np.ndarray:
    """State at rest on the floor with a slack cable.

    Parameters
    ----------
    p : VehicleParams
        The vehicle (its cable length).
    load_xy_m : (float, float)
        Payload position [m] on the floor, world ENU.
    yaw_rad : float
        Heading [rad].
    ground_z_m : float
        Floor height [m], world z-up.
    offset_fraction : float
        The vehicle stands this fraction of L beside the payload along world x.

    Returns
    -------
    numpy.ndarray, shape (18,)
        The plant state, level and at rest.
    """
    x = np.zeros(S.N_PLANT)
    x[S.LOAD_POS] = (load_xy_m[0], load_xy_m[1], ground_z_m)
    x[S.QUAD_POS] = (load_xy_m[0] + offset_fraction * p.cable_length_m, load_xy_m[1], ground_z_m)
    x[S.YAW] = yaw_rad
    return x
