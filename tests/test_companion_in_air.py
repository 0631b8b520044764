"""When the companion counts the vehicle as flying before its own OFFBOARD (a hand-over in the
air: it then streams a position hold where the vehicle is, not the idle zero thrust of a ground
start; tests/test_handover_sitl.py flies both). In process, no sockets opened."""

from __future__ import annotations

import pytest

from tests.sitl_helpers import MISSIONS
from tpf_offboard.companion.phases import Phase
from tpf_offboard.companion.runner import (
    LANDED_IN_AIR,
    LANDED_LANDING,
    LANDED_UNDEFINED,
    Companion,
    CompanionOptions,
)
from tpf_offboard.companion.vehicle import VehicleLink
from tpf_offboard.mavlink.px4 import FlightMode
from tpf_offboard.mavlink.transport import MavLink, parse_url
from tpf_offboard.mission.schema import load_mission

pytestmark = pytest.mark.unit

#: MAV_LANDED_STATE_ON_GROUND, MAV_LANDED_STATE_TAKEOFF
ON_GROUND, TAKEOFF = 1, 3


@pytest.mark.parametrize("landed_state, armed, in_air", [
    (LANDED_UNDEFINED, False, False),  # nothing heard yet, disarmed: a ground start
    (LANDED_UNDEFINED, True, True),  # armed before the first EXTENDED_SYS_STATE
    (ON_GROUND, True, False),  # armed on the ground: a hover thrust would lift it off
    (ON_GROUND, False, False),
    (TAKEOFF, True, False),
    (LANDED_IN_AIR, True, True),
    (LANDED_IN_AIR, False, True),  # the landed state wins over the HEARTBEAT's armed bit
    (LANDED_LANDING, True, True),
])
def test_in_air(landed_state: int, armed: bool, in_air: bool) -> None:
    link = MavLink(parse_url("udpin:127.0.0.1:0"), 245, 191)
    vehicle = VehicleLink(link, 1, 1, 2)
    c = Companion(load_mission(MISSIONS / "circle.yaml"), vehicle,
                  CompanionOptions(lockstep=True, status_line=False))
    vehicle.status.landed_state = landed_state
    vehicle.status.armed = armed
    assert c._in_air() is in_air


@pytest.mark.parametrize("phase", [Phase.FAILSAFE, Phase.LAND])
def test_a_vehicle_handed_to_its_autopilot_is_held_until_it_has_left_offboard(
        phase: Phase) -> None:
    """After LAND (or a failsafe's HOLD/LAND) is commanded, the vehicle is still in OFFBOARD
    until it switches, and takes the companion's setpoints: a lost command would leave it on the
    idle zero thrust, a free fall (a 20 % lossy link: about one flight in five). The companion
    holds it with the position controller until the HEARTBEAT shows another mode."""
    link = MavLink(parse_url("udpin:127.0.0.1:0"), 245, 191)
    vehicle = VehicleLink(link, 1, 1, 2)
    c = Companion(load_mission(MISSIONS / "circle.yaml"), vehicle,
                  CompanionOptions(lockstep=True, status_line=False))
    c.phase = phase
    vehicle.status.custom_mode = FlightMode.OFFBOARD.custom_mode
    assert c._flies_position()
    for mode in (FlightMode.LAND, FlightMode.HOLD):
        vehicle.status.custom_mode = mode.custom_mode
        assert not c._flies_position()
