"""The recovery's planner: a receding-horizon optimal control of the thrust vector that brings
a pushed payload back to the path and stops it there (docs/control-in-the-large.md, section 21).

The recovery law's chain (:mod:`tpf_offboard.control.recovery`) models the payload per axis
with a quasi-static cable, off by about two at the 40 deg swings of a hard push, and holds it
at a fixed point. This planner instead predicts with the rigid cable
(:func:`tpf_offboard.dynamics.models.point_mass_rhs`: the vehicle a point mass pushed by its
thrust vector, the tension from the cable's constraint) and the estimated external forces, and
lets the payload's point on the path move (a progress variable ``s`` along the path's
parameter, contouring): a push along the path may carry the payload along it; only its
distance from the path costs much.

Over ``planner_horizon_s`` in intervals of ``planner_interval_s`` (direct multiple shooting, the
project's RK4, one step per interval; IPOPT) it minimises, per second,

* ``w_c |x_l - sigma(s)|^2``: the payload's distance from its point on the path,
* ``w_v |v_l - sigma'(s) s'|^2``: its velocity against the path's tangent at the progress,
* ``w_s s'^2``: the progress rate (the payload comes to a stop on the path),
* ``w_u |f_k - f_(k-1)|^2 / dt``: the thrust vector's changes,

subject to the thrust vector's tilt below ``planner_max_tilt_rad``, its size below the
vehicle's thrust, its vertical part above a tenth of the vehicle's weight, and the cable's
tension above ``planner_min_tension_fraction`` of the payload's weight (the model's cable is
rigid: unbounded, a plan would push the payload with it). The attitude loop
under the planner turns the vehicle's thrust towards the command in about
``1 / attitude_gain_1_s``: the model's thrust vector follows the command with that lag.

No clock, no I/O; the solver is built once (:meth:`RecoveryPlanner.prepare`). A plan takes
tens of milliseconds (about 40 ms on a 2-core 2.x GHz machine, IPOPT's iterations): in lockstep
and offline the recovery law waits for it (:class:`PlanWorker`, inline); in real time the
runner drops the planner (the chain flies the recovery) unless ``planner_realtime``, which runs
it on a worker thread (casadi lets go of the GIL while IPOPT runs), the law flying each plan's
thrust vectors on its timeline from the moment it is ready, the chain until the first.
"""

from __future__ import annotations

import contextlib
import math
import os
import threading
import time
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass

import casadi as ca
import numpy as np

from tpf_offboard.control.config import Recovery
from tpf_offboard.core import state as S
from tpf_offboard.core.params import VehicleParams
from tpf_offboard.dynamics.integrate import rk4_step
from tpf_offboard.dynamics.models import point_mass_rhs, point_mass_tension
from tpf_offboard.paths.geometry import Path, PathDistance

#: the planner's state: payload and vehicle positions and velocities (the plant's first 12),
#: the thrust vector the vehicle has [N] and the progress along the path's parameter
N_STATE = 16
THRUST = slice(12, 15)
PROGRESS = 15
#: its input: the commanded thrust vector [N] and the progress rate [1/s of the parameter]
N_CONTROL = 4
#: the vertical thrust is at least this fraction of the vehicle's weight
MIN_THRUST_FRACTION = 0.1
#: Newton steps that refine the nearest sample's parameter (quadratic from a sample's spacing)
PROJECTION_NEWTON_STEPS = 3
#: IPOPT's return statuses whose plan is flown
FLOWN_STATUSES = frozenset({"Solve_Succeeded", "Solved_To_Acceptable_Level"})


@dataclass(frozen=True)
class Plan:
    """One plan: the thrust vectors to command over its intervals (world z-up [N]), the time of
    the state it starts from (the recovery law's clock [s]), the payload's parameter on the path
    there, IPOPT's status and iterations, whether it is flown (converged and finite), and the
    solve's wall time [s] (for the log: in real time a plan flies from when it is ready, so
    this is how far it lags its start state; in lockstep the plant waits for it)."""

    thrust_sequence_n: np.ndarray  # (n, 3)
    t_s: float
    progress: float
    status: str
    iterations: int
    flown: bool
    solve_s: float = 0.0

    @property
    def thrust_n(self) -> np.ndarray:
        """The first interval's thrust vector [N], world z-up (shape (3,))."""
        return self.thrust_sequence_n[0]


class RecoveryPlanner:
    """The receding-horizon planner of the module doc.

    Parameters
    ----------
    params : VehicleParams
        The nominal vehicle (masses, cable length, thrust limit).
    path : Path
        The path (its ``sigma``: the parameter's points).
    cfg : Recovery
        The horizon, interval, tilt bound, weights, iteration limit and the attitude gain
        (the thrust vector's lag).
    """

    def __init__(self, params: VehicleParams, path: Path, cfg: Recovery) -> None:
        self.params = params
        self.path = path
        self.cfg = cfg
        self.interval_s = cfg.planner_interval_s
        self.n = max(1, round(cfg.planner_horizon_s / cfg.planner_interval_s))
        self._distance = PathDistance(path)
        self._refine = _progress_refine(path)
        #: the same for :meth:`nearest_point`, which the recovery law calls on its own thread
        #: while a plan may be running on the planner's (one Function each, no shared memory)
        self._refine_caller = _progress_refine(path)
        self._step = _interval_step(params, cfg.attitude_gain_1_s, self.interval_s)
        #: the NLP and its bounds, built by :meth:`prepare` (0.7 s: not at construction)
        self._nlp: tuple[ca.Function, list[float], list[float], np.ndarray, np.ndarray] | None \
            = None
        self._guess: np.ndarray | None = None
        self._lam_g: np.ndarray | None = None
        self._lam_x: np.ndarray | None = None

    def prepare(self) -> None:
        """Build the solver now rather than at the first plan (blocking: about 0.7 s)."""
        if self._nlp is None:
            self._nlp = self._build()

    def reset(self) -> None:
        """Forget the last plan (a new recovery: the next plan starts cold)."""
        self._guess = self._lam_g = self._lam_x = None

    def nearest_point(self, point_m: np.ndarray) -> np.ndarray:
        """The path's point nearest to ``point_m`` (world z-up [m]).

        Parameters
        ----------
        point_m : numpy.ndarray, shape (3,)
            A point [m], world z-up.

        Returns
        -------
        numpy.ndarray, shape (3,)
            sigma at the nearest parameter [m].
        """
        # the global search (the windowed one keeps state, which the planner's thread uses)
        p = np.asarray(point_m, dtype=float)
        lam0 = self._distance.global_nearest_lam(p)
        lam = float(np.asarray(self._refine_caller(p, lam0)).ravel()[0])
        if not math.isfinite(lam):
            lam = lam0
        return np.asarray(self.path.sigma(lam), dtype=float).ravel()

    def plan(self, x18: np.ndarray, thrust_now_n: np.ndarray, force_load_n: np.ndarray,
             force_vehicle_n: np.ndarray, t_s: float = 0.0, shift: int = 1) -> Plan:
        """Plan from the state ``x18`` (warm: from the last plan, ``shift`` intervals on).

        Parameters
        ----------
        x18 : numpy.ndarray, shape (18,)
            The state (:mod:`tpf_offboard.core.state`, world z-up).
        thrust_now_n : numpy.ndarray, shape (3,)
            The vehicle's thrust vector now [N], world z-up (the last thrust along the body
            axis).
        force_load_n, force_vehicle_n : numpy.ndarray, shape (3,)
            The estimated external forces on the payload and on the vehicle [N], world z-up,
            taken as constant over the horizon.
        t_s : float
            The time of the state [s] (the caller's clock; stamped on the plan).
        shift : int
            Intervals from the last plan's start to this one's (its warm start is shifted by as
            many).

        Returns
        -------
        Plan
            The thrust vectors over the horizon and the solver's outcome.
        """
        self.prepare()
        assert self._nlp is not None
        solver, lbg, ubg, lbx, ubx = self._nlp
        n = self.n
        lam0 = self._nearest_progress(np.asarray(x18[S.LOAD_POS], dtype=float))
        x0 = np.concatenate([np.asarray(x18[:12], dtype=float),
                             np.asarray(thrust_now_n, dtype=float), [lam0]])
        fl = np.asarray(force_load_n, dtype=float)
        fq = np.asarray(force_vehicle_n, dtype=float)
        w0 = self._initial_guess(x0, fl, fq, shift)
        p = np.concatenate([x0, fl, fq])
        kw: dict[str, np.ndarray] = {}
        if self._lam_g is not None and self._lam_x is not None:
            kw = {"lam_g0": self._lam_g, "lam_x0": self._lam_x}
        started_s = time.perf_counter()
        r = solver(x0=w0, p=p, lbg=lbg, ubg=ubg, lbx=lbx, ubx=ubx, **kw)
        solve_s = time.perf_counter() - started_s
        stats = solver.stats()
        status = str(stats.get("return_status", "unknown"))
        w = np.asarray(r["x"], dtype=float).ravel()
        U = w[N_STATE * (n + 1):].reshape(N_CONTROL, n, order="F")
        flown = status in FLOWN_STATUSES and bool(np.all(np.isfinite(w)))
        if flown:
            self._guess = w
            self._lam_g = np.asarray(r["lam_g"], dtype=float).ravel()
            self._lam_x = np.asarray(r["lam_x"], dtype=float).ravel()
        else:
            self.reset()
        return Plan(thrust_sequence_n=U[0:3].T.copy(), t_s=t_s, progress=lam0, status=status,
                    iterations=int(stats.get("iter_count", 0)), flown=flown, solve_s=solve_s)

    def _nearest_progress(self, point: np.ndarray) -> float:
        """The parameter of the path's point nearest to ``point``: the nearest sample, refined
        by Newton's method on ``(sigma - p) . sigma' = 0``."""
        lam = self._distance.nearest_lam(point)
        out = float(np.asarray(self._refine(point, lam)).ravel()[0])
        return out if math.isfinite(out) else lam

    def _initial_guess(self, x0: np.ndarray, fl: np.ndarray, fq: np.ndarray,
                       shift: int) -> np.ndarray:
        """The last plan shifted by ``shift`` intervals (its first node the state now; the last
        node and input repeated), or, cold, the model rolled out holding the thrust vector of
        now with the payload's point still."""
        n = self.n
        nx = N_STATE * (n + 1)
        if self._guess is not None and shift <= n:
            X = self._guess[:nx].reshape(N_STATE, n + 1, order="F")
            U = self._guess[nx:].reshape(N_CONTROL, n, order="F")
            X = np.column_stack([X[:, shift:]] + [X[:, -1:]] * shift)
            U = np.column_stack([U[:, shift:]] + [U[:, -1:]] * shift)
            X[:, 0] = x0
        else:
            U = np.tile(np.r_[x0[THRUST], 0.0][:, None], (1, n))
            X = np.zeros((N_STATE, n + 1))
            X[:, 0] = x0
            for k in range(n):
                X[:, k + 1] = np.asarray(self._step(X[:, k], U[:, k], fl, fq)).ravel()
        return np.concatenate([X.ravel(order="F"), U.ravel(order="F")])

    def _build(self) -> tuple[ca.Function, list[float], list[float], np.ndarray, np.ndarray]:
        """The NLP and its bounds (built once)."""
        c, p, n, dt = self.cfg, self.params, self.n, self.interval_s
        X = ca.SX.sym("X", N_STATE, n + 1)
        U = ca.SX.sym("U", N_CONTROL, n)
        P = ca.SX.sym("P", N_STATE + 6)
        x0, fl, fq = P[:N_STATE], P[N_STATE:N_STATE + 3], P[N_STATE + 3:]
        lam = ca.SX.sym("lam")
        sigma = ca.Function("sigma", [lam], [self.path.sigma(lam)])
        tangent = ca.Function("tangent", [lam], [ca.jacobian(self.path.sigma(lam), lam)])
        tan2 = math.tan(c.planner_max_tilt_rad) ** 2
        g: list[ca.SX] = [X[:, 0] - x0]
        lbg: list[float] = [0.0] * N_STATE
        ubg: list[float] = [0.0] * N_STATE
        cost = ca.SX(0)
        f_prev = x0[THRUST]
        for k in range(n):
            g.append(X[:, k + 1] - self._step(X[:, k], U[:, k], fl, fq))
            lbg += [0.0] * N_STATE
            ubg += [0.0] * N_STATE
            f = U[0:3, k]
            # the tilt cone |f_h| <= tan(tilt) f_z (with f_z > 0 from the bounds) and the size
            g.append(tan2 * f[2] ** 2 - f[0] ** 2 - f[1] ** 2)
            lbg.append(0.0)
            ubg.append(math.inf)
            g.append(ca.sumsqr(f))
            lbg.append(0.0)
            ubg.append(p.max_thrust_n ** 2)
            rate = U[3, k]
            xk = X[:, k + 1]
            # the cable stays taut (the model's tension is the constraint's: negative, it
            # would push the payload, which no cable does)
            g.append(point_mass_tension(xk[:12], xk[THRUST], p, fl, fq))
            lbg.append(c.planner_min_tension_fraction * p.hover_tension_n)
            ubg.append(math.inf)
            cost += dt * (c.planner_cross_weight * ca.sumsqr(xk[S.LOAD_POS] - sigma(xk[PROGRESS]))
                          + c.planner_velocity_weight
                          * ca.sumsqr(xk[S.LOAD_VEL] - tangent(xk[PROGRESS]) * rate)
                          + c.planner_progress_weight * rate ** 2)
            cost += c.planner_smooth_weight * ca.sumsqr(f - f_prev) / dt
            f_prev = f
        w = ca.vertcat(ca.vec(X), ca.vec(U))
        nlp = {"x": w, "f": cost, "g": ca.vertcat(*g), "p": P}
        opts: dict[str, bool | int | float | str] = {
            "print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes",
            "ipopt.max_iter": c.planner_max_iter, "ipopt.tol": 1e-6,
            "ipopt.warm_start_init_point": "yes"}
        solver = ca.nlpsol("recovery_planner", "ipopt", nlp, opts)
        lbx = np.full(w.shape[0], -math.inf)
        ubx = np.full(w.shape[0], math.inf)
        nx = N_STATE * (n + 1)
        lbx[nx + 2: nx + N_CONTROL * n: N_CONTROL] = MIN_THRUST_FRACTION * p.quad_mass_kg \
            * p.gravity_m_s2
        return solver, lbg, ubg, lbx, ubx


def _interval_step(params: VehicleParams, attitude_gain_1_s: float,
                   interval_s: float) -> ca.Function:
    """``(x[16], u[4], f_load[3], f_vehicle[3]) -> x[16]`` one interval later: the point-mass
    rigid model, the thrust vector lagging the command by ``1 / attitude_gain_1_s``, the
    progress at the commanded rate; one RK4 step."""
    x = ca.SX.sym("x", N_STATE)
    u = ca.SX.sym("u", N_CONTROL)
    fl = ca.SX.sym("f_load", 3)
    fq = ca.SX.sym("f_vehicle", 3)

    def rhs(z: ca.SX) -> ca.SX:
        thrust = z[THRUST]
        return ca.vertcat(point_mass_rhs(z[:12], thrust, params, fl, fq),
                          attitude_gain_1_s * (u[0:3] - thrust), u[3])

    x1, _k1 = rk4_step(rhs, x, interval_s)
    return ca.Function("planner_step", [x, u, fl, fq], [x1], {"cse": True})


def _progress_refine(path: Path) -> ca.Function:
    """``(p[3], lam0) -> lam``: Newton's method on ``(sigma(lam) - p) . sigma'(lam) = 0``."""
    p = ca.SX.sym("p", 3)
    lam0 = ca.SX.sym("lam0")
    lam = ca.SX.sym("lam")
    sig = path.sigma(lam)
    d1 = ca.jacobian(sig, lam)
    r = ca.dot(sig - p, d1)
    dr = ca.jacobian(r, lam)
    newton = ca.Function("newton", [p, lam], [lam - r / dr])
    out = lam0
    for _ in range(PROJECTION_NEWTON_STEPS):
        out = newton(p, out)
    return ca.Function("progress_refine", [p, lam0], [out], {"cse": True})


class PlanWorker:
    """Runs :class:`RecoveryPlanner` for the recovery law: inline (the default: lockstep,
    offline) or on one worker thread (:meth:`set_background`: real time, where a plan's tens of
    milliseconds must not stall the control loop).

    Each period the law calls :meth:`poll` (a plan finished on the thread since), on its
    re-planning ticks :meth:`request`, then :meth:`thrust_at` for the thrust vector of the
    newest flown plan at this moment of its timeline (None: none, or past its horizon).

    Parameters
    ----------
    planner : RecoveryPlanner
        The planner (one thread at a time uses it).
    """

    def __init__(self, planner: RecoveryPlanner) -> None:
        self.planner = planner
        self.interval_s = planner.interval_s
        #: how long after its start state a plan flies [s] (``planner_max_age_s``)
        self.max_age_s = planner.cfg.planner_max_age_s
        self._executor: ThreadPoolExecutor | None = None
        self._future: Future[tuple[int, Plan]] | None = None
        self._latest: Plan | None = None
        #: plans of an earlier recovery (a thread's result after :meth:`reset`) are dropped
        self._generation = 0
        self._cold = True
        self._last_start_s: float | None = None

    @property
    def background(self) -> bool:
        """Whether plans run on the worker thread."""
        return self._executor is not None

    def set_background(self, on: bool) -> None:
        """Plan on a worker thread (``on``) or inline.

        Parameters
        ----------
        on : bool
            True: on the thread (real time); False: inline (lockstep, offline).
        """
        if on and self._executor is None:
            self._executor = ThreadPoolExecutor(max_workers=1,
                                                thread_name_prefix="recovery-planner",
                                                initializer=_below_the_loop)
        elif not on and self._executor is not None:
            self.close()

    def close(self) -> None:
        """Stop the worker thread (a plan under way finishes on it; its result is dropped)."""
        if self._executor is not None:
            self._executor.shutdown(wait=False, cancel_futures=True)
            self._executor = None
        self._future = None

    def reset(self) -> None:
        """A new recovery: no plan in force, the next starts cold."""
        self._generation += 1
        self._latest = None
        self._cold = True
        self._last_start_s = None

    def poll(self) -> Plan | None:
        """The plan the thread finished since the last call (None: none, or still running).

        Returns
        -------
        Plan or None
            The finished plan (flown or not), for the caller's counts.
        """
        f = self._future
        if f is None or not f.done():
            return None
        self._future = None
        generation, plan = f.result()
        if generation != self._generation:
            return None
        if plan.flown:
            self._latest = plan
        return plan

    def request(self, t_s: float, x18: np.ndarray, thrust_now_n: np.ndarray,
                force_load_n: np.ndarray, force_vehicle_n: np.ndarray) -> Plan | None:
        """Plan from this state: now (inline), or on the thread if it is free.

        Parameters
        ----------
        t_s : float
            The caller's time of the state [s].
        x18, thrust_now_n, force_load_n, force_vehicle_n
            As :meth:`RecoveryPlanner.plan`.

        Returns
        -------
        Plan or None
            Inline: the plan. On the thread: None (:meth:`poll` brings it).
        """
        if self.background and self._future is not None:
            return None  # the last one is still running
        shift = (1 if self._last_start_s is None
                 else max(1, round((t_s - self._last_start_s) / self.interval_s)))
        cold = self._cold
        self._cold = False
        self._last_start_s = t_s
        args = (np.array(x18, dtype=float), np.array(thrust_now_n, dtype=float),
                np.array(force_load_n, dtype=float), np.array(force_vehicle_n, dtype=float))
        if self._executor is None:
            plan = self._solve(self._generation, cold, t_s, shift, *args)[1]
            if plan.flown:
                self._latest = plan
            return plan
        self._future = self._executor.submit(self._solve, self._generation, cold, t_s, shift,
                                             *args)
        return None

    def _solve(self, generation: int, cold: bool, t_s: float, shift: int, x18: np.ndarray,
               thrust_now_n: np.ndarray, force_load_n: np.ndarray,
               force_vehicle_n: np.ndarray) -> tuple[int, Plan]:
        if cold:
            self.planner.reset()
        return generation, self.planner.plan(x18, thrust_now_n, force_load_n, force_vehicle_n,
                                             t_s, shift)

    def thrust_at(self, t_s: float) -> np.ndarray | None:
        """The newest flown plan's thrust vector at ``t_s`` on its timeline (world z-up [N]).

        Parameters
        ----------
        t_s : float
            The caller's time [s].

        Returns
        -------
        numpy.ndarray of shape (3,), or None
            None: no plan in force, or ``t_s`` past its horizon or its ``max_age_s``.
        """
        plan = self._latest
        if plan is None or t_s - plan.t_s > self.max_age_s:
            return None
        k = math.floor((t_s - plan.t_s) / self.interval_s + TIMELINE_SLACK)
        if k < 0 or k >= len(plan.thrust_sequence_n):
            return None
        return np.asarray(plan.thrust_sequence_n[k], dtype=float).copy()


def _below_the_loop() -> None:
    """Run the calling thread (the planner's) :data:`PLANNER_NICE_INCREMENT` below the
    process's priority, so that the control loop and the plant never wait on a plan (Linux,
    where the nice value is a thread's own; elsewhere the thread keeps the process's)."""
    prio = getattr(os, "PRIO_PROCESS", None)
    if prio is None or not hasattr(threading, "get_native_id"):
        return
    tid = threading.get_native_id()
    with contextlib.suppress(OSError):
        os.setpriority(prio, tid, os.getpriority(prio, tid) + PLANNER_NICE_INCREMENT)


#: how far below the control loop the planner's thread runs (nice levels): the loop's periods
#: come first, the plans take the CPU left (in the test suite's real-time tier, at nice -15
#: beside two workers' flights and a CPU hog, one flight in about ten ended in the cross-track
#: failsafe with the planner's thread at the loop's priority)
PLANNER_NICE_INCREMENT = 5

#: a fraction of an interval the plan's timeline is read early by (the caller's clock is a sum
#: of control periods, whose rounding must not put a plan's own start in the interval before)
TIMELINE_SLACK = 1e-6
