"""Disturbance compensation: the design model's external forces as run-time inputs of the law.

On the paper (design) plant a push on the payload is an external force the paper's law does not
know: the chains leave their linear closed-loop response. Given the force (here the true one,
as a perfect estimator would give it), the exact feedback cancels it and the chains stay on the
ideal integrator model.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tpf_offboard.control.transverse import TransverseController, nominal_disturbance
from tpf_offboard.dynamics.plant import CablePlant
from tpf_offboard.mission.schema import load_mission

MISSIONS = Path(__file__).resolve().parent.parent / "missions"
PUSH_T0_S = 10.0  # the approach is over by then: the references are at rest (zero)
PUSH_S = 2.0
PUSH_N = np.array([0.05, 0.0, 0.0])  # on the payload, world frame (the paper law survives it)


def _closed_loop_matrix(k: np.ndarray, ki: float) -> np.ndarray:
    """A of the xi chain with its integrator, state (integral of xi1, xi1..xi6)."""
    n = 7
    a = np.zeros((n, n))
    for i in range(n - 1):
        a[i, i + 1] = 1.0
    a[-1, 0] = -ki
    a[-1, 1:] = -k
    return a


def _rk4_transition(a: np.ndarray, dt: float, sub: int = 10) -> np.ndarray:
    """The linear map of ``sub`` RK4 steps of ``s' = A s`` over ``dt`` (the exact exponential
    to far below the tolerances here)."""
    h = dt / sub
    eye = np.eye(len(a))
    ah = a * h
    one = eye + ah + ah @ ah / 2 + ah @ ah @ ah / 6 + ah @ ah @ ah @ ah / 24
    return np.linalg.matrix_power(one, sub)


def _fly(compensate: bool) -> tuple[np.ndarray, np.ndarray, TransverseController]:
    m = load_mission(MISSIONS / "circle.yaml")
    dt = 1.0 / m.control_rate_hz
    ctrl = TransverseController(path=m.path, params=m.vehicle, reference=m.reference,
                                poles=m.poles, guards=m.guards, shaping=m.shaping,
                                integral=m.integral, integral_poles=m.integral_poles, dt_s=dt)
    plant = CablePlant(m.vehicle, model="paper", dt_s=dt / 5, state=m.initial_state())
    n = round((PUSH_T0_S + PUSH_S) / dt)
    xi = np.empty((n, 6))
    integ = np.empty(n)
    u = np.zeros(4)
    for k in range(n):
        push = k * dt >= PUSH_T0_S
        f = PUSH_N if push else np.zeros(3)
        if compensate:
            ctrl.set_disturbance(force_load_n=f)
        integ[k] = ctrl.integrators[0]
        cmd = ctrl.step(plant.state)
        xi[k] = cmd.coords.xi
        u[:3], u[3] = cmd.torque_nm, cmd.thrust_n
        plant.step_held(u, 5, force_load_n=f)
    return xi, integ, ctrl


@pytest.mark.unit
def test_nominal_disturbance_is_the_papers_design_point() -> None:
    m = load_mission(MISSIONS / "circle.yaml")
    d = nominal_disturbance(m.vehicle)
    assert d[0] == pytest.approx(m.vehicle.payload_mass_kg * m.vehicle.gravity_m_s2)
    assert np.all(d[1:7] == 0.0)
    assert d[7] == m.vehicle.cable_length_m


@pytest.mark.unit
def test_chains_stay_linear_under_a_push_when_the_force_is_compensated() -> None:
    m = load_mission(MISSIONS / "circle.yaml")
    dt = 1.0 / m.control_rate_hz
    k0 = round(PUSH_T0_S / dt)
    dev = {}
    for comp in (True, False):
        xi, integ, ctrl = _fly(comp)
        g = ctrl.gains
        a = _closed_loop_matrix(g.k_xi, float(g.ki[0]))
        s0 = np.r_[integ[k0], xi[k0]]
        # the ideal integrator model from the state at the push, sampled at the control steps
        step = _rk4_transition(a, dt)
        s = s0.copy()
        ideal = np.empty((len(xi) - k0, 6))
        for j in range(len(ideal)):
            ideal[j] = s[1:]
            s = step @ s
        dev[comp] = np.max(np.abs(xi[k0:, 0] - ideal[:, 0]))
    # uncompensated, the push moves the payload by centimetres off the chain's own response
    assert dev[False] > 0.01
    # compensated, the chain follows the integrator model to a small fraction of that (what is
    # left: the zero-order hold of the inputs over each 5 ms period)
    assert dev[True] < 0.05 * dev[False]


@pytest.mark.unit
def test_envelope_leaves_the_law_alone_inside_and_turns_it_back_at_the_limit() -> None:
    import math

    from tpf_offboard.control.config import Envelope
    from tpf_offboard.core import state as S

    m = load_mission(MISSIONS / "circle.yaml")

    def ctrl(env: bool) -> TransverseController:
        return TransverseController(path=m.path, params=m.vehicle, reference=m.reference,
                                    poles=m.poles, guards=m.guards, shaping=m.shaping,
                                    integral=m.integral, integral_poles=m.integral_poles,
                                    dt_s=1.0 / m.control_rate_hz, backend="casadi",
                                    envelope=Envelope(enabled=env))

    x = m.initial_state()
    on, off = ctrl(True), ctrl(False)
    a, b = on.step(x), off.step(x)
    assert np.array_equal(a.torque_nm, b.torque_nm)  # inside: the paper's law, to the bit
    assert on.counters.envelope == 0
    # rolled to 1 deg short of the 35 deg limit, rolling on at 2 rad/s and pushed further by
    # the law's torque: the barrier allows 4 x margin = 0.07 rad/s towards the limit, so it
    # brakes (a negative roll torque); yaw keeps the law's acceleration
    import casadi as ca

    from tpf_offboard.control.law import envelope_torque

    xs, ts = ca.SX.sym("x", S.N_EXTENDED), ca.SX.sym("tau", 3)
    env = Envelope(enabled=True)
    fn = ca.Function("env", [xs, ts], list(envelope_torque(xs, ts, m.vehicle, env)))
    x20 = np.zeros(S.N_EXTENDED)
    x20[S.ROLL] = env.max_tilt_rad - math.radians(1.0)
    x20[S.RATE] = (2.0, 0.0, 0.0)
    tau, active = (np.asarray(v).ravel() for v in fn(x20, [0.3, 0.0, 0.0]))
    assert active[0] == 1.0
    assert tau[0] < -0.1
    # far inside the envelope, at rest: the law's torque, unchanged
    tau, active = (np.asarray(v).ravel() for v in fn(np.zeros(S.N_EXTENDED), [0.3, 0.1, 0.0]))
    assert active[0] == 0.0
    assert np.array_equal(tau, [0.3, 0.1, 0.0])
