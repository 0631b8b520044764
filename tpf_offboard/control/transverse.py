"""Transverse feedback linearization (Sec. IV): coordinates (17), decoupling matrix (15),
feedback (18) and the linear controllers (20)-(22).

The design model is the dynamically extended paper model (9) with state x = (x1..x18, z1, z2):
the controller owns the thrust integrators z1 (thrust [N]) and z2 (thrust rate [N/s]) and its
inputs are (tau1, tau2, tau3 [N m], u_d [N/s^2]). All Lie derivatives are built once with casadi
(``jtimes`` along the drift f, ``cse=True``) into a single Function.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Final

import casadi as ca
import numpy as np

from tpf_offboard.control import law as L
from tpf_offboard.control.config import (
    JET,
    N_INTEGRATORS,
    Compensation,
    Envelope,
    Guards,
    IntegralSchedule,
    LawGains,
    Poles,
    Reference,
    RefMode,
    Shaping,
    law_gains,
    split_along_cable,
)
from tpf_offboard.control.planner import RecoveryPlanner
from tpf_offboard.control.recovery import (
    ChainErrors,
    ForceJump,
    Mode,
    RecoveryLaw,
    Supervisor,
    Switch,
)
from tpf_offboard.control.shaping import Transition, duration_for, ramp_duration_for
from tpf_offboard.core import state as S
from tpf_offboard.core.compiled import CompiledFunction, try_compile
from tpf_offboard.core.params import VehicleParams
from tpf_offboard.dynamics.models import paper_extended_rhs
from tpf_offboard.paths.geometry import Path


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
        """The 2-norm condition number of the decoupling matrix D."""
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


#: the design model's run-time constants (see :func:`lie_chains`): the cable tension [N], the
#: external forces on the payload and on the vehicle (world z-up [N]), the cable length [m]
N_DISTURBANCE = 8
DIST_TENSION = 0
DIST_FORCE_LOAD = slice(1, 4)
DIST_FORCE_QUAD = slice(4, 7)
DIST_CABLE_LENGTH = 7
#: this law takes the vehicle force unless the mission says not (Compensation.vehicle_force)
VEHICLE_FORCE_DEFAULT: Final = True


def nominal_disturbance(params: VehicleParams) -> np.ndarray:
    """The paper's design point: tension ``m_l g``, no external force, the nominal cable length
    (shape (N_DISTURBANCE,)).

    Parameters
    ----------
    params : VehicleParams
        The nominal vehicle.

    Returns
    -------
    numpy.ndarray, shape (N_DISTURBANCE,)
        Tension [N], forces [N, world z-up] (zero), cable length [m].
    """
    d = np.zeros(N_DISTURBANCE)
    d[DIST_TENSION] = params.hover_tension_n
    d[DIST_CABLE_LENGTH] = params.cable_length_m
    return d


def lie_chains(path: Path, params: VehicleParams, disturbance: ca.SX | None = None) -> LieChains:
    """The Lie derivatives of the outputs along the drift of the extended paper model.

    ``disturbance`` (an SX of :data:`N_DISTURBANCE`, optional) makes the tension and the
    external forces symbols of the model, constant along the flow (they are not states): at
    their nominal values (:func:`nominal_disturbance`) the model is the paper's eq. (9).

    Parameters
    ----------
    path : Path
        The path (its s and along maps).
    params : VehicleParams
        The nominal vehicle.
    disturbance : casadi.SX, optional
        Tension [N], forces on payload and vehicle [N, world z-up], cable length [m].

    Returns
    -------
    LieChains
        The symbolic state, drift, input fields and the outputs' Lie derivatives.
    """
    x = ca.SX.sym("x", S.N_EXTENDED)
    v = ca.SX.sym("v", S.N_INPUT)
    if disturbance is None:
        rhs = paper_extended_rhs(x, v, params)
    else:
        d = disturbance
        rhs = paper_extended_rhs(x, v, params, d[DIST_TENSION], d[DIST_FORCE_LOAD],
                                 d[DIST_FORCE_QUAD], d[DIST_CABLE_LENGTH])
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


def build_transverse_function(
    path: Path, params: VehicleParams, disturbance_input: bool = False
) -> ca.Function:
    """casadi Function ``x[20] -> (xi[6], zeta[6], eta[6], mu[2], lf_r[4], D[4x4])`` of the
    paper's design model; with ``disturbance_input``, ``(x[20], d[N_DISTURBANCE]) -> ...`` with
    ``d`` the model's tension, external forces and cable length (see :func:`lie_chains`;
    :func:`nominal_disturbance` gives the paper's law).

    Parameters
    ----------
    path : Path
        The path.
    params : VehicleParams
        The nominal vehicle.
    disturbance_input : bool
        Make the model's constants an input.

    Returns
    -------
    casadi.Function
        The map (cse=True).
    """
    d = ca.SX.sym("d", N_DISTURBANCE)
    lc = lie_chains(path, params, d if disturbance_input else None)
    h, m, x = lc.h, lc.m, lc.x
    xi = ca.vertcat(*(c[0] for c in h[:6]))
    zeta = ca.vertcat(*(c[1] for c in h[:6]))
    eta = ca.vertcat(*(c[2] for c in h[:6]))
    mu = ca.vertcat(m[0], m[1])
    lf_r = ca.vertcat(h[6], m[2])
    D = ca.vertcat(ca.jacobian(h[5], x) @ lc.G, ca.jacobian(m[1], x) @ lc.G)
    args, names = ([x, d], ["x", "d"]) if disturbance_input else ([x], ["x"])
    return ca.Function(
        "transverse",
        args,
        [xi, zeta, eta, mu, lf_r, D],
        names,
        ["xi", "zeta", "eta", "mu", "lf_r", "D"],
        {"cse": True},
    )


def _wrap(a: float, period: float) -> float:
    return (a + 0.5 * period) % period - 0.5 * period


@dataclass
class SaturationCounters:
    """Steps, and steps where the thrust or torque limit or the envelope acted."""

    thrust: int = 0
    torque: int = 0
    steps: int = 0
    #: steps where the attitude envelope replaced the law's torque
    envelope: int = 0
    #: hand-overs to the recovery law, and the steps it flew
    recoveries: int = 0
    recovery_steps: int = 0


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
    #: with ``integral``: the extra pole [1/s] of the eta chain (integral action along the path,
    #: see :func:`~tpf_offboard.control.config.law_gains`); None: none, as in the paper
    integral_along_pole: float | None = None
    #: faster integral poles on a fast link (None: ``integral_poles`` always)
    integral_schedule: IntegralSchedule | None = None
    dt_s: float = 0.005
    #: which estimates :meth:`compensate` lets into the law
    compensation: Compensation = field(default_factory=Compensation)
    #: the roll/pitch envelope of the law (see :func:`~tpf_offboard.control.law.envelope_torque`)
    envelope: Envelope = field(default_factory=Envelope)
    #: how :meth:`step` evaluates the law (one casadi Function, :mod:`tpf_offboard.control.law`):
    #: "compiled" (as C), "casadi" (on casadi's virtual machine), or "auto" (compiled where a C
    #: compiler is available, else the virtual machine with a logged warning)
    backend: str = "auto"

    def __post_init__(self) -> None:
        self.transverse = build_transverse_function(self.path, self.params,
                                                    disturbance_input=True)
        c = self.compensation
        # per-period constants of compensate(): the low-passes' gains, the vehicle force's choice
        self._gain = c.low_pass_gain(self.dt_s)
        self._gain_vehicle = c.low_pass_gain(self.dt_s, vehicle=True)
        self._takes_vehicle_force = c.takes_vehicle_force(VEHICLE_FORCE_DEFAULT)
        slow = law_gains(self.reference.mode, self.poles, self.integral, self.integral_poles,
                         self.integral_along_pole)
        #: the law of each integral pole choice: the mission's poles, and the schedule's for a
        #: fast link (:meth:`set_link_delay`); ``gains`` and the law in use are one of them
        self._laws = {self.integral_poles: (slow, _make_law(self, slow))}
        sched = self.integral_schedule
        if self.integral and sched is not None and sched.poles != self.integral_poles:
            fast = law_gains(self.reference.mode, self.poles, True, sched.poles,
                             self.integral_along_pole)
            self._laws[sched.poles] = (fast, _make_law(self, fast))
        #: the integral poles [1/s] of the law in use (the mission's until a fast link is known)
        self.integral_poles_in_use = self.integral_poles
        self.gains, self._law = self._laws[self.integral_poles]
        self._link_delay_s: float | None = None
        self.counters = SaturationCounters()
        #: the design model's tension and external forces (:data:`N_DISTURBANCE`), run-time
        #: inputs of the law (:meth:`set_disturbance`); nominal: the paper's law
        self.disturbance = nominal_disturbance(self.params)
        #: the large-signal supervisor and its recovery law (mission ``recovery:``)
        self.supervisor = Supervisor(self.envelope.recovery)
        rcfg = self.envelope.recovery
        planner = (RecoveryPlanner(self.params, self.path, rcfg)
                   if rcfg.enabled and rcfg.planner_enabled else None)
        self.recovery_law = RecoveryLaw(self.params, rcfg, self.dt_s, planner)
        self._project = _projection(self.path)
        #: the estimator's payload force (along-cable part removed), for the recovery law
        self.force_load_est_n = np.zeros(3)
        #: the estimator's external forces, payload then vehicle, as it splits them (world
        #: z-up [N], low-passed as the rest): the recovery's planner models the rigid cable, for
        #: which a pull along the cable acts alike on either body
        self.force_bias_est_n = np.zeros(6)
        #: whether an estimator has handed its forces over (:meth:`compensate`); offline, with
        #: none, the recovery law's own observer is all there is
        self._force_estimated = False
        #: the force trigger's measure: the estimator's payload force (before the low-pass)
        #: against its slow mean [N]
        self.force_jump = ForceJump(rcfg.trigger_force_mean_s, self.dt_s)
        self.force_jump_n = 0.0
        self._switches_taken = 0
        self.reset()

    def reset(self, thrust_n: float | None = None) -> None:
        """Start the dynamic extension at ``thrust_n`` (default: hover) with zero rate.

        Parameters
        ----------
        thrust_n : float, optional
            The thrust [N] at the hand-over; None: the hover thrust.
        """
        self.z = np.array([self.params.hover_thrust_n if thrust_n is None else thrust_n, 0.0])
        self.integrators = np.zeros(N_INTEGRATORS)
        self.disturbance[:] = nominal_disturbance(self.params)
        self._x20 = np.zeros(S.N_EXTENDED)
        self.t_s = 0.0
        self._transitions: tuple[Transition, Transition, Transition] | None = None
        self.supervisor.reset()
        self.force_load_est_n[:] = 0.0
        self.force_bias_est_n[:] = 0.0
        self.force_jump.reset()
        self.force_jump_n = 0.0
        self._e1 = np.zeros(N_INTEGRATORS)

    def set_link_delay(self, delay_s: float | None) -> None:
        """The link's one-way delay [s] (None: unknown), for the integral poles'
        :attr:`integral_schedule`: it takes effect where the law next (re)starts, and a delay
        past :data:`SLOW_LINK_RESTART_FACTOR` times the limit restarts a law flying the fast
        poles now.

        Parameters
        ----------
        delay_s : float or None
            The delay [s]: 0 in lockstep, the measured one in real time, None while unknown.
        """
        self._link_delay_s = delay_s
        sched = self.integral_schedule
        if (sched is not None and self.integral_poles_in_use != self.integral_poles
                and self._transitions is not None and self.supervisor.mode is Mode.FOLLOW
                and delay_s is not None
                and delay_s > SLOW_LINK_RESTART_FACTOR * sched.max_delay_s):
            # the link slowed down under the fast poles: restart the law on the mission's, as
            # at a return from the recovery law (references re-planned from the state then,
            # integrators at zero), rather than fly on without the margin the delay needs
            self._transitions = None
            self.integrators = np.zeros(N_INTEGRATORS)

    def _choose_integral_poles(self) -> None:
        """At a (re)start of the law (integrators at zero): the schedule's poles on a fast link,
        else the mission's."""
        sched, d = self.integral_schedule, self._link_delay_s
        poles = self.integral_poles
        if sched is not None and sched.poles in self._laws and d is not None \
                and d <= sched.max_delay_s:
            poles = sched.poles
        self.integral_poles_in_use = poles
        self.gains, self._law = self._laws[poles]

    def set_disturbance(
        self,
        tension_n: float | None = None,
        force_load_n: np.ndarray | None = None,
        force_quad_n: np.ndarray | None = None,
        cable_length_m: float | None = None,
    ) -> None:
        """Estimates the next :meth:`step` cancels: the cable tension [N] where the design
        model has ``m_l g``, the external forces on the payload and on the vehicle (world z-up
        [N]), the cable length [m]. ``None`` leaves an entry as it is; :meth:`reset` restores
        the nominal values.

        Parameters
        ----------
        tension_n : float, optional
            The cable tension [N].
        force_load_n, force_quad_n : numpy.ndarray, shape (3,), optional
            External forces [N, world z-up] on the payload and on the vehicle.
        cable_length_m : float, optional
            The cable length [m].
        """
        d = self.disturbance
        if cable_length_m is not None:
            d[DIST_CABLE_LENGTH] = cable_length_m
        if tension_n is not None:
            d[DIST_TENSION] = tension_n
        if force_load_n is not None:
            d[DIST_FORCE_LOAD] = force_load_n
        if force_quad_n is not None:
            d[DIST_FORCE_QUAD] = force_quad_n

    def compensate(
        self,
        x18: np.ndarray,
        tension_n: float,
        force_bias_n: np.ndarray,
        cable_length_m: float,
    ) -> None:
        """Hand the estimator's view of the model's constants to the next :meth:`step`, as
        :attr:`compensation` selects: the cable tension [N] (floored, see
        :class:`~tpf_offboard.control.config.Compensation`), the external forces on the
        payload then the vehicle (shape (6,), world z-up [N]) and the cable length [m], at the
        estimated state ``x18``.

        A force on the payload along the cable cannot be told from a change of tension (an
        equal and opposite pull along the cable is unobservable), and the estimator leaves it
        wherever its prior put it. The law needs the payload's pull along the cable as the
        tension: the payload force's component along the cable goes into the tension, and the
        vehicle's force takes it back, so that both bodies see the same total force.

        Parameters
        ----------
        x18 : numpy.ndarray, shape (18,)
            The estimated state (world z-up, body FLU).
        tension_n : float
            The estimated tension [N].
        force_bias_n : numpy.ndarray, shape (6,)
            The estimated external forces [N, world z-up], payload then vehicle.
        cable_length_m : float
            The estimated cable length [m].
        """
        c = self.compensation
        # first-order low-pass: the estimates (the tension above all) carry the estimator's
        # noise, which the chains' high gains would amplify
        a = self._gain
        self._force_estimated = True
        force_bias_n = np.asarray(force_bias_n, dtype=float)
        # the force trigger takes the estimate before the low-pass (a push shows sooner)
        self.force_jump_n = self.force_jump.update(force_bias_n[:3])
        self.force_bias_est_n += a * (force_bias_n - self.force_bias_est_n)
        # (also with forces and tension off: the recovery law takes the payload force)
        along, force_bias_n = split_along_cable(x18, force_bias_n)
        tension_n = tension_n - along
        d = self.disturbance
        self.force_load_est_n += a * (force_bias_n[:3] - self.force_load_est_n)
        if c.tension:
            floor = c.min_tension_fraction * self.params.hover_tension_n
            t = max(float(tension_n), floor)
            d[DIST_TENSION] += a * (t - d[DIST_TENSION])
        if c.payload_force:
            d[DIST_FORCE_LOAD] += a * (force_bias_n[:3] - d[DIST_FORCE_LOAD])
        if self._takes_vehicle_force:
            # the motors' lag errs along the thrust axis: the law takes the rest, more slowly
            fq = c.vehicle_force_in(x18, force_bias_n[3:6])
            d[DIST_FORCE_QUAD] += self._gain_vehicle * (fq - d[DIST_FORCE_QUAD])
        if c.cable_length:
            d[DIST_CABLE_LENGTH] += a * (float(cable_length_m) - d[DIST_CABLE_LENGTH])

    def _plan(
        self, c: Coordinates, t0_s: float = 0.0, jet: int = JET
    ) -> tuple[Transition, Transition, Transition]:
        """Reference transitions from the state ``c`` at controller time ``t0_s`` (the first
        step after :meth:`reset`, or a re-plan after the envelope acted), each starting from the
        chain's value and its first ``jet - 1`` derivatives (no error at the hand-over)."""
        sh, ref = self.shaping, self.reference
        on = sh.enabled
        off = math.hypot(c.xi[0], c.zeta[0])
        t_app = duration_for(off, sh.max_accel_mps2, sh.min_duration_s) if on else 0.0
        xi = Transition(float(c.xi[0]), 0.0, t0_s, t_app, tuple(c.xi[1:jet]))
        zeta = Transition(float(c.zeta[0]), 0.0, t0_s, t_app, tuple(c.zeta[1:jet]))
        if ref.mode is RefMode.SPEED:
            change = ref.speed - float(c.eta[1])
            t_eta = ramp_duration_for(change, sh.max_accel_mps2, sh.min_duration_s) if on else 0
            eta = Transition(float(c.eta[1]), ref.speed, t0_s, t_eta,
                             tuple(c.eta[2 : jet + 1]))
        elif ref.mode is RefMode.STOP:
            start = float(c.eta[0])
            delta = ref.stop_at - start
            if self.path.along_period is not None:
                delta = _wrap(delta, self.path.along_period)
            t_eta = duration_for(delta, sh.max_accel_mps2, sh.min_duration_s) if on else 0.0
            eta = Transition(start, start + delta, t0_s, t_eta, tuple(c.eta[1:jet]))
        else:
            eta = Transition(ref.acceleration, ref.acceleration, t0_s, 0.0)
        return xi, zeta, eta

    def _approaching(self) -> bool:
        """The shaped approach to the path (the xi and zeta transitions) is still under way."""
        if self._transitions is None:
            return True
        tx, tz, _ = self._transitions
        return self.t_s < max(tx.t0_s + tx.duration_s, tz.t0_s + tz.duration_s)

    def planned_offset(self) -> float:
        """Where the shaped approach wants the payload now: hypot of the xi and zeta references
        (about metres from the path; 0 once the approach is over or before the first step).

        Returns
        -------
        float
            The offset [about m].
        """
        if self._transitions is None:
            return 0.0
        tx, tz, _ = self._transitions
        return math.hypot(float(tx.at(self.t_s)[0]), float(tz.at(self.t_s)[0]))

    def coordinates(self, x20: np.ndarray) -> Coordinates:
        """Transverse coordinates (17) and the feedback terms at the extended state ``x20``
        (world z-up, :mod:`tpf_offboard.core.state` layout plus z1 [N], z2 [N/s]).

        Parameters
        ----------
        x20 : numpy.ndarray, shape (20,)
            The extended state.

        Returns
        -------
        Coordinates
            xi, zeta, eta (6 each), mu (2), L_f^r terms (4) and the decoupling matrix (4, 4).
        """
        out = self.transverse(x20, self.disturbance)
        return Coordinates(
            xi=np.asarray(out[0]).ravel(),
            zeta=np.asarray(out[1]).ravel(),
            eta=np.asarray(out[2]).ravel(),
            mu=np.asarray(out[3]).ravel(),
            lf_r=np.asarray(out[4]).ravel(),
            decoupling=np.asarray(out[5]),
        )

    def step(self, x18: np.ndarray) -> Command:
        """One control period.

        Parameters
        ----------
        x18 : numpy.ndarray, shape (18,)
            The plant state (estimate) in the :mod:`tpf_offboard.core.state` layout: world
            z-up positions [m] and velocities [m/s] of the load, ZYX Euler angles [rad] and
            body FLU rates [rad/s] of the vehicle, cable direction and its rate.

        Returns
        -------
        Command
            Thrust [N] (mean over the coming ``dt_s``), body torques [N m], saturated to the
            vehicle's limits, with the transverse coordinates of this state. The controller's
            own states (z1, z2, the integrators, the time) advance by ``dt_s``.

        Raises
        ------
        ControllerRefusal
            Where the law cannot act: a non-finite state, a tilt beyond
            ``guards.max_tilt_rad``, a near-singular decoupling matrix or a non-finite input.
        """
        g = self.guards
        x = self._x20
        x[: S.N_PLANT] = x18
        x[S.THRUST], x[S.THRUST_RATE] = self.z
        if not np.all(np.isfinite(x)):
            raise ControllerRefusal("state estimate is not finite")
        if self.supervisor.mode is Mode.RECOVER:
            return self._recover_step(x18)
        tilt = max(abs(x[S.ROLL]), abs(x[S.PITCH]))
        if tilt > g.max_tilt_rad:
            # past the guard even the recovery comes too late (the flight's tilt failsafe
            # is far below it): refuse
            raise ControllerRefusal(
                f"|roll| or |pitch| = {math.degrees(tilt):.1f} deg exceeds "
                f"{math.degrees(g.max_tilt_rad):.1f} deg (Euler singularity at 90 deg)")
        try:
            cmd = self._follow_step(x)
        except ControllerRefusal as exc:
            if self.supervisor.refused(self.t_s, str(exc)) is None:
                raise
            return self._start_recovery(x18)
        # the chains' position error against their references (this step's law output)
        err = math.hypot(float(self._e1[0]), float(self._e1[1]))
        # the tilt a little ahead (body rates as Euler rates: small angles), so that the
        # hand-over comes before the law has the vehicle tumbling
        h = self.envelope.recovery.tilt_horizon_s
        ahead = max(abs(x[S.ROLL] + h * x[S.RATE.start]), abs(x[S.PITCH] + h * x[S.RATE.start + 1]))
        # the force trigger hands over to the planner only: the chain, handed a push that
        # early, did worse than the paper's law riding its first 0.2 s (section 22)
        jump = self.force_jump_n if self.recovery_law.planner is not None else 0.0
        if self.supervisor.follow_step(self.t_s, max(tilt, ahead), ChainErrors(err, 0.0, 0.0),
                                       self._approaching(), jump) is not None:
            return self._start_recovery(x18)
        return cmd

    def _follow_step(self, x: np.ndarray) -> Command:
        """One period of the paper's law at the extended state ``x`` (see :meth:`step`)."""
        if self._transitions is None:
            self._choose_integral_poles()
        law = self._law
        buf = law.inputs[0]
        buf[L.P_X] = x
        buf[L.P_T] = self.t_s
        buf[L.P_INTEGRATORS] = self.integrators
        buf[L.P_DISTURBANCE] = self.disturbance
        if self._transitions is None:
            law.call()
            self._check_condition(law.outputs[0])
            self._transitions = self._plan(_law_coordinates(law.outputs[0].copy()), self.t_s)
            buf[L.P_TRANSITIONS] = np.concatenate([L.transition_params(tr)
                                                   for tr in self._transitions])
        law.call()
        y = law.outputs[0].copy()
        c = self._check_condition(y)
        if not np.all(np.isfinite(y[L.Y_U])):
            raise ControllerRefusal("feedback (18) produced a non-finite input")
        self.counters.steps += 1
        self.counters.envelope += bool(y[L.Y_ENVELOPE])
        sat_torque, sat_thrust = bool(y[L.Y_SAT_TORQUE]), bool(y[L.Y_SAT_THRUST])
        z2 = float(self.z[1])
        self.z = y[L.Y_Z]
        self._e1 = y[L.Y_E1]
        self.integrators += self.dt_s * y[L.Y_E1]
        self.t_s += self.dt_s
        self.counters.torque += sat_torque
        self.counters.thrust += sat_thrust
        return Command(thrust_n=float(y[L.Y_THRUST]), torque_nm=y[L.Y_TORQUE],
                       thrust_rate_n_s=z2, u_d=float(y[L.Y_U][3]),
                       saturated=sat_torque or sat_thrust, coords=c)

    def _start_recovery(self, x18: np.ndarray) -> Command:
        """Hand over to the recovery law: hold the payload at the path's point nearest to it,
        heading as the reference asks."""
        self.counters.recoveries += 1
        # where the payload comes to rest (it stops within about one time constant of the
        # recovery's slowest chain pole), on the path
        ahead = np.asarray(x18[S.LOAD_POS], dtype=float) \
            + self.recovery_law.stop_time_s * np.asarray(x18[S.LOAD_VEL], dtype=float)
        self.recovery_law.start(self._project(ahead), self.reference.heading_rad,
                                float(self.z[0]))
        return self._recover_step(x18)

    def _recover_step(self, x18: np.ndarray) -> Command:
        """One period of the recovery law; back to the paper's law when the supervisor says
        so (its references re-planned from this state at the next step)."""
        rc = self.recovery_law
        use_force = self.envelope.recovery.use_force_estimate and self._force_estimated
        cmd = rc.step(x18, self.force_load_est_n if use_force else None,
                      self.disturbance[DIST_FORCE_QUAD] if self._takes_vehicle_force else None,
                      self.force_bias_est_n if use_force else None)
        # the law's coordinates at this state (telemetry, and the chains' rest for re-entry)
        law = self._law
        law.inputs[0][L.P_X] = self._x20
        law.inputs[0][L.P_T] = self.t_s
        law.inputs[0][L.P_DISTURBANCE] = self.disturbance
        law.call()
        c = _law_coordinates(law.outputs[0].copy())
        chain = ChainErrors(math.hypot(c.xi[0], c.zeta[0]), math.hypot(c.xi[1], c.zeta[1]),
                            math.hypot(c.xi[2], c.zeta[2]))
        pl = x18[S.LOAD_POS]
        tilt = max(abs(float(x18[S.ROLL])), abs(float(x18[S.PITCH])))
        off = float(np.linalg.norm(pl - rc.target_m))
        cross = float(np.linalg.norm(pl - self._project(pl)))
        if off > self.envelope.recovery.abort_error_m and \
                cross > self.envelope.recovery.abort_error_m:
            # far from its target: given up only if far from the path too. A push along the
            # path carries the payload along it, away from the point the recovery holds,
            # without taking it off the path (a 1 N push on the vehicle: 1.0 m from the
            # target, 0.33 m from the path); that is no failure
            raise ControllerRefusal(
                f"recovery failed: payload {cross:.2f} m from the path and {off:.2f} m from "
                f"its target (limit {self.envelope.recovery.abort_error_m:g} m)")
        # back on the path is enough to hand back: the paper's law re-plans its references
        # from wherever along the path the payload is (waiting for the recovery's hold point
        # along the path held the x 0.5 N push 1.1 s longer; docs/control-in-the-large.md 18)
        sw = self.supervisor.recover_step(self.t_s, cross,
                                          float(np.linalg.norm(x18[S.LOAD_VEL])), tilt, chain)
        if sw is not None:
            # re-enter: the extension starts at the thrust now, the references from this state
            self.z = np.array([cmd.thrust_n, 0.0])
            self.integrators = np.zeros(N_INTEGRATORS)
            self._transitions = None
            # the force the law comes back to is its new normal: the force trigger's mean
            # starts there, so that a push that ends now shows whole (a mean that had tracked
            # it through the recovery saw the end of the y 0.2 N push as a 0.12 N jump)
            self.force_jump.reset()
        self.counters.steps += 1
        self.counters.recovery_steps += 1
        self.counters.torque += cmd.saturated
        self.t_s += self.dt_s
        return Command(thrust_n=cmd.thrust_n, torque_nm=cmd.torque_nm, thrust_rate_n_s=0.0,
                       u_d=0.0, saturated=cmd.saturated, coords=c)

    @property
    def mode(self) -> Mode:
        """Which law flies: the paper's (FOLLOW) or the recovery law (RECOVER)."""
        return self.supervisor.mode

    def take_switches(self) -> list[Switch]:
        """The supervisor's hand-overs since the last call (for the log)."""
        new = self.supervisor.switches[self._switches_taken:]
        self._switches_taken = len(self.supervisor.switches)
        return new

    def _check_condition(self, y: np.ndarray) -> Coordinates:
        c = _law_coordinates(y)
        if not float(y[L.Y_COND_BOUND]) <= self.guards.max_condition:
            cond = c.condition  # the bound is loose: the exact 2-norm condition number decides
            if not math.isfinite(cond) or cond > self.guards.max_condition:
                raise ControllerRefusal(
                    f"decoupling matrix D is near singular (condition number {cond:.3g} > "
                    f"{self.guards.max_condition:.3g})"
                )
        return c


#: a law flying the fast-link integral poles restarts on the mission's when the link's delay
#: exceeds this multiple of the schedule's limit (hysteresis: a delay near the limit does not
#: restart the law back and forth)
SLOW_LINK_RESTART_FACTOR = 2.0

#: Gauss-Newton iterations of :func:`_projection` (quadratic convergence from centimetres)
PROJECTION_ITERATIONS = 8


def _projection(path: Path) -> Callable[[np.ndarray], np.ndarray]:
    """A point of the path near ``y`` (world z-up [m]): Gauss-Newton on ``s(y) = 0`` (the
    minimum-norm step), from ``y``."""
    y = ca.SX.sym("y", 3)
    s = path.s(y)
    fn = ca.Function("path_projection_step", [y], [y - ca.pinv(ca.jacobian(s, y)) @ s],
                     {"cse": True})

    def project(p: np.ndarray) -> np.ndarray:
        q = np.asarray(p, dtype=float)
        for _ in range(PROJECTION_ITERATIONS):
            q2 = np.asarray(fn(q)).ravel()
            if not np.all(np.isfinite(q2)):
                return np.asarray(p, dtype=float).copy()
            q = q2
        return q

    return project


def _law_coordinates(y: np.ndarray) -> Coordinates:
    return Coordinates(xi=y[L.Y_XI], zeta=y[L.Y_ZETA], eta=y[L.Y_ETA], mu=y[L.Y_MU],
                       lf_r=y[L.Y_LF_R], decoupling=y[L.Y_D].reshape(4, 4, order="F"))


def _make_law(ctrl: TransverseController, gains: LawGains) -> CompiledFunction | L.VMFunction:
    """The law evaluator of ``ctrl.backend`` with ``gains``: compiled C, or casadi's virtual
    machine (the fallback of "auto" where no C compiler is available)."""
    if ctrl.backend not in ("auto", "compiled", "casadi"):
        raise ValueError(f"backend {ctrl.backend!r}: expected auto, compiled or casadi")
    fn = L.build_control_law(ctrl.transverse, ctrl.path, ctrl.params, ctrl.reference,
                             gains, ctrl.guards, ctrl.dt_s, ctrl.envelope)
    if ctrl.backend == "casadi":
        return L.VMFunction(fn)
    if ctrl.backend == "compiled":
        return CompiledFunction(fn)
    return try_compile(fn, "control law") or L.VMFunction(fn)
