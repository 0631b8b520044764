"""The robustness scenario suite (``tpf-offboard scenarios``): its catalogue and figures (unit),
a small lockstep form of it (sitl), and the real-time link checks (realtime)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from tpf_offboard.analysis import scenarios as sc

ROOT = Path(__file__).resolve().parent.parent


def run_cli(*args: str, timeout: float = 900,
            cwd: Path = ROOT) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "tpf_offboard.cli", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=timeout, check=False)


def fly_row(tmp_path: Path, name: str) -> tuple[dict[str, Any], str]:
    """One suite row from the hover start: its JSON figures and the suite's output."""
    out = tmp_path / "row.json"
    p = run_cli("scenarios", "--only", name, "--start", "hover", "--json", str(out),
                cwd=tmp_path)
    return json.loads(out.read_text())["scenarios"][0], p.stdout + p.stderr


@pytest.mark.unit
def test_the_catalogue_has_every_scenario_the_issue_names() -> None:
    names = [s.name for s in sc.default_scenarios()]
    assert len(names) == len(set(names))
    for axis in "xyz":
        for f in ("0.1", "0.2", "0.5"):
            assert f"push-load-{axis}-{f}N" in names
    need = ["push-quad-x-1N", "wind-1", "wind-2", "wind-3", "gust-0.5", "gust-1",
            "cable-30%", "cable-10%", "cable+10%", "cable+30%",
            "mass-30%", "mass-10%", "mass+10%", "mass+30%",
            "latency-10ms", "latency-20ms", "latency-30ms", "latency-50ms",
            "mavproxy-router", "realtime", "nominal-circle", "nominal-sine",
            "push-load-x-0.5N-sine"]
    assert set(need) <= set(names)
    by = {s.name: s for s in sc.default_scenarios()}
    assert by["latency-30ms"].realtime and by["latency-30ms"].proxy is not None
    assert "--jitter-ms" in (by["latency-30ms"].proxy or ())
    assert by["mavproxy-router"].router == "mavproxy" and by["mavproxy-router"].realtime
    assert not by["push-load-x-0.5N"].realtime
    assert by["push-load-x-0.5N"].disturbance_s == (26.0, 28.0)
    assert by["cable+10%"].true_scale == {"cable_length_m": pytest.approx(1.1)}


@pytest.mark.unit
def test_select_names_an_unknown_scenario() -> None:
    assert [s.name for s in sc.select(["wind-2", "wind-1"])] == ["wind-2", "wind-1"]
    with pytest.raises(ValueError, match="unknown scenario 'wind-9'"):
        sc.select(["wind-9"])


@pytest.mark.unit
def test_pushes_move_to_the_moments_given_and_the_rest_stay() -> None:
    chosen = sc.select(["push-load-x-0.5N-sine", "wind-1", "push-quad-x-1N"])
    moved = sc.at_push_times(chosen, [25.0, 28.5])
    assert [s.name for s in moved] == ["push-load-x-0.5N-sine@25", "push-load-x-0.5N-sine@28.5",
                                       "wind-1", "push-quad-x-1N@25", "push-quad-x-1N@28.5"]
    by = {s.name: s for s in moved}
    late = by["push-load-x-0.5N-sine@28.5"]
    assert late.mission == "sine"
    assert late.sim_args == ("--push", "load:28.5:2:0.5,0,0")
    assert late.disturbance_s == (28.5, 30.5)
    # the same following after the push as the 26 s row: 2.5 s later, 2.5 s longer
    assert late.follow_s == pytest.approx(sc.PUSH_FOLLOW_S + 2.5)
    assert by["push-load-x-0.5N-sine@25"].follow_s == sc.PUSH_FOLLOW_S
    assert "plant t 28.5 s" in late.description
    assert by["push-quad-x-1N@25"].sim_args == ("--push", "quad:25:2:1,0,0")
    assert by["wind-1"] == chosen[1]
    for bad, why in (([-1.0], "0 s or more"), ([float("nan")], "0 s or more"),
                     ([25.0, 25.0], "twice")):
        with pytest.raises(ValueError, match=why):
            sc.at_push_times(chosen, bad)
    p = run_cli("scenarios", "--only", "push-load-z-0.1N", "--push-at", "24", "30", "--list")
    assert p.returncode == 0, p.stderr
    assert "push-load-z-0.1N@24" in p.stdout and "push-load-z-0.1N@30" in p.stdout
    p = run_cli("scenarios", "--push-at", "-2", "--list")
    assert p.returncode == 2 and "--push-at: a push start must be" in p.stderr
    assert "Traceback" not in p.stderr


@pytest.mark.unit
def test_figures_come_from_the_summaries() -> None:
    s = sc.select(["push-load-x-0.2N"])[0]
    truth = {"cross_track_peak_m": 0.064, "recovered_after_s": 1.25, "converged_after_s": 3.0,
             "max_tilt_deg": 12.5, "cross_track_rms_m": 0.011, "cross_track_settled_m": 0.004,
             "setpoints_rejected": {"stale": 3, "range": 1}, "setpoints_accepted": 9000,
             "failsafe": None, "disturbance_s": [26.0, 28.0], "speed_error_rms_mps": 0.4866}
    r = sc.result_from_summaries(s, 0, truth, {"failsafe": None}, None, 12.0)
    assert r.peak_cm == pytest.approx(6.4)
    assert r.recovered_after_s == 1.25 and r.max_tilt_deg == 12.5
    assert r.rms_cm == pytest.approx(1.1) and r.settled_cm == pytest.approx(0.4)
    assert r.stale_setpoints == 3 and r.setpoints_accepted == 9000
    assert r.ok() and r.failsafe is None
    bad = sc.result_from_summaries(s, 3, {**truth, "recovered_after_s": None},
                                   {"failsafe": "roll/pitch 46 deg exceeds 45 deg"}, None, 9.0)
    assert not bad.ok() and bad.failsafe == "roll/pitch 46 deg exceeds 45 deg"
    table = sc.format_table([r, bad]).splitlines()
    assert len(table) == 4 and table[0] == sc.TABLE_HEADER
    assert "| never |" in table[3]  # a push it never came back from
    assert r.resumed is None and table[2].endswith("| - |")  # no recovery
    assert "| 0.49 | 3 | - |" in table[2]  # the speed error: a payload held still shows there


def test_the_recovery_laws_hold_comes_from_the_events() -> None:
    """How long the recovery law held the flight, from the companion's ``recovery`` events:
    from the last take-over to the hand-back, or "to the end" when it never handed back (the
    payload then held at one point near the path, not moving along it)."""
    s = sc.select(["push-load-x-0.5N"])[0]
    truth = {"cross_track_peak_m": 0.15, "recovered_after_s": 1.9, "disturbance_s": [26.0, 28.0]}
    ev = [{"t_s": 3.0, "kind": "law", "text": "integral poles -3, -3 1/s"},
          {"t_s": 26.355, "kind": "recovery", "text": "recover: chain error 10.2 cm > 10.0 cm"}]
    held = sc.result_from_summaries(s, 0, truth, {"events": ev}, None, 12.0)
    assert held.resumed is False and held.recovery_s is None
    back = [*ev, {"t_s": 33.545, "kind": "recovery", "text": "follow: payload 1.4 cm from ..."}]
    r = sc.result_from_summaries(s, 0, truth, {"events": back}, None, 12.0)
    assert r.resumed is True and r.recovery_s == pytest.approx(7.19, abs=1e-9)
    again = [*back, {"t_s": 35.0, "kind": "recovery", "text": "recover: tilt 20.5 deg > 20.0 deg"}]
    assert sc.result_from_summaries(s, 0, truth, {"events": again}, None, 1.0).resumed is False
    table = sc.format_table([held, r]).splitlines()
    assert table[2].endswith("| to the end |") and table[3].endswith("| 7.19 |")


@pytest.mark.sitl
def test_cli_usage_errors_are_one_line() -> None:
    p = run_cli("scenarios", "--only", "nope")
    assert p.returncode == 2 and "unknown scenario 'nope'" in p.stderr
    assert "Traceback" not in p.stderr
    p = run_cli("scenarios", "--list")
    assert p.returncode == 0 and "latency-30ms" in p.stdout and "realtime" in p.stdout


@pytest.mark.sitl
def test_small_lockstep_suite(tmp_path: Path) -> None:
    """Two lockstep flights at once: the nominal circle and a small push; the figures the
    suite reports are the plant's truth summary. ``--keep`` takes a path relative to where
    it is run (each flight's processes run in their own folder)."""
    out = tmp_path / "suite.json"
    p = run_cli("scenarios", "--only", "nominal-circle", "push-load-y-0.1N", "--jobs", "2",
                "--json", str(out), "--keep", "flights", cwd=tmp_path)
    assert (tmp_path / "flights" / "nominal-circle" / "truth.json").is_file(), p.stderr
    data = json.loads(out.read_text())
    rows = {r["name"]: r for r in data["scenarios"]}
    nom = rows["nominal-circle"]
    assert nom["exit_status"] == 0, p.stdout + p.stderr
    assert nom["failsafe"] is None and nom["error"] is None
    assert nom["rms_cm"] is not None and nom["rms_cm"] < 1.0
    assert nom["max_tilt_deg"] is not None and nom["max_tilt_deg"] < 15.0
    assert nom["stale_setpoints"] == 0
    assert nom["truth"]["disturbance_s"] is None
    push = rows["push-load-y-0.1N"]
    assert push["truth"]["disturbance_s"] == [26.0, 28.0]
    assert push["peak_cm"] is not None and push["peak_cm"] > nom["settled_cm"]
    assert "| nominal-circle | 0 |" in p.stdout  # the table
    # the suite's exit status says whether every flight exited 0
    assert p.returncode == (0 if push["exit_status"] == 0 else 1)


@pytest.mark.sitl
def test_a_cable_thirty_percent_off_the_missions_is_learnt(tmp_path: Path) -> None:
    """The true cable 30 % shorter and 30 % longer than the mission's, from the ground: the
    estimator measures the short one at the lift-off (by the nominal length it never reads
    taut: "payload not lifted") and learns the long one while taut (at most 15 % once: the
    cross-track failsafe); both fly the mission, settled within the issue's 0.5 cm of the
    +-10 % cables (measured 0.11 and 0.09 cm). Neither row pushes: no hand-over to the
    recovery either (the long cable, learnt slowly, fired the force trigger four times while
    its length was still 1-5 cm short; docs/estimation.md, "The cable's length")."""
    out = tmp_path / "cables.json"
    p = run_cli("scenarios", "--only", "cable-30%", "cable+30%", "--jobs", "2",
                "--json", str(out), cwd=tmp_path)
    rows = {r["name"]: r for r in json.loads(out.read_text())["scenarios"]}
    for name in ("cable-30%", "cable+30%"):
        row = rows[name]
        assert row["exit_status"] == 0 and row["failsafe"] is None, p.stdout + p.stderr
        assert row["settled_cm"] is not None and row["settled_cm"] <= 0.5, row
        assert row["max_tilt_deg"] < 35.0, row
        overs = [e for e in row["estimate"]["events"] if e["kind"] == "recovery"]
        assert overs == [], overs


@pytest.mark.sitl
def test_a_push_moved_in_time_lands_when_asked(tmp_path: Path) -> None:
    """``--push-at``: the plant pushes at the moment given, and the row's figures count from
    there (hover start, the y 0.1 N push at 23 s instead of 26 s)."""
    out = tmp_path / "moved.json"
    p = run_cli("scenarios", "--only", "push-load-y-0.1N", "--push-at", "23", "--start",
                "hover", "--json", str(out))
    rows = {r["name"]: r for r in json.loads(out.read_text())["scenarios"]}
    row = rows["push-load-y-0.1N@23"]
    assert row["exit_status"] == 0, p.stdout + p.stderr
    assert row["truth"]["disturbance_s"] == [23.0, 25.0]
    # the push moved the payload off the path and it came back
    assert row["peak_cm"] is not None and row["peak_cm"] > 2.0
    assert row["recovered_after_s"] is not None
    assert "| push-load-y-0.1N@23 | 0 |" in p.stdout


@pytest.mark.sitl
def test_steady_wind_does_not_stop_the_payload(tmp_path: Path) -> None:
    """2 m/s of wind along +x, hover start: the payload keeps the reference speed along the
    circle. (Before the vehicle force's estimate went into the law, the wind's drag on the
    vehicle stopped it on the path: speed error RMS 0.49 m/s of the 0.5 m/s reference, while
    the cross-track figures looked fine.)"""
    row, info = fly_row(tmp_path, "wind-2")
    assert row["exit_status"] == 0, info
    assert row["truth"]["speed_error_rms_mps"] < 0.1
    assert row["settled_cm"] < 1.0


@pytest.mark.sitl
def test_the_issues_push_from_a_hover_start_meets_its_targets(tmp_path: Path) -> None:
    """Issue 11's target row: circle, hover start, 0.5 N on the payload along +x for 2 s from
    plant time 26 s: exit 0, no failsafe, peak <= 15 cm, back within 2 cm for good <= 2 s after
    the push, tilt <= 35 deg. Measured 8.72 cm, 1.32 s, 27.1 deg; the same push 0.05-0.2 s
    earlier or later is back after 1.26-1.54 s (docs/control-in-the-large.md section 18), so
    the 2 s is no edge of this one flight (before section 18 it was: 1.85 s here, 1.93-3.96 s
    around it)."""
    row, info = fly_row(tmp_path, "push-load-x-0.5N")
    assert row["exit_status"] == 0 and row["failsafe"] is None, info
    assert row["truth"]["disturbance_s"] == [26.0, 28.0]
    assert row["peak_cm"] <= 15.0, info
    assert row["recovered_after_s"] is not None and row["recovered_after_s"] <= 2.0, info
    assert row["max_tilt_deg"] <= 35.0, info


@pytest.mark.sitl
def test_the_sines_push_at_its_crest_and_trough_no_longer_fails_safe(tmp_path: Path) -> None:
    """The sine's 0.5 N push along +x at 25 s and 28 s (the payload at the crest and in the
    trough: the push along the path where it bends most), hover start. With the chain alone
    both ended in the cross-track failsafe (50.4 and 50.8 cm); the recovery's planner brings
    them back: measured 27.97 cm / 2.77 s and 28.18 cm / 1.76 s, tilt 33.3 and 34.1 deg
    (docs/control-in-the-large.md section 21); with the force trigger 27.39 cm / 2.75 s and
    27.08 cm / 1.60 s, tilt 33.3 and 33.8 deg (section 22)."""
    out = tmp_path / "sine.json"
    p = run_cli("scenarios", "--only", "push-load-x-0.5N-sine", "--push-at", "25", "28",
                "--start", "hover", "--jobs", "2", "--json", str(out), cwd=tmp_path)
    rows = json.loads(out.read_text())["scenarios"]
    info = p.stdout + p.stderr
    assert [r["name"] for r in rows] == ["push-load-x-0.5N-sine@25", "push-load-x-0.5N-sine@28"]
    for r in rows:
        assert r["exit_status"] == 0 and r["failsafe"] is None, info
        assert r["peak_cm"] <= 35.0, info
        assert r["recovered_after_s"] is not None and r["recovered_after_s"] <= 4.0, info
        assert r["max_tilt_deg"] <= 35.0, info


@pytest.mark.sitl
def test_the_force_trigger_hands_the_sines_push_over_before_the_chain_error_does(
        tmp_path: Path) -> None:
    """The sine's 0.5 N push along +x at plant time 26 s, hover start: the estimated payload
    force's jump hands over 0.10 s into the push, where the chain error's 10 cm trigger came
    0.24 s into it (measured: the hand-over at 26.10 s, peak 27.56 cm against 32.18 cm on the
    chain-error trigger alone, back within 2 cm 2.20 s after the push;
    docs/control-in-the-large.md section 22)."""
    row, info = fly_row(tmp_path, "push-load-x-0.5N-sine")
    assert row["exit_status"] == 0 and row["failsafe"] is None, info
    assert row["truth"]["disturbance_s"] == [26.0, 28.0]
    events = [e for e in row["estimate"]["events"] if e["kind"] == "recovery"]
    assert events, info
    first = events[0]
    assert first["text"].startswith("recover: payload force jumped"), first
    # plant time [s] in lockstep: after the push's start, before the chain error's 26.24 s
    assert 26.0 <= first["t_s"] <= 26.15, first
    # the planner's plans: all flown, their solve times in the summary and the hand-back line
    plans = row["estimate"]["planner"]
    assert plans["plans"] >= 1 and plans["not_flown"] == 0, plans
    assert 0.0 < plans["solve_p50_ms"] <= plans["solve_p90_ms"] <= plans["solve_max_ms"], plans
    backs = [e for e in events if e["text"].startswith("follow:")]
    assert backs and f"{plans['plans']} plans so far" in backs[-1]["text"], events
    assert "ms median" in backs[-1]["text"], events
    assert row["peak_cm"] <= 30.0, info
    assert row["recovered_after_s"] is not None and row["recovered_after_s"] <= 3.0, info
    assert row["max_tilt_deg"] <= 35.0, info


@pytest.mark.sitl
def test_a_push_that_outlasts_the_first_calm_second_is_one_recovery(tmp_path: Path) -> None:
    """The circle's y 0.2 N push at plant time 26-28 s, hover start: the force trigger hands
    over 0.23 s into it and, with the re-entry's 1 s of calm, hands back only after the push
    has ended: one recovery, and the payload back within 2 cm 1.00 s after the push (measured:
    hand-over 26.23 s, hand-back 30.19 s, peak 11.74 cm; with 0.5 s of calm it was handed back
    at 27.92 s while the push acted, its end a second recovery and the return 4.28 s;
    docs/control-in-the-large.md section 24)."""
    row, info = fly_row(tmp_path, "push-load-y-0.2N")
    assert row["exit_status"] == 0 and row["failsafe"] is None, info
    events = [e for e in row["estimate"]["events"] if e["kind"] == "recovery"]
    overs = [e for e in events if e["text"].startswith("recover:")]
    backs = [e for e in events if e["text"].startswith("follow:")]
    assert len(overs) == 1 and len(backs) == 1, events
    assert 26.0 <= overs[0]["t_s"] <= 26.5, events
    assert backs[0]["t_s"] >= 28.0, events  # plant time in lockstep: after the push's end
    assert row["recovered_after_s"] is not None and row["recovered_after_s"] <= 2.0, info
    assert row["peak_cm"] <= 15.0, info


@pytest.mark.realtime
def test_plain_real_time_has_no_stale_setpoints(tmp_path: Path) -> None:
    """Real time, no router: every setpoint the companion sends is accepted (they were 4-6 %
    rejected as stale when the companion's clock ran backwards on a late telemetry batch)."""
    out = tmp_path / "rt.json"
    run_cli("scenarios", "--only", "realtime", "--json", str(out))
    r = json.loads(out.read_text())["scenarios"][0]
    assert r["exit_status"] == 0, r["failsafe"]
    assert r["stale_setpoints"] == 0
    assert r["setpoints_accepted"] > 5000
    assert r["rms_cm"] is not None and r["rms_cm"] < 2.0
    assert r["estimate"]["link_clock"]["synced"] is True
