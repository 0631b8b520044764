"""Physics of the SITL plant: equilibria, tension, constraint, slack/re-taut, ground contact,
actuators, the rate loop and the disturbance forces."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from tpf_sim.rate_control import RateGains, RatePid

from tpf_offboard.core import state as S
from tpf_offboard.core.params import VehicleParams, default_vehicle
from tpf_offboard.dynamics.disturbance import Disturbances, Push, WindConfig
from tpf_offboard.dynamics.models import hover_state
from tpf_offboard.dynamics.plant import CablePlant, ground_state

P = default_vehicle()


EPS = float(np.finfo(float).eps)


def hover_input(p: VehicleParams) -> np.ndarray:
    u = np.zeros(S.N_INPUT)
    u[S.U_THRUST] = p.hover_thrust_n
    return u


@pytest.mark.parametrize("model", ["paper", "rigid"])
def test_hover_equilibrium(model: str) -> None:
    x0 = hover_state(P, (1.0, -2.0, 3.0), yaw_rad=0.7)
    plant = CablePlant(P, model=model, dt_s=0.001, state=x0)  # type: ignore[arg-type]
    for _ in range(2000):
        plant.step(hover_input(P))
    assert np.max(np.abs(plant.state - x0)) < 1e-9
    assert plant.tension_n == pytest.approx(P.hover_tension_n, rel=1e-9)  # m_l g = 1.2753 N
    assert plant.counters.slack_events == 0


def test_tension_reference_values() -> None:
    """docs/model.md: m_q 1 kg, m_l 0.5 kg, 19.6 N straight up, at rest: T = 6.533 N."""
    p = P.replace(quad_mass_kg=1.0, payload_mass_kg=0.5, gravity_m_s2=9.8)
    plant = CablePlant(p, model="rigid", state=hover_state(p, (0.0, 0.0, 1.0)))
    u = np.zeros(S.N_INPUT)
    u[S.U_THRUST] = 19.6
    plant.step(u)
    assert plant.tension_n == pytest.approx(6.5333, abs=1e-4)
    plant = CablePlant(p, model="rigid", state=hover_state(p, (0.0, 0.0, 1.0)))
    plant.step(hover_input(p))
    assert plant.tension_n == pytest.approx(0.5 * 9.8, rel=1e-12)


def test_force_on_vehicle_enters_tension() -> None:
    """The same acceleration a applied to both bodies (F = m a) leaves the tension unchanged:
    the force on the vehicle must enter the tension (-rho . F_q / m_q), not only the load's."""
    plant = CablePlant(P, model="rigid", state=hover_state(P, (0.0, 0.0, 1.0)))
    a = np.array([0.3, -0.2, 0.5])
    plant.step(hover_input(P), P.payload_mass_kg * a, P.quad_mass_kg * a)
    assert plant.tension_n == pytest.approx(P.hover_tension_n, rel=1e-9)
    # a push on the vehicle alone, upwards, pulls the cable tighter
    plant = CablePlant(P, model="rigid", state=hover_state(P, (0.0, 0.0, 1.0)))
    plant.step(hover_input(P), None, np.array([0.0, 0.0, 1.0]))
    expected = P.hover_tension_n + P.payload_mass_kg / P.total_mass_kg * 1.0
    assert plant.tension_n == pytest.approx(expected, rel=1e-9)


def test_rigid_constraint_held_over_60_s_of_taut_flight() -> None:
    p = P.replace(cable_length_m=0.4)
    plant = CablePlant(p, model="rigid", dt_s=0.001, state=hover_state(p, (0.0, 0.0, 2.0)))
    u = hover_input(p)
    worst = 0.0
    min_t = math.inf
    for k in range(60_000):
        t = k * 1e-3
        # a rocking attitude swings the payload (tilt amplitude ~0.05 rad)
        u[0] = 0.002 * math.sin(2.0 * t)
        u[1] = 0.0015 * math.cos(1.3 * t)
        u[S.U_THRUST] = p.hover_thrust_n * (1.0 + 0.02 * math.sin(0.7 * t))
        plant.step(u)
        worst = max(worst, abs(plant.cable_distance_m() - p.cable_length_m))
        min_t = min(min_t, plant.tension_n)
    swing = np.linalg.norm(plant.state[S.LOAD_VEL] - plant.state[S.QUAD_VEL])
    assert plant.counters.slack_events == 0 and plant.taut
    assert min_t > 0.5
    assert worst < 1e-6, f"|x_l - x_q| - L reached {worst:.3g} m"
    assert swing > 1e-3  # the payload did move relative to the vehicle


def test_slack_episode_and_retaut() -> None:
    """Climbing at 3 m/s, the thrust drops to zero: air drag decelerates the vehicle faster
    than gravity alone, the payload overtakes it and the cable goes slack (T < 0 checked
    directly); thrust back on, the vehicle catches the payload and the cable snaps taut."""
    x0 = hover_state(P, (0.0, 0.0, 5.0))
    x0[S.LOAD_VEL] = x0[S.QUAD_VEL] = (0.0, 0.0, 3.0)
    plant = CablePlant(P, model="rigid", state=x0)
    drag = Disturbances(WindConfig(quad_drag_n_s2_m2=0.05, load_drag_n_s2_m2=0.003))
    u = np.zeros(S.N_INPUT)  # thrust dropped
    for _ in range(200):
        plant.step(u, *drag.forces(plant.t_s, plant.state))
    assert plant.counters.slack_events == 1 and not plant.taut
    assert plant.tension_n == 0.0
    assert plant.cable_distance_m() < P.cable_length_m
    u[S.U_THRUST] = 1.5 * P.hover_thrust_n  # the vehicle pulls up, the cable snaps taut
    for _ in range(3000):
        plant.step(u, *drag.forces(plant.t_s, plant.state))
        if plant.taut:
            break
    assert plant.taut and plant.counters.retaut_events == 1
    d = plant.state[S.LOAD_POS] - plant.state[S.QUAD_POS]
    w = plant.state[S.LOAD_VEL] - plant.state[S.QUAD_VEL]
    assert np.linalg.norm(d) == pytest.approx(P.cable_length_m, abs=1e-9)
    assert abs(np.dot(w, d)) < 1e-9  # the inelastic jerk removed the radial velocity
    plant.step(u)
    assert plant.tension_n > 0.0


def test_payload_lift_off_from_the_ground() -> None:
    p = P.replace(cable_length_m=0.4)
    x0 = ground_state(p, (0.0, 0.0), offset_fraction=0.01)  # vehicle almost above the payload
    plant = CablePlant(p, model="rigid", state=x0, ground_z_m=0.0,
                       motor_time_constant_s=0.015, saturate=True)
    assert plant.load_grounded and plant.quad_grounded and not plant.taut
    u = np.zeros(S.N_INPUT)
    u[S.U_THRUST] = 0.5 * p.hover_thrust_n  # less than the vehicle's own weight
    for _ in range(500):
        plant.step(u)
    assert plant.quad_grounded and plant.state[S.QUAD_POS][2] == 0.0
    # more than the vehicle, less than vehicle + payload: it rises until the cable is taut and
    # then hangs on the payload, which stays on the ground
    u[S.U_THRUST] = 0.5 * (p.quad_mass_kg * p.gravity_m_s2 + p.hover_thrust_n)
    for _ in range(3000):
        plant.step(u)
    assert plant.taut and plant.load_grounded and plant.counters.liftoff_events == 0
    assert plant.cable_distance_m() == pytest.approx(p.cable_length_m, abs=1e-9)
    assert plant.tension_n == pytest.approx(u[S.U_THRUST] - p.quad_mass_kg * p.gravity_m_s2,
                                            abs=0.05)
    u[S.U_THRUST] = 1.1 * p.hover_thrust_n  # now it lifts the payload
    for _ in range(1500):
        plant.step(u)
    assert plant.counters.liftoff_events == 1 and not plant.load_grounded
    assert plant.state[S.LOAD_POS][2] > 0.05
    assert plant.counters.touchdown_events == 0


def test_motor_lag_and_saturation() -> None:
    plant = CablePlant(P, model="rigid", state=hover_state(P, (0.0, 0.0, 5.0)),
                       motor_time_constant_s=0.02, saturate=True)
    plant.reset_actuators(hover_input(P))
    u = hover_input(P)
    u[S.U_THRUST] = 30.0  # beyond 16 N
    u[0] = -2.0  # beyond 0.8 N m
    for _ in range(20):  # one time constant
        plant.step(u)
    assert plant.saturated
    target = P.hover_thrust_n + (1 - math.exp(-1.0)) * (P.max_thrust_n - P.hover_thrust_n)
    assert plant.applied_input[S.U_THRUST] == pytest.approx(target, rel=2e-3)
    for _ in range(400):
        plant.step(u)
    assert plant.applied_input[S.U_THRUST] == pytest.approx(P.max_thrust_n, rel=1e-6)
    assert plant.applied_input[0] == pytest.approx(-P.max_torque_nm, rel=1e-6)


def test_defaults_are_the_bare_model() -> None:
    plant = CablePlant(P, model="rigid", state=hover_state(P, (0.0, 0.0, 0.5)))
    u = hover_input(P)
    u[S.U_THRUST] = 100.0
    plant.step(u)
    assert plant.applied_input[S.U_THRUST] == 100.0 and not plant.saturated


def test_rate_loop_follows_a_body_rate_step() -> None:
    plant = CablePlant(P, model="rigid", state=hover_state(P, (0.0, 0.0, 5.0)),
                       motor_time_constant_s=0.015, saturate=True)
    plant.reset_actuators(hover_input(P))
    pid = RatePid(RateGains(), P.max_torque_nm, 0.001)
    sp = np.array([1.0, -0.5, 0.3])  # rad/s, FLU
    rates = []
    for _ in range(400):
        u = hover_input(P)
        u[S.TORQUE] = pid.update(sp, plant.state[S.RATE], freeze_integral=False)
        plant.step(u)
        rates.append(plant.state[S.RATE].copy())
    r = np.asarray(rates)
    t90 = [int(np.argmax(r[:, i] / sp[i] >= 0.9)) + 1 for i in range(3)]
    assert max(t90[:2]) <= 100, f"roll/pitch 90 % rise at {t90} ms"
    assert t90[2] <= 150
    overshoot = np.max(r / sp, axis=0) - 1.0
    assert np.all(overshoot < 0.15), overshoot
    assert np.all(np.abs(r[-1] / sp - 1.0) < 0.05)


def test_disturbance_forces() -> None:
    x = hover_state(P, (0.0, 0.0, 1.0))
    wind = WindConfig(steady_m_s=(4.0, 0.0, 0.0), quad_drag_n_s2_m2=0.02,
                      load_drag_n_s2_m2=0.003)
    d = Disturbances(wind, (Push("load", 1.0, 0.5, (0.0, 0.5, 0.0)),), dt_s=0.001)
    fl, fq = d.forces(0.0, x)
    np.testing.assert_allclose(fq, [0.02 * 16.0, 0.0, 0.0])
    np.testing.assert_allclose(fl, [0.003 * 16.0, 0.0, 0.0])
    fl, _ = d.forces(1.2, x)
    np.testing.assert_allclose(fl, [0.048, 0.5, 0.0])
    fl, _ = d.forces(1.5, x)  # the push is over
    np.testing.assert_allclose(fl, [0.048, 0.0, 0.0])
    assert Push.parse("quad:2:0.5:1,0,-1") == Push("quad", 2.0, 0.5, (1.0, 0.0, -1.0))
    with pytest.raises(ValueError, match=r"load\|quad"):
        Push.parse("wing:1:1:0,0,0")
    with pytest.raises(ValueError, match="numbers"):
        Push.parse("load:x:1:0,0,0")


def test_taut_step_is_rk4_then_projection() -> None:
    # the compiled taut step folds the cable projection in: the same state as the bare RK4
    # step followed by the numeric projection, and the tension at the step's start
    from tpf_offboard.dynamics.models import project_on_cable
    from tpf_offboard.dynamics.plant import _plant_functions, _rk4

    rng = np.random.default_rng(4)
    plant = CablePlant(P, model="rigid", state=hover_state(P, (0.0, 0.0, 5.0)))
    fns = _plant_functions(P)
    bare = _rk4(fns["rigid"], "rk4_rigid", plant.dt_s, 2, fns["rigid_tension"])
    for _ in range(20):
        x = hover_state(P, (0.0, 0.0, 5.0))
        x[S.LOAD_VEL] = rng.normal(0.0, 0.5, 3)
        x[S.QUAD_VEL] = rng.normal(0.0, 0.5, 3)
        x[S.EULER] = rng.normal(0.0, 0.2, 3)
        x[S.RATE] = rng.normal(0.0, 1.0, 3)
        u = hover_input(P) + np.r_[rng.normal(0.0, 0.1, 3), 0.0]
        fl, fq = rng.normal(0.0, 0.1, 3), rng.normal(0.0, 0.1, 3)
        xn, tension = plant._step_rigid(x, u, fl, fq)
        xb, tb = bare(x, u, fl, fq)
        np.testing.assert_allclose(xn, project_on_cable(np.asarray(xb).ravel(), P),
                                   rtol=0, atol=1e-12)
        assert float(tension) == pytest.approx(float(tb), rel=1e-12)
        d = np.linalg.norm(xn[S.LOAD_POS] - xn[S.QUAD_POS])
        assert d == pytest.approx(P.cable_length_m, abs=1e-12)


def test_actuation_is_the_vector_form() -> None:
    # the float saturation and lag equal numpy's clip and first-order lag
    rng = np.random.default_rng(5)
    plant = CablePlant(P, model="rigid", state=hover_state(P, (0.0, 0.0, 5.0)),
                       motor_time_constant_s=0.02, saturate=True)
    prev = plant.applied_input.copy()
    alpha = 1.0 - math.exp(-plant.dt_s / 0.02)
    for _ in range(200):
        u = np.r_[rng.normal(0.0, 1.0, 3), rng.uniform(-5.0, 25.0)]
        sat = u.copy()
        sat[S.TORQUE] = np.clip(u[S.TORQUE], -P.max_torque_nm, P.max_torque_nm)
        sat[S.U_THRUST] = min(max(u[S.U_THRUST], 0.0), P.max_thrust_n)
        want = prev + alpha * (sat - prev)
        got = plant._actuate(u)
        np.testing.assert_allclose(got, want, rtol=4 * EPS, atol=4 * EPS)
        assert plant.saturated == bool(np.any(sat != u))
        prev = got.copy()


def test_rate_pid_is_the_vector_form() -> None:
    # the float PID equals the numpy vector form (clip = min of max) to a few ulp
    g = RateGains(d=(0.005, 0.004, 0.001), ff=(0.1, 0.0, 0.2), int_limit=(0.02, 0.3, 0.01))
    pid = RatePid(g, P.max_torque_nm, 0.001)
    p, i, d, ff, lim = (np.asarray(v, dtype=float) for v in (g.p, g.i, g.d, g.ff, g.int_limit))
    integral, last = np.zeros(3), None
    rng = np.random.default_rng(6)
    for k in range(300):
        sp, rate, freeze = rng.normal(0.0, 2.0, 3), rng.normal(0.0, 2.0, 3), k % 7 == 0
        e = sp - rate
        rate_dot = np.zeros(3) if last is None else (rate - last) / 0.001
        last = rate.copy()
        out = p * e + integral - d * rate_dot + ff * sp
        if not freeze:
            integral = np.clip(integral + i * e * 0.001, -lim, lim)
        want = np.clip(out, -1.0, 1.0) * P.max_torque_nm
        np.testing.assert_allclose(pid.update(sp, rate, freeze_integral=freeze), want,
                                   rtol=4 * EPS, atol=4 * EPS)


def test_drag_is_the_vector_form() -> None:
    wind = WindConfig(steady_m_s=(1.0, -0.5, 0.2), quad_drag_n_s2_m2=0.02,
                      load_drag_n_s2_m2=0.003)
    d = Disturbances(wind, (Push("quad", 0.0, 1.0, (0.1, 0.0, 0.0)),), dt_s=0.001)
    rng = np.random.default_rng(7)
    w = np.asarray(wind.steady_m_s)
    for _ in range(100):
        x = rng.normal(0.0, 2.0, S.N_PLANT)
        rl, rq = x[S.LOAD_VEL] - w, x[S.QUAD_VEL] - w
        fl, fq = d.forces(0.5, x)
        # the same formula in another order of operations: equal to a few ulp, not bit for bit
        # (a fused multiply-add or another vector width on a different CPU changes the last bit)
        np.testing.assert_allclose(fl, -0.003 * float(np.linalg.norm(rl)) * rl,
                                   rtol=4 * EPS, atol=4 * EPS * float(np.linalg.norm(rl)) ** 2)
        np.testing.assert_allclose(fq, -0.02 * float(np.linalg.norm(rq)) * rq
                                   + np.array([0.1, 0.0, 0.0]),
                                   rtol=4 * EPS,
                                   atol=4 * EPS * (float(np.linalg.norm(rq)) ** 2 + 1))
    still = Disturbances(WindConfig(quad_drag_n_s2_m2=0.0, load_drag_n_s2_m2=0.0))
    fl, fq = still.forces(0.0, rng.normal(0.0, 2.0, S.N_PLANT))
    assert not fl.any() and not fq.any()


def _paper_constant_step(p: VehicleParams, dt: float) -> Any:
    """The paper RK4 step of numeric parameters (the model's constants folded in)."""
    from tpf_offboard.dynamics.plant import _plant_functions, _rk4

    return _rk4(_plant_functions(p)["paper"], "rk4_paper", dt, 2)


@pytest.mark.parametrize("compiled", [True, False])
def test_paper_step_of_run_time_parameters_is_the_constant_one(compiled: bool) -> None:
    """The paper step takes the parameters as an input (one compiled library for every
    perturbation): the same results, to the last bit, as the step built with them as
    constants."""
    from tpf_offboard.core.compiled import fast_call, find_compiler
    from tpf_offboard.dynamics.plant import paper_parameters, paper_step_function

    if compiled and find_compiler() is None:
        pytest.skip("no C compiler")
    rng = np.random.default_rng(11)
    dt = 0.001
    par = paper_step_function(dt)
    par_c = fast_call(par, "test") if compiled else par
    for _ in range(4):
        p = P.perturbed(rng, 0.2, 0.2, 0.3)
        const = _paper_constant_step(p, dt)
        const_c = fast_call(const, "test") if compiled else const
        prm = paper_parameters(p)
        for _ in range(200):
            x = rng.normal(0.0, 1.0, S.N_PLANT)
            u = np.r_[rng.normal(0.0, 0.1, 3), p.hover_thrust_n * rng.uniform(0.5, 1.5)]
            fl, fq = rng.normal(0.0, 0.3, 3), rng.normal(0.0, 0.3, 3)
            a = np.asarray(const_c(x, u, fl, fq)).ravel()
            b = np.asarray(par_c(x, u, fl, fq, prm)).ravel()
            np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("forces", [False, True])
def test_held_steps_are_the_step_by_step_path(forces: bool) -> None:
    """``step_held(u, n)`` (one compiled call for the paper model) leaves the plant as ``n``
    calls of ``step(u)``: state, time, counters, acceleration, applied input, to the last bit."""
    rng = np.random.default_rng(3)
    p = P.perturbed(rng)
    x0 = hover_state(p, (0.5, -1.0, 3.0), yaw_rad=0.4)
    x0[S.LOAD_VEL] = (0.3, -0.1, 0.05)
    a = CablePlant(p, model="paper", dt_s=0.001, state=x0)
    b = CablePlant(p, model="paper", dt_s=0.001, state=x0)
    for k in range(300):
        u = np.r_[rng.normal(0.0, 0.02, 3), p.hover_thrust_n * (1.0 + 0.1 * math.sin(0.1 * k))]
        fl = rng.normal(0.0, 0.1, 3) if forces else None
        fq = rng.normal(0.0, 0.1, 3) if forces else None
        n = 1 + k % 7
        a.step_held(u, n, fl, fq)
        for _ in range(n):
            b.step(u, fl, fq)
        np.testing.assert_array_equal(a.state, b.state, err_msg=f"period {k}")
        np.testing.assert_array_equal(a.quad_accel_m_s2, b.quad_accel_m_s2)
        np.testing.assert_array_equal(a.applied_input, b.applied_input)
        assert a.t_s == b.t_s and a.tension_n == b.tension_n
        assert vars(a.counters) == vars(b.counters)
        assert a.saturated == b.saturated


def test_held_steps_go_one_by_one_where_something_acts_between_them() -> None:
    """Rigid cable, floor, saturation or motor lag: ``step_held`` is ``n`` calls of ``step``."""
    x0 = hover_state(P, (0.0, 0.0, 1.0))
    u = np.r_[0.01, -0.01, 0.0, P.hover_thrust_n * 1.2]
    for kw in ({"model": "rigid"}, {"model": "paper", "ground_z_m": 0.0},
               {"model": "paper", "saturate": True},
               {"model": "paper", "motor_time_constant_s": 0.02}):
        a = CablePlant(P, dt_s=0.001, state=x0, **kw)  # type: ignore[arg-type]
        b = CablePlant(P, dt_s=0.001, state=x0, **kw)  # type: ignore[arg-type]
        assert not a._holds_steps()
        for _ in range(20):
            a.step_held(u, 5)
            for _ in range(5):
                b.step(u)
        np.testing.assert_array_equal(a.state, b.state)
        np.testing.assert_array_equal(a.applied_input, b.applied_input)
        assert vars(a.counters) == vars(b.counters) and a.t_s == b.t_s


def test_overlapping_pushes_on_one_body_add_up() -> None:
    still = WindConfig(quad_drag_n_s2_m2=0.0, load_drag_n_s2_m2=0.0)
    d = Disturbances(still, (Push("quad", 0.0, 2.0, (0.1, 0.0, 0.0)),
                             Push("quad", 1.0, 2.0, (0.0, 0.2, -0.3)),
                             Push("load", 0.5, 1.0, (0.05, 0.0, 0.0))))
    x = hover_state(P, (0.0, 0.0, 1.0))
    fl, fq = d.forces(1.2, x)
    np.testing.assert_allclose(fq, [0.1, 0.2, -0.3], rtol=4 * EPS, atol=4 * EPS)
    np.testing.assert_allclose(fl, [0.05, 0.0, 0.0], rtol=4 * EPS, atol=4 * EPS)
    wind, pl, pq = d.wind_and_pushes(2.5)  # the first quad push is over
    assert (wind, pl, pq) == ([0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.2, -0.3])


def _pieces() -> list[tuple[str, Any, list[int]]]:
    """Each plant piece's Function and the sizes of its inputs."""
    from tpf_sim.rate_control import N_PARAMETERS, N_STATE, rate_pid_function

    from tpf_offboard.dynamics.disturbance import drag_function
    from tpf_offboard.dynamics.plant import actuation_function

    return [("rate_pid", rate_pid_function(), [3, 3, 1, N_PARAMETERS, N_STATE]),
            *[(f"actuation_{s}_{lag}", actuation_function(s, lag), [4, 4, 3])
              for s in (False, True) for lag in (False, True)],
            *[(f"drag_{d}", drag_function(d), [3, 3, 3, 3, 3, 2]) for d in (False, True)]]


def test_each_piece_compiled_is_its_virtual_machine_evaluation() -> None:
    # one expression per piece: its compiled C (the fast path) and casadi's virtual machine (the
    # fallback without a compiler) are generated from the same Function and agree to a few ulp
    from tpf_offboard.core.compiled import PackedCall, find_compiler

    if find_compiler() is None:
        pytest.skip("no C compiler")
    rng = np.random.default_rng(11)
    for name, fn, sizes in _pieces():
        fast, vm = PackedCall(fn, name), PackedCall(fn, name, compile=False)
        for _ in range(50):
            z = rng.normal(0.0, 2.0, sum(sizes))
            if name == "rate_pid":  # dt > 0, flags 0/1, positive limits
                z[6], z[22], z[23], z[30] = rng.integers(0, 2), 0.001, 0.8, rng.integers(0, 2)
                z[19:22] = np.abs(z[19:22])
            a, b = fast(z).copy(), vm(z)
            np.testing.assert_allclose(a, b, rtol=4 * EPS, atol=4 * EPS, err_msg=name)


def test_actuation_hand_computed() -> None:
    # 0.8 N m limit, thrust limit of the vehicle, lag 0.25: values worked out by hand
    from tpf_offboard.dynamics.plant import actuation_function

    f = actuation_function(True, True)
    ua, sat = f([1.2, -0.3, -2.0, 50.0], [0.0, 0.4, 0.0, 10.0], [0.25, 0.8, 20.0])
    np.testing.assert_allclose(np.asarray(ua).ravel(),
                               [0.2, 0.4 + 0.25 * (-0.7), -0.2, 10.0 + 0.25 * 10.0],
                               rtol=4 * EPS, atol=4 * EPS)
    assert float(sat) == 1.0
    _, sat = f([0.1, 0.0, 0.0, 5.0], [0.0] * 4, [0.25, 0.8, 20.0])
    assert float(sat) == 0.0
