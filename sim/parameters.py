"""A small, real PX4 parameter set for the PARAM protocol (PARAM_REQUEST_LIST / _READ / _SET).

Integer parameters travel bytewise in the float field, as PX4 does (the plant announces
MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE). The rate-loop gains keep PX4's meaning
(normalized torque per rad/s; see :mod:`tpf_sim.rate_control`).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import Final

from tpf_offboard.mavlink.transport import mavlink2 as M

REAL32: Final = M.MAV_PARAM_TYPE_REAL32
INT32: Final = M.MAV_PARAM_TYPE_INT32


@dataclass(frozen=True)
class ParamSpec:
    """One PX4 parameter: name, default, MAV_PARAM_TYPE and bounds."""

    name: str
    default: float
    type: int = REAL32
    min: float = -math.inf
    max: float = math.inf
    unit: str = ""


SPECS: Final = (
    ParamSpec("COM_OF_LOSS_T", 1.0, REAL32, 0.0, 60.0, "s"),
    ParamSpec("COM_OBL_RC_ACT", 0, INT32, 0, 7),
    ParamSpec("COM_DISARM_LAND", 2.0, REAL32, -1.0, 20.0, "s"),
    ParamSpec("MPC_LAND_SPEED", 0.7, REAL32, 0.1, 3.0, "m/s"),
    ParamSpec("MC_ROLLRATE_P", 0.5, REAL32, 0.0, 5.0),
    ParamSpec("MC_ROLLRATE_I", 0.5, REAL32, 0.0, 5.0),
    ParamSpec("MC_ROLLRATE_D", 0.005, REAL32, 0.0, 0.1),
    ParamSpec("MC_ROLLRATE_FF", 0.0, REAL32, 0.0, 1.0),
    ParamSpec("MC_PITCHRATE_P", 0.5, REAL32, 0.0, 5.0),
    ParamSpec("MC_PITCHRATE_I", 0.5, REAL32, 0.0, 5.0),
    ParamSpec("MC_PITCHRATE_D", 0.005, REAL32, 0.0, 0.1),
    ParamSpec("MC_PITCHRATE_FF", 0.0, REAL32, 0.0, 1.0),
    ParamSpec("MC_YAWRATE_P", 0.6, REAL32, 0.0, 5.0),
    ParamSpec("MC_YAWRATE_I", 0.3, REAL32, 0.0, 5.0),
    ParamSpec("MC_YAWRATE_D", 0.0, REAL32, 0.0, 0.1),
    ParamSpec("MC_YAWRATE_FF", 0.0, REAL32, 0.0, 1.0),
    ParamSpec("MAV_SYS_ID", 1, INT32, 1, 250),
    ParamSpec("MAV_TYPE", 2, INT32, 0, 30),
    ParamSpec("SYS_AUTOSTART", 4001, INT32, 0, 9999999),
    ParamSpec("COM_RC_IN_MODE", 4, INT32, 0, 4),
    ParamSpec("NAV_DLL_ACT", 0, INT32, 0, 6),
    ParamSpec("SIM_SLUP_SYSID", 2, INT32, 1, 250),
)


def encode_value(value: float, ptype: int) -> float:
    """The float that carries ``value`` in PARAM_VALUE (bytewise for integers).

    Parameters
    ----------
    value : float
        The parameter's value.
    ptype : int
        Its MAV_PARAM_TYPE (REAL32 or INT32).

    Returns
    -------
    float
        The ``param_value`` field.
    """
    if ptype == INT32:
        return float(struct.unpack("<f", struct.pack("<i", int(value)))[0])
    return float(value)


def decode_value(wire: float, ptype: int) -> float:
    """Inverse of :func:`encode_value`.

    Parameters
    ----------
    wire : float
        The ``param_value`` field.
    ptype : int
        Its MAV_PARAM_TYPE (REAL32 or INT32).

    Returns
    -------
    float
        The parameter's value.
    """
    if ptype == INT32:
        return float(struct.unpack("<i", struct.pack("<f", wire))[0])
    return float(wire)


class ParamError(ValueError):
    """A parameter that cannot be set (unknown name, out of range); the message says which."""

    pass


class ParameterSet:
    """Name -> value, in the order of :data:`SPECS` (that order gives param_index).

    Parameters
    ----------
    overrides : dict of str to float, optional
        Values over the defaults (``--param``).

    Raises
    ------
    ParamError
        An unknown name or a bad value.
    """

    def __init__(self, overrides: dict[str, float] | None = None) -> None:
        self._specs = {s.name: s for s in SPECS}
        self._names = [s.name for s in SPECS]
        self._values = {s.name: float(s.default) for s in SPECS}
        for k, v in (overrides or {}).items():
            self.set(k, v)

    def __len__(self) -> int:
        return len(self._names)

    def __getitem__(self, name: str) -> float:
        return self._values[name]

    def names(self) -> list[str]:
        """The parameter names, in index order."""
        return list(self._names)

    def spec(self, name: str) -> ParamSpec:
        """The specification of a parameter.

        Parameters
        ----------
        name : str
            The parameter's name.

        Returns
        -------
        ParamSpec
            Its default, type and bounds.
        """
        return self._specs[name]

    def index(self, name: str) -> int:
        """The ``param_index`` of a parameter.

        Parameters
        ----------
        name : str
            The parameter's name.

        Returns
        -------
        int
            The index.
        """
        return self._names.index(name)

    def name_at(self, index: int) -> str | None:
        """The parameter at ``param_index`` ``index``.

        Parameters
        ----------
        index : int
            The index.

        Returns
        -------
        str or None
            The name, or None out of range.
        """
        return self._names[index] if 0 <= index < len(self._names) else None

    def set(self, name: str, value: float) -> float:
        """Set a value (integers rounded); raise :class:`ParamError` naming what is wrong.

        Parameters
        ----------
        name : str
            The parameter's name.
        value : float
            The new value.

        Returns
        -------
        float
            The value stored.
        """
        spec = self._specs.get(name)
        if spec is None:
            raise ParamError(f"unknown parameter {name!r}")
        if not math.isfinite(value):
            raise ParamError(f"parameter {name}: value {value} is not finite")
        if spec.type == INT32:
            value = float(round(value))
        if not spec.min <= value <= spec.max:
            raise ParamError(f"parameter {name}: {value:g} outside [{spec.min:g}, {spec.max:g}]")
        self._values[name] = value
        return value
