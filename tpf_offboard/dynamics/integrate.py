"""The one RK4 of the project: the classic four-stage step as casadi expressions, shared by the
plant's steps (:mod:`tpf_offboard.dynamics.plant`) and the estimator's prediction
(:mod:`tpf_offboard.estimation.ekf`)."""

from __future__ import annotations

from collections.abc import Callable

import casadi as ca


def rk4_step(rhs: Callable[[ca.SX], ca.SX], x: ca.SX, h: ca.SX | float) -> tuple[ca.SX, ca.SX]:
    """One RK4 step of ``dx/dt = rhs(x)``.

    Parameters
    ----------
    rhs : callable
        The right-hand side as a function of the state alone (inputs, forces and parameters
        closed over), returning casadi expressions of ``x``'s shape.
    x : casadi.SX
        The state at the start of the step.
    h : casadi.SX or float
        The step [s].

    Returns
    -------
    (casadi.SX, casadi.SX)
        The state after the step, and ``rhs(x)`` at the start of the step (the first stage,
        which the estimator linearises).
    """
    k1 = rhs(x)
    k2 = rhs(x + h / 2 * k1)
    k3 = rhs(x + h / 2 * k2)
    k4 = rhs(x + h * k3)
    return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4), k1
