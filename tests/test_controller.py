"""Transverse feedback linearization checked against the paper's own equations."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

from tpf_offboard.control.config import Envelope, Guards, Recovery, Reference
from tpf_offboard.control.gains import chain_gains
from tpf_offboard.control.shaping import Transition, smoothstep
from tpf_offboard.control.transverse import (
    ControllerRefusal,
    TransverseController,
    build_transverse_function,
    lie_chains,
)
from tpf_offboard.core import state as S
from tpf_offboard.core.params import default_vehicle
from tpf_offboard.dynamics.models import paper_extended_rhs
from tpf_offboard.paths import geometry as P

#: the law alone, without the large-signal supervisor
NO_SUPERVISOR = Envelope(recovery=Recovery(enabled=False))


def random_states(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    p = default_vehicle()
    xs = np.zeros((n, S.N_EXTENDED))
    for i in range(n):
        x = xs[i]
        x[S.LOAD_POS] = rng.uniform(-2, 2, 3) + np.array([0, 0, 10])
        x[S.LOAD_VEL] = rng.normal(0, 1, 3)
        x[S.QUAD_POS] = x[S.LOAD_POS] + rng.normal(0, 0.3, 3) + [0, 0, p.cable_length_m]
        x[S.QUAD_VEL] = rng.normal(0, 1, 3)
        x[S.EULER] = rng.uniform(-0.6, 0.6, 3)
        x[S.RATE] = rng.normal(0, 0.5, 3)
        x[S.THRUST] = rng.uniform(5, 14)
        x[S.THRUST_RATE] = rng.normal(0, 2)
    return xs


PATHS = [P.sine(), P.circle(), P.helix(), P.figure_eight(), P.line(), P.ellipse()]


@pytest.mark.parametrize("path", PATHS, ids=lambda p: p.name)
def test_lie_derivatives_of_the_inputs_vanish_below_the_relative_degree(path: P.Path) -> None:
    p = default_vehicle()
    lc = lie_chains(path, p)
    below = [ca.jacobian(lc.h[k], lc.x) @ lc.G for k in range(5)]
    fn = ca.Function("lg", [lc.x], [*below, ca.jacobian(lc.m[0], lc.x) @ lc.G])
    for x in random_states(20):
        outs = [np.asarray(o) for o in fn(x)]
        for k, o in enumerate(outs):
            assert np.max(np.abs(o)) < 1e-9, f"L_g L_f^{k} alpha != 0"
    # and the decoupling matrix itself is not zero: relative degree exactly {6, 6, 6, 2}
    D = np.asarray(build_transverse_function(path, p)(random_states(1)[0])[5])
    assert np.all(np.max(np.abs(D), axis=1) > 1e-3)


def test_det_D_matches_eq_16_for_the_sine_outputs() -> None:
    """|det D| = T^3 z1^2 cos(phi) / (det J L^3 m_l^3 m_q^3 cos(theta)) * d_psi alpha4 *
    |<d alpha1, d alpha2 x d alpha3>| (docs/model.md: the triple product of the gradients)."""
    p = default_vehicle()
    path = P.sine()
    fn = build_transverse_function(path, p)
    T = p.hover_tension_n
    L, ml, mq = p.cable_length_m, p.payload_mass_kg, p.quad_mass_kg
    detJ = float(np.prod(p.inertia_kg_m2))
    for x in random_states(50, seed=1):
        D = np.asarray(fn(x)[5])
        x1 = x[0]
        g1, g2, g3 = np.array([-math.cos(x1), 1, 0]), np.array([0, 0, 1.0]), np.array([1.0, 0, 0])
        triple = float(np.dot(g1, np.cross(g2, g3)))
        phi, th = x[S.ROLL], x[S.PITCH]
        den = detJ * L**3 * ml**3 * mq**3 * math.cos(th)
        want = T**3 * x[S.THRUST] ** 2 * math.cos(phi) / den
        want *= 1.0 * triple  # d_psi alpha4 = 1
        assert abs(np.linalg.det(D)) == pytest.approx(abs(want), rel=1e-9)


@pytest.mark.parametrize("path", [P.sine(), P.circle(), P.helix()], ids=lambda p: p.name)
def test_feedback_18_gives_chains_of_integrators(path: P.Path) -> None:
    """With u = D^-1(-L_f^r alpha + v), d/dt xi_i = xi_(i+1) and d/dt xi_6 = v (eq. 19).

    The time derivative along the closed-loop vector field is taken two ways: by automatic
    differentiation (exact) and by central differences (an independent check, looser)."""
    p = default_vehicle()
    fn = build_transverse_function(path, p)
    xs = ca.SX.sym("x", 20)
    us = ca.SX.sym("u", 4)
    f = ca.Function("f", [xs, us], [paper_extended_rhs(xs, us, p)])
    dir_s = ca.SX.sym("d", 20)
    chains = ca.vertcat(*fn(xs)[:4])
    ddt = ca.Function("ddt", [xs, dir_s], [ca.jtimes(chains, xs, dir_s)])
    rng = np.random.default_rng(7)
    h = 1e-4
    for x in random_states(10, seed=2):
        out = fn(x)
        c = np.concatenate([np.asarray(o).ravel() for o in out[:4]])
        lf, D = np.asarray(out[4]).ravel(), np.asarray(out[5])
        v = rng.normal(size=4)
        u = np.linalg.solve(D, -lf + v)
        xdot = np.asarray(f(x, u)).ravel()
        # (xi2..xi6, v_xi, zeta2..zeta6, v_zeta, eta2..eta6, v_eta, mu2, v_mu)
        want = np.r_[c[1:6], v[0], c[7:12], v[1], c[13:18], v[2], c[19], v[3]]
        exact = np.asarray(ddt(x, xdot)).ravel()
        assert np.allclose(exact, want, rtol=1e-8, atol=1e-8 * (1 + np.max(np.abs(c))))
        def at(step: float, x: np.ndarray = x, xdot: np.ndarray = xdot) -> np.ndarray:
            return np.concatenate([np.asarray(o).ravel() for o in fn(x + step * xdot)[:4]])

        # fourth-order central difference
        fd = (8 * (at(h) - at(-h)) - (at(2 * h) - at(-2 * h))) / (12 * h)
        assert np.allclose(fd, want, rtol=1e-5, atol=1e-6 * (1 + np.max(np.abs(c))))


def test_pole_placement_gains() -> None:
    poles = [-1.0, -2.0, -3.0, -4.0, -5.0, -6.0]
    k = chain_gains(poles)
    A = np.diag(np.ones(5), 1)
    A[-1, :] = -k
    assert np.allclose(np.sort(np.linalg.eigvals(A).real), sorted(poles), atol=1e-6)
    kc = chain_gains([-1 + 1j, -1 - 1j])
    assert np.allclose(kc, [2.0, 2.0])
    with pytest.raises(ValueError, match="conjugate"):
        chain_gains([-1 + 1j, -2])


def test_smooth_step_has_six_vanishing_derivatives_at_both_ends() -> None:
    s0, s1 = smoothstep(1e-14), smoothstep(1.0 - 1e-14)
    assert s0[0] == pytest.approx(0, abs=1e-9) and s1[0] == pytest.approx(1, abs=1e-9)
    assert np.max(np.abs(s0[1:7])) < 1e-6
    t = Transition(2.0, -1.0, 0.0, 4.0)
    assert t.at(-1)[0] == 2.0 and t.at(5)[0] == -1.0
    assert t.at(2.0)[0] == pytest.approx(0.5)


def _hover_x18(z: float = 10.0, offset: float = 0.0):  # type: ignore[no-untyped-def]
    p = default_vehicle()
    x = np.zeros(18)
    x[S.LOAD_POS] = [0.0, offset, z]
    x[S.QUAD_POS] = [0.0, offset, z + p.cable_length_m]
    return x


def test_controller_refuses_near_the_euler_singularity() -> None:
    ctrl = TransverseController(P.sine(), default_vehicle(), Reference(speed=1.0))
    x = _hover_x18()
    x[S.PITCH] = math.radians(85)
    with pytest.raises(ControllerRefusal, match="pitch"):
        ctrl.step(x)


def test_controller_refuses_an_ill_conditioned_decoupling_matrix() -> None:
    # the law's own guard (the supervisor, off here, would hand over to the recovery law)
    ctrl = TransverseController(P.sine(), default_vehicle(), Reference(),
                                guards=Guards(max_condition=10.0), envelope=NO_SUPERVISOR)
    with pytest.raises(ControllerRefusal, match="condition number"):
        ctrl.step(_hover_x18())


def test_controller_refuses_non_finite_states() -> None:
    ctrl = TransverseController(P.sine(), default_vehicle(), Reference())
    x = _hover_x18()
    x[0] = float("nan")
    with pytest.raises(ControllerRefusal, match="not finite"):
        ctrl.step(x)


def test_outputs_are_saturated_and_counted() -> None:
    p = default_vehicle()
    # the law's saturation (the supervisor, off here, would hand over at 10 cm)
    ctrl = TransverseController(P.sine(), p, Reference(speed=1.0), envelope=NO_SUPERVISOR)
    ctrl.shaping = type(ctrl.shaping)(enabled=False)
    x = _hover_x18(offset=-10.0)  # 10 m off the path, no shaping: a huge demand
    for _ in range(100):
        cmd = ctrl.step(x)
    assert np.max(np.abs(cmd.torque_nm)) <= p.max_torque_nm
    assert 0 < cmd.thrust_n <= p.max_thrust_n
    assert ctrl.counters.torque + ctrl.counters.thrust >= 1
    assert cmd.saturated
