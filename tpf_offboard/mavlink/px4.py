"""PX4's flight modes and HEARTBEAT encoding, as PX4 v1.13 reports them over MAVLink.

``custom_mode = main_mode << 16 | sub_mode << 24``; OFFBOARD reads 0x00060000, HOLD (AUTO.LOITER)
0x03040000, LAND (AUTO.LAND) 0x06040000, POSITION 0x00030000.
"""

from __future__ import annotations

from enum import Enum
from typing import Final

from tpf_offboard.mavlink.transport import mavlink2 as M

MAIN_MANUAL: Final = 1
MAIN_POSCTL: Final = 3
MAIN_AUTO: Final = 4
MAIN_OFFBOARD: Final = 6
SUB_AUTO_LOITER: Final = 3
SUB_AUTO_LAND: Final = 6

# SITL only, the tpf-sim plant's NAMED_VALUE_INT conventions (a real autopilot ignores them;
# the name field holds 10 characters)
#: value 1 opens, 0 closes the window the plant's truth summary evaluates (path following)
EVAL_MARKER: Final = "tpf_eval"
#: value 0: the companion leaves the lockstep (it exits), so that the plant runs on by its own
#: clock at once instead of after its lockstep timeout
LOCKSTEP_RELEASE: Final = "tpf_unlock"


class FlightMode(Enum):
    """The modes this plant flies; value = (main, sub)."""

    MANUAL = (MAIN_MANUAL, 0)
    POSITION = (MAIN_POSCTL, 0)
    HOLD = (MAIN_AUTO, SUB_AUTO_LOITER)
    LAND = (MAIN_AUTO, SUB_AUTO_LAND)
    OFFBOARD = (MAIN_OFFBOARD, 0)

    @property
    def custom_mode(self) -> int:
        """HEARTBEAT ``custom_mode`` of this mode (``main << 16 | sub << 24``)."""
        main, sub = self.value
        return main << 16 | sub << 24

    @classmethod
    def from_main_sub(cls, main: int, sub: int) -> FlightMode | None:
        """The mode of a PX4 (main, sub) pair; a non-AUTO main mode matches whatever its sub mode.

        Parameters
        ----------
        main, sub : int
            PX4's main and sub mode.

        Returns
        -------
        FlightMode or None
            The mode, or None for one this project does not fly.
        """
        for m in cls:
            if m.value == (main, sub) or (m.value[0] == main and m.value[0] != MAIN_AUTO
                                           and sub == 0):
                return m
        return None

    @classmethod
    def from_custom_mode(cls, custom_mode: int) -> FlightMode | None:
        """The mode of a HEARTBEAT ``custom_mode``.

        Parameters
        ----------
        custom_mode : int
            The HEARTBEAT field.

        Returns
        -------
        FlightMode or None
            The mode, or None for one this project does not fly.
        """
        return cls.from_main_sub((custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF)


def base_mode(mode: FlightMode, armed: bool) -> int:
    """HEARTBEAT base_mode as PX4 sets it (commander's get_mavlink_mode_state).

    Parameters
    ----------
    mode : FlightMode
        The vehicle's mode.
    armed : bool
        Whether it is armed.

    Returns
    -------
    int
        The MAV_MODE_FLAG bits.
    """
    flags = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if armed:
        flags |= M.MAV_MODE_FLAG_SAFETY_ARMED
    if mode is FlightMode.MANUAL:
        flags |= M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    elif mode is FlightMode.POSITION:
        flags |= (M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED
                  | M.MAV_MODE_FLAG_GUIDED_ENABLED)
    else:
        flags |= (M.MAV_MODE_FLAG_AUTO_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED
                  | M.MAV_MODE_FLAG_GUIDED_ENABLED)
    return int(flags)


#: PX4 v1.13.3 release, as AUTOPILOT_VERSION.flight_sw_version (major, minor, patch, type 255)
FLIGHT_SW_VERSION: Final = (1 << 24) | (13 << 16) | (3 << 8) | 0xFF
CAPABILITIES: Final = (
    M.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    | M.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    | M.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
    | M.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
    | M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
)

#: COM_OBL_RC_ACT values (PX4): what to do when offboard is lost
OBL_ACTIONS: Final = {0: "position", 1: "altitude", 2: "manual", 3: "rtl", 4: "land", 5: "hold",
                      6: "terminate", 7: "disarm"}
