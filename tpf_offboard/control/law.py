"""The whole control step of :class:`~tpf_offboard.control.transverse.TransverseController` as one
casadi
Function, for compiling to C (:mod:`tpf_offboard.core.compiled`).

``law(p[N_IN]) -> y[N_OUT]`` evaluates, for one configuration of the controller (path, design
parameters, reference mode and heading, gains, limits, ``dt_s`` baked in as constants):

* the transverse coordinates (17) and the terms of the feedback (18) (the same expressions as
  :func:`~tpf_offboard.control.transverse.build_transverse_function`);
* the shaped references of the three :class:`~tpf_offboard.control.shaping.Transition` (their Horner
  polynomials and derivatives at the controller time);
* the linear controllers (20)-(22) with the optional integral action;
* ``u = D^-1 (v - L_f^r alpha)`` by casadi's ``solve``, and ``D^-1`` for a cheap bound of the
  condition number (``4 cond_1(D) >= cond_2(D)``, so the SVD is only needed near the guard);
* the saturation and the dynamic extension's integration of :meth:`TransverseController._apply`.

The layouts of ``p`` and ``y`` are the ``P_*`` and ``Y_*`` slices below. Everything stays
evaluated either compiled to C or on casadi's virtual machine (the fallback where no compiler
exists); ``tests/test_compiled.py`` checks that both agree.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, Final

import casadi as ca
import numpy as np

from tpf_offboard.control.config import (
    ETA_ORDER,
    N_INTEGRATORS,
    Envelope,
    Guards,
    LawGains,
    Reference,
    RefMode,
)
from tpf_offboard.control.shaping import ORDER, Transition
from tpf_offboard.core import state as S
from tpf_offboard.core.params import VehicleParams
from tpf_offboard.dynamics.models import euler_rate_matrix
from tpf_offboard.paths.geometry import Path

N_COEFFS: Final = 2 * ORDER + 2  # degree-13 transition polynomials
#: per transition: coefficients, t0 [s], duration [s], start, end, constant flag
N_TRANSITION: Final = N_COEFFS + 5

P_X: Final = slice(0, 20)  # x18 + (z1 [N], z2 [N/s])
P_T: Final = 20  # controller time [s]
P_INTEGRATORS: Final = slice(21, 21 + N_INTEGRATORS)
_N_HEAD: Final = 21 + N_INTEGRATORS
P_TRANSITIONS: Final = slice(_N_HEAD, _N_HEAD + 3 * N_TRANSITION)  # xi, zeta, eta
_N_BASE: Final = _N_HEAD + 3 * N_TRANSITION
#: the design model's tension, external forces and cable length (controller.N_DISTURBANCE)
P_DISTURBANCE: Final = slice(_N_BASE, _N_BASE + 8)
N_IN: Final = _N_BASE + 8

Y_XI: Final = slice(0, 6)
Y_ZETA: Final = slice(6, 12)
Y_ETA: Final = slice(12, 18)
Y_MU: Final = slice(18, 20)
Y_LF_R: Final = slice(20, 24)
Y_D: Final = slice(24, 40)  # column-major 4x4
Y_U: Final = slice(40, 44)  # (tau1..3 [N m], u_d [N/s^2]) before saturation
Y_TORQUE: Final = slice(44, 47)  # saturated [N m]
Y_THRUST: Final = 47  # mean thrust over the period, clamped [N]
Y_Z: Final = slice(48, 50)  # next (z1 [N], z2 [N/s])
Y_SAT_TORQUE: Final = 50
Y_SAT_THRUST: Final = 51
#: (xi1 - r, zeta1 - r [m], the eta chain's lowest tracked state's error) for the integrators
Y_E1: Final = slice(52, 52 + N_INTEGRATORS)
Y_COND_BOUND: Final = 52 + N_INTEGRATORS  # 4 cond_1(D) >= cond_2(D)
#: 1 where the attitude envelope replaced the law's torque
Y_ENVELOPE: Final = Y_COND_BOUND + 1
N_OUT: Final = Y_ENVELOPE + 1


def _horner(c: Sequence[ca.SX], x: ca.SX) -> ca.SX:
    """numpy.polynomial.polynomial.polyval's order of operations."""
    acc = c[-1]
    for ci in reversed(c[:-1]):
        acc = ci + acc * x
    return acc


def _transition_at(q: ca.SX, t: ca.SX) -> list[ca.SX]:
    """(r, r', ..., r^(6)) of :meth:`Transition.at` for the parameters ``q`` (see
    :func:`transition_params`) at time ``t``."""
    coeffs = [q[i] for i in range(N_COEFFS)]
    t0, dur, start, end, const = (q[N_COEFFS + i] for i in range(5))
    after = ca.fmax(const, t >= t0 + dur)
    before = t < t0
    tau = ca.fmax(t - t0, 0) / dur
    out = []
    c = coeffs
    for k in range(ORDER + 1):
        val = _horner(c, tau) / dur**k if k else _horner(c, tau)
        at_end = end if k == 0 else 0
        at_start = start if k == 0 else 0
        out.append(ca.if_else(after, at_end, ca.if_else(before, at_start, val)))
        c = [j * c[j] for j in range(1, len(c))]
    return out


def transition_params(tr: Transition) -> np.ndarray:
    """The ``N_TRANSITION`` parameters of ``tr`` for :func:`build_control_law`.

    Parameters
    ----------
    tr : Transition
        A smooth reference transition (or a constant).

    Returns
    -------
    numpy.ndarray, shape (N_TRANSITION,)
        The polynomial's coefficients, start time [s], duration [s], start and end values, and
        a flag (1: a constant, no polynomial).
    """
    q = np.zeros(N_TRANSITION)
    coeffs = tr.coeffs
    if coeffs is None:
        q[N_COEFFS:] = (0.0, 1.0, tr.start, tr.end, 1.0)
    else:
        q[:N_COEFFS] = coeffs
        q[N_COEFFS:] = (tr.t0_s, tr.duration_s, tr.start, tr.end, 0.0)
    return q


def _wrap(a: ca.SX, period: float) -> ca.SX:
    """Python's ``(a + P/2) % P - P/2`` (floor modulo)."""
    b = a + 0.5 * period
    return b - period * ca.floor(b / period) - 0.5 * period


def _dot(k: np.ndarray, e: Sequence[ca.SX]) -> ca.SX:
    acc: Any = 0
    for ki, ei in zip(k, e, strict=True):
        acc = acc + float(ki) * ei
    return acc


def _norm1(m: ca.SX) -> ca.SX:
    """Largest absolute column sum."""
    cols = [ca.sum1(ca.fabs(m[:, j])) for j in range(m.size2())]
    out = cols[0]
    for c in cols[1:]:
        out = ca.fmax(out, c)
    return out


def build_control_law(transverse: ca.Function, path: Path, params: VehicleParams,
                      reference: Reference, gains: LawGains, guards: Guards,
                      dt_s: float, envelope: Envelope | None = None) -> ca.Function:
    """The casadi Function ``law(p) -> y`` of one controller configuration (see module doc).

    Parameters
    ----------
    transverse : casadi.Function
        ``(x[20], d[N_DISTURBANCE]) -> (xi, zeta, eta, mu, lf_r, D)`` of
        :func:`~tpf_offboard.control.transverse.build_transverse_function`.
    path : Path
        The path (its along period wraps the stop error).
    params : VehicleParams
        Design parameters: the torque [N m] and thrust [N] limits.
    reference : Reference
        Mode and heading [rad] (the targets along the path arrive as transitions in ``p``).
    gains : LawGains
        Feedback gains of the chains.
    guards : Guards
        The minimum thrust [N].
    dt_s : float
        Control period [s] of the dynamic extension's integration.
    envelope : Envelope, optional
        The roll/pitch envelope (:func:`envelope_torque`); none: the paper's law alone.

    Returns
    -------
    casadi.Function
        ``law(p[N_IN]) -> y[N_OUT]`` with the ``P_*`` / ``Y_*`` layouts of this module.
    """
    p = ca.SX.sym("p", N_IN)
    x = p[P_X]
    t = p[P_T]
    integ = p[P_INTEGRATORS]
    out = transverse(x, p[P_DISTURBANCE])
    xi, zeta, eta, mu, lf_r, D = out
    trs = [p[P_TRANSITIONS.start + i * N_TRANSITION: P_TRANSITIONS.start + (i + 1) * N_TRANSITION]
           for i in range(3)]
    rx, rz, r = (_transition_at(q, t) for q in trs)
    ki = gains.ki
    if envelope is not None and envelope.enabled and envelope.schedule:
        c = _bandwidth_scale(x, envelope)
    else:
        c = ca.SX(1.0)
    # the poles of the transverse chains scaled by c (1 inside the envelope): gain k_i of
    # state i (i = 1..6) by c^(7 - i), the integrator's by c^7
    sc = [c ** (6 - i) for i in range(6)]
    v0 = rx[6] - _dot(gains.k_xi, [sc[i] * (xi[i] - rx[i]) for i in range(6)]) \
        - float(ki[0]) * c * sc[0] * integ[0]
    v1 = rz[6] - _dot(gains.k_zeta, [sc[i] * (zeta[i] - rz[i]) for i in range(6)]) \
        - float(ki[1]) * c * sc[0] * integ[1]
    mode = reference.mode
    ref: list[Any] = [0.0] * 6
    n = ETA_ORDER[mode]  # the last n eta states track r, r', ...; r^(n) is the feedforward
    ref[6 - n:], ff = r[:n], r[n]
    e = [eta[i] - ref[i] for i in range(6)]
    if mode is RefMode.STOP and path.along_period is not None:
        e[0] = _wrap(e[0], path.along_period)
    # the along-path integrator integrates the lowest tracked state's error (zero gain without)
    v2 = ff - _dot(gains.k_eta, e) - float(ki[2]) * integ[2]
    e1 = ca.vertcat(xi[0] - rx[0], zeta[0] - rz[0], e[6 - n])
    mu_err = [_wrap(mu[0] - reference.heading_rad, 2 * math.pi), mu[1]]
    v3 = -_dot(gains.k_mu, mu_err)
    v = ca.vertcat(v0, v1, v2, v3)
    sol = ca.solve(D, ca.horzcat(v - lf_r, ca.SX.eye(4)))
    u = sol[:, 0]
    d_inv = sol[:, 1:]
    cond_bound = 4.0 * _norm1(D) * _norm1(d_inv)
    # the attitude envelope, then saturation and the dynamic extension over the period
    par, dt = params, dt_s
    tmax = par.max_torque_nm
    if envelope is not None and envelope.enabled:
        tau, in_envelope = envelope_torque(x, u[:3], params, envelope)
    else:
        tau, in_envelope = u[:3], ca.SX(0)
    torque = ca.fmin(ca.fmax(tau, -tmax), tmax)
    sat_torque = ca.logic_or(ca.logic_or(torque[0] != tau[0], torque[1] != tau[1]),
                             torque[2] != tau[2])
    ud = u[3]
    z1, z2 = x[S.THRUST], x[S.THRUST_RATE]
    thrust = z1 + z2 * dt / 2 + ud * dt * dt / 6
    z1n = z1 + z2 * dt + ud * dt * dt / 2
    z2n = z2 + ud * dt
    lo, hi = guards.min_thrust_n, par.max_thrust_n
    sat_thrust = ca.logic_not(ca.logic_and(lo <= z1n, z1n <= hi))
    z1n = ca.if_else(sat_thrust, ca.fmin(ca.fmax(z1n, lo), hi), z1n)
    z2n = ca.if_else(sat_thrust, 0.0, z2n)
    thrust = ca.fmin(ca.fmax(thrust, lo), hi)
    y = ca.vertcat(xi, zeta, eta, mu, lf_r, ca.vec(D), u, torque, thrust, z1n, z2n,
                   sat_torque, sat_thrust, e1, cond_bound, in_envelope)
    assert y.numel() == N_OUT
    return ca.Function("tpf_law", [p], [y], ["p"], ["y"], {"cse": True})


def _bandwidth_scale(x: ca.SX, env: Envelope) -> ca.SX:
    """1 while roll and pitch are within ``env.schedule_onset`` of the limit, then down to
    ``env.min_bandwidth_scale`` at the limit (linear in the larger of the two)."""
    tilt = ca.fmax(ca.fabs(x[S.ROLL]), ca.fabs(x[S.PITCH])) / env.max_tilt_rad
    on = env.schedule_onset
    frac = ca.fmin(ca.fmax((tilt - on) / (1.0 - on), 0.0), 1.0)
    return 1.0 - (1.0 - env.min_bandwidth_scale) * frac


def envelope_torque(x: ca.SX, tau: ca.SX, params: VehicleParams,
                    env: Envelope) -> tuple[ca.SX, ca.SX]:
    """The law's torque ``tau`` (3, body FLU [N m]) with roll and pitch kept within
    ``env.max_tilt_rad``.

    The Euler angles e = (phi, theta, psi) obey ``e'' = M' w + M w'`` (``M`` of
    :func:`~tpf_offboard.dynamics.models.euler_rate_matrix`, ``w`` the body rate). For roll and
    pitch the angular acceleration the law asks for is clamped between the two barriers
    ``-k_r (e' -/+ k_b (lim -/+ e))``: the rate towards a limit decays to zero as the margin
    does, so the angle approaches the limit and never crosses it (exactly so in continuous
    time, for a torque within the actuator's limit). Yaw keeps the law's acceleration. Where
    neither barrier binds the law's torque is returned unchanged (not recomputed), so inside
    the envelope the law is the paper's to the bit.

    Returns the torque and a flag (1 where the envelope acted).

    Parameters
    ----------
    x : casadi.SX, shape (20,)
        The extended state (:mod:`tpf_offboard.core.state` layout).
    tau : casadi.SX, shape (3,)
        The law's torque [N m], body FLU.
    params : VehicleParams
        The vehicle (its inertia [kg m^2]).
    env : Envelope
        The barrier's limit [rad] and gains.

    Returns
    -------
    tuple of (casadi.SX, casadi.SX)
        The torque [N m] and the flag.
    """
    euler, w = x[S.EULER], x[S.RATE]
    J = ca.diag(ca.vertcat(*params.inertia_kg_m2))
    M = euler_rate_matrix(euler[0], euler[1])
    e_dot = M @ w
    m_dot_w = ca.jtimes(M @ w, euler, e_dot)  # (d/dt M) w
    gyro = ca.cross(w, J @ w)
    e_ddot = m_dot_w + M @ ca.solve(J, tau - gyro)
    lim, kb, kr = env.max_tilt_rad, env.approach_rate_1_s, env.rate_gain_1_s
    clamped = []
    for i in (0, 1):
        hi = -kr * (e_dot[i] - kb * (lim - euler[i]))
        lo = -kr * (e_dot[i] - kb * (-lim - euler[i]))
        clamped.append(ca.fmin(ca.fmax(e_ddot[i], lo), hi))
    active = ca.logic_or(clamped[0] != e_ddot[0], clamped[1] != e_ddot[1])
    want = ca.vertcat(clamped[0], clamped[1], e_ddot[2])
    tau_env = J @ ca.solve(M, want - m_dot_w) + gyro
    return ca.if_else(active, tau_env, tau), active


class VMFunction:
    """The interface of :class:`~tpf_offboard.core.compiled.CompiledFunction` (``inputs``,
    ``outputs``, ``call()``) on casadi's virtual machine: the fallback and the benchmark's
    reference.

    Parameters
    ----------
    f : casadi.Function
        The Function to evaluate.
    """

    def __init__(self, f: ca.Function) -> None:
        self._f = f
        self.inputs = [np.zeros(f.size1_in(i) * f.size2_in(i)) for i in range(f.n_in())]
        self.outputs = [np.zeros(f.size1_out(i) * f.size2_out(i)) for i in range(f.n_out())]

    def call(self) -> None:
        """Evaluate the Function on ``inputs`` into ``outputs`` (column-major buffers)."""
        res = self._f.call(self.inputs)
        for buf, r in zip(self.outputs, res, strict=True):
            buf[:] = np.asarray(ca.densify(r)).ravel(order="F")
