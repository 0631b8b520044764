"""The geometric baseline: Sreenath, Lee and Kumar, "Geometric control and differential flatness
of a quadrotor UAV with a cable-suspended load" (CDC 2013), on the paper's state (x1..x18).

Three nested loops (equations and signs in ``docs/geometric-controller.md``):

* payload position: ``A = -k_x e_x - k_v e_v + (m_q + m_l)(a_d + g e3) + m_q L |q_dot|^2 q``,
  the commanded cable direction ``q_c = -A/|A|``;
* cable direction on S^2: ``e_q = q x (q x q_c)``, ``e_q_dot = q_dot - (q_c x q_c_dot) x q``,
  ``F = (A.q) q + k_q e_q + k_w e_q_dot - F_ff`` with
  ``F_ff = m_q L <q, q_c x q_c_dot>(q x q_dot) + m_q L (q_c x q_c_ddot) x q``; thrust
  ``f = F . R e3``, ``b3_c = F/|F|``;
* attitude on SO(3) (Lee, Leok, McClamroch, CDC 2010): ``e_R = (R_c^T R - R^T R_c)^v / 2``,
  ``e_W = W - R^T R_c W_c``, ``M = -k_R e_R - k_W e_W + W x J W - J (W^ R^T R_c W_c -
  R^T R_c W_c_dot)``.

World z-up, ``q`` the unit vector from the vehicle to the payload (it is ``-e3`` at hover), thrust
along ``+b3``: the paper's own convention. The trajectory ``x_d(t)`` is the path's point
``sigma(lambda(t))`` moving at the mission's ``speed`` (or to its ``stop`` point) plus a shaped
approach offset from where the payload starts, so that it starts on the payload with its velocity
and blends onto the path as the transverse controller's shaped approach does. The derivatives of
the commands (``q_c_dot``, ``q_c_ddot``, ``W_c``, ``W_c_dot``) are the differentially flat ones of
that trajectory (the load trajectory's derivatives up to the sixth): exact on the trajectory,
and they avoid differentiating the measured state four times.

:meth:`GeometricController.compensate` (the contract's) lets the estimator's external forces on
the payload ``F_l`` and the vehicle ``F_q`` in as feedforward (``A - (m/m_l) F_l`` sets ``q_c``,
``F`` takes ``- F_q + (m_q/m_l) F_l`` more; the flat map uses the same forced model) and the
estimated cable length into the model's terms; ``docs/geometric-controller.md``, *Estimates*.

The whole step (trajectory jets, flat feedforward, the three loops, saturation) is one casadi
Function (``cse=True``), compiled by :mod:`tpf_offboard.core.compiled` like the transverse law.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Final

import casadi as ca
import numpy as np

from tpf_offboard.control.config import (
    Compensation,
    Guards,
    Reference,
    RefMode,
    Shaping,
    split_along_cable,
)
from tpf_offboard.control.law import N_TRANSITION, VMFunction, _transition_at, transition_params
from tpf_offboard.control.shaping import ORDER, Transition, duration_for, ramp_duration_for
from tpf_offboard.control.transverse import ControllerRefusal, SaturationCounters
from tpf_offboard.core import state as S
from tpf_offboard.core.compiled import CompiledFunction, try_compile
from tpf_offboard.core.params import VehicleParams
from tpf_offboard.dynamics.models import rotation_zyx
from tpf_offboard.paths.geometry import Path


@dataclass(frozen=True)
class GeometricGains:
    """Gains of the three loops, each per unit of what it moves, so that one set serves every
    vehicle and cable: the paper's ``k_x``, ``k_v`` are ``kx (m_q + m_l)`` [N/m] and
    ``kv (m_q + m_l)`` [N s/m]; ``k_q``, ``k_w`` are ``kq m_q L`` [N] and ``kw m_q L`` [N s];
    ``k_R``, ``k_Omega`` are ``kR J`` [N m/rad] and ``kOmega J`` [N m s/rad]. So ``kx`` [1/s^2]
    and ``kv`` [1/s] set the payload loop's natural frequency and damping (``kx = w^2``,
    ``kv = 2 zeta w``), and the same for the cable-direction and attitude loops.

    ``ki`` [1/s^3] integrates the payload's error across the path (the path's transverse map
    ``s``, zero on the path: the transverse controller's ``xi1``, ``zeta1``), pulled back along
    its gradient into ``A`` as ``-ki (m_q + m_l) ds^T int (s(x_l) - s(x_d)) dt`` (an integral as
    in the geometric PID of Goodarzi, Lee and Lee, 2013, but across the path), used where the
    mission's ``integral.enabled`` is true, as the transverse controller's integrators are:
    without it a 1 % mass error leaves a steady offset of ``0.01 g / kx``. Its force is clamped
    to ``INTEGRAL_LIMIT`` of the weight per axis (no wind-up through a long approach or a push).

    Defaults, tuned for the Table I vehicle on the bundled missions through the SITL plant's
    rate loop (see ``docs/geometric-controller.md``, *Tuning*): payload loop 2.5 rad/s, cable
    loop 7 rad/s, both at damping 0.9, attitude loop 25 rad/s at damping 1, ``ki = 0.5``.
    """

    kx: float = 6.25  # 1/s^2
    kv: float = 4.5  # 1/s
    kq: float = 49.0  # 1/s^2
    kw: float = 12.6  # 1/s
    kR: float = 625.0  # 1/s^2
    kOmega: float = 50.0  # 1/s
    ki: float = 0.5  # 1/s^3


#: largest integral force, as a fraction of the weight (m_q + m_l) g, per axis
INTEGRAL_LIMIT: Final = 0.2
#: this law leaves the vehicle force out unless the mission asks for it
#: (Compensation.vehicle_force): with it the nominal sine from the ground ended 2.7 cm off
#: the path (SITL, seed 1); in wind it helps (README, the geometric law's tables)
VEHICLE_FORCE_DEFAULT: Final = False


#: the trajectory jets carry the load position's derivatives 0..ORDER (the flat map needs the
#: sixth for the attitude's angular acceleration)
N_JET: Final = ORDER + 1

#: transitions in the law's parameter vector: along-rate (speed mode) or along (stop mode),
#: approach offset x, y, z, heading
N_TRS: Final = 5
P_X: Final = slice(0, 18)
P_T: Final = 18  # controller time [s]
P_LAM: Final = slice(19, 21)  # (lambda, lambda_dot) integrated by the caller in some modes
P_INTEGRAL: Final = slice(21, 23)  # int (s(x_l) - s(x_d)) dt, the path's transverse map [m s]
P_TRANSITIONS: Final = slice(23, 23 + N_TRS * N_TRANSITION)
_P_EST: Final = 23 + N_TRS * N_TRANSITION
#: the estimates :meth:`GeometricController.compensate` hands in (nominal: no force, the design
#: cable length): external forces on the payload and on the vehicle (world z-up [N]), cable [m]
P_FORCE_LOAD: Final = slice(_P_EST, _P_EST + 3)
P_FORCE_QUAD: Final = slice(_P_EST + 3, _P_EST + 6)
P_CABLE: Final = _P_EST + 6
N_IN: Final = _P_EST + 7

Y_THRUST: Final = 0  # clamped [N]
Y_TORQUE: Final = slice(1, 4)  # clamped [N m], body FLU
Y_SAT_THRUST: Final = 4
Y_SAT_TORQUE: Final = 5
Y_LAM_NEXT: Final = 6  # lambda at the next step (speed mode)
Y_EX: Final = slice(7, 10)  # payload position error x_l - x_d [m]
Y_EV: Final = slice(10, 13)  # payload velocity error [m/s]
Y_EQ: Final = slice(13, 16)  # cable direction error e_q
Y_EQDOT: Final = slice(16, 19)  # cable direction rate error [1/s]
Y_ER: Final = slice(19, 22)  # attitude error e_R
Y_EW: Final = slice(22, 25)  # angular rate error e_Omega [rad/s]
Y_QC: Final = slice(25, 28)  # commanded cable direction q_c
Y_RC: Final = slice(28, 37)  # commanded attitude R_c, column-major
Y_WC: Final = slice(37, 40)  # Omega_c [rad/s]
Y_XD: Final = slice(40, 43)  # x_d [m]
Y_VD: Final = slice(43, 46)  # v_d [m/s]
Y_F: Final = 46  # thrust before the clamp [N]
Y_U: Final = slice(47, 50)  # torque before the clamp [N m]
Y_A: Final = slice(50, 53)  # the payload loop's force A [N]
Y_E_S: Final = slice(53, 55)  # s(x_l) - s(x_d): the error across the path [m]
N_OUT: Final = 55


def hat(v: Any) -> Any:
    """Skew matrix of a 3-vector (casadi).

    Parameters
    ----------
    v : casadi.SX, shape (3,)
        The vector.

    Returns
    -------
    casadi.SX, shape (3, 3)
        ``hat(v)`` with ``hat(v) w = v x w``.
    """
    return ca.vertcat(ca.horzcat(0, -v[2], v[1]), ca.horzcat(v[2], 0, -v[0]),
                      ca.horzcat(-v[1], v[0], 0))


def vee(m: Any) -> Any:
    """Inverse of :func:`hat` (the skew part of ``m``).

    Parameters
    ----------
    m : casadi.SX, shape (3, 3)
        A skew (or any) matrix.

    Returns
    -------
    casadi.SX, shape (3,)
        The vector ``v`` with ``hat(v)`` the skew part's.
    """
    return ca.vertcat(m[2, 1], m[0, 2], m[1, 0])


def _normalize(v: Any) -> Any:
    return v / ca.norm_2(v)


def attitude_from(b3: Any, heading_rad: Any) -> Any:
    """R_c with third column ``b3`` whose ZYX yaw is ``heading_rad``: ``b1`` is in the vertical
    plane of the heading direction (n x b3 with n the horizontal normal of that plane), so the
    heading means what the mission's ``heading_deg`` means for the transverse controller.

    Parameters
    ----------
    b3 : casadi.SX, shape (3,)
        The unit thrust direction, world z-up.
    heading_rad : casadi.SX
        The heading [rad] (from x towards y).

    Returns
    -------
    casadi.SX, shape (3, 3)
        R_c, body FLU -> world.
    """
    n = ca.vertcat(-ca.sin(heading_rad), ca.cos(heading_rad), 0)
    b1 = _normalize(ca.cross(n, b3))
    b2 = ca.cross(b3, b1)
    return ca.horzcat(b1, b2, b3)


def _d(expr: Any, jet: Any, shift: Any) -> Any:
    """Time derivative of ``expr`` of a jet (the columns of ``jet`` hold the derivatives 0..k-1,
    ``shift`` their derivatives 1..k), as a matrix of the shape of ``expr``."""
    out = ca.jtimes(ca.vec(expr), jet, shift)
    return ca.reshape(out, expr.size1(), expr.size2())


@dataclass(frozen=True)
class FlatReference:
    """Symbolic flat outputs of a load trajectory and a heading (derivatives of ``x_d`` 0..6)."""

    q: Any
    q_dot: Any
    q_ddot: Any
    force_n: Any
    R: Any
    omega: Any
    omega_dot: Any


def flat_reference(xj: Any, psij: Any, p: VehicleParams, cable_length_m: Any = None,
                   force_load_n: Any = None, force_quad_n: Any = None) -> FlatReference:
    """The flat map of Sreenath et al. (Sec. III): from the payload's trajectory jet ``xj``
    (3 x 7, column k = k-th derivative) and the heading jet ``psij`` (3: psi, psi', psi''),
    the cable direction and its derivatives, the thrust vector, the attitude and its rate.

    ``cable_length_m`` (default: the design one) and constant external forces on the payload
    and on the vehicle (world z-up [N], default none) make it the flat map of the forced model:
    the cable pulls the payload with ``m_l (a_l + g e3) - F_l``, so ``q`` is along minus that,
    and ``f R e3 = m_q (a_q + g e3) + m_l (a_l + g e3) - F_l - F_q``.

    Parameters
    ----------
    xj : casadi.SX, shape (3, 7)
        The payload trajectory's jet [m, m/s, ...], world z-up.
    psij : casadi.SX, shape (3,)
        The heading jet [rad, rad/s, rad/s^2].
    p : VehicleParams
        The vehicle (masses [kg], gravity [m/s^2], cable [m]).
    cable_length_m : casadi.SX, optional
        The cable length [m]; None: ``p.cable_length_m``.
    force_load_n, force_quad_n : casadi.SX, shape (3,), optional
        Constant external forces [N, world z-up] on the payload and on the vehicle.

    Returns
    -------
    FlatReference
        q, its rates, the force [N], R (body FLU -> world), omega [rad/s] and its rate.
    """
    jet = ca.vertcat(ca.vec(xj[:, :-1]), psij[:2])
    shift = ca.vertcat(ca.vec(xj[:, 1:]), psij[1:])
    mq, ml, g = p.quad_mass_kg, p.payload_mass_kg, p.gravity_m_s2
    L = p.cable_length_m if cable_length_m is None else cable_length_m
    fl = ca.DM.zeros(3) if force_load_n is None else force_load_n
    fq = ca.DM.zeros(3) if force_quad_n is None else force_quad_n
    e3 = ca.DM([0.0, 0.0, 1.0])
    t = xj[:, 2] + g * e3
    q = -_normalize(ml * t - fl)  # the tension pulls the payload along -q
    q1 = _d(q, jet, shift)
    q2 = _d(q1, jet, shift)
    force = (mq + ml) * t - mq * L * q2 - fl - fq
    R = attitude_from(_normalize(force), psij[0])
    omega = vee(R.T @ _d(R, jet, shift))
    omega_dot = _d(omega, jet, shift)
    return FlatReference(q, q1, q2, force, R, omega, omega_dot)


def command_rates(xj: Any, err: Any, gains: GeometricGains, p: VehicleParams,
                  cable_length_m: Any = None, force_load_n: Any = None) -> tuple[Any, Any]:
    """q_c_dot and q_c_ddot: the time derivatives of ``q_c = -A/|A|`` along the trajectory (jet
    ``xj``, 3 x 7) and the payload loop's ideal closed loop ``e_ddot = -kx e - kv e_dot`` from
    the error ``err = (e_x, e_v)`` (3 x 2). On the trajectory they are the flat ones; off it they
    carry the rate of the feedback's own correction, which the cable loop must follow too.
    ``cable_length_m`` and a constant force on the payload ``force_load_n`` (world z-up [N]) as
    in :func:`flat_reference` (defaults: the design cable, no force).

    Parameters
    ----------
    xj : casadi.SX, shape (3, 7)
        The payload trajectory's jet, world z-up.
    err : casadi.SX, shape (3, 2)
        Position and velocity errors of the payload [m, m/s].
    gains : GeometricGains
        The payload loop's gains kx, kv.
    p : VehicleParams
        The vehicle.
    cable_length_m : casadi.SX, optional
        The cable length [m]; None: the design one.
    force_load_n : casadi.SX, shape (3,), optional
        A constant force on the payload [N, world z-up].

    Returns
    -------
    tuple of (casadi.SX, casadi.SX)
        q_c_dot [1/s] and q_c_ddot [1/s^2], shape (3,) each.
    """
    mq, ml, g = p.quad_mass_kg, p.payload_mass_kg, p.gravity_m_s2
    L = p.cable_length_m if cable_length_m is None else cable_length_m
    fl = ca.DM.zeros(3) if force_load_n is None else force_load_n
    e3 = ca.DM([0.0, 0.0, 1.0])
    e, e1 = err[:, 0], err[:, 1]
    e2 = -gains.kx * e - gains.kv * e1
    jet = ca.vertcat(ca.vec(xj[:, :-1]), e, e1)
    shift = ca.vertcat(ca.vec(xj[:, 1:]), e1, e2)
    qd = -_normalize(ml * (xj[:, 2] + g * e3) - fl)
    qd1 = _d(qd, jet, shift)
    A = ((mq + ml) * (-gains.kx * e - gains.kv * e1 + xj[:, 2] + g * e3)
         + mq * L * ca.dot(qd1, qd1) * qd - (mq + ml) / ml * fl)
    qc = -_normalize(A)
    qc1 = _d(qc, jet, shift)
    return qc1, _d(qc1, jet, shift)


def _jet_of_sigma(path: Path, lamj: list[Any]) -> list[Any]:
    """Derivatives 0..6 of sigma(lambda(t)) from the jet of lambda (7 entries)."""
    lam = ca.SX.sym("lam", N_JET)
    out = [path.sigma(lam[0])]
    for _ in range(ORDER):
        out.append(ca.jtimes(out[-1], lam[:-1], lam[1:]))
    fn = ca.Function("sigma_jet", [lam], [ca.horzcat(*out)])
    jets = fn(ca.vertcat(*lamj))
    return [jets[:, k] for k in range(N_JET)]


def build_geometric_law(ctrl: GeometricController) -> ca.Function:
    """``law(p[N_IN]) -> y[N_OUT]`` for one configuration (layouts: the ``P_*``, ``Y_*``).

    Parameters
    ----------
    ctrl : GeometricController
        The controller whose vehicle, gains and reference mode the law is built for.

    Returns
    -------
    casadi.Function
        The law (cse=True).
    """
    par, gains, mode = ctrl.params, ctrl.gains, ctrl.reference.mode
    p = ca.SX.sym("p", N_IN)
    x, t, lam, integ = p[P_X], p[P_T], p[P_LAM], p[P_INTEGRAL]
    trs = [p[P_TRANSITIONS.start + i * N_TRANSITION: P_TRANSITIONS.start + (i + 1) * N_TRANSITION]
           for i in range(N_TRS)]
    r_lam, ox, oy, oz, r_psi = (_transition_at(q, t) for q in trs)
    if mode is RefMode.SPEED:
        lamj = [lam[0], *r_lam[:ORDER]]
        dt = ctrl.dt_s
        # lambda over the step: the Taylor series of the rate transition (a degree-13
        # polynomial; the remainder, dt^8 r^(7)/8!, is far below rounding)
        lam_next = lam[0] + sum(r_lam[k] * dt ** (k + 1) / math.factorial(k + 1)
                                for k in range(ORDER + 1))
    elif mode is RefMode.STOP:
        lamj = list(r_lam)
        lam_next = lam[0]
    else:  # constant acceleration from the start's rate; the caller integrates lambda
        lamj = [lam[0], lam[1], ca.SX(ctrl.reference.acceleration)] + [ca.SX(0)] * (ORDER - 2)
        lam_next = lam[0]
    sig = _jet_of_sigma(ctrl.path, lamj)
    xj = ca.horzcat(*(sig[k] + ca.vertcat(ox[k], oy[k], oz[k]) for k in range(N_JET)))
    psij = ca.vertcat(r_psi[0], r_psi[1], r_psi[2])
    # the estimates (compensate): constant along the flow, like the trajectory's parameters
    f_l, f_q, L = p[P_FORCE_LOAD], p[P_FORCE_QUAD], p[P_CABLE]
    xs, ps = ca.SX.sym("xj", 3, N_JET), ca.SX.sym("psij", 3)
    es, ls, fls, fqs = (ca.SX.sym("err", 3, 2), ca.SX.sym("L"), ca.SX.sym("fl", 3),
                        ca.SX.sym("fq", 3))
    sym = flat_reference(xs, ps, par, ls, fls, fqs)
    rates = command_rates(xs, es, gains, par, ls, fls)
    flat = ca.Function("flat", [xs, ps, es, ls, fls, fqs],
                       [*rates, sym.omega, sym.omega_dot])

    mq, ml, g = par.quad_mass_kg, par.payload_mass_kg, par.gravity_m_s2
    e3 = ca.DM([0.0, 0.0, 1.0])
    xl, vl, xq, vq = x[S.LOAD_POS], x[S.LOAD_VEL], x[S.QUAD_POS], x[S.QUAD_VEL]
    eul, w = x[S.EULER], x[S.RATE]
    R = rotation_zyx(eul[0], eul[1], eul[2])
    d = xl - xq
    dn = ca.norm_2(d)
    q = d / dn
    q_dot = (vl - vq - ca.dot(q, vl - vq) * q) / dn  # the radial part is the stretch, not q_dot
    # payload position loop
    ex = xl - xj[:, 0]
    ev = vl - xj[:, 1]
    # the loops' gains are per unit of these (see the gains), at the design cable length: the
    # estimated one enters the model's terms only
    m_tot, m_cable = mq + ml, mq * par.cable_length_m
    # the integral acts across the path only, as the transverse controller's (on xi1, zeta1):
    # on the path's transverse map s (zero on the path), pulled back along its gradient
    s_l = ctrl.path.s(xl)
    e_s = s_l - ctrl.path.s(xj[:, 0])
    grad_s = ca.jacobian(s_l, x)[:, S.LOAD_POS]  # 2 x 3
    # A: what the whole system must feel, (m_q + m_l)(a_l + g e3) + m_q L |q_dot|^2 q, with the
    # payload's own force taken out along the cable's direction: the cable must pull the
    # payload with m_l (a_l + g e3) - F_l (docs/geometric-controller.md, *Estimates*)
    A = (-gains.kx * m_tot * ex - gains.kv * m_tot * ev + (mq + ml) * (xj[:, 2] + g * e3)
         - (gains.ki * m_tot if ctrl.integral else 0.0) * (grad_s.T @ integ)
         + mq * L * ca.dot(q_dot, q_dot) * q - m_tot / ml * f_l)
    qc = -_normalize(A)
    qc_dot, qc_ddot, wc, wc_dot = flat(xj, psij, ca.horzcat(ex, ev), L, f_l, f_q)
    # cable direction loop on S^2
    eq = ca.cross(q, ca.cross(q, qc))
    eq_dot = q_dot - ca.cross(ca.cross(qc, qc_dot), q)
    f_n = ca.dot(A, q) * q
    f_pd = -gains.kq * m_cable * eq - gains.kw * m_cable * eq_dot
    f_ff = (mq * L * ca.dot(q, ca.cross(qc, qc_dot)) * ca.cross(q, q_dot)
            + mq * L * ca.cross(ca.cross(qc, qc_ddot), q))
    # the forces' feedforward: -F_q cancels the vehicle's, + (m_q/m_l) F_l the payload's part
    # that the cable's rotation carries to the vehicle (zero without estimates)
    F = f_n - f_pd - f_ff - f_q + (mq / ml) * f_l
    thrust = ca.dot(F, R[:, 2])
    Rc = attitude_from(_normalize(F), r_psi[0])
    # attitude loop on SO(3)
    J = ca.diag(ca.DM(par.inertia_kg_m2))
    eR = 0.5 * vee(Rc.T @ R - R.T @ Rc)
    RtRc = R.T @ Rc
    ew = w - RtRc @ wc
    u = (-gains.kR * (J @ eR) - gains.kOmega * (J @ ew) + ca.cross(w, J @ w)
         - J @ (hat(w) @ RtRc @ wc - RtRc @ wc_dot))
    tmax = par.max_torque_nm
    torque = ca.fmin(ca.fmax(u, -tmax), tmax)
    sat_torque = ca.logic_or(ca.logic_or(torque[0] != u[0], torque[1] != u[1]),
                             torque[2] != u[2])
    lo, hi = ctrl.guards.min_thrust_n, par.max_thrust_n
    thrust_c = ca.fmin(ca.fmax(thrust, lo), hi)
    sat_thrust = thrust_c != thrust
    y = ca.vertcat(thrust_c, torque, sat_thrust, sat_torque, lam_next, ex, ev, eq, eq_dot, eR,
                   ew, qc, ca.vec(Rc), wc, xj[:, 0], xj[:, 1], thrust, u, A, e_s)
    assert y.numel() == N_OUT
    return ca.Function("tpf_geometric", [p], [y], ["p"], ["y"], {"cse": True})


@dataclass(frozen=True)
class GeometricErrors:
    """The loops' errors at one step (world z-up / body FLU)."""

    e_x_m: np.ndarray  # (3,) x_l - x_d
    e_v_m_s: np.ndarray  # (3,) v_l - v_d
    e_q: np.ndarray  # (3,) q x (q x q_c)
    e_q_dot_1_s: np.ndarray  # (3,) q_dot - (q_c x q_c_dot) x q
    e_R: np.ndarray  # (3,) (R_c^T R - R^T R_c)^v / 2
    e_omega_rad_s: np.ndarray  # (3,) Omega - R^T R_c Omega_c
    q_c: np.ndarray  # (3,) commanded cable direction (vehicle -> payload)
    R_c: np.ndarray  # (3, 3) commanded attitude, body to world
    omega_c_rad_s: np.ndarray  # (3,)
    x_d_m: np.ndarray  # (3,) the trajectory's point
    v_d_m_s: np.ndarray  # (3,)
    force_a_n: np.ndarray  # (3,) the payload loop's A
    thrust_unclamped_n: float
    torque_unclamped_nm: np.ndarray  # (3,)


@dataclass(frozen=True)
class GeometricCommand:
    """One step's output, saturated (same fields as the transverse controller's ``Command``
    where they mean the same; ``coords`` is None: there are no transverse coordinates)."""

    thrust_n: float
    torque_nm: np.ndarray  # (3,) body FLU
    saturated: bool
    errors: GeometricErrors
    coords: None = None


@dataclass
class GeometricController:
    """Sreenath-Lee-Kumar tracking of the path's moving point: call :meth:`step` once per
    control period with the plant state (18, world z-up); it returns the saturated command to
    hold over the next ``dt_s``. The first step after :meth:`reset` plans the trajectory from
    the payload's state then (the shaped approach starts on the payload)."""

    path: Path
    params: VehicleParams  # the design (nominal) parameters
    reference: Reference = field(default_factory=Reference)
    gains: GeometricGains = field(default_factory=GeometricGains)
    guards: Guards = field(default_factory=Guards)
    shaping: Shaping = field(default_factory=Shaping)
    integral: bool = False  # the integral of e_x (gain ``gains.ki``)
    dt_s: float = 0.005
    #: which estimates :meth:`compensate` lets into the law (forces, cable length; the tension
    #: is not a constant of this law's rigid-cable model)
    compensation: Compensation = field(default_factory=Compensation)
    #: "compiled" (C through :mod:`tpf_offboard.core.compiled`), "casadi" (the same Function on
    #: casadi's virtual machine) or "auto" (compiled where a C compiler is available)
    backend: str = "auto"

    def __post_init__(self) -> None:
        _check_parametrization(self.path)
        c = self.compensation
        # per-period constants of compensate(): the low-passes' gains, the vehicle force's choice
        self._gain = c.low_pass_gain(self.dt_s)
        self._gain_vehicle = c.low_pass_gain(self.dt_s, vehicle=True)
        self._takes_vehicle_force = c.takes_vehicle_force(VEHICLE_FORCE_DEFAULT)
        self.law_function = build_geometric_law(self)
        self._law = _make_law(self.law_function, self.backend)
        y = ca.SX.sym("y", 3)
        v = ca.SX.sym("v", 3)
        lam = ca.SX.sym("lam")
        along = self.path.along(y)
        self._start = ca.Function(
            "geometric_start", [y, v, lam],
            [along, ca.jtimes(along, y, v), self.path.sigma(lam),
             ca.jacobian(self.path.sigma(lam), lam)], {"cse": True})
        self.counters = SaturationCounters()
        self.reset()

    def reset(self, thrust_n: float | None = None) -> None:
        """Forget the trajectory and the time (the next step plans anew from the state then);
        ``thrust_n`` is accepted for the common interface (this law has no thrust state).

        Parameters
        ----------
        thrust_n : float, optional
            Ignored.
        """
        del thrust_n
        self.t_s = 0.0
        #: the estimates in effect: forces on the payload then the vehicle (6, world z-up
        #: [N]) and the cable length [m]; nominal: none, the design cable (the paper's law)
        self.force_n = np.zeros(6)
        self.cable_length_m = self.params.cable_length_m
        self._lam = np.zeros(2)
        self.integrator_m_s = np.zeros(2)
        self._transitions: tuple[Transition, ...] | None = None
        self.last_errors: GeometricErrors | None = None

    def _plan(self, x18: np.ndarray) -> tuple[Transition, ...]:
        sh, ref = self.shaping, self.reference
        on = sh.enabled
        xl, vl = x18[S.LOAD_POS], x18[S.LOAD_VEL]
        a0, rate0 = (float(v) for v in self._start(xl, vl, 0.0)[:2])
        _, _, sig, dsig = (np.asarray(v, dtype=float).ravel() for v in self._start(xl, vl, a0))
        off = xl - sig
        off_rate = vl - dsig * rate0
        t_app = duration_for(float(np.linalg.norm(off)), sh.max_accel_mps2,
                             sh.min_duration_s) if on else 0.0
        offsets = [Transition(float(off[i]), 0.0, 0.0, t_app, (float(off_rate[i]),))
                   for i in range(3)]
        if ref.mode is RefMode.SPEED:
            change = ref.speed - rate0
            t_eta = ramp_duration_for(change, sh.max_accel_mps2, sh.min_duration_s) if on else 0.0
            lam_tr = Transition(rate0, ref.speed, 0.0, t_eta)
        elif ref.mode is RefMode.STOP:
            delta = ref.stop_at - a0
            if self.path.along_period is not None:
                delta = _wrap(delta, self.path.along_period)
            t_eta = duration_for(delta, sh.max_accel_mps2, sh.min_duration_s) if on else 0.0
            lam_tr = Transition(a0, a0 + delta, 0.0, t_eta, (rate0,))
        else:
            lam_tr = Transition(0.0, 0.0, 0.0, 0.0)
        self._lam[:] = (a0, rate0)
        yaw0 = float(x18[S.YAW])
        turn = _wrap(ref.heading_rad - yaw0, 2 * math.pi)
        psi = Transition(yaw0, yaw0 + turn, 0.0, max(t_app, sh.min_duration_s) if on else 0.0)
        trs = (lam_tr, *offsets, psi)
        buf = self._law.inputs[0]
        buf[P_TRANSITIONS] = np.concatenate([transition_params(tr) for tr in trs])
        return trs

    def compensate(
        self,
        x18: np.ndarray,
        tension_n: float,
        force_bias_n: np.ndarray,
        cable_length_m: float,
    ) -> None:
        """Hand the estimator's view of the model's constants to the next :meth:`step`, as
        :attr:`compensation` selects: the external forces on the payload then the vehicle
        (shape (6,), world z-up [N]) as feedforward in the force ``F`` and the cable's
        commanded direction, the cable length [m] in the model's terms (the centripetal term,
        ``F_ff``, the flat rates; the gains stay those of the design length). ``tension_n`` is
        accepted for the common interface: the rigid-cable law has no tension constant (its
        tension follows from the accelerations).

        As for the transverse law, the payload force's component along the cable (which the
        estimator cannot tell from a change of tension) is moved to the vehicle: on a taut
        cable both act the same on the pair, and the payload loop would amplify it by
        ``(m_q + m_l)/m_l`` (at the estimated state ``x18``).

        Parameters
        ----------
        x18 : numpy.ndarray, shape (18,)
            The estimated state (world z-up, body FLU).
        tension_n : float
            The estimated tension [N] (ignored).
        force_bias_n : numpy.ndarray, shape (6,)
            The estimated external forces [N, world z-up], payload then vehicle.
        cable_length_m : float
            The estimated cable length [m].
        """
        del tension_n
        c = self.compensation
        a = self._gain
        vehicle = self._takes_vehicle_force
        if c.payload_force or vehicle:
            _, f = split_along_cable(x18, force_bias_n)  # a new array
            if not c.payload_force:
                f[:3] = 0.0
            if not vehicle:
                f[3:] = 0.0
            else:
                f[3:] = c.vehicle_force_in(x18, f[3:])
            # the same low-passes as the transverse law's
            self.force_n[:3] += a * (f[:3] - self.force_n[:3])
            self.force_n[3:] += self._gain_vehicle * (f[3:] - self.force_n[3:])
        if c.cable_length:
            self.cable_length_m += a * (float(cable_length_m) - self.cable_length_m)

    def set_link_delay(self, delay_s: float | None) -> None:
        """The link's one-way delay [s]: this law does not schedule on it (ignored).

        Parameters
        ----------
        delay_s : float or None
            The delay [s].
        """

    def planned_offset(self) -> float:
        """How far the shaped approach still wants the payload from the path now [m] (0 once
        the approach is over or before the first step).

        Returns
        -------
        float
            The distance [m].
        """
        if self._transitions is None:
            return 0.0
        return math.sqrt(sum(float(tr.at(self.t_s)[0]) ** 2 for tr in self._transitions[1:4]))

    def step(self, x18: np.ndarray) -> GeometricCommand:
        """One control step; raises :class:`ControllerRefusal` where the law cannot act.

        Parameters
        ----------
        x18 : numpy.ndarray, shape (18,)
            The plant state (estimate): world z-up, body FLU, :mod:`tpf_offboard.core.state` layout.

        Returns
        -------
        GeometricCommand
            Thrust [N] and body FLU torques [N m], saturated, with the loop errors.

        Raises
        ------
        ControllerRefusal
            A non-finite state or input, or a tilt past ``guards.max_tilt_rad``.
        """
        if not np.all(np.isfinite(x18)):
            raise ControllerRefusal("state estimate is not finite")
        g = self.guards
        tilt = max(abs(float(x18[S.ROLL])), abs(float(x18[S.PITCH])))
        if tilt > g.max_tilt_rad:
            raise ControllerRefusal(
                f"|roll| or |pitch| = {math.degrees(tilt):.1f} deg exceeds "
                f"{math.degrees(g.max_tilt_rad):.1f} deg (Euler singularity at 90 deg)")
        if self._transitions is None:
            self._transitions = self._plan(x18)
        law = self._law
        buf = law.inputs[0]
        buf[P_X] = x18
        buf[P_T] = self.t_s
        buf[P_LAM] = self._lam
        buf[P_INTEGRAL] = self.integrator_m_s
        buf[P_FORCE_LOAD] = self.force_n[:3]
        buf[P_FORCE_QUAD] = self.force_n[3:]
        buf[P_CABLE] = self.cable_length_m
        law.call()
        y = law.outputs[0]
        if not math.isfinite(float(y[Y_THRUST] + y[Y_TORQUE].sum())):
            raise ControllerRefusal("geometric law produced a non-finite command (|A| or |F| "
                                    "is zero: the commanded cable direction is undefined)")
        sat_thrust, sat_torque = bool(y[Y_SAT_THRUST]), bool(y[Y_SAT_TORQUE])
        mode, dt = self.reference.mode, self.dt_s
        if mode is RefMode.SPEED:
            self._lam[0] = y[Y_LAM_NEXT]
        elif mode is RefMode.ACCELERATION:
            a = self.reference.acceleration
            self._lam[0] += self._lam[1] * dt + 0.5 * a * dt * dt
            self._lam[1] += a * dt
        if self.integral:
            lim = INTEGRAL_LIMIT * self.params.gravity_m_s2 / self.gains.ki
            self.integrator_m_s = np.clip(self.integrator_m_s + dt * y[Y_E_S], -lim, lim)
        self.t_s += dt
        self.counters.steps += 1
        self.counters.thrust += sat_thrust
        self.counters.torque += sat_torque
        y = y.copy()
        self.last_errors = GeometricErrors(
            e_x_m=y[Y_EX], e_v_m_s=y[Y_EV], e_q=y[Y_EQ], e_q_dot_1_s=y[Y_EQDOT], e_R=y[Y_ER],
            e_omega_rad_s=y[Y_EW], q_c=y[Y_QC], R_c=y[Y_RC].reshape(3, 3, order="F"),
            omega_c_rad_s=y[Y_WC], x_d_m=y[Y_XD], v_d_m_s=y[Y_VD], force_a_n=y[Y_A],
            thrust_unclamped_n=float(y[Y_F]), torque_unclamped_nm=y[Y_U])
        return GeometricCommand(thrust_n=float(y[Y_THRUST]), torque_nm=y[Y_TORQUE],
                                saturated=sat_thrust or sat_torque, errors=self.last_errors)


def _wrap(a: float, period: float) -> float:
    return (a + 0.5 * period) % period - 0.5 * period


#: how far along(sigma(lam)) may be from lam [along units] for the trajectory to be the path's
PARAM_TOL: Final = 1e-6


def _check_parametrization(path: Path) -> None:
    """The trajectory moves sigma's parameter at the speed reference, which is the along
    coordinate's rate: that needs along(sigma(lam)) = lam (true of every built-in path)."""
    lam = np.linspace(path.domain[0], path.domain[1], 7)[1:-1]
    for v in lam:
        a = float(path.along(path.sigma(v)))
        err = a - v
        if path.along_period is not None:
            err = _wrap(err, path.along_period)
        if not abs(err) <= PARAM_TOL * max(1.0, abs(v)):
            raise ValueError(f"path {path.name}: along(sigma({v:.3g})) = {a:.6g}, not {v:.6g}: the "
                             "geometric controller needs sigma parametrized by the along "
                             "coordinate")


def _make_law(fn: ca.Function, backend: str) -> CompiledFunction | VMFunction:
    """The evaluator of ``backend``, as the transverse law's: compiled C, or casadi's virtual
    machine (the fallback of "auto" where no C compiler is available)."""
    if backend not in ("auto", "compiled", "casadi"):
        raise ValueError(f"backend {backend!r}: expected auto, compiled or casadi")
    if backend == "casadi":
        return VMFunction(fn)
    if backend == "compiled":
        return CompiledFunction(fn)
    return try_compile(fn, "geometric control law") or VMFunction(fn)
