"""The large-signal supervisor in SITL (issue 11's principle: a disturbance the vehicle can
reject never ends in a failsafe): lockstep ``tpf-sim`` + ``tpf-offboard`` over loopback UDP,
circle mission, rigid plant, rate mode, from the ground (as the scenario suite flies it), a
0.5 N push on the payload along +x for 2 s at plant time 26 s. Without the supervisor this
flight ends in the 45 deg tilt failsafe (LAND, exit 3). Figures and what is still missed:
docs/control-in-the-large.md, section 6.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from tests.sitl_helpers import fly
from tpf_offboard.analysis.scenarios import recovery_time_s

pytestmark = pytest.mark.sitl


def test_half_newton_push_ends_without_failsafe(tmp_path: Path) -> None:
    r = fly(tmp_path, "circle", mode="rates", plant="rigid",
            sim_args=["--start", "ground", "--push", "load:26:2:0.5,0,0"], timeout=300)
    t = r.truth
    info = f"companion exit {r.companion_rc}; truth {t}"
    assert r.companion_rc == 0, info
    assert t["failsafe"] is None, info
    # with the defaults the push is ridden out by the paper's law or handed over to the
    # recovery law (chain error or tilt trigger), depending on the flight: not asserted
    assert t["disturbance_s"] == [26.0, 28.0], info
    # measured 26.6 deg (34.3 before docs/control-in-the-large.md section 18, 33.9 before
    # section 17): the recovery law's clamp is 28 deg, the target 35 deg; without the velocity
    # lead of section 18 the attitude loop overshot the clamp under this push
    assert t["max_tilt_deg"] <= 35.0, info
    # measured in the suite's row of this flight (docs/control-in-the-large.md section 18's
    # defaults): 35.2 cm peak, back within 2 cm 2.96 s after the push, settled 0.14 cm
    # (section 17: 36.7 cm, 4.44 s; section 16: 36.5 cm, 7.07 s; section 15: 39.0 cm, 6.51 s;
    # af0153b: 43.6 cm, 10.4 s).
    # From the ground the 15 cm and 2 s are missed (its targets are from a hover
    # start); asserted: it comes back within 2 cm for good before the end
    assert t["cross_track_peak_m"] <= 0.45, info
    assert t["recovered_after_s"] is not None, info
    assert t["cross_track_settled_m"] <= 0.02, info
    # and the payload follows the path again: a recovery law that took the flight handed it
    # back (before section 14 of docs/control-in-the-large.md it held the payload at one point
    # to the end, within 2 cm of the path but not moving along it)
    held = recovery_time_s(r.estimate)
    assert held is None or math.isfinite(held), [
        e for e in r.estimate.get("events", []) if e.get("kind") == "recovery"]
