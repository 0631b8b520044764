"""The defaults a user's own mission gets (issue 11, deliverable 5)."""

from __future__ import annotations

import math

import pytest

from tpf_offboard.companion.runner import estimator_config
from tpf_offboard.estimation.config import WITHOUT_ACCELEROMETER, EstimatorConfig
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
    assert c.cable_length and not c.tension and c.accelerometer
    # the vehicle force: each law's own default (on in the transverse law, off in the geometric)
    assert c.payload_force and c.vehicle_force is None and c.vehicle_force_across_thrust
    assert c.takes_vehicle_force(True) and not c.takes_vehicle_force(False)
    assert parse_mission(MINIMAL + "compensation:\n  vehicle_force: false\n")\
        .compensation.takes_vehicle_force(True) is False
    assert c.vehicle_force_time_constant_s == 0.3
    assert m.integral_along_pole is None
    assert m.integral_poles == (-1.0, -1.0)
    assert not m.envelope.enabled


@pytest.mark.unit
def test_envelope_must_sit_below_the_tilt_failsafe() -> None:
    text = MINIMAL + "envelope:\n  enabled: true\n  max_tilt_deg: 50\n"
    with pytest.raises(MissionError, match=r"envelope\.max_tilt_deg: 50.0 deg must be below"):
        parse_mission(text)
    m = parse_mission(MINIMAL + "envelope:\n  enabled: true\n  max_tilt_deg: 30\n")
    assert m.envelope.enabled
    assert m.envelope.max_tilt_rad == pytest.approx(0.5235987755982988)


@pytest.mark.unit
def test_companion_filter_fuses_the_accelerometer_by_default() -> None:
    """The default mission's filter fuses the accelerometer with the faster force walks and an
    agile payload force (the law takes the payload's force); with ``payload_force: false`` the
    payload force does not turn agile; with ``accelerometer: false`` it is the earlier filter."""
    full = EstimatorConfig()
    c = estimator_config(parse_mission(MINIMAL).compensation, max_payload_age_s=0.3)
    assert c.use_accel and c.ground_z_m == 0.0 and c.max_payload_age_s == 0.3
    assert c.load_force_bias_noise_n_rt_hz == full.load_force_bias_noise_n_rt_hz
    assert c.agile_load_trigger_chi2 == full.agile_load_trigger_chi2
    calm = parse_mission(MINIMAL + "compensation:\n  payload_force: false\n").compensation
    assert estimator_config(calm, 0.3).agile_load_trigger_chi2 == math.inf
    off = parse_mission(MINIMAL + "compensation:\n  accelerometer: false\n").compensation
    c_off = estimator_config(off, 0.3)
    for key, value in WITHOUT_ACCELEROMETER.items():
        assert getattr(c_off, key) == value, key


@pytest.mark.unit
def test_forces_is_shorthand_for_both_forces() -> None:
    """``compensation.forces`` sets the payload's and the vehicle's force at once; given with
    either of them it is one error line naming the key."""
    both = parse_mission(MINIMAL + "compensation:\n  forces: true\n").compensation
    assert both.payload_force and both.vehicle_force
    none = parse_mission(MINIMAL + "compensation:\n  forces: false\n").compensation
    assert not none.payload_force and not none.vehicle_force
    vehicle = parse_mission(MINIMAL + "compensation:\n  vehicle_force: true\n").compensation
    assert vehicle.payload_force and vehicle.vehicle_force
    with pytest.raises(MissionError, match=r"^<mission>:7: compensation\.forces: give either "
                       r"forces \(both at once\) or vehicle_force, not both$"):
        parse_mission(MINIMAL + "compensation:\n  forces: true\n  vehicle_force: false\n")
