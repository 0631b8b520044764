"""The geometric baseline (Sreenath, Lee, Kumar, CDC 2013) against its own paper: errors as
defined there, a hand-computed thrust and torque, exponential convergence on the rigid model,
and the controller switch of the mission, simulate and the factory."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from tpf_offboard.analysis.simulate import SimOptions, simulate
from tpf_offboard.control.config import Reference, RefMode
from tpf_offboard.control.factory import make_controller
from tpf_offboard.control.geometric import GeometricController, GeometricGains
from tpf_offboard.control.transverse import ControllerRefusal, TransverseController
from tpf_offboard.core import state as S
from tpf_offboard.dynamics.models import project_on_cable
from tpf_offboard.dynamics.plant import CablePlant
from tpf_offboard.mission.schema import Mission, MissionError, load_mission, parse_mission

MISSIONS = Path(__file__).resolve().parent.parent / "missions"


def _rot_zyx(phi: float, theta: float, psi: float) -> np.ndarray:
    cf, sf, ct, st, cp, sp = (math.cos(phi), math.sin(phi), math.cos(theta), math.sin(theta),
                              math.cos(psi), math.sin(psi))
    return np.array([[cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf],
                     [sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf],
                     [-st, ct * sf, ct * cf]])


def _vee(m: np.ndarray) -> np.ndarray:
    return np.array([m[2, 1], m[0, 2], m[1, 0]])


def _hover_on_path(m: Mission) -> Mission:
    """The circle mission held still on the path: speed 0, heading 0, start on the path."""
    return dataclasses.replace(m, start_load_position_m=(1.0, 0.0, 0.3),
                               reference=Reference(mode=RefMode.SPEED, speed=0.0),
                               integral=False)


@pytest.fixture(scope="module")
def circle() -> Mission:
    return load_mission(MISSIONS / "circle.yaml")


@pytest.fixture(scope="module")
def held(circle: Mission) -> GeometricController:
    """A controller planned on the hover state of the held circle mission, its trajectory at
    rest after the shaped approach (t = 100 s)."""
    m = _hover_on_path(circle)
    c = make_controller(m, "geometric")
    assert isinstance(c, GeometricController)
    c.step(m.initial_state())
    return c


def _at(c: GeometricController, x: np.ndarray, t_s: float = 100.0) -> None:
    c.t_s = t_s
    c.step(x)


@pytest.mark.unit
def test_hand_computed_thrust_and_torque(circle: Mission, held: GeometricController) -> None:
    """Payload 1 cm below the held point, at rest, cable vertical, vehicle level: q = q_c = -e3,
    A = m (g + kx 0.01) e3 (kx per unit of mass), so f = A.e3 and no torque. Then a roll of
    0.02 rad: R_c = I, e_R = (sin 0.02, 0, 0), tau1 = -kR J1 sin(0.02), f = m g cos(0.02)."""
    p, g = circle.vehicle, circle.geometric
    m_tot = p.quad_mass_kg + p.payload_mass_kg
    x = _hover_on_path(circle).initial_state()
    x[2] -= 0.01
    x[S.QUAD_POS.start + 2] -= 0.01
    _at(held, x)
    e = held.last_errors
    assert e is not None
    f_want = m_tot * (p.gravity_m_s2 + g.kx * 0.01)
    assert e.thrust_unclamped_n == pytest.approx(f_want, rel=1e-12)
    np.testing.assert_allclose(e.torque_unclamped_nm, 0.0, atol=1e-12)
    np.testing.assert_allclose(e.q_c, [0.0, 0.0, -1.0], atol=1e-15)
    np.testing.assert_allclose(e.e_x_m, [0.0, 0.0, -0.01], atol=1e-12)

    x = _hover_on_path(circle).initial_state()
    x[S.ROLL] = 0.02
    _at(held, x)
    e = held.last_errors
    assert e is not None
    np.testing.assert_allclose(e.R_c, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(e.e_R, [math.sin(0.02), 0.0, 0.0], atol=1e-12)
    tau1 = -g.kR * p.inertia_kg_m2[0] * math.sin(0.02)
    np.testing.assert_allclose(e.torque_unclamped_nm, [tau1, 0.0, 0.0], atol=1e-12)
    assert e.thrust_unclamped_n == pytest.approx(m_tot * p.gravity_m_s2 * math.cos(0.02),
                                                 rel=1e-12)


@pytest.mark.unit
def test_errors_follow_the_paper_definitions(circle: Mission, held: GeometricController) -> None:
    """At random states near the held point: e_q = q x (q x q_c), e_R = (R_c^T R - R^T R_c)^v/2,
    e_Omega = Omega - R^T R_c Omega_c, computed here from the law's q_c, R_c, Omega_c and the
    state; q_c is a unit vector, R_c a rotation with the commanded b3 along the thrust."""
    rng = np.random.default_rng(3)
    base = _hover_on_path(circle).initial_state()
    for _ in range(20):
        x = base.copy()
        x[:12] += rng.normal(0.0, 0.05, 12)
        x[S.EULER] += rng.normal(0.0, 0.1, 3)
        x[S.RATE] += rng.normal(0.0, 0.3, 3)
        x = project_on_cable(x, circle.vehicle)
        _at(held, x)
        e = held.last_errors
        assert e is not None
        d = x[S.LOAD_POS] - x[S.QUAD_POS]
        q = d / np.linalg.norm(d)
        R = _rot_zyx(*x[S.EULER])
        assert np.linalg.norm(e.q_c) == pytest.approx(1.0, abs=1e-14)
        np.testing.assert_allclose(e.e_q, np.cross(q, np.cross(q, e.q_c)), atol=1e-14)
        assert abs(float(q @ e.e_q)) < 1e-14  # tangent to S^2 at q
        np.testing.assert_allclose(e.R_c.T @ e.R_c, np.eye(3), atol=1e-14)
        np.testing.assert_allclose(e.e_R, 0.5 * _vee(e.R_c.T @ R - R.T @ e.R_c), atol=1e-14)
        np.testing.assert_allclose(e.e_omega_rad_s,
                                   x[S.RATE] - R.T @ e.R_c @ e.omega_c_rad_s, atol=1e-13)
        # the commanded heading is the mission's (ZYX yaw of R_c), here 0
        assert math.atan2(e.R_c[1, 0], e.R_c[0, 0]) == pytest.approx(0.0, abs=1e-12)


def _closed_loop(m: Mission, x0: np.ndarray, seconds: float, plan_at: np.ndarray,
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Rigid plant, no noise, nominal parameters: the error norm |(e_x, e_v, e_q, e_R)| at each
    step after planning on ``plan_at`` and starting the plant at ``x0``."""
    c = make_controller(m, "geometric")
    assert isinstance(c, GeometricController)
    c.step(plan_at)
    c.reset()
    c.step(plan_at)  # the trajectory: planned from the unperturbed state, at rest on the path
    dt = 1.0 / m.control_rate_hz
    plant = CablePlant(m.vehicle, model="rigid", dt_s=dt / 5, state=x0)
    u = np.zeros(4)
    t, err = [], []
    for k in range(round(seconds / dt)):
        cmd = c.step(plant.state)
        e = c.last_errors
        assert e is not None
        t.append(k * dt)
        err.append(float(np.linalg.norm(np.concatenate([e.e_x_m, e.e_v_m_s, e.e_q, e.e_R]))))
        u[:3], u[3] = cmd.torque_nm, cmd.thrust_n
        plant.step_held(u, 5)
    return np.array(t), np.array(err)


@pytest.mark.unit
def test_exponential_convergence_from_small_errors(circle: Mission) -> None:
    """From 3 cm and a small swing off the held point, on the rigid plant without noise, the
    error norm |(e_x, e_v, e_q, e_R)| stays under an exponential envelope 3 |e|_0 exp(-0.5 t)
    (the slowest linearized pole of the default gains is about -0.8/s) down to rounding: each
    second's peak, while it is above 1e-10, and the last second four orders below the first."""
    m = _hover_on_path(circle)
    ref = m.initial_state()
    x0 = ref.copy()
    x0[S.LOAD_POS] += (0.03, -0.02, 0.01)
    x0[S.LOAD_VEL] += (0.05, 0.05, 0.0)
    x0 = project_on_cable(x0, m.vehicle)
    t, err = _closed_loop(m, x0, 16.0, ref)
    assert err[0] > 0.03
    peaks = [float(err[(t >= s) & (t < s + 1.0)].max()) for s in range(16)]
    for k, pk in enumerate(peaks):
        if pk < 1e-10:
            break
        assert pk <= 3.0 * peaks[0] * math.exp(-0.5 * k), (k, peaks)
    assert peaks[-1] < 1e-4 * peaks[0], peaks


@pytest.mark.unit
def test_mission_switch_and_gains(tmp_path: Path) -> None:
    text = (MISSIONS / "circle.yaml").read_text()
    m = parse_mission(text, "c.yaml")
    assert m.controller == "transverse"
    assert m.geometric == GeometricGains()
    g = parse_mission(text + "controller: geometric\ngeometric:\n  kx: 4.0\n  kR: 400\n", "g.yaml")
    assert g.controller == "geometric"
    assert g.geometric.kx == 4.0 and g.geometric.kR == 400.0
    assert g.geometric.kv == GeometricGains().kv
    assert isinstance(make_controller(g), GeometricController)
    assert isinstance(make_controller(g, "transverse"), TransverseController)
    with pytest.raises(MissionError, match=r"x\.yaml:\d+: controller: "):
        parse_mission(text + "controller: pid\n", "x.yaml")
    n = len(text.splitlines())
    with pytest.raises(MissionError, match=rf"y\.yaml:{n + 3}: geometric\.kq: "):
        parse_mission(text + "geometric:\n  kx: 4.0\n  kq: -1\n", "y.yaml")
    with pytest.raises(MissionError, match=r"z\.yaml:\d+: geometric\.kz: unknown key"):
        parse_mission(text + "geometric:\n  kz: 1\n", "z.yaml")


@pytest.mark.unit
def test_refuses_where_it_cannot_act(circle: Mission) -> None:
    c = make_controller(circle, "geometric")
    x = circle.initial_state()
    x[0] = math.nan
    with pytest.raises(ControllerRefusal, match="not finite"):
        c.step(x)
    x = circle.initial_state()
    x[S.PITCH] = math.radians(85.0)
    with pytest.raises(ControllerRefusal, match="exceeds"):
        c.step(x)


@pytest.mark.unit
def test_compiled_and_virtual_machine_agree(circle: Mission) -> None:
    """The compiled law and casadi's virtual machine give the same command to rounding."""
    rng = np.random.default_rng(1)
    a = make_controller(circle, "geometric", backend="compiled")
    b = make_controller(circle, "geometric", backend="casadi")
    for _ in range(20):
        x = circle.initial_state()
        x[:12] += rng.normal(0.0, 0.05, 12)
        x[S.EULER] += rng.normal(0.0, 0.1, 3)
        x = project_on_cable(x, circle.vehicle)
        ca_, cb = a.step(x), b.step(x)
        assert ca_.thrust_n == pytest.approx(cb.thrust_n, rel=1e-12, abs=1e-12)
        np.testing.assert_allclose(ca_.torque_nm, cb.torque_nm, rtol=1e-10, atol=1e-12)


@pytest.mark.unit
@pytest.mark.parametrize("name", ["circle", "sine"])
def test_simulate_flies_the_bundled_missions(name: str) -> None:
    """Offline, rigid plant, the paper's perturbations and noise (seed 0): converged, with the
    cross-track RMS after convergence under 2 cm (the SITL target, here without the estimator
    and the take-off)."""
    m = load_mission(MISSIONS / f"{name}.yaml")
    s = simulate(m, SimOptions(plant="rigid", controller="geometric", duration_s=30.0)).summary
    assert s["controller"] == "geometric"
    assert s["refusal"] is None
    assert s["converged"] is True
    assert s["cross_track_rms_m"] < 0.02
