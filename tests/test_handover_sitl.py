"""A hand-over in the air: the plant starts hovering, armed in POSITION with the payload hanging
(``tpf-sim --start hover``, a pilot holding the vehicle), and the companion takes it into
OFFBOARD. Lockstep SITL, short circle, rate mode, rigid plant.

Before: the companion streamed the ground start's idle zero thrust until its HEARTBEAT confirmed
OFFBOARD, so the vehicle fell freely for a quarter of a second once OFFBOARD engaged (the
payload hit the ground: 0.6 m down); the filter counted those idle setpoints as acting and
projected the payload onto the nominal cable length, so its tension read 0.1 N (true 1.28 N), or
9 N with the true cable 10 % longer, and that flight ended in the tilt failsafe 1.3 s into path
following. (The issue's targets are measured from this start.)
"""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

from tests.sitl_helpers import FlightResult, fly, mission_path, phase_time_s
from tpf_offboard.mission.schema import load_mission
from tpf_offboard.telemetry import keys
from tpf_offboard.telemetry.flightlog import read_log

pytestmark = pytest.mark.sitl

MISSION = "short_circle"
#: the path's height [m]: the payload, hanging at 0.6 m at the start, stays above it until path
#: following starts (the free fall took it to the ground)
PATH_HEIGHT_M = 0.3
#: the thrust [N] never drops below this fraction of the hover thrust in the hand-over (the
#: free fall: 0 N)
MIN_THRUST_FRACTION = 0.5
#: the filter's tension from the first estimate on, against the payload's weight
TENSION_REL_TOL = 0.1
#: the issue's target for a cable 10 % off: settled within 0.5 cm (the mean over the last 10 s
#: of path following, so the flight follows the path this long [s])
SETTLED_M = 0.005
SETTLED_FOLLOW_S = 14.0
PARAMS = load_mission(mission_path(MISSION)).vehicle


def _handover(tmp_path: Path, sim_args: list[str], companion_args: list[str] | None = None
              ) -> tuple[FlightResult, list[dict[str, str]]]:
    truth_csv = tmp_path / "truth.csv"
    r = fly(tmp_path, MISSION, sim_args=["--start", "hover", "--seed", "1", "--truth-record",
                                         str(truth_csv), *sim_args],
            companion_args=companion_args or [], timeout=300)
    with truth_csv.open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    return r, rows


def _assert_held(r: FlightResult, rows: list[dict[str, str]]) -> None:
    assert r.companion_rc == 0, r.companion_log[-3000:]
    assert r.truth["failsafe"] is None and r.truth["offboard_losses"] == 0, r.truth
    assert "streaming a hold where the vehicle is" in r.companion_log
    follow_s = phase_time_s(r.estimate, "follow")
    window = [row for row in rows if row["mode"] == "OFFBOARD" and float(row["t_s"]) < follow_s]
    assert len(window) > 100, (len(window), follow_s)
    hover_n = PARAMS.hover_thrust_n
    min_thrust = min(float(row["thrust_n"]) for row in window)
    min_load_z = min(float(row["load_z_m"]) for row in window)
    assert min_thrust > MIN_THRUST_FRACTION * hover_n, (min_thrust, hover_n)
    assert min_load_z > PATH_HEIGHT_M, min_load_z


def _first_tensions(r: FlightResult, n: int) -> list[float]:
    assert r.log_path is not None
    states = read_log(r.log_path)[keys.STATE]
    return [float(m["tension_n"]) for m in states if m["tension_n"] > 0.0][:n]


def test_handover_in_the_air_holds_the_vehicle(tmp_path: Path) -> None:
    """Taken over hovering: no free fall (thrust above half the hover thrust, the payload above
    the path's height until path following), the filter's tension the payload's weight within
    10 % from its first estimate, and a nominal flight."""
    r, rows = _handover(tmp_path, [])
    _assert_held(r, rows)
    weight_n = PARAMS.payload_mass_kg * PARAMS.gravity_m_s2
    first = _first_tensions(r, 200)
    assert len(first) == 200
    assert all(abs(t / weight_n - 1.0) < TENSION_REL_TOL for t in first), (min(first),
                                                                          max(first))
    assert r.truth["cross_track_rms_m"] < 0.02, r.truth


def test_handover_in_the_air_with_the_cable_ten_percent_long(tmp_path: Path) -> None:
    """The true cable 10 % longer than the mission's (0.44 m against 0.4 m), taken over
    hovering: the filter starts from the measured length, the flight is nominal and settles
    within the issue's 0.5 cm (it ended in the tilt failsafe)."""
    vehicle = tmp_path / "true_vehicle.yaml"
    vehicle.write_text("cable_length_m: 0.44\n", encoding="utf-8")
    r, rows = _handover(tmp_path, ["--vehicle", str(vehicle)],
                        ["--duration", f"{SETTLED_FOLLOW_S:g}"])
    _assert_held(r, rows)
    assert r.truth["cross_track_settled_m"] < SETTLED_M, r.truth
