"""Numerical safety near the singular set (hypothesis).

``TransverseController.step`` at states near the singularities (roll or pitch near 90 deg, the
thrust state z1 near 0, D ill-conditioned, huge errors and speeds) either returns a finite
command within the actuator limits or raises :class:`ControllerRefusal`; with the guards opened
wide (condition limit 1e300, tilt limit 89.99 deg) the same holds, so the guards are not what
keeps NaN out. The companion's ``_send`` puts only finite, clipped numbers on the wire whatever
it is handed (NaN, inf, 1e308), in both setpoint modes; a refusal in path following makes the
runner fail safe with a finite setpoint.
"""

from __future__ import annotations

import asyncio
import dataclasses
import math
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.sitl_helpers import MISSIONS
from tpf_offboard.companion.monitor import FailsafeMonitor
from tpf_offboard.companion.phases import Phase
from tpf_offboard.companion.runner import Companion, CompanionOptions
from tpf_offboard.companion.vehicle import VehicleLink
from tpf_offboard.control.config import Guards
from tpf_offboard.control.transverse import ControllerRefusal, TransverseController
from tpf_offboard.core import state as S
from tpf_offboard.estimation.ekf import StateEstimate
from tpf_offboard.mavlink.transport import MavLink, mavlink2, parse_url
from tpf_offboard.mission.schema import Mission, load_mission

MISSION: Mission = load_mission(MISSIONS / "circle.yaml")
P = MISSION.vehicle
SETTINGS = settings(max_examples=300, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.too_slow])
WIDE = Guards(max_condition=1e300, max_tilt_rad=math.radians(89.99), min_thrust_n=0.0)


def _controller(guards: Guards, backend: str) -> TransverseController:
    m = MISSION
    return TransverseController(
        path=m.path, params=P, reference=m.reference, poles=m.poles, guards=guards,
        shaping=m.shaping, integral=m.integral, integral_poles=m.integral_poles,
        dt_s=1.0 / m.control_rate_hz, backend=backend)


CONTROLLERS = {
    (name, backend): _controller(g, backend)
    for name, g in (("mission", MISSION.guards), ("wide", WIDE))
    for backend in ("auto", "casadi")
}

near_90 = st.one_of(
    st.floats(math.pi / 2 - 1e-3, math.pi / 2 + 1e-3),
    st.floats(-math.pi / 2 - 1e-3, -math.pi / 2 + 1e-3),
    st.floats(-math.pi, math.pi),
    st.sampled_from([math.pi / 2, -math.pi / 2, math.pi / 2 - 1e-12, 1.5707]),
)
big = st.one_of(st.floats(-1e6, 1e6), st.sampled_from([0.0, 1e-12, -1e-12, 1e9, -1e9]))
z1s = st.one_of(st.floats(0.0, 1e-3), st.sampled_from([0.0, 1e-300, 5e-324, P.hover_thrust_n]),
                st.floats(-1.0, 2 * P.max_thrust_n))


@st.composite
def states(draw: st.DrawFn) -> tuple[np.ndarray, float, float]:
    x = np.zeros(S.N_PLANT)
    on_path = np.array([1.0, 0.0, 0.3])
    scale = draw(st.sampled_from([0.0, 1e-3, 1.0, 1e3, 1e6]))
    x[S.LOAD_POS] = on_path + scale * np.array([draw(st.floats(-1, 1)) for _ in range(3)])
    x[S.QUAD_POS] = x[S.LOAD_POS] + np.array([draw(st.floats(-0.5, 0.5)),
                                               draw(st.floats(-0.5, 0.5)),
                                               draw(st.sampled_from([P.cable_length_m, 0.0,
                                                                     1e-9, -0.4]))])
    x[S.LOAD_VEL] = [draw(big) for _ in range(3)]
    x[S.QUAD_VEL] = [draw(big) for _ in range(3)]
    x[S.ROLL] = draw(near_90)
    x[S.PITCH] = draw(near_90)
    x[S.YAW] = draw(st.floats(-10, 10))
    x[S.RATE] = [draw(st.floats(-1e3, 1e3)) for _ in range(3)]
    return x, draw(z1s), draw(st.floats(-1e6, 1e6))


def _check_command(ctrl: TransverseController, x: np.ndarray, z1: float, z2: float) -> str:
    ctrl.reset(thrust_n=z1)
    ctrl.z = np.array([z1, z2])
    try:
        cmd = ctrl.step(x)
    except ControllerRefusal as exc:
        assert str(exc)
        return "refused"
    assert math.isfinite(cmd.thrust_n) and ctrl.guards.min_thrust_n <= cmd.thrust_n <= \
        P.max_thrust_n, cmd
    assert np.all(np.isfinite(cmd.torque_nm)) and np.all(np.abs(cmd.torque_nm) <=
                                                          P.max_torque_nm + 1e-12), cmd
    assert np.all(np.isfinite(ctrl.z)) and np.all(np.isfinite(ctrl.integrators))
    return "saturated" if cmd.saturated else "ok"


OUTCOMES: dict[str, dict[str, int]] = {}


@pytest.mark.parametrize("key", list(CONTROLLERS), ids=lambda k: f"{k[0]}-{k[1]}")
def test_controller_near_singular_states(key: tuple[str, str]) -> None:
    ctrl = CONTROLLERS[key]
    tally: dict[str, int] = {"ok": 0, "saturated": 0, "refused": 0}

    @SETTINGS
    @given(states())
    def run(sample: tuple[np.ndarray, float, float]) -> None:
        x, z1, z2 = sample
        tally[_check_command(ctrl, x, z1, z2)] += 1

    run()
    OUTCOMES[f"{key[0]}-{key[1]}"] = tally
    assert tally["refused"] > 0 and tally["saturated"] + tally["ok"] > 0, tally
    print(f"\n{key}: {tally}")


@pytest.mark.parametrize("key", list(CONTROLLERS), ids=lambda k: f"{k[0]}-{k[1]}")
def test_controller_exactly_singular(key: tuple[str, str]) -> None:
    """The exact singular points: roll/pitch = +-90 deg, z1 = 0, the vehicle on the payload."""
    ctrl = CONTROLLERS[key]
    base = np.asarray(MISSION.initial_state(), dtype=float)
    cases = []
    for roll, pitch in ((math.pi / 2, 0.0), (0.0, math.pi / 2), (0.0, -math.pi / 2),
                        (math.pi / 2, math.pi / 2)):
        x = base.copy()
        x[S.ROLL], x[S.PITCH] = roll, pitch
        cases.append((x, P.hover_thrust_n))
    cases.append((base.copy(), 0.0))
    x = base.copy()
    x[S.QUAD_POS] = x[S.LOAD_POS]
    cases.append((x, P.hover_thrust_n))
    for x, z1 in cases:
        _check_command(ctrl, x, z1, 0.0)
    for bad in (math.nan, math.inf):
        x = base.copy()
        x[S.LOAD_VEL][1] = bad
        assert _check_command(ctrl, x, P.hover_thrust_n, 0.0) == "refused"


# --- the wire --------------------------------------------------------------------------------


def _companion(mode: str) -> tuple[Companion, list[bytes]]:
    link = MavLink(parse_url("udpin:127.0.0.1:0"), 245, 191)
    wire: list[bytes] = []
    link._write = wire.append  # type: ignore[method-assign, assignment]
    vehicle = VehicleLink(link, 1, 1, 2)
    return Companion(MISSION, vehicle, CompanionOptions(mode=mode, lockstep=True,  # type: ignore[arg-type]
                                                        status_line=False)), wire


def _decoded(wire: list[bytes]) -> list[Any]:
    dec = mavlink2.MAVLink(None)
    return [m for fr in wire for m in (dec.parse_buffer(fr) or [])]


hostile = st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                    st.sampled_from([math.nan, math.inf, -math.inf, 1e308, -1e308, 0.0]))


@pytest.mark.parametrize("mode", ["rates", "torque"])
def test_send_never_puts_nan_or_inf_on_the_wire(mode: str) -> None:
    c, wire = _companion(mode)
    c.phase = Phase.ARM  # setpoints stream from ARM on (none before the vehicle is known)
    n = 0

    @settings(max_examples=500, deadline=None, derandomize=True)
    @given(hostile, st.lists(hostile, min_size=3, max_size=3),
           st.lists(hostile, min_size=3, max_size=3))
    def run(thrust: float, rate: list[float], torque: list[float]) -> None:
        nonlocal n
        n += 1
        c._send(0.005 * n, thrust, np.array(rate), np.array(torque), False)

    run()
    msgs = _decoded(wire)
    assert len(msgs) == n > 400
    for m in msgs:
        if mode == "rates":
            assert m.get_type() == "SET_ATTITUDE_TARGET"
            vals = [m.thrust, m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate, *m.q]
            assert 0.0 <= m.thrust <= 1.0
            assert all(abs(v) <= 6.0 for v in vals[1:4])
        else:
            assert m.get_type() == "SET_ACTUATOR_CONTROL_TARGET"
            vals = list(m.controls)
            assert 0.0 <= m.controls[3] <= 1.0
            assert all(abs(v) <= 1.0 for v in m.controls[:3])
        assert all(math.isfinite(v) for v in vals), m
    # what the estimator was told it commanded is finite too
    assert all(math.isfinite(v) for v in (c.last_command["thrust_n"],
                                          *c.last_command["torque_nm"]))


def test_refusal_in_path_following_fails_safe_with_a_finite_setpoint() -> None:
    async def run() -> tuple[Companion, list[Any]]:
        c, wire = _companion("rates")
        x = np.asarray(MISSION.initial_state(), dtype=float)
        x[S.PITCH] = math.radians(89.0)  # inside the mission's tilt check: the controller
        c.flight = c.flight.model_copy(update={"max_tilt_deg": 89.5})  # is the one to refuse
        c.monitor = FailsafeMonitor(c.flight)
        c.controller.guards = dataclasses.replace(c.controller.guards,
                                                  max_tilt_rad=math.radians(85.0))
        est = StateEstimate(t_s=1.0, x=x, covariance=np.eye(S.N_PLANT) * 1e-6, tension_n=1.0,
                            payload_age_s=0.0, payload_lost=False, converged=True, taut=True,
                            force_bias_n=np.zeros(6))
        c.estimator.estimate = lambda t: est  # type: ignore[method-assign, assignment]
        c.phase = Phase.FOLLOW
        c.flight_sm.follow_started(0.0, 0.0)
        c._last_sample_t_s = 1.0
        c.step(1.0)
        for t in list(c._tasks):
            t.cancel()
        await asyncio.gather(*c._tasks, return_exceptions=True)
        return c, _decoded(wire)

    c, msgs = asyncio.run(run())
    assert c.phase is Phase.FAILSAFE and "controller refused" in str(c.failsafe_reason)
    sps = [m for m in msgs if m.get_type() == "SET_ATTITUDE_TARGET"]
    assert sps and all(math.isfinite(v) for m in sps for v in
                       (m.thrust, m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate))
