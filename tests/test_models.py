"""The models: hover equilibria, tension reference values, one source of truth."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from tpf_offboard.core import state as S
from tpf_offboard.core.params import VehicleParams, default_vehicle
from tpf_offboard.dynamics.models import (
    build_model_functions,
    cable_projection,
    euler_rate_matrix,
    hover_state,
    paper_extended_rhs,
    project_on_cable,
    rotation_zyx,
)
from tpf_offboard.dynamics.plant import CablePlant

ZERO3 = np.zeros(3)


def test_table_one_defaults_come_from_the_parameter_file() -> None:
    p = default_vehicle()
    assert p.quad_mass_kg == 0.85
    assert p.payload_mass_kg == 0.13
    assert p.inertia_kg_m2 == (0.01, 0.0082, 0.0148)
    assert p.max_thrust_n == 16.0 and p.max_torque_nm == 0.8


@pytest.mark.parametrize("model", ["paper", "rigid"])
def test_hover_equilibrium(model: str) -> None:
    p = default_vehicle()
    fns = build_model_functions(p)
    x = hover_state(p, (0.3, -0.2, 2.0), yaw_rad=0.7)
    u = np.array([0.0, 0.0, 0.0, p.hover_thrust_n])
    xdot = fns.paper(x, u) if model == "paper" else fns.rigid(x, u, ZERO3, ZERO3)[0]
    assert np.max(np.abs(np.asarray(xdot))) < 1e-12
    # z1 = (m_q + m_l) g for the paper model
    assert p.hover_thrust_n == pytest.approx((0.85 + 0.13) * 9.81, rel=1e-12)


def test_extended_model_hover_is_at_z1_equal_total_weight() -> None:
    p = default_vehicle()
    x = np.r_[hover_state(p, (0, 0, 1)), p.hover_thrust_n, 0.0]
    xs = ca.SX.sym("x", 20)
    v = ca.SX.sym("v", 4)
    f = ca.Function("f", [xs, v], [paper_extended_rhs(xs, v, p)])
    assert np.max(np.abs(np.asarray(f(x, np.zeros(4))))) < 1e-12
    x[S.THRUST] += 0.1
    assert float(f(x, np.zeros(4))[S.QUAD_VEL][2]) == pytest.approx(0.1 / p.quad_mass_kg)


def test_rigid_tension_reference_values() -> None:
    # docs/model.md: m_q 1 kg, m_l 0.5 kg, thrust 19.6 N straight up, at rest: T = 6.533 N
    p = VehicleParams(quad_mass_kg=1.0, payload_mass_kg=0.5, cable_length_m=1.0)
    fns = build_model_functions(p)
    x = hover_state(p, (0, 0, 0))
    T = float(fns.rigid(x, [0, 0, 0, 19.6], ZERO3, ZERO3)[1])
    assert pytest.approx(0.5 / 1.5 * 19.6, abs=1e-9) == T
    assert pytest.approx(6.533, abs=5e-4) == T
    # hanging at rest under hover thrust: T = m_l g
    T_hover = float(fns.rigid(x, [0, 0, 0, p.hover_thrust_n], ZERO3, ZERO3)[1])
    assert T_hover == pytest.approx(0.5 * 9.81, abs=1e-9)


def test_rigid_tension_with_an_external_force_keeps_the_cable_length_rate_zero() -> None:
    p = default_vehicle()
    fns = build_model_functions(p)
    rng = np.random.default_rng(3)
    for _ in range(20):
        x = hover_state(p, (0, 0, 0))
        rho = rng.normal(size=3)
        rho[2] = -abs(rho[2]) - 0.5
        rho /= np.linalg.norm(rho)
        x[S.LOAD_POS] = x[S.QUAD_POS] + p.cable_length_m * rho
        w = rng.normal(size=3)
        w -= np.dot(w, rho) * rho  # no radial relative velocity
        x[S.LOAD_VEL] = w
        x[S.EULER] = rng.uniform(-0.4, 0.4, 3)
        f_load = rng.normal(size=3)
        xdot = np.asarray(fns.rigid(x, [0, 0, 0, 10.0], f_load, ZERO3)[0]).ravel()
        # d^2/dt^2 |d|^2 / 2 = |w|^2 + d . (a_l - a_q) = 0 on the constraint
        d = x[S.LOAD_POS] - x[S.QUAD_POS]
        rel_acc = xdot[S.LOAD_VEL] - xdot[S.QUAD_VEL]
        assert np.dot(w, w) + np.dot(d, rel_acc) == pytest.approx(0.0, abs=1e-10)


def test_rotation_and_euler_rate_matrix() -> None:
    phi, th, psi = ca.SX.sym("phi"), ca.SX.sym("th"), ca.SX.sym("psi")
    R = ca.Function("R", [phi, th, psi], [rotation_zyx(phi, th, psi)])
    rng = np.random.default_rng(0)
    for _ in range(10):
        a = rng.uniform(-1, 1, 3)
        Rn = np.asarray(R(*a))
        assert np.allclose(Rn @ Rn.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(Rn) == pytest.approx(1.0)
    # M maps body rates to Euler rates: a pure yaw rate about the world z axis at zero tilt
    M = ca.Function("M", [phi, th], [euler_rate_matrix(phi, th)])
    assert np.allclose(np.asarray(M(0, 0)) @ [0, 0, 1.0], [0, 0, 1.0])


def test_plant_integrator_uses_the_same_model() -> None:
    """The plant's RK4 step agrees with integrating models.paper by small Euler steps."""
    p = default_vehicle()
    fns = build_model_functions(p)
    x0 = hover_state(p, (0, 0, 1))
    x0[S.LOAD_POS][0] += 0.05  # swing
    x0[S.EULER] = [0.05, -0.03, 0.2]
    u = np.array([0.001, -0.002, 0.0005, p.hover_thrust_n + 0.2])
    plant = CablePlant(p, model="paper", dt_s=0.001, state=x0)
    for _ in range(100):
        plant.step(u)
    x = x0.copy()
    for _ in range(100000):
        x = x + 1e-6 * np.asarray(fns.paper(x, u)).ravel()
    assert np.max(np.abs(plant.state - x)) < 1e-5


def test_symbolic_cable_projection_matches_the_numeric_one() -> None:
    p = default_vehicle()
    x, length = ca.SX.sym("x", S.N_PLANT + 6), ca.SX.sym("L")
    f = ca.Function("projection", [x, length], [cable_projection(x, p, length)])
    rng = np.random.default_rng(3)
    for _ in range(20):
        xv = rng.normal(size=S.N_PLANT + 6)
        out = np.asarray(f(xv, 0.93)).ravel()
        np.testing.assert_allclose(out, project_on_cable(xv, p, 0.93), rtol=0, atol=1e-12)
        # on the constraint, no radial relative velocity, centre of mass kept
        d = out[S.LOAD_POS] - out[S.QUAD_POS]
        assert abs(np.linalg.norm(d) - 0.93) < 1e-12
        assert abs(np.dot(out[S.LOAD_VEL] - out[S.QUAD_VEL], d)) < 1e-12
        m = p.payload_mass_kg, p.quad_mass_kg
        np.testing.assert_allclose(m[0] * out[S.LOAD_POS] + m[1] * out[S.QUAD_POS],
                                   m[0] * xv[S.LOAD_POS] + m[1] * xv[S.QUAD_POS], atol=1e-12)
