"""PX4 mode encoding now lives in :mod:`tpf_offboard.mavlink.px4` (shared with the companion);
re-exported here for the plant's modules."""

from tpf_offboard.mavlink.px4 import (
    CAPABILITIES,
    FLIGHT_SW_VERSION,
    MAIN_AUTO,
    MAIN_MANUAL,
    MAIN_OFFBOARD,
    MAIN_POSCTL,
    OBL_ACTIONS,
    SUB_AUTO_LAND,
    SUB_AUTO_LOITER,
    FlightMode,
    base_mode,
)

__all__ = [
    "CAPABILITIES", "FLIGHT_SW_VERSION", "MAIN_AUTO", "MAIN_MANUAL", "MAIN_OFFBOARD",
    "MAIN_POSCTL", "OBL_ACTIONS", "SUB_AUTO_LAND", "SUB_AUTO_LOITER", "FlightMode", "base_mode",
]
