"""Large-signal recovery: a supervisor around the paper's law and a saturated payload-position
controller it hands over to.

The paper's law linearizes the payload's motion into chains of six integrators with gains of
thousands of s^-6. Inside a small error the chains are linear and the law is exact; a push that
the design model does not know (a payload force, a tension far from ``m_l g``) makes the law ask
for tilts no vehicle survives (docs/control-in-the-large.md). :class:`Supervisor` watches the
chain error, the tilt and the jump of the estimated payload force (:class:`ForceJump`); when
one leaves its envelope it switches to :class:`RecoveryLaw`,
a low-order controller whose tilt is clamped by construction, and switches back (the law's
reference re-planned from the state then) once the payload is back, slow and the chains'
errors are small again. Both are pure (no clock, no I/O): the caller passes the state and the
time, and every switch comes back with its reason.

The recovery law (world z-up, body FLU):

* horizontal, per axis, the payload position ``y`` is a flat output of the hanging pendulum:
  ``y'' = g d_h / d_z`` (``d`` = vehicle minus payload position), and with the vehicle's
  horizontal acceleration ``a`` as input ``y'''' = (g / L)(a - y'')``. A pole-placed chain of
  four states plus an integrator gives ``v = y''''``, and ``a = y'' + (L / g) v``. The chain
  arrests the payload on the poles as given and, once the payload is slow, holds it on poles
  no faster than the attitude loop (:func:`hold_poles`): as fast as the arrest, the
  clipped body rate sustains an oscillation of the tilt at its clamp;
* vertical: the payload's height by a PID on the vehicle's vertical acceleration (rigid cable);
* the integrators remove a small steady error; the push is the observer's: outside
  ``integral_band_horizontal_m`` / ``integral_band_vertical_m`` of the target they stand still
  while the payload is arrested (:meth:`RecoveryLaw._integral_weight`);
* the thrust vector ``f = m_q (a + g e_z) + T n - F_q`` (``n`` the cable's unit vector from
  payload to vehicle, ``T`` the quasi-static tension, ``F_q`` the estimated external force on
  the vehicle) has its horizontal part clamped so that its tilt
  stays below ``max_tilt_rad``; the attitude follows by a PD on SO(3) (Lee's error) within the
  torque limit;
* the law feeds the vehicle's velocity back (through the payload's jerk) with a gain near the
  attitude loop's; the vehicle answers a new thrust direction only through that loop, and the
  velocity is taken ``vehicle_velocity_lead_s`` ahead along the vehicle's present acceleration
  (its body axis and the last thrust, the cable, ``F_q``) to give the loop back the phase the
  attitude loop takes;
  once the payload is held the clamp is ``hold_max_tilt_rad``: a swing of the tilt between
  wider clamps outruns the body-rate bound, whose lag then sustains it;
* with a planner (:mod:`tpf_offboard.control.planner`, on by default) the thrust vector comes
  from its plans instead, every period that one is in force (the chain's integrators stand
  still meanwhile), and the attitude loop above follows it; the chain flies only until the
  first plan and after a plan that did not converge has run out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from tpf_offboard.control.config import Recovery
from tpf_offboard.control.gains import chain_gains
from tpf_offboard.control.planner import Plan, PlanWorker, RecoveryPlanner
from tpf_offboard.core import state as S
from tpf_offboard.core.params import VehicleParams
from tpf_offboard.core.rotations import rotation_zyx_rows


class Mode(StrEnum):
    """The law in charge: the paper's (FOLLOW) or the recovery cascade (RECOVER)."""

    FOLLOW = "follow"  # the paper's law
    RECOVER = "recover"  # the recovery law


@dataclass(frozen=True)
class Switch:
    """One hand-over: controller time [s], the mode entered and why."""

    t_s: float
    to: Mode
    why: str


@dataclass(frozen=True)
class ChainErrors:
    """The transverse chains' errors against their references at one step (xi, zeta): position
    [about m], rate [about m/s] and acceleration [about m/s^2] (hypot of the two chains)."""

    position: float
    rate: float
    accel: float


class ForceJump:
    """How far a force estimate has departed from its slow mean [N]: the force trigger's
    measure (a push starts as a step of the estimated payload force; wind and the estimate's
    walk move it slowly). Pure: one :meth:`update` per control period.

    Parameters
    ----------
    mean_time_constant_s : float
        The slow mean's time constant [s] (a first-order low-pass).
    dt_s : float
        The control period [s].
    """

    def __init__(self, mean_time_constant_s: float, dt_s: float) -> None:
        self._gain = 1.0 - math.exp(-dt_s / mean_time_constant_s)
        self._mean: np.ndarray | None = None

    def reset(self) -> None:
        """Forget the mean: the next estimate starts it."""
        self._mean = None

    def update(self, force_n: np.ndarray) -> float:
        """Take this period's estimate and return its distance from the mean before it.

        Parameters
        ----------
        force_n : numpy.ndarray, shape (3,)
            The estimated force [N, world z-up].

        Returns
        -------
        float
            ``|force_n - mean|`` [N] (0 at the first estimate).
        """
        f = np.asarray(force_n, dtype=float)
        if self._mean is None:
            self._mean = f.copy()
        jump = float(np.linalg.norm(f - self._mean))
        self._mean += self._gain * (f - self._mean)
        return jump


class Supervisor:
    """The switching logic, pure: :meth:`follow_step` in FOLLOW, :meth:`recover_step` in
    RECOVER, each returning the :class:`Switch` to take or None.

    Parameters
    ----------
    cfg : Recovery
        The triggers, arming error [m] and re-entry thresholds.
    """

    def __init__(self, cfg: Recovery) -> None:
        self.cfg = cfg
        self.mode = Mode.FOLLOW
        self._ok_since_s: float | None = None
        #: the chain-error trigger is armed once the chains have converged (error below
        #: ``arm_error_m`` after the approach); before that only the tilt counts
        self.armed = False
        self.switches: list[Switch] = []

    def reset(self) -> None:
        """Back to FOLLOW, disarmed (a new hand-over)."""
        self.mode = Mode.FOLLOW
        self._ok_since_s = None
        self.armed = False

    def follow_step(self, t_s: float, tilt_rad: float, chain: ChainErrors,
                    approaching: bool = False, force_jump_n: float = 0.0) -> Switch | None:
        """In FOLLOW: leave it when the chain error, the tilt (the larger of now and a
        little ahead) or the payload force's jump is out of the envelope. While
        ``approaching`` (the shaped approach to the path is under way: the chains start from
        rest wherever the payload hangs, and their error may be large) nothing counts: the
        triggers arm once the chains have been within ``arm_error_m`` (a tilt trigger in the
        approach handed over 0.42 m off the path, where the 0.5 m cross-track failsafe then
        took the flight). A hand-back leaves them armed: the payload is on the path and slow
        then, and the short approach the paper's law re-plans from there is no take-off (a
        push that ended just after a hand-back was the paper's law's alone, 15.6 cm).

        Parameters
        ----------
        t_s : float
            Controller time [s].
        tilt_rad : float
            The larger of |roll| and |pitch| [rad] now and a little ahead.
        chain : ChainErrors
            The chains' errors against their references.
        approaching : bool
            Whether the shaped approach is under way.
        force_jump_n : float
            The estimated payload force's departure from its slow mean [N]
            (:class:`ForceJump`; 0 without an estimator).

        Returns
        -------
        Switch or None
            The switch to RECOVER, or None.
        """
        c = self.cfg
        if not c.enabled:
            return None
        if not approaching and chain.position < c.arm_error_m:
            self.armed = True
        why = None
        limit = c.trigger_error_m
        if self.armed and not chain.position <= limit:  # NaN leaves too
            why = f"chain error {chain.position * 100:.1f} cm > {limit * 100:.1f} cm"
        elif self.armed and tilt_rad > c.trigger_tilt_rad:
            why = (f"tilt {math.degrees(tilt_rad):.1f} deg > "
                   f"{math.degrees(c.trigger_tilt_rad):.1f} deg")
        elif self.armed and c.trigger_force_n is not None and force_jump_n > c.trigger_force_n:
            why = f"payload force jumped {force_jump_n:.2f} N > {c.trigger_force_n:g} N"
        if why is None:
            return None
        return self._switch(t_s, Mode.RECOVER, why)

    def refused(self, t_s: float, why: str) -> Switch | None:
        """The law refused at a finite state: recover instead (None if recovery is off).

        Parameters
        ----------
        t_s : float
            Controller time [s].
        why : str
            The law's refusal.

        Returns
        -------
        Switch or None
            The switch to RECOVER.
        """
        if not self.cfg.enabled:
            return None
        return self._switch(t_s, Mode.RECOVER, f"law refused: {why}")

    def recover_step(self, t_s: float, error_m: float, speed_m_s: float, tilt_rad: float,
                     chain: ChainErrors) -> Switch | None:
        """In RECOVER: back to FOLLOW once everything has been small for ``reentry_hold_s``.

        ``error_m`` is the payload's distance to the path [m], ``speed_m_s`` its
        speed [m/s], ``chain`` the law's chain errors at this state (against a reference that
        starts here: rate and acceleration as the law's model sees them).

        Parameters
        ----------
        t_s : float
            Controller time [s].
        error_m : float
            Distance of the payload to the path [m] (the paper's law re-plans from wherever
            along it the payload is).
        speed_m_s : float
            The payload's speed [m/s].
        tilt_rad : float
            The larger of |roll| and |pitch| [rad].
        chain : ChainErrors
            The law's chain errors at this state.

        Returns
        -------
        Switch or None
            The switch back to FOLLOW, or None.
        """
        c = self.cfg
        ok = (error_m < c.reentry_error_m and speed_m_s < c.reentry_speed_m_s
              and tilt_rad < c.reentry_tilt_rad and chain.rate < c.reentry_chain_rate_m_s
              and chain.accel < c.reentry_chain_accel_m_s2)
        if not ok:
            self._ok_since_s = None
            return None
        if self._ok_since_s is None:
            self._ok_since_s = t_s
        if t_s - self._ok_since_s < c.reentry_hold_s:
            return None
        return self._switch(t_s, Mode.FOLLOW,
                            f"payload {error_m * 100:.1f} cm from the path at "
                            f"{speed_m_s:.2f} m/s for {c.reentry_hold_s:g} s")

    def _switch(self, t_s: float, to: Mode, why: str) -> Switch:
        self.mode = to
        self._ok_since_s = None
        # armed again at a hand-back (see follow_step), disarmed for the recovery
        self.armed = to is Mode.FOLLOW
        sw = Switch(t_s, to, why)
        self.switches.append(sw)
        return sw


@dataclass(frozen=True)
class RecoveryCommand:
    """The recovery law's output: thrust [N], body FLU torque [N m], whether a limit acted."""

    thrust_n: float
    torque_nm: np.ndarray  # (3,) body FLU
    saturated: bool  # tilt clamp or torque limit acted


class RecoveryLaw:
    """The saturated cascade of the module doc; :meth:`start` at the hand-over, then
    :meth:`step` once per period.

    Parameters
    ----------
    params : VehicleParams
        The nominal vehicle.
    cfg : Recovery
        The cascade's poles, limits and observer bandwidth.
    dt_s : float
        The control period [s].
    planner : RecoveryPlanner, optional
        The receding-horizon planner that commands the thrust vector while the recovery lasts
        (``planner_throughout``; else until the payload is arrested, then the holding chain;
        :mod:`tpf_offboard.control.planner`); none: the chain throughout.
    """

    def __init__(self, params: VehicleParams, cfg: Recovery, dt_s: float,
                 planner: RecoveryPlanner | None = None) -> None:
        self.params = params
        self.cfg = cfg
        self.dt_s = dt_s
        #: runs the planner inline or on a thread (:meth:`plan_in_background`); None: no planner
        self.planner: PlanWorker | None = None if planner is None else PlanWorker(planner)
        #: control periods per plan (the planner re-plans every interval)
        self._plan_every = 1 if planner is None else max(1, round(planner.interval_s / dt_s))
        self._plan_step = 0
        #: the law's clock since :meth:`start` [s] (the plans' timeline)
        self._t_s = 0.0
        #: the thrust vector of the plan in force (world z-up [N]; None: the chain flies)
        self._plan_thrust_n: np.ndarray | None = None
        #: the plans' solve wall times since construction [s] (one per plan, for the log) and
        #: the plans not flown (not converged)
        self.plan_solve_s: list[float] = []
        self.plans_not_flown = 0
        self._J = np.asarray(params.inertia_kg_m2, dtype=float)
        #: the vehicle's own rate loop [N m s] (the torque per rad/s of rate error): the law's
        #: torque is what that loop applies for its rate setpoint, so that in rate mode the
        #: setpoint sent is the law's rate exactly
        self._rate_gain_nm_s = params.max_torque_nm * np.asarray(cfg.rate_p, dtype=float)
        wo = cfg.observer_rad_s
        self._l_obs = (2.0 * wo, wo * wo)
        #: chain gains: horizontal (integral, y, y', y'', y'''), vertical (integral, z, z')
        #: the horizontal chain's poles while it arrests the payload (as given) and once it
        #: holds it (never faster than the attitude loop, :func:`hold_poles`)
        self.arrest_poles = arrest_poles(params, cfg)
        self.hold_poles = hold_poles(params, cfg)
        self._kh_arrest = chain_gains(list(self.arrest_poles))
        self._kh_hold = chain_gains(list(self.hold_poles))
        self._kh = self._kh_arrest
        self.holding = False
        #: about how long the payload takes to stop [s] (the second-slowest horizontal pole:
        #: the slowest is the integrator's)
        self.stop_time_s = 1.0 / sorted(abs(p) for p in self.arrest_poles)[1]
        self._kv = chain_gains(cfg.vertical_poles)
        self.target_m = np.zeros(3)
        self.yaw_rad = 0.0
        self._int = np.zeros(3)
        #: the disturbance observer: the payload's velocity, and its acceleration that the
        #: cable does not explain (an external force / m_l, world z-up [m/s^2])
        self._v_hat = np.zeros(3)
        self.w_hat = np.zeros(3)
        self._started = False
        #: the thrust of the last command [N] (None: none yet), for the vehicle's acceleration
        self._thrust_prev_n: float | None = None

    def start(self, target_m: np.ndarray, yaw_rad: float, thrust_n: float | None = None) -> None:
        """Hold the payload at ``target_m`` (world z-up [m]) with heading ``yaw_rad``.

        Parameters
        ----------
        target_m : numpy.ndarray, shape (3,)
            The payload's hold position [m], world z-up (with a planner: where the chain holds
            it should the planner not converge; once arrested, it is held where it stopped).
        yaw_rad : float
            The heading [rad].
        thrust_n : float, optional
            The thrust [N] the vehicle has now (the planner's start); none: the weight of both
            bodies.
        """
        self.target_m = np.asarray(target_m, dtype=float).copy()
        self.yaw_rad = yaw_rad
        self._int[:] = 0.0
        self._started = False
        self._thrust_prev_n = thrust_n
        self._kh = self._kh_arrest
        self.holding = False
        self._plan_step = 0
        self._plan_thrust_n = None
        self._t_s = 0.0
        if self.planner is not None:
            self.planner.reset()

    def step(self, x18: np.ndarray, force_load_n: np.ndarray | None = None,
             force_vehicle_n: np.ndarray | None = None,
             planner_forces_n: np.ndarray | None = None) -> RecoveryCommand:
        """One period.

        Parameters
        ----------
        x18 : numpy.ndarray, shape (18,)
            The state (:mod:`tpf_offboard.core.state`, world z-up, body FLU).
        force_load_n : numpy.ndarray, shape (3,), optional
            An estimate of the external force on the payload (world z-up [N]) that starts the
            disturbance observer (none: it starts from zero).
        force_vehicle_n : numpy.ndarray, shape (3,), optional
            An estimate of the external force on the vehicle (world z-up [N]): the thrust
            cancels it, and the vehicle's acceleration for the velocity lead counts it (none:
            zero).
        planner_forces_n : numpy.ndarray, shape (6,), optional
            The external forces on the payload then the vehicle (world z-up [N]) that the
            planner takes (none: ``force_load_n`` or the observer's, and ``force_vehicle_n``).

        Returns
        -------
        RecoveryCommand
            Thrust [N] and body torque [N m], within the vehicle's limits.
        """
        p, c, dt = self.params, self.cfg, self.dt_s
        g, L = p.gravity_m_s2, p.cable_length_m
        ml, mq = p.payload_mass_kg, p.quad_mass_kg
        ez = np.array([0.0, 0.0, g])
        pl, vl = x18[S.LOAD_POS], x18[S.LOAD_VEL]
        pq, vq = x18[S.QUAD_POS], x18[S.QUAD_VEL]
        d = pq - pl
        dist = float(np.linalg.norm(d))
        n = d / dist if dist > 1e-6 else np.array([0.0, 0.0, 1.0])
        # the cable's pull on the payload per unit mass, quasi-static (the vertical balance)
        cable_acc = (g / max(float(n[2]), MIN_CABLE_COS)) * n - ez
        if not self._started:
            self._v_hat[:] = vl
            self.w_hat[:] = 0.0 if force_load_n is None else np.asarray(force_load_n) / ml
            self.w_hat[2] = 0.0
            self._started = True
        # horizontal, per axis: the flat output y (the payload) with y'' = cable + w and
        # y'''' = (g / L)(a - y''): a = y'' + (L / g) v, v from the pole-placed chain
        e = pl - self.target_m
        inc = dt * e
        inc[:2] *= self._integral_weight(math.hypot(e[0], e[1]), None,
                                         c.integral_band_horizontal_m)
        inc[2] *= self._integral_weight(abs(float(e[2])), abs(float(vl[2])),
                                        c.integral_band_vertical_m)
        self._int += inc
        if not self.holding and (self.planner is None or not c.planner_throughout) \
                and math.hypot(vl[0], vl[1]) < c.hold_speed_m_s and \
                math.hypot(self.w_hat[0], self.w_hat[1]) < c.hold_external_accel_m_s2:
            # arrested, the push over: hold on the calmer chain from here on
            self.holding = True
            self._kh = self._kh_hold
            if self.planner is not None and self._plan_thrust_n is not None:
                # the planner stopped the payload on the path where the push left it: hold
                # it there (the integrators start now)
                self.target_m = self.planner.planner.nearest_point(pl)
                e = pl - self.target_m
                self._int[:] = 0.0
                inc = dt * e
            self._plan_thrust_n = None
        kh, kv = self._kh, self._kv
        dz = max(float(d[2]), MIN_CABLE_COS * L)
        roll, pitch, yaw = (float(v) for v in x18[S.EULER])
        R = np.array(rotation_zyx_rows(roll, pitch, yaw))
        tension = ml * g / max(float(n[2]), MIN_CABLE_COS)
        f_vehicle = np.zeros(3) if force_vehicle_n is None else np.asarray(force_vehicle_n,
                                                                            dtype=float)
        if c.vehicle_velocity_lead_s > 0 and self._thrust_prev_n is not None:
            # the vehicle's acceleration now: its thrust along its body axis, the cable's pull
            a_now = (self._thrust_prev_n * R[:, 2] - tension * n + f_vehicle) / mq - ez
            vq = vq + c.vehicle_velocity_lead_s * a_now
        a_q = np.zeros(3)
        for i in (0, 1):
            acc = cable_acc[i] + self.w_hat[i]
            jerk = g * ((vq[i] - vl[i]) * dz - d[i] * (vq[2] - vl[2])) / (dz * dz)
            v4 = -(kh[0] * self._int[i] + kh[1] * e[i] + kh[2] * vl[i] + kh[3] * acc
                   + kh[4] * jerk)
            a_q[i] = acc + (L / g) * v4
        # vertical: the rigid cable moves the payload with the vehicle
        a_q[2] = -(kv[0] * self._int[2] + kv[1] * e[2] + kv[2] * vl[2])
        # the external force on the vehicle: the thrust cancels it
        f = mq * (a_q + ez) + tension * n - f_vehicle
        f[2] = max(float(f[2]), MIN_THRUST_FRACTION * mq * g)
        clamp_rad = c.max_tilt_rad
        if self.planner is not None and not self.holding:
            if planner_forces_n is not None:
                fl_plan = np.asarray(planner_forces_n[:3], dtype=float)
                fq_plan = np.asarray(planner_forces_n[3:6], dtype=float)
            else:
                fl_plan = (np.asarray(force_load_n, dtype=float) if force_load_n is not None
                           else ml * self.w_hat)
                fq_plan = f_vehicle
            self._replan(x18, R, fl_plan, fq_plan)
            flew = self._plan_thrust_n is not None
            self._plan_thrust_n = self.planner.thrust_at(self._t_s)
            if flew and self._plan_thrust_n is None:
                # the plan ran out (a late planner): the chain holds the payload where it is,
                # from the next period on, its integrators from zero
                self.target_m = self.planner.planner.nearest_point(pl)
                self._int[:] = 0.0
            if self._plan_thrust_n is not None:
                # the plan flies: the chain's integrators stand still meanwhile
                f = self._plan_thrust_n.copy()
                f[2] = max(float(f[2]), MIN_THRUST_FRACTION * mq * g)
                self._int -= inc
                inc = np.zeros(3)
                clamp_rad = c.planner_max_tilt_rad
        saturated = False
        horiz = math.hypot(f[0], f[1])
        if self.holding and c.hold_max_tilt_rad is not None:
            clamp_rad = min(clamp_rad, c.hold_max_tilt_rad)
        max_h = f[2] * math.tan(clamp_rad)
        if horiz > max_h:
            f[:2] *= max_h / horiz
            saturated = True
            self._int[:2] -= inc[:2]  # anti-windup: no integration while clamped
        if c.observer_rad_s > 0:
            # explicit Euler over the period (the observer's poles well below 1 / dt)
            l1, l2 = self._l_obs
            innov = vl - self._v_hat
            self._v_hat += dt * (cable_acc + self.w_hat + l1 * innov)
            self.w_hat += dt * l2 * innov
            # vertically the rigid cable ties the payload to the vehicle: nothing to observe
            # there (the vehicle's own acceleration would feed back)
            self._v_hat[2] = vl[2]
            self.w_hat[2] = 0.0
        b3 = f / float(np.linalg.norm(f))
        c1 = np.array([math.cos(self.yaw_rad), math.sin(self.yaw_rad), 0.0])
        b2 = np.cross(b3, c1)
        b2 /= float(np.linalg.norm(b2))
        Rd = np.column_stack((np.cross(b2, b3), b2, b3))
        m = Rd.T @ R - R.T @ Rd
        e_r = 0.5 * np.array([m[2, 1], m[0, 2], m[1, 0]])
        w = np.asarray(x18[S.RATE], dtype=float)
        # attitude error -> bounded body rate -> torque (the angle loop cannot ask for more
        # rate than the torque can stop: no bang-bang limit cycle at the torque limit)
        w_des = np.clip(-c.attitude_gain_1_s * e_r, -c.max_rate_rad_s, c.max_rate_rad_s)
        tau = self._rate_gain_nm_s * (w_des - w) + np.cross(w, self._J * w)
        tmax = p.max_torque_nm
        torque = np.clip(tau, -tmax, tmax)
        saturated = saturated or bool(np.any(torque != tau))
        thrust = float(np.clip(f @ R[:, 2], 0.0, p.max_thrust_n))
        self._thrust_prev_n = thrust
        self._t_s += dt
        return RecoveryCommand(thrust, torque, saturated)

    def _replan(self, x18: np.ndarray, R: np.ndarray, force_load_n: np.ndarray,
                force_vehicle_n: np.ndarray) -> None:
        """Take a plan the planner's thread finished, and every planner interval ask for one
        from this state with these external forces (world z-up [N]). A plan that does not
        converge is not flown: the last one flies on its timeline, then the chain."""
        assert self.planner is not None
        done = self.planner.poll()
        if done is not None:
            self._count(done)
        if self._plan_step % self._plan_every == 0:
            p = self.params
            thrust = (p.hover_thrust_n if self._thrust_prev_n is None else self._thrust_prev_n)
            plan = self.planner.request(self._t_s, x18, thrust * R[:, 2], force_load_n,
                                        force_vehicle_n)
            if plan is not None:
                self._count(plan)
        self._plan_step += 1

    @property
    def plans(self) -> int:
        """Plans made since construction (flown or not)."""
        return len(self.plan_solve_s)

    def _count(self, plan: Plan) -> None:
        self.plans_not_flown += not plan.flown
        self.plan_solve_s.append(plan.solve_s)

    def plan_in_background(self, on: bool) -> None:
        """Plan on a worker thread (real time: a plan's tens of milliseconds must not stall the
        control loop) or inline (lockstep, offline: the default).

        Parameters
        ----------
        on : bool
            True: on the thread.
        """
        if self.planner is not None:
            self.planner.set_background(on)

    def drop_planner(self) -> None:
        """Fly the chain alone from now on (real time with ``planner_realtime`` off)."""
        self.close()
        self.planner = None

    def prepare(self) -> None:
        """Build the planner's solver now (about 0.7 s; blocking) rather than at the first
        recovery."""
        if self.planner is not None:
            self.planner.planner.prepare()

    def close(self) -> None:
        """Stop the planner's thread, if any."""
        if self.planner is not None:
            self.planner.close()

    def _integral_weight(self, error_m: float, speed_m_s: float | None,
                         band_m: float | None) -> float:
        """How much of this period's error an integrator takes (0..1): all of it within
        ``band_m`` [m] of the target (or with no band); outside it nothing while the payload is
        being arrested (the arrest's decimetres, integrated while the observer carried the push,
        wound the integrators up, and they unwound at the holding chain's slowest pole after
        it). With ``speed_m_s`` given [m/s], once the payload is held and slower than
        ``hold_speed_m_s`` along that axis, the band's worth of the error: a steady error that a
        model error leaves outside the band is still removed (vertically the law has no
        observer; a payload 30 % heavier than the mission's hangs 3.5 cm low on its PID alone).
        Horizontally the observer takes a steady error, and the integrator's rest is zero."""
        if band_m is None or error_m < band_m:
            return 1.0
        if speed_m_s is not None and self.holding and speed_m_s < self.cfg.hold_speed_m_s:
            return band_m / error_m
        return 0.0


def arrest_poles(params: VehicleParams, cfg: Recovery) -> tuple[float, ...]:
    """The recovery law's horizontal chain poles [1/s] while it arrests the payload:
    ``cfg.horizontal_pole_factors`` times the pendulum's frequency sqrt(g / L).

    Parameters
    ----------
    params : VehicleParams
        The vehicle (gravity [m/s^2], cable length [m]).
    cfg : Recovery
        The factors.

    Returns
    -------
    tuple of float
        The five poles [1/s] (integrator, y, y', y'', y''').
    """
    pendulum = math.sqrt(params.gravity_m_s2 / params.cable_length_m)
    return tuple(pendulum * f for f in cfg.horizontal_pole_factors)


def hold_poles(params: VehicleParams, cfg: Recovery) -> tuple[float, ...]:
    """The recovery law's horizontal chain poles [1/s] once it holds the payload: the arrest's
    (:func:`arrest_poles`), scaled down where their sum would exceed
    ``cfg.max_velocity_gain_ratio`` times the attitude loop's gain.

    Parameters
    ----------
    params : VehicleParams
        The vehicle (gravity [m/s^2], cable length [m]).
    cfg : Recovery
        The factors, the attitude gain [1/s] and the ratio (None: no scaling).

    Returns
    -------
    tuple of float
        The five poles [1/s] (integrator, y, y', y'', y''').
    """
    poles = arrest_poles(params, cfg)
    if cfg.max_velocity_gain_ratio is None:
        return poles
    limit = cfg.max_velocity_gain_ratio * cfg.attitude_gain_1_s
    total = sum(abs(p) for p in poles)
    return poles if total <= limit else tuple(p * limit / total for p in poles)


#: the cable counts at most this far from the vertical (cosine) in the recovery law's model
MIN_CABLE_COS = 0.2
#: the recovery law's vertical thrust is at least this fraction of the vehicle's weight
MIN_THRUST_FRACTION = 0.1
