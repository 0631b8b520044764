"""Who releases a lockstep plant's clock: only a companion that drove it (sent a setpoint).
Real MAVLink bytes over loopback UDP; the plant's end is a plain link that reads them."""

from __future__ import annotations

import asyncio
import contextlib
from typing import Any

import numpy as np
import pytest

from tests.sitl_helpers import MISSIONS
from tpf_offboard.companion.runner import Companion, CompanionOptions
from tpf_offboard.companion.vehicle import VehicleLink
from tpf_offboard.mavlink.px4 import LOCKSTEP_RELEASE
from tpf_offboard.mavlink.transport import open_link
from tpf_offboard.mission.schema import load_mission

pytestmark = pytest.mark.unit

#: MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID: the sentinel heartbeat that follows each exit
_GCS, _INVALID = 6, 8


async def _after_exit(setpoints: int) -> list[Any]:
    """What the plant receives from a lockstep companion that sends ``setpoints`` rate setpoints
    and leaves, up to a sentinel heartbeat sent right after (loopback UDP keeps the order, so
    nothing sent before the sentinel can still be on its way)."""
    async with contextlib.AsyncExitStack() as stack:
        plant = await stack.enter_async_context(
            open_link("udpin:127.0.0.1:0", source_system=1, source_component=1))
        link = await stack.enter_async_context(
            open_link(f"udpout:127.0.0.1:{plant.local_port}", source_system=245,
                      source_component=191))
        vehicle = VehicleLink(link, 1, 1, 2)
        c = Companion(load_mission(MISSIONS / "circle.yaml"), vehicle,
                      CompanionOptions(lockstep=True, status_line=False))
        for k in range(setpoints):
            vehicle.send_rates(0.005 * (k + 1), 0.5, np.zeros(3))
        c.leave_lockstep()
        link.send(link.mav.heartbeat_encode(_GCS, _INVALID, 0, 0, 0))
        got = []
        while not got or got[-1].get_type() != "HEARTBEAT":
            got.append(await plant.recv(timeout_s=30.0))
        return got


def test_a_companion_that_never_sent_a_setpoint_does_not_release_the_clock() -> None:
    """A second companion that refused to take over (the vehicle armed in OFFBOARD under
    another) sent no setpoint: its exit sends no release, which would let the plant run free
    beside the first companion's lockstep. One that streamed setpoints releases it once."""
    refused = asyncio.run(_after_exit(0))
    assert [m.get_type() for m in refused] == ["HEARTBEAT"]
    flew = asyncio.run(_after_exit(1))
    assert [m.get_type() for m in flew] == ["SET_ATTITUDE_TARGET", "NAMED_VALUE_INT", "HEARTBEAT"]
    rel = flew[1]
    assert rel.name.rstrip("\x00") == LOCKSTEP_RELEASE and rel.value == 0
