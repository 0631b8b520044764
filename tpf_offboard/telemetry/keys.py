"""Zenoh key expressions of the telemetry, all under ``tpf/<vehicle>/``.

=====================================  ================  ==========================================
key expression                         schema            sent by
=====================================  ================  ==========================================
``tpf/<vehicle>/telemetry/state``      tpf.State         companion, every control tick
``tpf/<vehicle>/telemetry/transverse`` tpf.Transverse    companion, every control tick
``tpf/<vehicle>/telemetry/setpoint``   tpf.Setpoint      companion, every control tick
``tpf/<vehicle>/telemetry/status``     tpf.Status        companion, a few Hz
``tpf/<vehicle>/telemetry/event``      tpf.Event         companion, on events
``tpf/<vehicle>/truth/state``          tpf.Truth         SITL plant
``tpf/<vehicle>/mission``              tpf.Mission       companion, at start
``tpf/<vehicle>/alive``                (liveliness)      every publisher's session
``tpf/<vehicle>/latest/<suffix>``      (queryable)       latest sample of ``<suffix>``, e.g.
                                                         ``latest/telemetry/status``,
                                                         ``latest/mission``
=====================================  ================  ==========================================
"""

from __future__ import annotations

import re
from typing import Final

from tpf_offboard.telemetry.schemas import (
    EventMsg,
    MissionMsg,
    SetpointMsg,
    StateMsg,
    StatusMsg,
    TelemetryMsg,
    TransverseMsg,
    TruthMsg,
)

ROOT: Final = "tpf"
STATE: Final = "telemetry/state"
TRANSVERSE: Final = "telemetry/transverse"
SETPOINT: Final = "telemetry/setpoint"
STATUS: Final = "telemetry/status"
EVENT: Final = "telemetry/event"
TRUTH: Final = "truth/state"
MISSION: Final = "mission"
ALIVE: Final = "alive"
LATEST: Final = "latest"

#: message class expected on each key suffix
CHANNELS: Final[dict[str, type[TelemetryMsg]]] = {
    STATE: StateMsg,
    TRANSVERSE: TransverseMsg,
    SETPOINT: SetpointMsg,
    STATUS: StatusMsg,
    EVENT: EventMsg,
    TRUTH: TruthMsg,
    MISSION: MissionMsg,
}

# a vehicle name is one key-expression chunk without wildcards or Zenoh's reserved characters
_VEHICLE_RE: Final = re.compile(r"^[A-Za-z0-9_.\-]+$")


def check_vehicle(vehicle: str) -> str:
    """Returns ``vehicle`` if it is a valid single key chunk, else raises ``ValueError``.

    Parameters
    ----------
    vehicle : str
        A vehicle name.

    Returns
    -------
    str
        ``vehicle``, unchanged.

    Raises
    ------
    ValueError
        The name is not a single key chunk (letters, digits, ``_``, ``-``, ``.``).
    """
    if not _VEHICLE_RE.match(vehicle):
        raise ValueError(f"vehicle name {vehicle!r}: use letters, digits, '_', '-', '.'")
    return vehicle


def key(vehicle: str, suffix: str) -> str:
    """``tpf/<vehicle>/<suffix>``.

    Parameters
    ----------
    vehicle : str
        The vehicle's name (checked by :func:`check_vehicle`).
    suffix : str
        The key suffix, e.g. :data:`STATE`.

    Returns
    -------
    str
        The key expression.
    """
    return f"{ROOT}/{check_vehicle(vehicle)}/{suffix}"


def alive_key(vehicle: str) -> str:
    """``tpf/<vehicle>/alive``: the liveliness token of the vehicle's publishers.

    Parameters
    ----------
    vehicle : str
        The vehicle's name.

    Returns
    -------
    str
        The key expression.
    """
    return key(vehicle, ALIVE)


def latest_key(vehicle: str, suffix: str) -> str:
    """Where the queryable answers the latest sample of ``suffix``.

    Parameters
    ----------
    vehicle : str
        The vehicle's name.
    suffix : str
        The key suffix.

    Returns
    -------
    str
        ``tpf/<vehicle>/latest/<suffix>``.
    """
    return key(vehicle, f"{LATEST}/{suffix}")


def split_key(key_expr: str) -> tuple[str, str] | None:
    """``tpf/<vehicle>/<suffix>`` -> ``(vehicle, suffix)``; ``None`` for keys outside ``tpf/``.

    A ``latest/<suffix>`` reply maps to ``<suffix>``, so replies and live samples look alike.

    Parameters
    ----------
    key_expr : str
        A key expression as received.

    Returns
    -------
    tuple of (str, str) or None
        Vehicle and suffix, or None outside ``tpf/``.
    """
    parts = key_expr.split("/", 2)
    if len(parts) < 3 or parts[0] != ROOT:
        return None
    vehicle, suffix = parts[1], parts[2]
    if suffix.startswith(LATEST + "/"):
        suffix = suffix[len(LATEST) + 1 :]
    return vehicle, suffix
