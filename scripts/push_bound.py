"""The least peak cross-track error an optimiser finds for a clairvoyant controller of the
vehicle under a push on the payload: what the suite's push rows could reach at best
(docs/control-in-the-large.md sections 14 and 20).

    python scripts/push_bound.py missions/circle.yaml --at 3.92 --push 0.5,0,0
    python scripts/push_bound.py missions/sine.yaml --at 21.1 --push 0.5,0,0 --max-tilt-deg 35
    python scripts/push_bound.py missions/sine.yaml --at 21.67 --horizon 1.5 --react-after 0.06

The payload starts on the path at the curve parameter ``--at`` [m] (the bundled paths' parameter
is their along coordinate), moving along it at the mission's speed, with the vehicle where the
hanging payload's steady motion puts it; a constant force acts on the payload for
``--duration`` seconds. Over the horizon an optimiser (casadi + IPOPT, direct multiple shooting)
chooses the vehicle's thrust vector to make the largest distance from the payload to the path as
small as it can be. The model is the project's rigid-cable model
(:func:`tpf_offboard.dynamics.models.build_model_functions`, taut), integrated by the project's
RK4, with the vehicle's own limits: thrust within ``[0, max_thrust_n]``, torque within
``max_torque_nm`` per axis, tilt within ``--max-tilt-deg``, the cable's tension at least
``--min-tension`` (0: a cable pulls only), optionally body rates within ``--max-rate`` and
thrust above ``--min-thrust``. The optimiser knows the push beforehand (when it starts, how
strong it is, when it ends) and has no sensor noise, estimator, link delay, rate loop or motor
lag, which every real controller has; ``--react-after`` takes the first of those back: the
optimiser learns of the push that late (in whole 0.02 s intervals), holding the steady motion's
input until then, as a controller whose detector needs that long would (section 23 of
docs/control-in-the-large.md). The problem is not convex
and IPOPT returns a local optimum: the figure is a peak that a clairvoyant controller reaches,
and an estimate (not a proof) of the least any controller could; a controller doing better than
it is unlikely, not impossible. A run whose IPOPT does not converge reports no figure (exit 1).
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass

import casadi as ca
import numpy as np

from tpf_offboard.core import state as S
from tpf_offboard.dynamics.integrate import rk4_step
from tpf_offboard.dynamics.models import build_model_functions
from tpf_offboard.mission.schema import Mission, MissionError, load_mission
from tpf_offboard.paths.geometry import PathDistance

#: the optimiser's control interval [s] and RK4 sub-steps per interval
INTERVAL_S = 0.02
SUBSTEPS = 2
#: IPOPT's default iteration limit here
MAX_ITER = 3000


def _vec(text: str) -> np.ndarray:
    parts = [float(p) for p in text.split(",")]
    if len(parts) != 3:
        raise argparse.ArgumentTypeError(f"expected three comma-separated numbers, got {text!r}")
    return np.array(parts)


def steady_motion(m: Mission) -> ca.Function:
    """The steady motion along the path as a function of the curve parameter: the payload on
    the path moving at the mission's speed, the vehicle where the taut cable of that motion
    puts it, and the thrust that keeps it so.

    Parameters
    ----------
    m : Mission
        The mission (its path, vehicle and speed).

    Returns
    -------
    casadi.Function
        ``lam [m] -> (x[12], thrust_n[3])``: vehicle position, vehicle velocity, payload
        position, payload velocity [m, m/s], and the thrust vector [N], world z-up.
    """
    v = m.vehicle
    lam = ca.SX.sym("lam")
    rate = float(m.reference.speed)  # d lam / dt: the along coordinate is lam on these paths
    g = ca.DM([0.0, 0.0, v.gravity_m_s2])
    pl = m.path.sigma(lam)
    al = ca.jacobian(ca.jacobian(pl, lam), lam) * rate**2
    # the cable is along the payload's acceleration plus gravity; the vehicle's position is
    # then a function of lam alone, and so are its velocity and acceleration
    pq = pl + v.cable_length_m * (al + g) / ca.norm_2(al + g)
    vq = ca.jacobian(pq, lam) * rate
    aq = ca.jacobian(ca.jacobian(pq, lam), lam) * rate**2
    vl = ca.jacobian(pl, lam) * rate
    thrust = v.quad_mass_kg * (aq + g) + v.payload_mass_kg * (al + g)
    return ca.Function("steady", [lam], [ca.vertcat(pq, vq, pl, vl), thrust], {"cse": True})


@dataclass(frozen=True)
class Problem:
    """The discretised push: the mission, its steady motion, the step over one control
    interval, the horizon."""

    mission: Mission
    steady: ca.Function  # :func:`steady_motion`
    step: ca.Function  # (x[18], u[4], push[3]) -> x[18] after INTERVAL_S
    n: int  # intervals over the horizon
    tension: ca.Function  # (x[18], u[4], push[3]) -> the rigid cable's tension [N]

    def steady_at(self, at_m: float) -> tuple[np.ndarray, np.ndarray]:
        """The plant state (18,) and input (4,) of the steady motion at ``at_m`` [m]: the
        attitude that points the thrust along the steady thrust at the mission's heading, body
        rates zero (the steady motion's are below 0.02 rad/s on the bundled missions)."""
        x12, f0 = (np.asarray(a).ravel() for a in self.steady(at_m))
        yaw = float(self.mission.reference.heading_rad)
        fy = np.array([[math.cos(yaw), math.sin(yaw), 0.0], [-math.sin(yaw), math.cos(yaw), 0.0],
                       [0.0, 0.0, 1.0]]) @ (f0 / np.linalg.norm(f0))
        x = np.zeros(S.N_PLANT)
        x[S.QUAD_POS], x[S.QUAD_VEL] = x12[0:3], x12[3:6]
        x[S.LOAD_POS], x[S.LOAD_VEL] = x12[6:9], x12[9:12]
        x[S.EULER] = (-math.asin(fy[1]), math.atan2(fy[0], fy[2]), yaw)
        return x, np.array([0.0, 0.0, 0.0, float(np.linalg.norm(f0))])

    @staticmethod
    def push_at(k: int, push_n: np.ndarray, duration_s: float) -> np.ndarray:
        """The push [N] over interval ``k`` (on while the interval starts before its end)."""
        return push_n if (k + 0.5) * INTERVAL_S < duration_s else np.zeros(3)

    def peak_m(self, xs: np.ndarray) -> tuple[float, int]:
        """The largest distance [m] of the payload from the path over the nodes ``xs``
        (18, n + 1), and its node."""
        dist = PathDistance(self.mission.path)
        d = [dist(xs[S.LOAD_POS, k]) for k in range(xs.shape[1])]
        k = int(np.argmax(d))
        return float(d[k]), k


def problem(m: Mission, horizon_s: float) -> Problem:
    """The model and the steady motion of ``m``, discretised over ``horizon_s`` [s].

    Parameters
    ----------
    m : Mission
        The mission.
    horizon_s : float
        The optimisation's horizon [s].

    Returns
    -------
    Problem
        What :func:`least_peak` and :func:`held_peak` solve.
    """
    model = build_model_functions(m.vehicle)
    h = INTERVAL_S / SUBSTEPS
    xs = ca.SX.sym("x", S.N_PLANT)
    us = ca.SX.sym("u", S.N_INPUT)
    ps = ca.SX.sym("push", 3)
    zero = ca.DM.zeros(3)
    xe = xs
    for _ in range(SUBSTEPS):
        xe, _k1 = rk4_step(lambda x: model.rigid(x, us, ps, zero)[0], xe, h)
    step = ca.Function("step", [xs, us, ps], [xe], {"cse": True})
    tension = ca.Function("tension", [xs, us, ps], [model.rigid(xs, us, ps, zero)[1]],
                          {"cse": True})
    return Problem(m, steady_motion(m), step, round(horizon_s / INTERVAL_S), tension)


def held_peak(pr: Problem, at_m: float, push_n: np.ndarray, duration_s: float) -> float:
    """The peak distance [m] when the steady input is held through the push (no control).

    Parameters
    ----------
    pr : Problem
        The discretised problem.
    at_m, push_n, duration_s
        As :func:`least_peak`.

    Returns
    -------
    float
        The peak distance of the payload from the path [m].
    """
    x0, u0 = pr.steady_at(at_m)
    xs = np.zeros((S.N_PLANT, pr.n + 1))
    xs[:, 0] = x0
    for k in range(pr.n):
        xs[:, k + 1] = np.asarray(pr.step(xs[:, k], u0, pr.push_at(k, push_n, duration_s))
                                  ).ravel()
    return pr.peak_m(xs)[0]


def least_peak(
    pr: Problem, at_m: float, push_n: np.ndarray, duration_s: float, max_tilt_deg: float,
    max_iter: int = MAX_ITER, react_after_s: float = 0.0,
    min_tension_n: float | None = 0.0, max_rate_rad_s: float | None = None,
    min_thrust_n: float = 0.0,
) -> dict[str, float | str]:
    """Solve for the smallest peak distance of the payload from the path.

    Parameters
    ----------
    pr : Problem
        The discretised problem (mission, model, horizon).
    at_m : float
        The curve parameter of the payload when the push starts [m].
    push_n : numpy.ndarray, shape (3,)
        The force on the payload [N], world z-up, from t = 0 for ``duration_s``.
    duration_s : float
        The push's length [s].
    max_tilt_deg : float
        The largest angle of the thrust from the vertical [deg].
    max_iter : int, optional
        IPOPT's iteration limit.
    react_after_s : float, optional
        How late the controller learns of the push [s], rounded up to whole intervals
        (``INTERVAL_S``): until then it holds the steady motion's input (0: clairvoyant).
    min_tension_n : float or None, optional
        The least tension of the cable at the start of every interval [N] (0: a cable cannot
        push; None: unbounded, the rigid model's rod, as the figures before this option).
    max_rate_rad_s : float or None, optional
        The largest body rate about each axis [rad/s] (None: unbounded; the torque bounds it).
    min_thrust_n : float, optional
        The least thrust [N] (0: the motors may stop).

    Returns
    -------
    dict
        ``peak_m`` (the bound) and ``peak_time_s`` after the push starts, the largest tilt
        [deg], thrust range [N] and body rate [rad/s] of the solution, IPOPT's ``status``.
    """
    m, v, n = pr.mission, pr.mission.vehicle, pr.n
    # the initial guess: the steady motion along the path (as if there were no push)
    speed = float(m.reference.speed)
    lams = [at_m + speed * k * INTERVAL_S for k in range(n + 1)]
    steady = [pr.steady_at(lam) for lam in lams]
    opti = ca.Opti()
    X = opti.variable(S.N_PLANT, n + 1)
    U = opti.variable(S.N_INPUT, n)
    lam = opti.variable(1, n + 1)  # the nearest curve parameter at each node (free)
    peak2 = opti.variable()
    held_intervals = math.ceil(react_after_s / INTERVAL_S - 1e-9)
    cos_tilt = math.cos(math.radians(max_tilt_deg))
    opti.subject_to(X[:, 0] == steady[0][0])
    for k in range(n):
        opti.subject_to(X[:, k + 1] == pr.step(X[:, k], U[:, k],
                                               pr.push_at(k, push_n, duration_s)))
        opti.subject_to(opti.bounded(min_thrust_n, U[S.U_THRUST, k], v.max_thrust_n))
        opti.subject_to(opti.bounded(-v.max_torque_nm, U[S.TORQUE, k], v.max_torque_nm))
        if k < held_intervals:
            # not yet aware of the push: the input of the steady motion it started in
            opti.subject_to(U[:, k] == steady[0][1])
        if min_tension_n is not None:
            opti.subject_to(pr.tension(X[:, k], U[:, k], pr.push_at(k, push_n, duration_s))
                            >= min_tension_n)
        opti.set_initial(U[:, k], steady[k][1])
    for k in range(n + 1):
        opti.subject_to(ca.cos(X[S.ROLL, k]) * ca.cos(X[S.PITCH, k]) >= cos_tilt)
        if max_rate_rad_s is not None:
            opti.subject_to(opti.bounded(-max_rate_rad_s, X[S.RATE, k], max_rate_rad_s))
        opti.subject_to(ca.sumsqr(X[S.LOAD_POS, k] - m.path.sigma(lam[k])) <= peak2)
        opti.set_initial(X[:, k], steady[k][0])
        opti.set_initial(lam[k], lams[k])
    opti.subject_to(peak2 >= 0)
    opti.minimize(peak2)
    opti.solver("ipopt", {"print_time": False, "expand": True},
                {"print_level": 0, "sb": "yes", "max_iter": max_iter, "tol": 1e-9})
    try:
        sol = opti.solve()
        value, stats = sol.value, sol.stats()
    except RuntimeError:
        # IPOPT stopped without converging: report its last iterate and status (no figure)
        value, stats = opti.debug.value, opti.stats()
    xv = np.asarray(value(X))
    uv = np.asarray(value(U))
    peak, k = pr.peak_m(xv)
    tilt = np.degrees(np.arccos(np.clip(np.cos(xv[S.ROLL]) * np.cos(xv[S.PITCH]), -1.0, 1.0)))
    tension = [float(pr.tension(xv[:, j], uv[:, j], pr.push_at(j, push_n, duration_s)))
               for j in range(n)]
    return {"peak_m": peak, "peak_time_s": k * INTERVAL_S, "max_tilt_deg": float(tilt.max()),
            "min_tension_n": min(tension), "react_after_s": held_intervals * INTERVAL_S,
            "max_thrust_n": float(uv[S.U_THRUST].max()),
            "min_thrust_n": float(uv[S.U_THRUST].min()),
            "max_rate_rad_s": float(np.abs(xv[S.RATE]).max()),
            "status": str(stats["return_status"])}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("mission")
    ap.add_argument("--at", type=float, required=True,
                    help="curve parameter of the payload when the push starts [m]")
    ap.add_argument("--push", type=_vec, default=np.array([0.5, 0.0, 0.0]),
                    help="force on the payload fx,fy,fz [N], world z-up (default 0.5,0,0)")
    ap.add_argument("--duration", type=float, default=2.0, help="the push's length [s]")
    ap.add_argument("--horizon", type=float, default=5.0, help="optimisation horizon [s]")
    ap.add_argument("--max-tilt-deg", type=float, default=35.0,
                    help="largest tilt of the thrust [deg] (default 35, the issue's target)")
    ap.add_argument("--react-after", type=float, default=0.0,
                    help="the controller learns of the push this late [s], holding the steady "
                         "input until then (default 0: clairvoyant)")
    ap.add_argument("--min-tension", type=float, default=0.0,
                    help="least cable tension [N] at every interval's start (default 0: a "
                         "cable cannot push); a negative value leaves it unbounded")
    ap.add_argument("--max-rate", type=float, default=None,
                    help="largest body rate about each axis [rad/s] (default: unbounded)")
    ap.add_argument("--min-thrust", type=float, default=0.0,
                    help="least thrust [N] (default 0: the motors may stop)")
    ap.add_argument("--max-iter", type=int, default=MAX_ITER,
                    help=f"IPOPT's iteration limit (default {MAX_ITER})")
    a = ap.parse_args(argv)
    try:
        m = load_mission(a.mission)
    except MissionError as exc:
        print(f"push_bound: {exc}", file=sys.stderr)
        return 2
    pr = problem(m, a.horizon)
    r = least_peak(pr, a.at, a.push, a.duration, a.max_tilt_deg, a.max_iter, a.react_after,
                   a.min_tension if a.min_tension >= 0 else None, a.max_rate, a.min_thrust)
    held = held_peak(pr, a.at, a.push, a.duration)
    print(f"holding the steady input: peak {100 * held:.2f} cm")
    if r["status"] != "Solve_Succeeded":
        print(f"push_bound: IPOPT did not converge ({r['status']}); its last iterate's peak "
              f"{100 * r['peak_m']:.2f} cm is no figure (try another --horizon)", file=sys.stderr)
        return 1
    late = (f" (learning of the push {r['react_after_s']:.2f} s after it starts)"
            if r["react_after_s"] else "")
    print(f"least peak distance from the path found{late}: {100 * r['peak_m']:.2f} cm at "
          f"{r['peak_time_s']:.2f} s after the push starts (tilt up to {r['max_tilt_deg']:.1f} "
          f"deg, thrust {r['min_thrust_n']:.1f} to {r['max_thrust_n']:.1f} N, body rates up to "
          f"{r['max_rate_rad_s']:.1f} rad/s, cable tension from {r['min_tension_n']:.2f} N; "
          f"IPOPT: {r['status']}, a local optimum)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
