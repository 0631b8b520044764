"""The SITL loop (issue 4): ``tpf-sim`` and ``tpf-offboard`` as separate processes over real
UDP sockets on loopback, in lockstep, with the plant's default noise, latency and a parameter
perturbation (``--seed``). Thresholds are asserted on the plant's truth summary, which covers the
companion's path-following window.

Each mission starts on the ground with a slack cable: take-off, lift, damp, follow, put the
payload down, LAND, disarm.
"""

from __future__ import annotations

import json
import re
import time
from pathlib import Path

import pytest

from tests.sitl_helpers import STANDING_PLANT_GRACE_S, Flight, FlightResult, fly
from tpf_offboard.mavlink.px4 import LOCKSTEP_RELEASE

RMS_LIMIT_M = 0.03  # issue 4: within 3 cm RMS of the path after convergence


def report(r: FlightResult, label: str) -> None:
    """One line of figures for the README (``pytest -s -k sitl``)."""
    t, e = r.truth, r.estimate
    print(f"\nSITL {label}: truth RMS {t.get('cross_track_rms_m')}, max "
          f"{t.get('cross_track_max_m')}, converged after {t.get('converged_after_s')} s, "
          f"estimate RMS {e.get('cross_track_rms_m')}, plant {t.get('plant_time_s')} s in "
          f"{r.wall_s:.1f} s wall")


def assert_flown(r: FlightResult, *, rms_limit_m: float = RMS_LIMIT_M) -> None:
    """Reached path following, converged, held the path, landed and disarmed."""
    info = f"\n--- companion ---\n{r.companion_log[-3000:]}\n--- sim ---\n{r.sim_log[-2000:]}"
    assert r.companion_rc == 0, info
    t = r.truth
    assert t["evaluation_window"].startswith("marked (1 window"), info
    assert t["converged"] is True, info
    assert t["cross_track_rms_m"] <= rms_limit_m, info
    assert t["offboard_losses"] == 0 and t["failsafe"] is None, info
    assert t["armed_at_end"] is False, info  # landed and disarmed
    assert "OFFBOARD -> LAND" in " ".join(t["mode_changes"]), info
    e = r.estimate
    assert e["phase"] == "done" and e["exit_status"] == 0, info
    for phase in ("takeoff", "lift", "damp", "follow", "lower", "land", "done"):
        assert f"-> {phase}:" in r.companion_log, (phase, info)
    assert t["saturated_steps"] == 0, info
    assert t["max_torque_nm"] <= 0.8 and t["max_thrust_n"] <= 16.0, info


@pytest.mark.parametrize("mission", ["circle", "sine"])
def test_rigid_plant_rate_mode_full_mission(tmp_path: Path, mission: str) -> None:
    r = fly(tmp_path, mission, mode="rates", plant="rigid", sim_args=["--seed", "1"],
            timeout=240)
    report(r, f"{mission} rates rigid 40 s")
    assert_flown(r)
    # lockstep: no link delay, so the fast-link integral poles
    assert "law: integral poles -3, -3 1/s (link delay 0.0 ms)" in r.companion_log
    # the estimate's own figures agree with the truth to within a few millimetres
    assert abs(r.estimate["cross_track_rms_m"] - r.truth["cross_track_rms_m"]) < 0.005
    assert r.log_path is not None and r.log_path.stat().st_size > 100_000


# Every pair of (mission, mode, plant) values is flown at least once, here or in the
# rigid-plant rate-mode flights above: (circle|sine, rates, rigid) there; (circle, torque,
# rigid), (circle, rates, paper) and (sine, torque, paper) here. The other three of the eight
# combinations add no pair (the whole product took three more flights, about a minute of the
# run on two workers).
@pytest.mark.parametrize(
    "mission, mode, plant",
    [
        ("circle", "torque", "rigid"),
        ("circle", "rates", "paper"),
        ("sine", "torque", "paper"),
    ],
)
def test_other_modes_and_plants(tmp_path: Path, mission: str, mode: str, plant: str) -> None:
    """Torque mode and the paper plant hold the same 3 cm bound (25 s of path following on the
    circle, 30 s on the sine, whose approach from 9 m takes about 12 s). The paper plant's
    circle converges after 10-13 s (the spring cable's hand-over swing), hence 25 s."""
    follow_s = 25 if mission == "circle" else 30
    # the paper plant's cable is the design model's spring (its length varies with the
    # tension): the cable-length estimate fed to the law is for a rigid cable, so a
    # paper-plant mission turns it off
    # The supervisor's recovery law is a rigid-pendulum design: on the spring it hands over at
    # the approach and does not bring the payload back (circle, torque: cross-track failsafe;
    # rates: converged after 19.7 s), so a paper-plant mission turns it off too.
    # The payload's force estimate too: the rigid-cable filter reads the spring's stretch as a
    # force on the payload, and fed to the law it keeps the paper flights off the path (circle,
    # torque: 2.4 cm off at the end; docs/control-in-the-large.md section 8).
    over = ({"compensation": {"cable_length": False, "payload_force": False},
             "recovery": {"enabled": False}} if plant == "paper" else None)
    r = fly(tmp_path, mission, mode=mode, plant=plant, sim_args=["--seed", "2"],
            companion_args=["--duration", str(follow_s)], timeout=240, mission_overrides=over)
    report(r, f"{mission} {mode} {plant} {follow_s} s")
    assert_flown(r)
    # converged early enough that the RMS covers at least 10 s of following
    assert r.truth["converged_after_s"] <= follow_s - 10


# --- failsafes: each commands the configured HOLD or LAND and exits with status 3 -----------


def assert_failsafe(r: FlightResult, reason: str, mode: str) -> None:
    info = f"\n--- companion ---\n{r.companion_log[-3000:]}\n--- sim ---\n{r.sim_log[-2000:]}"
    assert r.companion_rc == 3, info
    assert re.search(reason, r.estimate["failsafe"] or ""), info
    assert f"vehicle acknowledged {mode}" in r.companion_log, info
    assert f"OFFBOARD -> {mode}" in " ".join(r.truth["mode_changes"]), info
    assert r.truth["offboard_losses"] == 0, info  # the companion acted, not the plant's timer


def test_failsafe_geofence(tmp_path: Path) -> None:
    r = fly(tmp_path, "short_circle", mission_overrides={
        "flight": {"geofence": {"min_m": [-0.8, -2.0, -0.5], "max_m": [2.0, 2.0, 3.0]},
                   "failsafe_action": "land"}}, timeout=120)
    assert_failsafe(r, r"payload left the geofence", "LAND")
    # the companion left the lockstep as it exited: the plant ran on at once (no lockstep
    # timeout), landed and disarmed by itself
    clock = [json.loads(m) for m in re.findall(r"^tpf-sim: clock (\{.*\})$", r.sim_log, re.M)]
    assert clock and clock[-1]["lockstep_releases"] == 1, r.sim_log[-1500:]
    assert clock[-1]["lockstep_timeouts"] == 0, r.sim_log[-1500:]
    assert r.sim_rc == 0 and r.truth["armed_at_end"] is False, r.sim_log[-1500:]


def test_lockstep_release_fits_the_name_field() -> None:
    # NAMED_VALUE_INT's name holds 10 characters: a longer one arrives cut and is not heard
    assert 0 < len(LOCKSTEP_RELEASE) <= 10


def test_failsafe_payload_too_far_from_the_path(tmp_path: Path) -> None:
    # a 4 N push on the payload for 1 s during path following, with a 15 cm allowance
    r = fly(tmp_path, "short_circle", sim_args=["--push", "load:12:1:4,0,0"],
            mission_overrides={"flight": {"max_cross_track_m": 0.15, "failsafe_action": "hold"},
                               "duration_s": 20}, timeout=120, sim_grace_s=STANDING_PLANT_GRACE_S)
    assert_failsafe(r, r"payload [0-9.]+ m from the path", "HOLD")


def test_failsafe_large_roll_pitch(tmp_path: Path) -> None:
    # a 1 deg limit is below the recovery law's tilt clamp (the mission would be refused with
    # the supervisor on: test_recovery): the failsafe itself, with the supervisor off
    r = fly(tmp_path, "short_circle", mission_overrides={"flight": {"max_tilt_deg": 1.0},
                                                         "recovery": {"enabled": False}},
            timeout=120)
    assert_failsafe(r, r"roll/pitch [0-9.]+ deg exceeds 1.0 deg", "LAND")


def test_failsafe_near_singular_decoupling_matrix(tmp_path: Path) -> None:
    # with the supervisor on, a refusal hands over to the recovery law (test_recovery); the
    # failsafe behind it, with the supervisor off
    r = fly(tmp_path, "short_circle", mission_overrides={"guards": {"max_condition": 10.0},
                                                         "recovery": {"enabled": False}},
            timeout=120)
    assert_failsafe(r, r"controller refused: decoupling matrix D is near singular", "LAND")


def test_failsafe_estimator_divergence(tmp_path: Path) -> None:
    # an estimate that must be better than 0.1 mm: the filter cannot promise that in flight
    r = fly(tmp_path, "short_circle", mission_overrides={"flight": {"max_position_std_m": 1e-4}},
            timeout=120)
    assert_failsafe(r, r"estimator diverged", "LAND")


@pytest.mark.parametrize("action, mode", [("land", "LAND"), ("hold", "HOLD")])
def test_sigterm_mid_flight_lands_or_holds(tmp_path: Path, action: str, mode: str) -> None:
    """SIGTERM (as Ctrl-C) during path following: the configured action is commanded and
    acknowledged, the companion exits with status 4, the plant never sees setpoints vanish."""
    with Flight(tmp_path, "short_circle", mission_overrides={
            "flight": {"failsafe_action": action}, "duration_s": 30}) as f:
        f.start()
        assert f.companion is not None
        f.companion.wait_for(r"-> follow:", timeout=90)
        f.companion.terminate(grace_s=30)
        r = f.finish_without_companion(
            sim_grace_s=15.0 if mode == "LAND" else STANDING_PLANT_GRACE_S)
    info = f"\n--- companion ---\n{r.companion_log[-3000:]}\n--- sim ---\n{r.sim_log[-2000:]}"
    assert r.companion_rc == 4, info
    assert f"SIGTERM: commanding {mode}" in r.companion_log, info
    assert f"vehicle acknowledged {mode}" in r.companion_log, info
    assert f"OFFBOARD -> {mode}" in " ".join(r.truth["mode_changes"]), info
    assert r.truth["offboard_losses"] == 0, info


def test_real_time_flight_without_lockstep(tmp_path: Path) -> None:
    """As with a real vehicle: the plant runs on its own clock (real time), the companion steps
    on its wall-clock timer at 200 Hz with the vehicle time taken from telemetry."""
    r = fly(tmp_path, "short_circle", sim_args=["--seed", "1"], lockstep=False, timeout=120)
    report(r, "short circle rates rigid, real time")
    assert_flown(r)
    loop = r.estimate["loop"]
    assert 4.5 < loop["period_p50_ms"] < 5.5  # the 200 Hz timer held
    # the integral poles follow the measured link delay (a loaded machine's round trips may
    # pass the 10 ms limit: then the mission's poles, as on a slow link)
    law = re.findall(r"law: integral poles (-?[\d.]+), (-?[\d.]+) 1/s \(link delay ([\d.]+) ms\)",
                     r.companion_log)
    assert law, r.companion_log[-2000:]
    for p_xi, p_zeta, delay_ms in law:
        d = float(delay_ms)  # printed to 0.1 ms: at the limit itself either choice is right
        want = {(-3.0, -3.0)} if d < 9.95 else {(-1.0, -1.0)} if d > 10.05 else \
            {(-3.0, -3.0), (-1.0, -1.0)}
        assert (float(p_xi), float(p_zeta)) in want, law


@pytest.mark.sitl
def test_lockstep_flight_is_the_same_whoever_starts_first(tmp_path: Path) -> None:
    """The same lockstep flight three times: the companion first; the plant first with the
    companion 3 s later (the plant repeats its standing telemetry every 1 s meanwhile, the
    keepalives); the plant first with a 10 ms telemetry latency. Once engaged, the plant waits
    up to 60 s for a setpoint (with 1 s, a loaded machine's stall let it run free: a different
    flight by design). The first two give the same truth summary to the last bit and the same
    phase changes at the same plant times (the same code on the same machine: the run depends
    on nothing but its inputs), and the plant's clock waited for the companion in the second.
    The streams are set up at plant time 0, before the first setpoint; a keepalive repeats the
    first snapshot's samples; the companion's filter starts from the first full set after its
    stream requests (from a partial set, as the load let through first, 1 run in 3 differed).
    Before both, flights differed with the load and the start order.
    The third flies (a latency plant's HEARTBEAT used never to leave the standing clock)."""
    sim = ["--seed", "1", "--lockstep-timeout-s", "60", "--keepalive-s", "1"]
    runs = []
    for name, delay_s, extra in (("companion-first", None, []), ("plant-first", 3.0, []),
                                 ("latency", 3.0, ["--latency-ms", "10"])):
        d = tmp_path / name
        d.mkdir()
        with Flight(d, "short_circle", sim_args=[*sim, *extra]) as f:
            if delay_s is None:
                f.start()
            else:
                f._t0 = time.monotonic()
                f.start_sim()
                time.sleep(delay_s)
                f.start_companion()
            runs.append(f.finish(timeout=300))
    a, b, c = runs
    for r in runs:
        assert r.companion_rc == 0, r.companion_log[-2000:]
    keepalives = [int(m) for m in re.findall(r'"keepalives": (\d+)', b.sim_log)]
    assert keepalives and keepalives[-1] >= 1, b.sim_log[-1500:]
    for r in (a, b):
        timeouts = [int(m) for m in re.findall(r'"lockstep_timeouts": (\d+)', r.sim_log)]
        assert timeouts == [0], r.sim_log[-1500:]  # never ran free
    for k in ("cross_track_rms_m", "cross_track_settled_m", "max_tilt_deg", "max_thrust_n",
              "tension_min_n"):
        assert a.truth[k] == b.truth[k], (k, a.truth[k], b.truth[k])
    # every phase change at the same plant time, to the printed millisecond. Not compared: the
    # counts of setpoints and plant steps, which include the tail after 'landed and disarmed'
    # (the companion steps on while it shuts down, for as long as that takes in wall time: CI
    # once saw 4829 against 4834)
    phases = [re.findall(r"^\[ *([\d.]+) s\] phase: (.*)$", r.companion_log, re.M)
              for r in (a, b)]
    assert len(phases[0]) >= 9 and phases[0] == phases[1], phases
    assert c.truth["cross_track_rms_m"] < 0.03, c.truth
