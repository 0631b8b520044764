"""The filter's numerical kernels: casadi expressions of the prediction (one RK4 step and its
covariance transition per cable mode), the linear updates of each stream, the accelerometer's
update through the model's specific force, the cable constraint and the tension, built once per
estimator and compiled (:mod:`tpf_offboard.core.compiled`)."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Final

import casadi as ca
import numpy as np

from tpf_offboard.core import state as S
from tpf_offboard.core.buildcache import cached_functions
from tpf_offboard.core.compiled import FastCall, fast_call
from tpf_offboard.core.params import VehicleParams
from tpf_offboard.dynamics.integrate import rk4_step
from tpf_offboard.dynamics.models import (
    cable_projection,
    cable_rhs,
    paper_rhs,
    rigid_tension,
    rotation_zyx,
)

from .config import (
    BIAS_LOAD,
    BIAS_QUAD,
    CABLE_LENGTH_TOLERANCE,
    N_BIAS,
    EstimatorConfig,
    EstimatorModel,
)

#: streams with a Mahalanobis gate: vehicle position, vehicle attitude (mocap), payload,
#: autopilot attitude, gyro, accelerometer
STREAMS: Final = ("quad_pos", "quad_att", "payload", "attitude", "gyro", "accel")


@dataclass(frozen=True)
class FilterKernels:
    """The filter's numerical kernels, each one compiled casadi Function (C where a compiler is
    available: the filter calls them thousands of times a second, and one call per event step
    costs less than a dozen numpy operations).

    * ``steps["taut"](x[n], u[4], h, L) -> (x_next[n], F[n, n], T)``: one RK4 step (rigid model:
      then projected onto the cable of length ``L`` [m]), the covariance transition
      ``F = I + hA + (hA)^2/2`` with ``A = df/dx`` at the start, and the tension ``T`` [N] at the
      start (the spring force for the paper model);
    * ``steps["slack"](x, u, h, L) -> (x_next, F, distance, x_next_projected)`` (rigid model): free
      flight; ``distance`` = |x_l - x_q| after the step [m], and the state projected onto the
      cable for when that reaches ``L`` (the inelastic jerk);
    * ``updates[stream](x[n], P[n, n], z[3]) -> (x_new, P_new, d2)``: the linear update of the
      stream's three states with its noise (angles wrapped to [-pi, pi)), and the squared
      Mahalanobis distance ``d2`` of the innovation for the gate;
    * ``accel_updates[mode](x[n], P[n, n], z[3], u[4]) -> (x_new, P_new, d2, nu[3],
      S_inv[3, 3])``: the update with the accelerometer's specific force ``z`` (body FLU
      [m/s^2]) against the model's ``R^T (a_q + g e3)`` of the mode ("taut" or "slack"; "taut"
      for the paper model), whose vehicle acceleration carries the tension and both force
      biases; also the innovation ``nu`` [m/s^2] and the inverse of its covariance, for the
      gate's test that a run of gated samples is alike (:meth:`PayloadEKF._update_accel`);
    * ``constrain(x[n], L, gain) -> (x_out, taut, L_new)`` (rigid model): after a position
      update, whether the cable is taut, the length learnt by ``gain`` (of the distance's
      departure from ``L``), and the state projected when taut;
    * ``tension(x[n], u[4]) -> T [N]``.
    """

    n: int
    steps: dict[str, FastCall]
    updates: dict[str, FastCall]
    accel_updates: dict[str, FastCall]
    constrain: FastCall | None
    tension: FastCall


def build_kernels(
    p: VehicleParams, model: EstimatorModel, cfg: EstimatorConfig
) -> FilterKernels:
    """Every kernel of the filter for the vehicle ``p``, the prediction ``model`` and the noise
    levels of ``cfg`` (baked into the updates), each built once as one casadi expression graph
    (``cse=True``) and compiled at its first call (:func:`~tpf_offboard.core.compiled.fast_call`).

    Parameters
    ----------
    p : VehicleParams
        The nominal vehicle (masses [kg], cable length [m], gravity [m/s^2]).
    model : {"rigid", "paper"}
        Rigid hybrid cable (taut/slack steps, the constraint) or the paper's spring model.
    cfg : EstimatorConfig
        Measurement noise, whether the force biases are states, the accelerometer's reach.

    Returns
    -------
    FilterKernels
        See the class; the state size ``n`` is 18, or 24 with the force biases.
    """
    # built once per set of inputs on this machine: later starts read the graphs back
    # (0.04 s against 0.28 s of building)
    fns = cached_functions("estimator-kernels", (p, model, cfg),
                           lambda: _build_functions(p, model, cfg))

    def fc(name: str, what: str) -> FastCall:
        b = fns[name]
        return fast_call(b.function, what, b.serialized)

    def family(prefix: str, what: str) -> dict[str, FastCall]:
        return {k.split(":", 1)[1]: fc(k, what.format(k.split(":", 1)[1]))
                for k in fns if k.startswith(prefix + ":")}

    return FilterKernels(
        n=S.N_PLANT + (N_BIAS if cfg.estimate_force_bias else 0),
        steps=family("step", "estimator {} step"),
        updates=family("update", "estimator {} update"),
        accel_updates=family("accel", "estimator accel {} update"),
        constrain=fc("constrain", "estimator constraint") if "constrain" in fns else None,
        tension=fc("tension", "estimator tension"),
    )


def _build_functions(
    p: VehicleParams, model: EstimatorModel, cfg: EstimatorConfig
) -> dict[str, ca.Function]:
    """The kernels of :func:`build_kernels` as casadi Functions, by ``family:mode`` (``step:``,
    ``update:``, ``accel:``), ``constrain`` (rigid model) and ``tension``."""
    with_bias, bias_tau_s = cfg.estimate_force_bias, cfg.force_bias_time_constant_s
    n = S.N_PLANT + (N_BIAS if with_bias else 0)
    xa = ca.SX.sym("x", n)
    u = ca.SX.sym("u", S.N_INPUT)
    h = ca.SX.sym("h")
    length = ca.SX.sym("L")
    ml, mq, L = p.payload_mass_kg, p.quad_mass_kg, p.cable_length_m
    zero3 = ca.SX.zeros(3)

    def parts(x: ca.SX) -> tuple[ca.SX, ca.SX, ca.SX]:
        if with_bias:
            return x[: S.N_PLANT], x[BIAS_LOAD], x[BIAS_QUAD]
        return x[: S.N_PLANT], zero3, zero3

    def with_bias_rhs(xdot: ca.SX, x: ca.SX) -> ca.SX:
        return ca.vertcat(xdot, -x[S.N_PLANT:] / bias_tau_s) if with_bias else xdot

    def rigid_T(x: ca.SX) -> ca.SX:
        xp, fl, fq = parts(x)
        # a force on the vehicle enters the tension like -(m_l/m_q) of it on the payload
        return ca.SX(rigid_tension(xp, u, p, fl, fq))

    def rhs_rigid(x: ca.SX) -> ca.SX:
        xp, fl, fq = parts(x)
        return with_bias_rhs(ca.SX(cable_rhs(xp, u, p, rigid_T(x), fl, fq)), x)

    def specific_force(xdot: ca.SX, x: ca.SX) -> ca.SX:
        """What the accelerometer reads: R^T (a_q + g e3), body FLU [m/s^2]."""
        e = x[S.EULER]
        R = rotation_zyx(e[0], e[1], e[2])
        return ca.mtimes(R.T, xdot[S.QUAD_VEL] + ca.vertcat(0, 0, p.gravity_m_s2))

    def rhs_slack(x: ca.SX) -> ca.SX:
        xp, fl, fq = parts(x)
        return with_bias_rhs(ca.SX(cable_rhs(xp, u, p, ca.SX(0), fl, fq)), x)

    def rhs_paper(x: ca.SX) -> ca.SX:
        xp, fl, fq = parts(x)
        xdot = ca.SX(paper_rhs(xp, u, p))
        xdot[S.LOAD_VEL] += fl / ml
        xdot[S.QUAD_VEL] += fq / mq
        return with_bias_rhs(xdot, x)

    def spring_T(x: ca.SX) -> ca.SX:
        d = x[S.LOAD_POS] - x[S.QUAD_POS]
        return p.hover_tension_n * ca.norm_2(d) / L

    def distance(x: ca.SX) -> ca.SX:
        return ca.norm_2(x[S.LOAD_POS] - x[S.QUAD_POS])

    opts = {"cse": True}

    def rk4(rhs: Callable[[ca.SX], ca.SX]) -> tuple[ca.SX, ca.SX]:
        """The RK4 step and F; the Jacobian is that of the right-hand side at the start of the
        step, not of the RK4 step: 4x fewer instructions, and accurate enough for P."""
        xn, k1 = rk4_step(rhs, xa, h)
        hA = h * ca.jacobian(k1, xa)
        F = ca.SX.eye(n) + hA + 0.5 * ca.mtimes(hA, hA)
        return xn, ca.densify(F)

    step_in = [xa, u, h, length]
    if model == "rigid":
        xn, F = rk4(rhs_rigid)
        xs, Fs = rk4(rhs_slack)
        steps = {
            "taut": ca.Function("ekf_rigid_step", step_in,
                                [cable_projection(xn, p, length), F, rigid_T(xa)], opts),
            "slack": ca.Function("ekf_slack_step", step_in,
                                 [xs, Fs, distance(xs), cable_projection(xs, p, length)], opts),
        }
        tension = ca.Function("ekf_tension", [xa, u], [rigid_T(xa)], opts)
        # taut after a position update when |x_l - x_q| >= L - band; the length is learnt
        # while taut within the tolerance of the nominal one, by the gain given (see
        # CABLE_LENGTH_GAIN)
        d = distance(xa)
        gain = ca.SX.sym("gain")
        taut = d >= length - cfg.taut_band_m
        learn = ca.logic_and(taut, ca.fabs(d / L - 1.0) < CABLE_LENGTH_TOLERANCE)
        new_length = ca.if_else(learn, length + gain * (d - length), length)
        x_out = ca.if_else(taut, cable_projection(xa, p, new_length), xa)
        constrain: ca.Function | None = ca.Function(
            "ekf_constrain", [xa, length, gain], [x_out, taut, new_length], opts)
    else:
        xn, F = rk4(rhs_paper)
        steps = {"taut": ca.Function("ekf_paper_step", step_in, [xn, F, spring_T(xa)], opts)}
        tension = ca.Function("ekf_tension", [xa, u], [spring_T(xa)], opts)
        constrain = None

    P = ca.SX.sym("P", n, n)
    z = ca.SX.sym("z", 3)

    # which states the accelerometer corrects (1) or leaves alone (0): only the force biases by
    # default, a Schmidt ("consider") update. The mocap measures the kinematics far better than
    # a model of the specific force (motor lag and the rate loop left out) can; through that
    # model the accelerometer would drag the attitude, the velocities and the cable angle
    corrected = np.zeros(n)
    corrected[S.N_PLANT:] = 1.0
    if cfg.accel_corrects_state:
        corrected[:] = 1.0
    mask = ca.DM(corrected)
    # P+ = P - M A - A M + M A M with A = P H^T S^-1 H P and M = diag(mask): entry (i, j) loses
    # A_ij (m_i + m_j - m_i m_j); the optimal update where every state is corrected
    weight = ca.DM(1.0 - np.outer(1.0 - corrected, 1.0 - corrected))

    def accel_update(name: str, rhs: Callable[[ca.SX], ca.SX]) -> ca.Function:
        hx = specific_force(rhs(xa), xa)
        H = ca.jacobian(hx, xa)
        nu = z - hx
        PHt = ca.mtimes(P, H.T)
        Sm = ca.mtimes(H, PHt) + cfg.accel_std_m_s2**2 * ca.SX.eye(3)
        Sinv = _inv3(Sm)
        K = ca.mtimes(PHt, Sinv)
        A = ca.mtimes(K, PHt.T)
        Pn = P - weight * A
        return ca.Function(f"ekf_update_accel_{name}", [xa, P, z, u],
                           [xa + mask * ca.mtimes(K, nu), 0.5 * (Pn + Pn.T),
                            ca.dot(nu, ca.mtimes(Sinv, nu)), nu, Sinv], opts)

    if model == "rigid":
        accel_updates = {"taut": accel_update("taut", rhs_rigid),
                         "slack": accel_update("slack", rhs_slack)}
    else:
        accel_updates = {"taut": accel_update("paper", rhs_paper)}

    def update(name: str, idx: slice, std: float, angles: bool) -> ca.Function:
        nu = z - xa[idx]
        if angles:
            # yaw (and roll) wrap: the state keeps a continuous yaw
            nu = nu - 2.0 * math.pi * ca.floor((nu + math.pi) / (2.0 * math.pi))
        Pxz = P[:, idx]
        Sm = Pxz[idx, :] + std**2 * ca.SX.eye(3)
        Sinv = _inv3(Sm)
        d2 = ca.dot(nu, ca.mtimes(Sinv, nu))
        K = ca.mtimes(Pxz, Sinv)
        Pn = P - ca.mtimes(K, Pxz.T)
        return ca.Function(f"ekf_update_{name}", [xa, P, z],
                           [xa + ca.mtimes(K, nu), 0.5 * (Pn + Pn.T), d2], opts)

    updates = {
        "quad_pos": update("quad_pos", S.QUAD_POS, cfg.mocap_pos_std_m, False),
        "quad_att": update("quad_att", S.EULER, cfg.mocap_angle_std_rad, True),
        "payload": update("payload", S.LOAD_POS, cfg.mocap_pos_std_m, False),
        "attitude": update("attitude", S.EULER, cfg.attitude_std_rad, True),
        "gyro": update("gyro", S.RATE, cfg.gyro_std_rad_s, False),
    }
    out = {f"step:{k}": f for k, f in steps.items()}
    out.update({f"update:{k}": f for k, f in updates.items()})
    out.update({f"accel:{k}": f for k, f in accel_updates.items()})
    if constrain is not None:
        out["constrain"] = constrain
    out["tension"] = tension
    return out


def _inv3(m: ca.SX) -> ca.SX:
    """Inverse of a 3x3 matrix by cofactors (closed form: no pivoting branches in the C)."""
    c = ca.SX(3, 3)
    for i in range(3):
        for j in range(3):
            r = [k for k in range(3) if k != i]
            q = [k for k in range(3) if k != j]
            c[j, i] = (-1) ** (i + j) * (m[r[0], q[0]] * m[r[1], q[1]]
                                         - m[r[0], q[1]] * m[r[1], q[0]])
    det = m[0, 0] * c[0, 0] + m[0, 1] * c[1, 0] + m[0, 2] * c[2, 0]
    return c / det
