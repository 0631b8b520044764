"""Fault injection in the SITL loop: the plant (``tpf-sim``), the companion (``tpf-offboard``) and,
for the link faults, the fault proxy (``python -m tpf_offboard.tools.faultproxy``) as real
processes on
loopback UDP, flying ``tests/data/short_circle.yaml`` (8 s of path following; ~24 s plant time).

Each test states its expected outcome in its docstring and asserts it: either the flight goes on
(the truth's cross-track RMS over the path-following window within a stated bound; nominal is
0.9 cm) or a failsafe is taken within a stated time; the companion's MCAP log holds every step
and every event (or, after ``kill -9``, everything up to its last flush).

Link faults run in lockstep with a short plant lockstep timeout (5 ms): a lost lockstep marker or
setpoint then costs the plant one short wait and a free-running period (it holds the last
setpoint, as PX4 does), so the faults act on the plant's own clock. That wait is wall-clock time,
so these flights are in the ``realtime`` tier (run one at a time, not beside other flights).
"""

from __future__ import annotations

import asyncio
import re
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from tpf_sim.autopilot import STREAMING_MAX_AGE_US, Autopilot
from tpf_sim.parameters import ParameterSet
from tpf_sim.runner import DISARM_HEARD_WITHIN_S, ClockConfig, Runner

from tests.sitl_helpers import Flight, FlightResult, event_time_s, fly, mission_path
from tpf_offboard.mission.schema import load_mission
from tpf_offboard.telemetry import keys
from tpf_offboard.telemetry.flightlog import CLOCK_TOPIC, iter_log, read_log

MISSION = "short_circle"
#: a lost marker or setpoint costs the plant this long a wait [s, wall]
FAST_TIMEOUT = ["--lockstep-timeout-s", "0.005"]
#: on a lossy link the HEARTBEATs after disarming can be lost: the plant stays a little, and
#: (from DISARM_HEARD_WITHIN_S on) as long as the companion streams on, unaware of the disarm
LINGER = ["--exit-after-disarm", "4"]
#: the nominal flight's truth cross-track RMS is 0.9 cm; faults that the loop rides through
#: must keep it within this [m]
RIDE_THROUGH_RMS_M = 0.02
EVENT_LINE = re.compile(r"^\[\s*-?[0-9.]+ s\] ", re.M)
#: COM_OF_LOSS_T of the plant [s]
OF_LOSS_T = 1.0
#: the companion's control period [s] (200 Hz)
DT_S = 0.005


def _events(log: str) -> int:
    return len(EVENT_LINE.findall(log))


def assert_log_complete(r: FlightResult) -> dict[str, list[dict[str, Any]]]:
    """The companion's MCAP log has one setpoint per control step and every event it printed."""
    assert r.log_path is not None
    log = read_log(r.log_path)
    steps = int(r.estimate["steps"])
    n_sp = len(log.get(keys.SETPOINT, []))
    assert steps > 1000 and n_sp >= steps - 1, (n_sp, steps)
    assert len(log.get(keys.EVENT, [])) == _events(r.companion_log), r.companion_log[-2000:]
    return log


def _stale_setpoints(r: FlightResult) -> int:
    """Setpoints the plant ignored as stale (from its exit counters)."""
    m = re.findall(r'"setpoints_rejected": \{[^}]*"stale": (\d+)', r.sim_log)
    return int(m[-1]) if m else 0


def assert_rides_through(r: FlightResult, rms_m: float = RIDE_THROUGH_RMS_M) -> None:
    t = r.truth
    assert r.companion_rc == 0, r.companion_log[-3000:]
    assert r.estimate["phase"] == "done" and r.estimate["failsafe"] is None
    assert t["failsafe"] is None and t["offboard_losses"] == 0, t
    assert t["duration_s"] > 7.9, t  # the whole 8 s path-following window was evaluated
    assert t["cross_track_rms_m"] < rms_m, t
    assert t["final_mode"] == "LAND" and t["armed_at_end"] is False, t
    assert_log_complete(r)


def assert_landed_safely(r: FlightResult) -> None:
    """The failsafe LAND was taken: the plant ended in LAND, disarmed on the ground."""
    t = r.truth
    assert r.companion_rc == 3, r.companion_log[-3000:]
    assert t["final_mode"] == "LAND" and t["armed_at_end"] is False, t


# --- link faults through the proxy -----------------------------------------------------------


@pytest.mark.realtime  # the plant free-runs after a 5 ms wall-clock wait
def test_random_loss_20_percent(tmp_path: Path) -> None:
    """20 % of the datagrams lost, both ways: keeps following; truth RMS < 2 cm."""
    r = fly(tmp_path, MISSION, proxy=["--loss", "0.2", "--seed", "7"],
            sim_args=[*FAST_TIMEOUT, *LINGER], timeout=120)
    ps = r.proxy_stats
    assert ps is not None
    for d in ("up", "down"):
        frac = ps[d]["lost"] / ps[d]["received"]
        assert 0.17 < frac < 0.23, ps
    assert_rides_through(r)
    print(f"\nloss 20 %: lost up {ps['up']['lost']} / down {ps['down']['lost']}; truth RMS "
          f"{r.truth['cross_track_rms_m'] * 100:.2f} cm; wall {r.wall_s:.1f} s")


@pytest.mark.realtime  # the plant free-runs after a 5 ms wall-clock wait
def test_latency_50ms_with_jitter(tmp_path: Path) -> None:
    """50 ms +- 10 ms added each way (about 100 ms round trip) to a companion started with
    ``--lockstep``, which has no delay compensation (the predictor runs in real-time mode only:
    a lockstep plant's clock has no link delay) and poles too fast for that delay: the loop
    goes unstable and the companion takes its failsafe (tilt, cross-track or estimator) and
    LANDs during path following, before the mission's following time would have ended it; the
    vehicle ends on the ground, disarmed, without the plant's offboard-loss failsafe (the
    companion kept streaming). (How soon it diverges depends on the law: 1.0-3.3 s before the
    accelerometer was fused by default, 5.1 s after.)"""
    r = fly(tmp_path, MISSION, proxy=["--latency-ms", "50", "--jitter-ms", "10", "--seed", "3"],
            sim_args=[*FAST_TIMEOUT, *LINGER], timeout=120)
    assert r.proxy_stats is not None and r.proxy_stats["up"]["delayed"] > 1000
    assert_landed_safely(r)
    t_follow = event_time_s(r.companion_log, r"-> follow")
    t_fail = event_time_s(r.companion_log, r"-> failsafe")
    following_s = load_mission(mission_path(MISSION)).duration_s
    assert 0 < t_fail - t_follow < following_s, (t_follow, t_fail, following_s)
    assert r.truth["offboard_losses"] == 0
    assert re.search(r"roll/pitch|from the path|estimator", r.estimate["failsafe"]), r.estimate
    assert_log_complete(r)
    print(f"\nlatency 50+-10 ms: failsafe {t_fail - t_follow:.2f} s into following: "
          f"{r.estimate['failsafe']}")


@pytest.mark.realtime  # the plant free-runs after a 5 ms wall-clock wait
def test_reordering(tmp_path: Path) -> None:
    """10 % of the datagrams held back 20 ms (overtaken by later ones), both ways: keeps
    following, truth RMS < 2 cm (late telemetry is fused in order by the estimator's rewind;
    a late setpoint or marker only holds the lockstep plant for 20 ms of wall time)."""
    r = fly(tmp_path, MISSION, proxy=["--reorder", "0.1", "--seed", "5"], sim_args=LINGER,
            timeout=120)
    ps = r.proxy_stats
    # the plant sends one datagram per control period (its telemetry and the marker)
    assert ps is not None and ps["up"]["reordered"] > 0.07 * ps["up"]["received"] > 300, ps
    assert_rides_through(r)
    print(f"\nreorder 10 %: truth RMS {r.truth['cross_track_rms_m'] * 100:.2f} cm; markers "
          f"ignored {r.estimate['ticks_ignored']}, stale setpoints {_stale_setpoints(r)}")


@pytest.mark.realtime  # the plant free-runs after a 5 ms wall-clock wait
def test_duplication(tmp_path: Path) -> None:
    """10 % of the datagrams sent twice, both ways: keeps following, truth RMS < 2 cm; the
    estimator counts the duplicate samples, the companion the duplicate markers, the plant the
    duplicate (stale) setpoints."""
    r = fly(tmp_path, MISSION, proxy=["--duplicate", "0.1", "--seed", "9"], sim_args=LINGER,
            timeout=120)
    ps = r.proxy_stats
    assert ps is not None and ps["up"]["duplicated"] > 0.07 * ps["up"]["received"] > 300, ps
    assert r.estimate["estimator"]["duplicates"] > 1000
    assert_rides_through(r)
    assert _stale_setpoints(r) > 100
    print(f"\nduplicate 10 %: truth RMS {r.truth['cross_track_rms_m'] * 100:.2f} cm; duplicates "
          f"counted {r.estimate['estimator']['duplicates']}, markers ignored "
          f"{r.estimate['ticks_ignored']}, stale setpoints {_stale_setpoints(r)}")


@pytest.mark.realtime  # the plant free-runs after a 5 ms wall-clock wait
def test_telemetry_blackout_half_second(tmp_path: Path) -> None:
    """Nothing from the vehicle for 0.5 s during path following, in real time: both processes
    on their own clocks (in lockstep the companion's clock is the plant's markers, which ride in
    the telemetry's datagrams and so stop with them: the companion would not step through the
    gap at all). Shorter than COM_OF_LOSS_T: the plant stays in OFFBOARD holding the last
    body-rate setpoint (no plant failsafe). Longer than the mission's max_payload_age_s (0.3 s):
    the companion, still stepping at 200 Hz, takes the 'payload track lost' (or 'telemetry
    stale') failsafe 0.3 s into the gap and commands LAND (the link down still works); the
    vehicle ends on the ground, disarmed; nothing lost from the log."""
    # on the plant's clock (the vehicle's TIMESYNC answers, 20 Hz): a slow start-up (the
    # kernels compiled on a loaded machine) does not move the blackout out of path following
    r = fly(tmp_path, MISSION, proxy=["--blackout", "13:0.5:up", "--clock", "plant"],
            sim_args=LINGER, lockstep=False, timeout=120)
    ps = r.proxy_stats
    # at least a datagram a control period was dropped
    assert ps is not None and ps["up"]["blacked_out"] >= 0.5 / DT_S - 2, ps
    (w0, w1), = ps["blackout_windows"]
    # the proxy's plant clock steps with the answers (20 Hz, later on a loaded machine): the
    # window is seen from the first answer at or after 13 s to the last before 13.5 s (the
    # proxy reads them from the packets it drops); its length is the count above
    assert 13.0 <= w0 < 13.1 and 13.2 < w1 < 13.5, ps["blackout_windows"]
    assert_landed_safely(r)
    assert r.truth["offboard_losses"] == 0
    m = re.search(r"payload track lost for ([0-9.]+) s|telemetry stale: nothing new for "
                  r"([0-9.]+) s", r.estimate["failsafe"] or "")
    assert m, r.estimate
    age_s = float(m.group(1) or m.group(2))
    assert 0.3 <= age_s < 0.36, r.estimate["failsafe"]
    t_follow = event_time_s(r.companion_log, r"-> follow")
    t_fail = event_time_s(r.companion_log, r"-> failsafe")
    assert t_follow < t_fail and "follow -> lower" not in r.companion_log, r.companion_log[-2000:]
    assert_log_complete(r)
    print(f"\nblackout 0.5 s (real time): {ps['up']['blacked_out']} datagrams dropped; "
          f"failsafe {t_fail - t_follow:.2f} s into following: {r.estimate['failsafe']}")


@pytest.mark.realtime  # the plant free-runs after a 5 ms wall-clock wait
def test_telemetry_blackout_three_seconds(tmp_path: Path) -> None:
    """Nothing from the vehicle for 3 s of plant time during path following: the companion,
    stepping on the plant's markers, sends nothing; the plant's offboard-loss failsafe takes
    the vehicle 1.0 s (COM_OF_LOSS_T) after the last setpoint; when the link comes back the
    companion's first step takes its failsafe (telemetry stale, payload lost, or the vehicle out
    of OFFBOARD: exit 3), or, if 3 s of wall time passed first, it declares the link lost
    (exit 5). The vehicle is never back in OFFBOARD."""
    r = fly(tmp_path, MISSION, proxy=["--blackout", "12:3:up"],
            sim_args=[*FAST_TIMEOUT, *LINGER], timeout=120)
    t = r.truth
    assert t["offboard_losses"] == 1 and t["failsafe"] in ("hold", "land"), t
    (t_loss, _), = t["failsafe_events"]
    # the last setpoint came one period before 12 s, or a few after (those in flight); the
    # failsafe COM_OF_LOSS_T after it
    assert 12.0 + OF_LOSS_T - 0.01 < t_loss < 12.0 + OF_LOSS_T + 0.15, t
    assert r.companion_rc in (3, 5), r.companion_log[-3000:]
    assert re.search(r"vehicle left OFFBOARD|link lost|telemetry stale|payload track lost",
                     r.estimate["failsafe"]), r.estimate
    assert t["mode_changes"][-1].split()[-1] != "OFFBOARD", t
    assert t["final_mode"] != "OFFBOARD", t
    print(f"\nblackout 3 s: plant failsafe {t['failsafe']} at {t_loss:.3f} s (last setpoint "
          f"{t['last_setpoint_s']:.3f} s); companion: {r.estimate['failsafe']}")


# --- plant-side faults -------------------------------------------------------------------------


def _payload_fault(tmp_path: Path, kind: str) -> tuple[FlightResult, float]:
    t_fault = 12.0
    r = fly(tmp_path, MISSION, sim_args=["--payload-fault", f"{kind}:{t_fault}"], timeout=90)
    assert_landed_safely(r)
    assert re.search(r"payload track lost", r.estimate["failsafe"]), r.estimate
    t_fail = event_time_s(r.companion_log, r"-> failsafe")
    assert_log_complete(r)
    return r, t_fail - t_fault


@pytest.mark.realtime  # the plant free-runs after a 5 ms wall-clock wait
def test_payload_track_lost(tmp_path: Path) -> None:
    """The payload's mocap stream stops at plant time 12 s (path following): the companion's
    'payload track lost' failsafe within max_payload_age_s (0.3 s) + the mocap latency and
    one period (0.05 s), then LAND; the vehicle ends on the ground, disarmed."""
    _, dt = _payload_fault(tmp_path, "lost")
    assert 0.28 <= dt < 0.35, dt
    print(f"\npayload track lost: failsafe {dt:.3f} s after the fault")


@pytest.mark.realtime  # the plant free-runs after a 5 ms wall-clock wait
def test_payload_track_frozen(tmp_path: Path) -> None:
    """From plant time 12 s the mocap resends its last payload fix verbatim (same timestamp):
    the estimator counts the repeats as duplicates, the fix ages, and the companion takes the
    'payload track lost' failsafe within 0.35 s, then LANDs."""
    r, dt = _payload_fault(tmp_path, "frozen")
    assert 0.28 <= dt < 0.35, dt
    assert r.estimate["estimator"]["duplicates"] > 20
    print(f"\npayload track frozen: failsafe {dt:.3f} s after the fault; duplicates "
          f"{r.estimate['estimator']['duplicates']}")


@pytest.mark.realtime  # the plant free-runs after a 5 ms wall-clock wait
def test_plant_restarted_mid_flight(tmp_path: Path) -> None:
    """The plant is killed (``kill -9``) when path following starts and a fresh one (on the
    ground, disarmed, POSITION) starts on the same port: the companion sees the vehicle
    disarmed and out of OFFBOARD and stops (exit 3) without commanding anything, within 5 s of
    wall time; its log holds every step and event. The plant listens on its port (as PX4's
    MAVLink instance does): the fresh one speaks from the address the companion pinned (one
    that comes back from another address is refused: tests/test_hardening_sitl.py)."""
    with Flight(tmp_path, MISSION, sim_args=FAST_TIMEOUT, sim_listens=True) as f:
        f.start()
        assert f.companion is not None
        f.companion.wait_for(r"-> follow", timeout=60)
        f.restart_sim()
        f.companion.wait_for(r"-> failsafe", timeout=5)
        r = f.finish(timeout=60, sim_grace_s=2)
    assert r.companion_rc == 3, r.companion_log[-3000:]
    assert re.search(r"vehicle left OFFBOARD \(now POSITION, disarmed\)", r.estimate["failsafe"])
    assert not re.search(r"commanding (LAND|HOLD)", r.companion_log)
    assert_log_complete(r)
    print(f"\nplant restart: {r.estimate['failsafe']}")


@pytest.mark.realtime  # the plant free-runs after a 5 ms wall-clock wait
def test_companion_killed(tmp_path: Path) -> None:
    """``kill -9`` of the companion when path following starts: the plant's offboard-loss
    failsafe 1.0 s (COM_OF_LOSS_T, +- one physics step) of plant time after the last setpoint;
    the companion's MCAP log is readable and holds its data up to 1 s (wall time; the flusher
    writes every 0.5 s) before the kill."""
    with Flight(tmp_path, MISSION, sim_args=["--lockstep-timeout-s", "0.05"]) as f:
        f.start()
        assert f.companion is not None
        m = f.companion.wait_for(r"^\[\s*([0-9.]+) s\] phase: damp -> follow", timeout=60)
        t_follow = float(m.group(1))
        killed_ns = time.time_ns()
        f.companion.kill()
        r = f.finish_without_companion(sim_grace_s=5)
    assert r.companion_rc == -9
    t = r.truth
    assert t["offboard_losses"] == 1, t
    (t_loss, action), = t["failsafe_events"]
    dt = t_loss - t["last_setpoint_s"]
    assert OF_LOSS_T < dt <= OF_LOSS_T + 0.002, t
    assert t["last_setpoint_s"] >= t_follow - 0.05, t  # killed as path following began
    assert action == "hold" and t["final_mode"] != "OFFBOARD" and t["armed_at_end"], t
    assert r.log_path is not None
    records = list(iter_log(r.log_path))
    setpoints = [rec for rec in records if rec.topic == keys.SETPOINT]
    # what was flushed is whole: one setpoint per control period from the first on, no gap
    # (how much plant time the unflushed last 0.5 s of wall time held depends on the lockstep
    # speed; the wall-time bound is the flusher's contract)
    t_sp = np.array(sorted(rec.data["t_s"] for rec in setpoints))
    assert t_sp[-1] - t_sp[0] > 2.0, t_sp[-1] - t_sp[0]
    assert float(np.max(np.diff(t_sp))) < 2.5 * DT_S, float(np.max(np.diff(t_sp)))
    # the log is stamped on the vehicle clock; its log/clock records hold the flushes' wall time
    lost_s = (killed_ns - max(rec.data["wall_unix_ns"] for rec in records
                              if rec.topic == CLOCK_TOPIC)) / 1e9
    assert 0 <= lost_s < 1.0, lost_s
    last_t = float(t_sp[-1])
    print(f"\ncompanion kill -9: plant failsafe {action} {dt:.3f} s after the last setpoint; "
          f"log complete up to {lost_s:.3f} s (wall) before the kill (plant time "
          f"{t_follow - last_t:.2f} s)")


@pytest.mark.unit
def test_proxy_plant_clock_reads_markers_and_answers() -> None:
    """The proxy's plant clock: a lockstep marker (tc1 = 0, time in ts1) and, in real time, the
    vehicle's answer to a TIMESYNC request (its time in tc1); other frames leave it alone."""
    from tpf_offboard.mavlink.transport import mavlink2
    from tpf_offboard.tools.faultproxy import plant_time_of

    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    marker = mav.timesync_encode(0, 12_345_000_000).pack(mav)
    answer = mav.timesync_encode(13_250_000_000, 987_654_321).pack(mav)
    hb = mav.heartbeat_encode(2, 12, 0, 0, 4).pack(mav)
    assert plant_time_of(marker) == pytest.approx(12.345)
    assert plant_time_of(answer) == pytest.approx(13.25)
    assert plant_time_of(hb) is None
    assert plant_time_of(hb + answer + hb) == pytest.approx(13.25)  # batched frames


class _DisarmingVehicle:
    """What the plant's runner reads of a vehicle at its exit after disarm: the autopilot and
    the clock (a control period at a time)."""

    dt_s = 0.001  # the physics step [s] (1 kHz)

    def __init__(self) -> None:
        self.autopilot = Autopilot(ParameterSet())
        self.autopilot.armed = True
        self.t_us = 0

    @property
    def t_s(self) -> float:
        return self.t_us * 1e-6


def _plant_exit_after_disarm(linger_s: float, disarm_s: float, streams_until_s: float
                             ) -> tuple[float, float]:
    """(plant time of the exit [s], the clock's ``exit_held_s``) of a plant with
    ``--exit-after-disarm linger_s`` whose vehicle disarms at ``disarm_s`` while a companion
    streams a setpoint every control period until ``streams_until_s``."""
    v = _DisarmingVehicle()
    runner = Runner(v, None, ClockConfig(exit_after_disarm_s=linger_s), asyncio.Event())
    period_us = round(DT_S * 1e6)
    while not runner._done():
        v.t_us += period_us
        if v.t_s <= streams_until_s + 1e-9:
            v.autopilot.last_setpoint_us = v.t_us
        if v.autopilot.armed and v.t_s >= disarm_s - 1e-9:
            v.autopilot.armed = False
        assert v.t_s < 60.0, "the plant never exited"  # a bound far beyond every case
    return v.t_s, runner.stats.exit_held_s


@pytest.mark.unit
def test_plant_exit_after_disarm_waits_for_a_companion_unaware_of_it() -> None:
    """``--exit-after-disarm S``: the plant exits S s (plant time) after the disarm once the
    companion has stopped streaming (it heard the disarm from a HEARTBEAT and left: a nominal
    flight's exit, as before). A companion still streaming setpoints DISARM_HEARD_WITHIN_S after
    the disarm has not heard it (the link lost every HEARTBEAT since: the one message that
    carries it, once a second; 20 % loss loses the four of a 4 s linger once in 625 flights, and
    the companion, its vehicle gone, ended with "link lost"): the plant runs on, as a real
    vehicle would, until the stream stops (the autopilot's streaming age). A linger shorter than
    DISARM_HEARD_WITHIN_S exits as before, whoever streams."""
    stream_age_s = STREAMING_MAX_AGE_US * 1e-6
    # (each exit comes within a control period of its time: the check runs once a period)
    # heard the first HEARTBEAT after the disarm (at 21 s) and left 1.2 s later
    t_exit, held_s = _plant_exit_after_disarm(4.0, 20.3, 22.2)
    assert t_exit == pytest.approx(20.3 + 4.0, abs=1.01 * DT_S) and held_s == 0.0
    # heard none of those sent before the linger ran out: stays until the stream stops
    t_exit, held_s = _plant_exit_after_disarm(4.0, 20.3, 26.2)
    assert t_exit == pytest.approx(26.2 + stream_age_s, abs=1.01 * DT_S)
    assert held_s == pytest.approx(t_exit - 20.3 - 4.0, abs=1e-6)
    assert float(LINGER[-1]) >= DISARM_HEARD_WITHIN_S  # the link-fault flights get the wait
    # a short linger (the nominal flights' 1 s): exits as before
    t_exit, held_s = _plant_exit_after_disarm(1.0, 20.3, 26.2)
    assert t_exit == pytest.approx(20.3 + 1.0, abs=1.01 * DT_S) and held_s == 0.0


@pytest.mark.realtime  # the order of a real vehicle: it flies before the companion starts
def test_companion_joins_a_vehicle_already_hovering(tmp_path: Path) -> None:
    """The plant hovers in POSITION with the payload hanging (``--start hover``, real time)
    for a while before the companion starts. Its first HEARTBEAT (once a second) can come up
    to a second after the first telemetry; until then the companion knows neither its arming
    nor its mode and takes none of its own (unsent) setpoints as acting. (It took its idle
    zero thrust as acting: the model fell, the filter read the hanging payload's cable as
    slack, a tension of 0.00-0.05 N for seconds or 8 N at the take-over, and 2 of 7 such
    flights ended in the cross-track failsafe; how long the fall lasted depended on where in
    the HEARTBEAT's second the companion joined: this flight failed with it in 1 of 3 runs.)
    Asserted: from the converged estimate to the start of path following (the vehicle hovers
    and is taken over) the estimated tension stays within 30 % of the payload's weight, and
    the flight is nominal."""
    m = load_mission(mission_path(MISSION))
    weight_n = m.vehicle.payload_mass_kg * m.vehicle.gravity_m_s2
    with Flight(tmp_path, MISSION, lockstep=False, sim_args=["--start", "hover"]) as f:
        f.start_sim()
        # a wall-clock wait only makes the join later (under load the plant may start late
        # and the companion join at its start, the easy case): no bound on anything
        time.sleep(2.0)
        f.start_companion()
        r = f.finish(timeout=300)
    assert r.companion_rc == 0, r.companion_log[-3000:]
    assert r.truth["failsafe"] is None, r.truth
    phases = [(e["t_s"], e["text"]) for e in r.estimate["events"] if e["kind"] == "phase"]
    t_conv = next(t for t, text in phases if text.startswith("estimate -> arm"))
    t_follow = next(t for t, text in phases if text.startswith("damp -> follow"))
    assert r.log_path is not None
    states = [s for s in read_log(r.log_path)["telemetry/state"]
              if t_conv <= s["t_s"] <= t_follow]
    tension = np.array([s["tension_n"] for s in states])
    assert len(tension) > 100, (t_conv, t_follow, len(tension))
    assert np.all(np.abs(tension / weight_n - 1.0) <= 0.3), (
        float(tension.min()), float(tension.max()), weight_n)
    assert r.truth["cross_track_rms_m"] <= RIDE_THROUGH_RMS_M, r.truth
    print(f"\njoined a hovering vehicle: tension {tension.min():.2f}-{tension.max():.2f} N "
          f"(weight {weight_n:.2f} N) over {t_follow - t_conv:.1f} s; RMS "
          f"{r.truth['cross_track_rms_m'] * 100:.2f} cm")
