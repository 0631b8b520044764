"""The dynamics, one source of truth: pure ``f(x, u, params)`` written in casadi.

Frames: world z-up (gravity is ``-g e3``), body z-up with thrust along ``+b3``; attitude as ZYX
roll-pitch-yaw Euler angles, ``R = Rz(psi) Ry(theta) Rx(phi)`` maps body to world.

Two models share the state layout of :mod:`tpf_offboard.core.state` (x1..x18):

* ``paper``: eq. (2) with the tension ``T`` a constant parameter (default ``m_l g``), i.e. the
  cable force ``(T/L)(x_l - x_q)`` of a zero-rest-length spring. It is the controller's design
  model; :func:`paper_extended_rhs` adds the dynamic extension (7)-(9) (x19 = thrust, x20 = rate).
* ``rigid``: the inextensible taut cable; the tension comes from the constraint
  ``|x_l - x_q| = L`` (see :func:`rigid_tension`). It is the physical truth of the plant.

Inputs are ``u = (tau1, tau2, tau3 [N m], u_t [N])`` for both models.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, TypeAlias

import casadi as ca
import numpy as np

from tpf_offboard.core import state as S
from tpf_offboard.core.params import VehicleParams

Sym: TypeAlias = ca.SX


def rotation_zyx(phi: Sym, theta: Sym, psi: Sym) -> Sym:
    """Body-to-world rotation ``R = Rz(psi) Ry(theta) Rx(phi)`` (body FLU -> world ENU).

    Parameters
    ----------
    phi, theta, psi : casadi.SX
        Roll, pitch, yaw [rad] (ZYX Euler angles).

    Returns
    -------
    casadi.SX, shape (3, 3)
        R; its columns are the body axes in the world frame (``R[:, 2]`` the thrust direction).
    """
    cf, sf = ca.cos(phi), ca.sin(phi)
    ct, st = ca.cos(theta), ca.sin(theta)
    cp, sp = ca.cos(psi), ca.sin(psi)
    return ca.vertcat(
        ca.horzcat(cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf),
        ca.horzcat(sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf),
        ca.horzcat(-st, ct * sf, ct * cf),
    )


def euler_rate_matrix(phi: Sym, theta: Sym) -> Sym:
    """M(phi, theta) with ``d/dt (phi, theta, psi) = M Omega``.

    Parameters
    ----------
    phi, theta : casadi.SX
        Roll and pitch [rad].

    Returns
    -------
    casadi.SX, shape (3, 3)
        M; ``Omega`` is the body rate [rad/s], body FLU. Singular at ``theta = +-pi/2``.
    """
    cf, sf = ca.cos(phi), ca.sin(phi)
    ct, tt = ca.cos(theta), ca.tan(theta)
    return ca.vertcat(
        ca.horzcat(1, sf * tt, cf * tt),
        ca.horzcat(0, cf, -sf),
        ca.horzcat(0, sf / ct, cf / ct),
    )


def _split(x: Sym) -> tuple[Sym, Sym, Sym, Sym, Sym, Sym]:
    return (x[S.LOAD_POS], x[S.LOAD_VEL], x[S.QUAD_POS], x[S.QUAD_VEL], x[S.EULER], x[S.RATE])


def _attitude_rhs(euler: Sym, rate: Sym, torque: Sym, p: VehicleParams) -> tuple[Sym, Sym]:
    # vertcat: the inertia may be symbolic (the plant's parametric step takes it at run time)
    J = ca.diag(ca.vertcat(*p.inertia_kg_m2))
    euler_dot = euler_rate_matrix(euler[0], euler[1]) @ rate
    rate_dot = ca.solve(J, torque - ca.cross(rate, J @ rate))
    return euler_dot, rate_dot


def _e3() -> ca.DM:
    return ca.DM([0.0, 0.0, 1.0])


def paper_rhs(
    x: Sym,
    u: Sym,
    p: VehicleParams,
    tension_n: float | Sym | None = None,
    force_load_n: Sym | None = None,
    force_quad_n: Sym | None = None,
    cable_length_m: float | Sym | None = None,
) -> Sym:
    """Eq. (2): the paper model's right-hand side.

    Parameters
    ----------
    x : casadi.SX, shape (18,)
        Plant state (:mod:`tpf_offboard.core.state`): payload and vehicle position [m] and
        velocity [m/s] world ENU, Euler angles [rad], body rate [rad/s] body FLU.
    u : casadi.SX, shape (4,)
        Torques tau1..tau3 [N m] body FLU and thrust u_t [N].
    p : VehicleParams
        Masses, cable length, gravity, inertia (numbers or symbols).
    tension_n : float or casadi.SX, optional
        Cable tension [N]; default ``m_l g`` (the paper's constant).
    force_load_n, force_quad_n : casadi.SX, shape (3,), optional
        External forces [N] world ENU on the payload and on the vehicle; default none.
    cable_length_m : float or casadi.SX, optional
        Cable length [m]; default ``p``'s.

    Returns
    -------
    casadi.SX, shape (18,)
        xdot. Symbols among the constants become run-time parameters of whatever is built on it
        (the control law's estimates).
    """
    T = p.hover_tension_n if tension_n is None else tension_n
    xl, vl, xq, vq, euler, rate = _split(x)
    g = p.gravity_m_s2
    L = p.cable_length_m if cable_length_m is None else cable_length_m
    R = rotation_zyx(euler[0], euler[1], euler[2])
    al = -T / (p.payload_mass_kg * L) * (xl - xq) - g * _e3()
    aq = u[S.U_THRUST] / p.quad_mass_kg * R[:, 2] - g * _e3() + T / (p.quad_mass_kg * L) * (xl - xq)
    if force_load_n is not None:
        al = al + force_load_n / p.payload_mass_kg
    if force_quad_n is not None:
        aq = aq + force_quad_n / p.quad_mass_kg
    euler_dot, rate_dot = _attitude_rhs(euler, rate, u[S.TORQUE], p)
    return ca.vertcat(vl, al, vq, aq, euler_dot, rate_dot)


def paper_extended_rhs(
    x: Sym,
    v: Sym,
    p: VehicleParams,
    tension_n: float | Sym | None = None,
    force_load_n: Sym | None = None,
    force_quad_n: Sym | None = None,
    cable_length_m: float | Sym | None = None,
) -> Sym:
    """Eqs. (7)-(9): the dynamic extension of the thrust.

    Parameters
    ----------
    x : casadi.SX, shape (20,)
        x1..x18 as in :func:`paper_rhs`, z1 = thrust [N], z2 = its rate [N/s].
    v : casadi.SX, shape (4,)
        Torques tau1..tau3 [N m] body FLU and u_d = thrust acceleration [N/s^2].
    p, tension_n, force_load_n, force_quad_n, cable_length_m
        As in :func:`paper_rhs`.

    Returns
    -------
    casadi.SX, shape (20,)
        xdot.
    """
    u = ca.vertcat(v[S.TORQUE], x[S.THRUST])
    xdot = paper_rhs(x[: S.N_PLANT], u, p, tension_n, force_load_n, force_quad_n, cable_length_m)
    return ca.vertcat(xdot, x[S.THRUST_RATE], v[3])


def rigid_tension(
    x: Sym,
    u: Sym,
    p: VehicleParams,
    force_load_n: Sym | None = None,
    force_quad_n: Sym | None = None,
) -> Sym:
    """Taut-cable tension from the constraint ``|x_l - x_q| = L`` (docs/model.md).

    ``T = m_l m_q/(m_l + m_q) (|v_l - v_q|^2/L + rho.F_l/m_l - rho.(f + F_q)/m_q)`` with ``rho``
    the unit vector quad -> load, ``f = u_t R b3`` the thrust.

    Parameters
    ----------
    x : casadi.SX, shape (18,)
        Plant state (as :func:`paper_rhs`).
    u : casadi.SX, shape (4,)
        Torques [N m] body FLU and thrust [N].
    p : VehicleParams
        Masses and cable length.
    force_load_n, force_quad_n : casadi.SX, shape (3,), optional
        External forces [N] world ENU on the payload and on the vehicle.

    Returns
    -------
    casadi.SX, scalar
        Tension [N]; negative means the cable would go slack.
    """
    euler = x[S.EULER]
    R = rotation_zyx(euler[0], euler[1], euler[2])
    # the first twelve states are the two bodies' positions and velocities
    return point_mass_tension(x[:12], u[S.U_THRUST] * R[:, 2], p, force_load_n, force_quad_n)


def point_mass_tension(
    x12: Sym,
    thrust_n: Sym,
    p: VehicleParams,
    force_load_n: Sym | None = None,
    force_quad_n: Sym | None = None,
) -> Sym:
    """The taut cable's tension [N] of :func:`point_mass_rhs` (:func:`rigid_tension` with the
    thrust vector given); negative means the cable would go slack.

    Parameters
    ----------
    x12, thrust_n, p, force_load_n, force_quad_n
        As :func:`point_mass_rhs`.

    Returns
    -------
    casadi.SX, scalar
        Tension [N].
    """
    xl, vl = x12[S.LOAD_POS], x12[S.LOAD_VEL]
    xq, vq = x12[S.QUAD_POS], x12[S.QUAD_VEL]
    d = xl - xq
    rho = d / ca.norm_2(d)
    f = thrust_n
    if force_quad_n is not None:
        f = f + force_quad_n
    mq, ml, L = p.quad_mass_kg, p.payload_mass_kg, p.cable_length_m
    w = vl - vq
    ext = 0 if force_load_n is None else ca.dot(rho, force_load_n) / ml
    return ml * mq / (ml + mq) * (ca.dot(w, w) / L + ext - ca.dot(rho, f) / mq)


def point_mass_rhs(
    x12: Sym,
    thrust_n: Sym,
    p: VehicleParams,
    force_load_n: Sym | None = None,
    force_quad_n: Sym | None = None,
) -> Sym:
    """The translational part of the rigid model with the thrust vector as the input: the
    vehicle a point mass, the cable taut (its tension :func:`rigid_tension`'s). The recovery's
    planner (:mod:`tpf_offboard.control.planner`) predicts with it; the attitude that points
    the thrust is left to the loop under it.

    Parameters
    ----------
    x12 : casadi.SX, shape (12,)
        The first twelve states of :mod:`tpf_offboard.core.state` (payload and vehicle
        positions [m] and velocities [m/s], world z-up).
    thrust_n : casadi.SX, shape (3,)
        The thrust vector [N], world z-up.
    p : VehicleParams
        Masses, gravity and cable length.
    force_load_n, force_quad_n : casadi.SX, shape (3,), optional
        External forces [N] world z-up.

    Returns
    -------
    casadi.SX, shape (12,)
        d x12 / dt.
    """
    xl, vl = x12[S.LOAD_POS], x12[S.LOAD_VEL]
    xq, vq = x12[S.QUAD_POS], x12[S.QUAD_VEL]
    T = point_mass_tension(x12, thrust_n, p, force_load_n, force_quad_n)
    al, aq = _cable_accelerations(xl, xq, thrust_n, T, p, force_load_n, force_quad_n)
    return ca.vertcat(vl, al, vq, aq)


def cable_rhs(
    x: Sym,
    u: Sym,
    p: VehicleParams,
    tension_n: Sym,
    force_load_n: Sym | None = None,
    force_quad_n: Sym | None = None,
) -> Sym:
    """xdot of the two bodies joined by a cable that pulls with ``tension_n`` along rho.

    Parameters
    ----------
    x : casadi.SX, shape (18,)
        Plant state (as :func:`paper_rhs`).
    u : casadi.SX, shape (4,)
        Torques [N m] body FLU and thrust [N].
    p : VehicleParams
        Masses, gravity, inertia.
    tension_n : casadi.SX
        Tension [N] (:func:`rigid_tension` when taut, 0 when slack).
    force_load_n, force_quad_n : casadi.SX, shape (3,), optional
        External forces [N] world ENU.

    Returns
    -------
    casadi.SX, shape (18,)
        xdot.
    """
    xl, vl, xq, vq, euler, rate = _split(x)
    R = rotation_zyx(euler[0], euler[1], euler[2])
    al, aq = _cable_accelerations(xl, xq, u[S.U_THRUST] * R[:, 2], tension_n, p, force_load_n,
                                  force_quad_n)
    euler_dot, rate_dot = _attitude_rhs(euler, rate, u[S.TORQUE], p)
    return ca.vertcat(vl, al, vq, aq, euler_dot, rate_dot)


def _cable_accelerations(xl: Sym, xq: Sym, thrust_n: Sym, tension_n: Sym, p: VehicleParams,
                         force_load_n: Sym | None,
                         force_quad_n: Sym | None) -> tuple[Sym, Sym]:
    """The payload's and the vehicle's accelerations [m/s^2] (world z-up) under gravity, the
    thrust vector ``thrust_n`` [N], the cable's pull ``tension_n`` [N] along it and the
    external forces (the rigid plant's and the planner's point-mass model's one copy)."""
    g = p.gravity_m_s2
    d = xl - xq
    rho = d / ca.norm_2(d)
    fl = 0 if force_load_n is None else force_load_n
    fq = 0 if force_quad_n is None else force_quad_n
    al = (-tension_n * rho + fl) / p.payload_mass_kg - g * _e3()
    aq = (thrust_n + tension_n * rho + fq) / p.quad_mass_kg - g * _e3()
    return al, aq


@dataclass(frozen=True)
class ModelFunctions:
    """casadi Functions built once for one parameter set (``cse=True``).

    * ``paper(x[18], u[4]) -> xdot[18]``
    * ``paper_extended(x[20], v[4]) -> xdot[20]``
    * ``rigid(x[18], u[4], f_load[3], f_quad[3]) -> (xdot[18], tension[1])``
    * ``slack(x[18], u[4], f_load[3], f_quad[3]) -> xdot[18]`` (free flight, no cable force)
    """

    params: VehicleParams
    paper: ca.Function
    paper_extended: ca.Function
    rigid: ca.Function
    slack: ca.Function


def build_model_functions(p: VehicleParams) -> ModelFunctions:
    """The model's casadi Functions for one parameter set, built once (``cse=True``).

    Parameters
    ----------
    p : VehicleParams
        The vehicle.

    Returns
    -------
    ModelFunctions
        ``paper``, ``paper_extended``, ``rigid`` (with the tension) and ``slack``.
    """
    x = ca.SX.sym("x", S.N_PLANT)
    xe = ca.SX.sym("x", S.N_EXTENDED)
    u = ca.SX.sym("u", S.N_INPUT)
    fl = ca.SX.sym("f_load", 3)
    fq = ca.SX.sym("f_quad", 3)
    opts = {"cse": True}
    T = rigid_tension(x, u, p, fl, fq)
    return ModelFunctions(
        params=p,
        paper=ca.Function("paper", [x, u], [paper_rhs(x, u, p)], opts),
        paper_extended=ca.Function(
            "paper_extended", [xe, u], [paper_extended_rhs(xe, u, p)], opts
        ),
        rigid=ca.Function(
            "rigid", [x, u, fl, fq], [cable_rhs(x, u, p, T, fl, fq), T], opts
        ),
        slack=ca.Function("slack", [x, u, fl, fq], [cable_rhs(x, u, p, ca.SX(0), fl, fq)], opts),
    )


def hover_state(
    p: VehicleParams, load_pos_m: tuple[float, float, float], yaw_rad: float = 0.0
) -> np.ndarray:
    """State at rest with the payload hanging a cable length below the vehicle.

    Parameters
    ----------
    p : VehicleParams
        The vehicle (its cable length).
    load_pos_m : (float, float, float)
        Payload position [m], world ENU.
    yaw_rad : float
        Heading [rad].

    Returns
    -------
    numpy.ndarray, shape (18,)
        The plant state (velocities, roll, pitch and rates zero).
    """
    x = np.zeros(S.N_PLANT)
    x[S.LOAD_POS] = load_pos_m
    x[S.QUAD_POS] = np.asarray(load_pos_m) + np.array([0.0, 0.0, p.cable_length_m])
    x[S.YAW] = yaw_rad
    return x


def project_on_cable(
    x: np.ndarray, p: VehicleParams, length_m: float | None = None
) -> np.ndarray:
    """The state put back on ``|x_l - x_q| = L`` with no radial relative velocity, keeping the
    centre of mass and the total momentum (after each taut step of the plant and the estimator).

    Parameters
    ----------
    x : numpy.ndarray, shape (18,) or more
        Plant state (world ENU); entries past 18 are copied as they are.
    p : VehicleParams
        Masses and (default) cable length.
    length_m : float, optional
        Cable length [m]; default ``p``'s.

    Returns
    -------
    numpy.ndarray, shape of ``x``
        A projected copy.
    """
    L = p.cable_length_m if length_m is None else length_m
    out: np.ndarray = _projection(x, p, L, np.linalg.norm, np.dot, x.copy())
    return out


def cable_projection(x: ca.SX, p: VehicleParams, length_m: ca.SX | float) -> ca.SX:
    """:func:`project_on_cable` as a casadi expression, to be folded into compiled steps.

    Parameters
    ----------
    x : casadi.SX, shape (18,) or more
        Plant state.
    p : VehicleParams
        Masses.
    length_m : casadi.SX or float
        Cable length [m].

    Returns
    -------
    casadi.SX, shape of ``x``
        The projected state.
    """
    out: ca.SX = _projection(x, p, length_m, ca.norm_2, ca.dot, ca.SX(x))
    return out


def _projection(x: Any, p: VehicleParams, L: Any, norm: Any, dot: Any, out: Any) -> Any:
    """The projection's arithmetic, for numpy arrays or casadi expressions (``norm``, ``dot``
    of that kind), written into ``out`` (a copy of ``x``)."""
    ml, mq = p.payload_mass_kg, p.quad_mass_kg
    m = ml + mq
    xl, xq = x[S.LOAD_POS], x[S.QUAD_POS]
    vl, vq = x[S.LOAD_VEL], x[S.QUAD_VEL]
    d = xl - xq
    rho = d / norm(d)
    c = (ml * xl + mq * xq) / m
    vc = (ml * vl + mq * vq) / m
    w = vl - vq
    w = w - dot(w, rho) * rho
    out[S.LOAD_POS] = c + (mq / m) * L * rho
    out[S.QUAD_POS] = c - (ml / m) * L * rho
    out[S.LOAD_VEL] = vc + (mq / m) * w
    out[S.QUAD_VEL] = vc - (ml / m) * w
    return out
