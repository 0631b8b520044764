"""The mission runner's phases and exit reasons."""

from __future__ import annotations

from enum import StrEnum


class Phase(StrEnum):
    """The phases of a flight, in their order, and the two ends (DONE, FAILSAFE)."""

    CONNECT = "connect"  # waiting for the vehicle's heartbeat and telemetry
    ESTIMATE = "estimate"  # waiting for a converged estimate
    ARM = "arm"  # streaming idle setpoints, arming
    OFFBOARD = "offboard"  # switching to OFFBOARD (confirmed from HEARTBEAT)
    TAKEOFF = "takeoff"  # climbing, payload on the ground, cable slack
    LIFT = "lift"  # cable taut, payload lifted, moving to the hand-over point
    DAMP = "damp"  # holding until the swing has died down
    FOLLOW = "follow"  # transverse controller: path following (G1-G3)
    LOWER = "lower"  # putting the payload down
    LAND = "land"  # autopilot LAND, waiting for touchdown and disarm
    DONE = "done"
    FAILSAFE = "failsafe"


#: exit statuses of ``tpf-offboard --connect``
EXIT_OK = 0
EXIT_FAILSAFE = 3
EXIT_INTERRUPTED = 4
EXIT_LINK = 5
#: the vehicle was already armed when first heard (another controller has it): nothing sent
EXIT_REFUSED = 6
EXIT_USAGE = 2
