"""Issue 11's wind target flown in lockstep SITL: circle mission, rigid plant, rate mode, start in
hover, steady wind 2 m/s along +x with 0.5 m/s gusts, the estimator's external forces handed to
the law (``compensation.forces: true``): the payload settles within 1 cm of the path."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.sitl_helpers import fly
from tests.test_sitl import report

#: issue 11: "steady wind 2 m/s with 0.5 m/s gusts: settled error <= 1 cm" (mean cross-track
#: over the last 10 s; measured 0.614 cm, 3.43 cm on main before the accelerometer and agility)
SETTLED_LIMIT_M = 0.01


# lockstep, but with the accelerometer in the estimates its outcome depends on the load
# (an intermittent divergence at the lift-off: docs/estimation.md), so it flies alone
@pytest.mark.realtime
def test_wind_with_gusts_settles_within_a_centimetre(tmp_path: Path) -> None:
    r = fly(tmp_path, "circle", mode="rates", plant="rigid",
            sim_args=["--start", "hover", "--wind-enu", "2,0,0", "--gust-std", "0.5"],
            mission_overrides={"compensation": {"forces": True, "accelerometer": True}},
            timeout=600)
    report(r, "circle wind 2 m/s + 0.5 gusts, forces compensated")
    info = f"\n--- companion ---\n{r.companion_log[-3000:]}\n--- sim ---\n{r.sim_log[-2000:]}"
    assert r.companion_rc == 0, info
    t = r.truth
    assert t["failsafe"] is None and t["converged"] is True, info
    assert t["cross_track_settled_m"] <= SETTLED_LIMIT_M, info
