"""Delay compensation: the TIMESYNC link clock and the state predictor (pure, no sockets)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from tpf_offboard.core import state as S
from tpf_offboard.core.params import default_vehicle
from tpf_offboard.dynamics.models import hover_state
from tpf_offboard.dynamics.plant import CablePlant
from tpf_offboard.estimation.predict import ClockSample, LinkClock, StatePredictor

pytestmark = pytest.mark.unit


def test_clock_offset_and_delay_from_jittered_round_trips() -> None:
    # vehicle clock = local + 100 s; each leg 30 ms +- 5 ms (uniform), like the fault proxy
    rng = np.random.default_rng(0)
    clock = LinkClock()
    t = 0.0
    for _ in range(40):
        up, down = 0.030 + rng.uniform(-0.005, 0.005), 0.030 + rng.uniform(-0.005, 0.005)
        clock.add(ClockSample(t, t + down + 100.0, t + down + up))
        t += 0.05
    now = clock.now_s(t)
    assert now is not None
    assert now == pytest.approx(t + 100.0, abs=0.005)  # within half the legs' asymmetry
    assert clock.one_way_delay_s() == pytest.approx(0.030, abs=0.004)


def test_clock_never_runs_backwards() -> None:
    clock = LinkClock(window=4)
    assert clock.now_s(0.0) is None
    clock.add(ClockSample(0.0, 10.05, 0.1))  # offset 10.0
    a = clock.now_s(1.0)
    # a better (shorter) exchange says the offset is 50 ms lower: slewed in, never a jump back
    clock.add(ClockSample(1.0, 10.95, 1.002))
    b = clock.now_s(1.001)
    assert a is not None and b is not None and b >= a
    later = [clock.now_s(1.001 + 0.1 * k) for k in range(1, 40)]
    assert all(x is not None for x in later)
    vals = [v for v in later if v is not None]
    assert all(y >= x for x, y in itertools.pairwise(vals))
    assert vals[-1] == pytest.approx(1.001 + 3.9 + 9.949, abs=1e-6)  # caught up


def test_clock_ignores_negative_round_trip() -> None:
    clock = LinkClock()
    assert not clock.add(ClockSample(1.0, 5.0, 0.9))
    assert not clock.synced


def test_prediction_matches_the_plant_through_the_inputs_sent() -> None:
    p = default_vehicle()
    x0 = hover_state(p, (0.0, 0.0, 1.0))
    x0[S.LOAD_VEL] = (0.1, -0.05, 0.0)
    x0[S.QUAD_VEL] = (0.1, -0.05, 0.0)
    pred = StatePredictor(p)
    # two commands: a little extra thrust and a roll torque, then hover thrust
    u1 = (p.hover_thrust_n * 1.05, np.array([0.01, 0.0, 0.0]))
    u2 = (p.hover_thrust_n, np.array([0.0, -0.005, 0.0]))
    pred.sent(10.0, *u1)
    pred.sent(10.02, *u2)
    got = pred.predict(x0, 10.0, 10.05, taut=True)
    plant = CablePlant(p, model="rigid", dt_s=0.001, state=x0.copy(), motor_time_constant_s=0.0,
                       saturate=False)
    for k in range(50):
        thrust, torque = u1 if k < 20 else u2
        u = np.zeros(S.N_INPUT)
        u[S.TORQUE] = torque
        u[S.U_THRUST] = thrust
        plant.step(u)
    # RK4 at 5 ms against the plant's 1 ms (with its cable projection): well under a millimetre
    assert np.max(np.abs(got[S.LOAD_POS] - plant.state[S.LOAD_POS])) < 1e-4
    assert np.max(np.abs(got[S.QUAD_POS] - plant.state[S.QUAD_POS])) < 1e-4
    assert np.max(np.abs(got[S.EULER] - plant.state[S.EULER])) < 1e-4
    assert np.max(np.abs(got - x0)) > 1e-4  # it did move


def test_no_prediction_without_delay_or_inputs() -> None:
    p = default_vehicle()
    x0 = hover_state(p, (0.0, 0.0, 1.0))
    pred = StatePredictor(p)
    assert np.array_equal(pred.predict(x0, 1.0, 1.05, taut=True), x0)  # nothing sent yet
    pred.sent(0.5, p.hover_thrust_n, np.zeros(3))
    assert np.array_equal(pred.predict(x0, 1.0, 1.0, taut=True), x0)
    # hovering stays put
    x = pred.predict(x0, 1.0, 1.1, taut=True)
    assert np.max(np.abs(x - x0)) < 1e-9
