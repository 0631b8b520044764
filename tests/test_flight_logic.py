"""The companion's pure rooms without sockets: the failsafe monitor's verdicts and the flight
state machine's phases, driven by hand-made estimates."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from tpf_offboard.companion.flight import (
    AT_HANDOVER_M,
    MAX_DURATIONS,
    ON_GROUND_FOR_S,
    FlightStateMachine,
)
from tpf_offboard.companion.monitor import DIVERGED_AFTER_S, FailsafeMonitor, VehicleFacts
from tpf_offboard.companion.phases import Phase
from tpf_offboard.core import state as S
from tpf_offboard.estimation.ekf import StateEstimate
from tpf_offboard.mission.schema import Mission, load_mission

pytestmark = pytest.mark.unit

ROOT = Path(__file__).resolve().parent.parent
OFFBOARD = VehicleFacts(heard=True, offboard=True, armed=True, mode_name="OFFBOARD")


@pytest.fixture(scope="module")
def mission() -> Mission:
    return load_mission(ROOT / "missions" / "circle.yaml")


def estimate(x: np.ndarray | None = None, *, std_m: float = 0.001, taut: bool = True,
             tension_n: float = 1.3, payload_lost: bool = False) -> StateEstimate:
    return StateEstimate(t_s=0.0, x=np.zeros(S.N_PLANT) if x is None else x,
                         covariance=np.eye(S.N_PLANT) * std_m**2, tension_n=tension_n,
                         payload_age_s=0.4 if payload_lost else 0.0, payload_lost=payload_lost,
                         converged=True, taut=taut, force_bias_n=np.zeros(6))


def test_monitor_passes_a_healthy_follow(mission: Mission) -> None:
    m = FailsafeMonitor(mission.flight)
    assert m.check(1.0, Phase.FOLLOW, OFFBOARD, 1.0, estimate(), 0.01, 0.0) is None


def test_monitor_vehicle_left_offboard_is_not_commanded(mission: Mission) -> None:
    m = FailsafeMonitor(mission.flight)
    hold = VehicleFacts(heard=True, offboard=False, armed=True, mode_name="HOLD")
    v = m.check(1.0, Phase.FOLLOW, hold, 1.0, estimate(), 0.0, 0.0)
    assert v is not None and not v.command
    assert v.reason == "vehicle left OFFBOARD (now HOLD, armed)"
    # on the ground (ARM phase) the mode is the start-up's business, not a failsafe
    assert m.check(1.0, Phase.ARM, hold, 1.0, estimate(), 0.0, 0.0) is None


def test_monitor_stale_telemetry(mission: Mission) -> None:
    f = mission.flight
    m = FailsafeMonitor(f)
    late = 1.0 + f.telemetry_timeout_s + 0.01
    v = m.check(late, Phase.LIFT, OFFBOARD, 1.0, estimate(), 0.0, 0.0)
    assert v is not None and v.command and v.reason.startswith("telemetry stale")
    assert m.check(1.0 + f.telemetry_timeout_s - 0.01, Phase.LIFT, OFFBOARD, 1.0, estimate(),
                   0.0, 0.0) is None


def test_monitor_divergence_needs_its_duration(mission: Mission) -> None:
    f = mission.flight
    m = FailsafeMonitor(f)
    wide = estimate(std_m=2 * f.max_position_std_m)
    assert m.check(1.0, Phase.DAMP, OFFBOARD, 1.0, wide, 0.0, 0.0) is None
    half = 1.0 + DIVERGED_AFTER_S / 2
    assert m.check(half, Phase.DAMP, OFFBOARD, half, wide, 0.0, 0.0) is None
    # the std shrinks again (the first fixes after a gap): the timer starts over
    assert m.check(half, Phase.DAMP, OFFBOARD, half, estimate(), 0.0, 0.0) is None
    t = half + DIVERGED_AFTER_S * 0.9
    assert m.check(t, Phase.DAMP, OFFBOARD, t, wide, 0.0, 0.0) is None
    t2 = t + DIVERGED_AFTER_S
    v = m.check(t2, Phase.DAMP, OFFBOARD, t2, wide, 0.0, 0.0)
    assert v is not None and v.reason.startswith("estimator diverged")


def test_monitor_tilt_geofence_payload_and_distance(mission: Mission) -> None:
    f = mission.flight
    m = FailsafeMonitor(f)
    x = np.zeros(S.N_PLANT)
    x[S.ROLL] = math.radians(f.max_tilt_deg + 1.0)
    v = m.check(1.0, Phase.FOLLOW, OFFBOARD, 1.0, estimate(x), 0.0, 0.0)
    assert v is not None and v.reason.startswith("roll/pitch")
    lost = estimate(payload_lost=True)
    v = m.check(1.0, Phase.DAMP, OFFBOARD, 1.0, lost, 0.0, 0.0)
    assert v is not None and v.reason == (f"payload track lost for 0.40 s (limit "
                                          f"{f.max_payload_age_s} s)")
    # taking off, the payload is on the ground and may be out of sight
    assert m.check(1.0, Phase.TAKEOFF, OFFBOARD, 1.0, lost, 0.0, 0.0) is None
    far = f.max_cross_track_m + 0.01
    v = m.check(1.0, Phase.FOLLOW, OFFBOARD, 1.0, estimate(), far, 0.0)
    assert v is not None and v.reason.startswith("payload 0.51 m from the path")
    # the shaped approach still wants the payload 1 m off: not too far
    assert m.check(1.0, Phase.FOLLOW, OFFBOARD, 1.0, estimate(), far, 1.0) is None
    fenced = replace(f, geofence=replace(f.geofence, max_m=(0.5, 5.0, 5.0))) \
        if f.geofence is not None else None
    if fenced is not None:
        x = np.zeros(S.N_PLANT)
        x[S.QUAD_POS] = (0.6, 0.0, 1.0)
        v = FailsafeMonitor(fenced).check(1.0, Phase.FOLLOW, OFFBOARD, 1.0, estimate(x), 0.0,
                                          0.0)
        assert v is not None and v.reason.startswith("vehicle left the geofence")


def test_state_machine_takeoff_to_follow(mission: Mission) -> None:
    f = mission.flight
    sm = FlightStateMachine(mission)
    x = np.zeros(S.N_PLANT)
    x[S.LOAD_POS] = mission.start_load_position_m
    x[S.LOAD_POS.start + 2] = 0.0
    d = sm.advance(Phase.TAKEOFF, 0.0, 1.0, estimate(x, taut=False))
    assert d.next_phase is None and d.hold_m is not None
    assert d.hold_m[2] == pytest.approx(mission.vehicle.cable_length_m + f.lift_margin_m)
    x[S.LOAD_POS.start + 2] = 0.06  # lifted, taut
    d = sm.advance(Phase.TAKEOFF, 0.0, 2.0, estimate(x))
    assert d.next_phase is Phase.LIFT and d.why.startswith("payload lifted")
    # LIFT: to the hand-over point, above the payload's start by the cable's length
    handover = np.asarray(mission.start_load_position_m) + np.array(
        [0.0, 0.0, mission.vehicle.cable_length_m])
    d = sm.advance(Phase.LIFT, 2.0, 3.0, estimate(x))
    assert d.next_phase is None and d.hold_m is not None
    np.testing.assert_allclose(d.hold_m, handover)
    x[S.QUAD_POS] = handover + np.array([AT_HANDOVER_M / 2, 0.0, 0.0])
    d = sm.advance(Phase.LIFT, 2.0, 4.0, estimate(x))
    assert d.next_phase is Phase.DAMP
    # DAMP: calm for damp_time_s -> FOLLOW
    t0 = 4.0
    assert sm.advance(Phase.DAMP, t0, t0, estimate(x)).next_phase is None
    d = sm.advance(Phase.DAMP, t0, t0 + f.damp_time_s, estimate(x))
    assert d.next_phase is Phase.FOLLOW and d.why == "swing damped"


def test_state_machine_damp_times_out_into_follow(mission: Mission) -> None:
    f = mission.flight
    sm = FlightStateMachine(mission)
    x = np.zeros(S.N_PLANT)
    x[S.LOAD_VEL] = (f.damp_max_swing_m_s * 2, 0.0, 0.0)  # still swinging
    assert sm.advance(Phase.DAMP, 0.0, f.damp_timeout_s - 0.01, estimate(x)).next_phase is None
    d = sm.advance(Phase.DAMP, 0.0, f.damp_timeout_s, estimate(x))
    assert d.next_phase is Phase.FOLLOW and "takes it over" in d.why


def test_state_machine_damp_never_hands_over_a_large_swing(mission: Mission) -> None:
    """Past the damping timeout a swing above ``handover_max_swing_m_s`` is not handed to the
    path-following controller: the damping goes on, and at ``damp_give_up_s`` the failsafe;
    a swing that falls below the limit meanwhile is handed over then."""
    f = mission.flight
    assert f.damp_timeout_s < f.damp_give_up_s
    sm = FlightStateMachine(mission)
    x = np.zeros(S.N_PLANT)
    x[S.LOAD_VEL] = (0.0, f.handover_max_swing_m_s * 1.5, 0.0)
    for t in (f.damp_timeout_s, 0.5 * (f.damp_timeout_s + f.damp_give_up_s),
              f.damp_give_up_s - 0.01):
        d = sm.advance(Phase.DAMP, 0.0, t, estimate(x))
        assert d.next_phase is None and d.hold_m is not None, (t, d)
    d = sm.advance(Phase.DAMP, 0.0, f.damp_give_up_s, estimate(x))
    assert d.next_phase is Phase.FAILSAFE
    assert d.why == (f"swing still {f.handover_max_swing_m_s * 1.5:.2f} m/s after "
                     f"{f.damp_give_up_s:.1f} s of damping, above the hand-over limit "
                     f"{f.handover_max_swing_m_s:g} m/s: path following not started")
    x[S.LOAD_VEL] = (0.0, f.handover_max_swing_m_s * 0.9, 0.0)  # calmer, not yet calm
    d = sm.advance(Phase.DAMP, 0.0, f.damp_timeout_s + 1.0, estimate(x))
    assert d.next_phase is Phase.FOLLOW and "takes it over" in d.why


def test_state_machine_follow_ends_and_lowers(mission: Mission) -> None:
    sm = FlightStateMachine(mission)
    sm.follow_started(10.0, 0.0)
    assert sm.advance(Phase.FOLLOW, 10.0, 10.005, estimate(), along=0.01).next_phase is None
    assert sm.along_travel == pytest.approx(0.01)
    d = sm.advance(Phase.FOLLOW, 10.0, 10.0 + mission.duration_s, estimate(), along=0.02)
    assert d.next_phase is Phase.LOWER
    assert d.why == f"time limit {mission.duration_s:g} s reached; putting the payload down"
    # LOWER: on the ground for ON_GROUND_FOR_S -> LAND
    x = np.zeros(S.N_PLANT)
    slack = estimate(x, taut=False)
    assert sm.advance(Phase.LOWER, 50.0, 50.0, slack).next_phase is None
    assert sm.advance(Phase.LOWER, 50.0, 50.0 + ON_GROUND_FOR_S, slack).next_phase is None
    d = sm.advance(Phase.LOWER, 50.0, 50.0 + ON_GROUND_FOR_S + 0.01, slack)
    assert d.next_phase is Phase.LAND


def test_state_machine_laps_and_the_hard_time_limit(mission: Mission) -> None:
    laps = replace(mission, flight=mission.flight.model_copy(update={"end": "laps", "laps": 1.0}))
    sm = FlightStateMachine(laps)
    period = laps.path.along_period
    assert period is not None
    sm.follow_started(0.0, 0.0)
    along, t = 0.0, 0.0
    d = None
    for _ in range(400):  # a lap in steps of period/200, wrapped at the seam
        t += 0.01
        along = (along + period / 200 + period / 2) % period - period / 2
        d = sm.advance(Phase.FOLLOW, 0.0, t, estimate(), along=along)
        if d.next_phase is not None:
            break
    assert d is not None and d.next_phase is Phase.LOWER and d.why.startswith("1 laps done")
    assert period <= sm.along_travel <= period * (1 + 1 / 200) + 1e-9
    stuck = FlightStateMachine(laps)
    stuck.follow_started(0.0, 0.0)
    d = stuck.advance(Phase.FOLLOW, 0.0, MAX_DURATIONS * laps.duration_s, estimate(), along=0.0)
    assert d.next_phase is Phase.LOWER and "4x duration" in d.why


def test_state_machine_takeoff_and_lift_time_out_into_the_failsafe(mission: Mission) -> None:
    """A payload never lifted (a cable far shorter than the mission's kept the estimate slack:
    the flight hovered in TAKEOFF for 1170 s), or a hand-over point never reached: the
    failsafe, naming what did not happen, after the mission's timeouts."""
    f = mission.flight
    sm = FlightStateMachine(mission)
    x = np.zeros(S.N_PLANT)
    slack = estimate(x, taut=False)
    assert sm.advance(Phase.TAKEOFF, 1.0, 1.0 + f.takeoff_timeout_s - 0.01, slack).next_phase \
        is None
    d = sm.advance(Phase.TAKEOFF, 1.0, 1.0 + f.takeoff_timeout_s, slack)
    assert d.next_phase is Phase.FAILSAFE and d.why.startswith("payload not lifted"), d.why
    assert d.hold_m is not None  # the vehicle is held until the failsafe action takes it
    x[S.QUAD_POS] = (5.0, 0.0, 1.0)  # far from the hand-over point
    assert sm.advance(Phase.LIFT, 2.0, 2.0 + f.lift_timeout_s - 0.01, estimate(x)).next_phase \
        is None
    d = sm.advance(Phase.LIFT, 2.0, 2.0 + f.lift_timeout_s, estimate(x))
    assert d.next_phase is Phase.FAILSAFE and "hand-over point" in d.why, d.why
