"""The defaults a user's own mission gets (issue 11, deliverable 5)."""

from __future__ import annotations

import pytest

from tpf_offboard.mission.schema import MissionError, parse_mission

MINIMAL = "path:\n  type: line\nreference:\n  mode: stop\n  stop_at: 5.0\n"


@pytest.mark.unit
def test_minimal_mission_gets_integral_action_and_the_bundled_poles() -> None:
    m = parse_mission(MINIMAL)
    assert m.integral
    assert m.poles.xi == (-3.0, -3.5, -4.0, -4.5, -5.0, -5.5)
    assert m.poles.zeta == m.poles.xi
    assert m.poles.eta == (-2.0, -2.5, -3.0, -3.5, -4.0, -4.5)  # stop mode: six
    c = m.compensation
    assert c.cable_length and not c.tension and not c.forces
    assert not m.envelope.enabled


@pytest.mark.unit
def test_envelope_must_sit_below_the_tilt_failsafe() -> None:
    text = MINIMAL + "envelope:\n  enabled: true\n  max_tilt_deg: 50\n"
    with pytest.raises(MissionError, match=r"envelope\.max_tilt_deg: 50.0 deg must be below"):
        parse_mission(text)
    m = parse_mission(MINIMAL + "envelope:\n  enabled: true\n  max_tilt_deg: 30\n")
    assert m.envelope.enabled
    assert m.envelope.max_tilt_rad == pytest.approx(0.5235987755982988)
