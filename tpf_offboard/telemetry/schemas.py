"""Telemetry messages: one frozen dataclass per channel, each with a schema name and a JSON Schema.

Frames and units: world frame z-up (ENU: x east, y north, z up) in metres, body frame FLU
(x forward, y left, z up), angles in radians, time ``t_s`` in seconds on the sender's mission clock.
Vectors are tuples of floats (``[3]`` = 3 components). The same JSON (orjson) is the Zenoh payload,
the MCAP message data and what the dashboard receives, so one schema serves all three.

Non-finite floats (NaN, inf) have no JSON form: orjson writes them as ``null``, which every float
field's schema allows.
"""

from __future__ import annotations

import dataclasses
import types
from collections.abc import Sequence
from dataclasses import dataclass
from typing import (
    Annotated,
    Any,
    ClassVar,
    Final,
    TypeVar,
    Union,
    get_args,
    get_origin,
    get_type_hints,
)

import numpy as np
import orjson

from tpf_offboard.core import state as S

_ORJSON_OPTS: Final = orjson.OPT_SERIALIZE_NUMPY

Vec2 = tuple[float, float]
Vec3 = tuple[float, float, float]
Vec6 = tuple[float, float, float, float, float, float]

T = TypeVar("T", bound="TelemetryMsg")


class TelemetryMsg:
    """Base of every telemetry message; subclasses are frozen dataclasses.

    ``SCHEMA`` is the schema name carried in the Zenoh encoding (``application/json;<SCHEMA>``) and
    as the MCAP schema name; ``json_schema()`` is its JSON Schema (draft 2020-12).
    """

    SCHEMA: ClassVar[str]

    def to_json(self) -> bytes:
        """The message as UTF-8 JSON (numpy arrays and scalars accepted in fields).

        Returns
        -------
        bytes
            The JSON text (non-finite floats as ``null``).
        """
        return orjson.dumps(self, option=_ORJSON_OPTS)

    def to_dict(self) -> dict[str, Any]:
        """The message as plain JSON-compatible Python values.

        Returns
        -------
        dict
            Field name -> value (lists, numbers, strings, None).
        """
        out: dict[str, Any] = orjson.loads(self.to_json())
        return out

    @classmethod
    def from_dict(cls: type[T], data: dict[str, Any]) -> T:
        """Builds the message from decoded JSON (lists -> tuples, ``null`` floats -> NaN).

        Parameters
        ----------
        data : dict
            Field name -> decoded JSON value; a missing field takes its default.

        Returns
        -------
        TelemetryMsg
            The message of this class.
        """
        hints = get_type_hints(cls)
        kwargs = {
            f.name: _from_json_value(hints[f.name], data[f.name])
            for f in dataclasses.fields(cls)  # type: ignore[arg-type]
            if f.name in data
        }
        return cls(**kwargs)

    @classmethod
    def from_json(cls: type[T], payload: bytes | str) -> T:
        """Build the message from its JSON text (see :meth:`from_dict`).

        Parameters
        ----------
        payload : bytes or str
            The JSON text.

        Returns
        -------
        TelemetryMsg
            The message of this class.
        """
        return cls.from_dict(orjson.loads(payload))

    @classmethod
    def json_schema(cls) -> dict[str, Any]:
        """JSON Schema of the message, generated from the dataclass fields and their types.

        Returns
        -------
        dict
            The schema (draft 2020-12) with each field's type and, where annotated, its description.
        """
        hints = get_type_hints(cls, include_extras=True)
        props: dict[str, Any] = {}
        for f in dataclasses.fields(cls):  # type: ignore[arg-type]
            tp = hints[f.name]
            description = None
            if get_origin(tp) is Annotated:
                tp, description = get_args(tp)[0], get_args(tp)[1]
            prop = _type_schema(tp)
            if description is not None:
                prop["description"] = description
            props[f.name] = prop
        return {
            "$schema": "https://json-schema.org/draft/2020-12/schema",
            "title": cls.SCHEMA,
            "description": (cls.__doc__ or "").strip().split("\n\n")[0],
            "type": "object",
            "properties": props,
            "required": [f.name for f in dataclasses.fields(cls)],  # type: ignore[arg-type]
            "additionalProperties": False,
        }


def _type_schema(tp: Any) -> dict[str, Any]:
    """JSON Schema of one field type (the subset of types the messages use)."""
    origin = get_origin(tp)
    if tp is float:
        return {"type": ["number", "null"]}
    if tp is bool:
        return {"type": "boolean"}
    if tp is int:
        return {"type": "integer"}
    if tp is str:
        return {"type": "string"}
    if origin is tuple:
        args = get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return {"type": "array", "items": _type_schema(args[0])}
        return {
            "type": "array",
            "items": _type_schema(args[0]),
            "minItems": len(args),
            "maxItems": len(args),
        }
    if origin is dict:
        _, value_tp = get_args(tp)
        return {"type": "object", "additionalProperties": _type_schema(value_tp)}
    if origin in (Union, types.UnionType):
        inner = _type_schema(next(a for a in get_args(tp) if a is not type(None)))
        kinds = inner["type"] if isinstance(inner["type"], list) else [inner["type"]]
        return {**inner, "type": [*kinds, "null"]}
    raise TypeError(f"no JSON Schema for field type {tp!r}")


def _from_json_value(tp: Any, value: Any) -> Any:
    """Converts a decoded JSON value back to the field's Python type."""
    origin = get_origin(tp)
    if tp is float:
        return float("nan") if value is None else float(value)
    if origin is tuple and isinstance(value, list):
        args = get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_from_json_value(args[0], v) for v in value)
        return tuple(_from_json_value(a, v) for a, v in zip(args, value, strict=True))
    if origin in (Union, types.UnionType) and value is not None:
        return _from_json_value(next(a for a in get_args(tp) if a is not type(None)), value)
    return value


def _vec3(x: Sequence[float] | np.ndarray, sl: slice) -> Vec3:
    a, b, c = (float(v) for v in x[sl])
    return (a, b, c)


def _state_fields(x: Sequence[float] | np.ndarray) -> tuple[Vec3, Vec3, Vec3, Vec3, Vec3, Vec3]:
    """The six 3-vectors of a state vector, in StateMsg's field order."""
    return (_vec3(x, S.LOAD_POS), _vec3(x, S.LOAD_VEL), _vec3(x, S.QUAD_POS),
            _vec3(x, S.QUAD_VEL), _vec3(x, S.EULER), _vec3(x, S.RATE))


@dataclass(frozen=True)
class StateMsg(TelemetryMsg):
    """The companion's state estimate (world ENU z-up, body FLU)."""

    SCHEMA: ClassVar[str] = "tpf.State"

    @classmethod
    def from_state_vector(
        cls, t_s: float, x: Sequence[float] | np.ndarray, tension_n: float, pos_std_m: float
    ) -> StateMsg:
        """From the plant/controller state vector ``x`` (:mod:`tpf_offboard.core.state` layout,
        at least 18 entries, world ENU / body FLU).

        Parameters
        ----------
        t_s : float
            Vehicle time [s].
        x : sequence of float or numpy.ndarray, shape (>= 18,)
            The state vector.
        tension_n : float
            Cable tension [N].
        pos_std_m : float
            The payload position's standard deviation [m] (largest axis).

        Returns
        -------
        StateMsg
            The message.
        """
        return cls(t_s, *_state_fields(x), float(tension_n), float(pos_std_m))

    t_s: Annotated[float, "time [s], sender's mission clock"]
    load_pos_m: Annotated[Vec3, "payload position [m], world ENU"]
    load_vel_m_s: Annotated[Vec3, "payload velocity [m/s], world ENU"]
    quad_pos_m: Annotated[Vec3, "vehicle position [m], world ENU"]
    quad_vel_m_s: Annotated[Vec3, "vehicle velocity [m/s], world ENU"]
    euler_rad: Annotated[Vec3, "roll, pitch, yaw [rad], ZYX, body FLU w.r.t. world ENU"]
    rate_flu_rad_s: Annotated[Vec3, "body rates [rad/s], body FLU"]
    tension_n: Annotated[float, "cable tension [N]"]
    pos_std_m: Annotated[float, "payload position standard deviation [m]"]


@dataclass(frozen=True)
class TruthMsg(TelemetryMsg):
    """The plant's true state (SITL only), same fields as tpf.State plus cable tautness."""

    SCHEMA: ClassVar[str] = "tpf.Truth"

    @classmethod
    def from_state_vector(
        cls, t_s: float, x: Sequence[float] | np.ndarray, tension_n: float, taut: bool
    ) -> TruthMsg:
        """From the plant's true state vector ``x`` (:mod:`tpf_offboard.core.state` layout).

        Parameters
        ----------
        t_s : float
            Plant time [s].
        x : sequence of float or numpy.ndarray, shape (>= 18,)
            The true state vector (world ENU / body FLU).
        tension_n : float
            Cable tension [N].
        taut : bool
            Whether the cable is taut.

        Returns
        -------
        TruthMsg
            The message.
        """
        return cls(t_s, *_state_fields(x), float(tension_n), 0.0, bool(taut))

    t_s: Annotated[float, "time [s], plant clock"]
    load_pos_m: Annotated[Vec3, "payload position [m], world ENU"]
    load_vel_m_s: Annotated[Vec3, "payload velocity [m/s], world ENU"]
    quad_pos_m: Annotated[Vec3, "vehicle position [m], world ENU"]
    quad_vel_m_s: Annotated[Vec3, "vehicle velocity [m/s], world ENU"]
    euler_rad: Annotated[Vec3, "roll, pitch, yaw [rad], ZYX, body FLU w.r.t. world ENU"]
    rate_flu_rad_s: Annotated[Vec3, "body rates [rad/s], body FLU"]
    tension_n: Annotated[float, "cable tension [N]"]
    pos_std_m: Annotated[float, "payload position standard deviation [m] (0 for truth)"]
    taut: Annotated[bool, "cable taut"]


@dataclass(frozen=True)
class TransverseMsg(TelemetryMsg):
    """Transverse coordinates of the paper's eq. (17): xi, zeta transversal, eta along, mu yaw."""

    SCHEMA: ClassVar[str] = "tpf.Transverse"

    t_s: Annotated[float, "time [s], sender's mission clock"]
    xi: Annotated[Vec6, "xi_1..xi_6: first transversal chain (xi_1 [m] and its derivatives)"]
    zeta: Annotated[Vec6, "zeta_1..zeta_6: second transversal chain (zeta_1 [m] and derivatives)"]
    eta: Annotated[Vec6, "eta_1..eta_6: along-path chain (eta_1 path parameter, eta_2 its rate)"]
    mu: Annotated[Vec2, "mu_1 yaw [rad], mu_2 yaw rate [rad/s]"]
    cross_track_m: Annotated[float, "distance of the payload from the path [m]"]
    along_speed: Annotated[float, "speed along the path (eta_2), path-parameter units per second"]
    condition: Annotated[float, "condition number of the decoupling matrix D(x)"]


@dataclass(frozen=True)
class SetpointMsg(TelemetryMsg):
    """What the companion commanded: thrust and torques (and the body rates sent in rates mode)."""

    SCHEMA: ClassVar[str] = "tpf.Setpoint"

    t_s: Annotated[float, "time [s], sender's mission clock"]
    mode: Annotated[str, '"rates" (SET_ATTITUDE_TARGET body rates) or "torque" (actuator control)']
    thrust_n: Annotated[float, "collective thrust [N] along body +z (FLU)"]
    thrust_norm: Annotated[float, "thrust normalised to [0, 1] as sent to the autopilot"]
    torque_nm: Annotated[Vec3, "body torques tau_1..tau_3 [N m], body FLU"]
    rate_flu_rad_s: Annotated[Vec3, "commanded body rates [rad/s], body FLU"]
    saturated: Annotated[bool, "a command was clipped to its limit"]
    max_thrust_n: Annotated[float, "thrust limit [N]"]
    max_torque_nm: Annotated[float, "torque limit per axis [N m]"]


@dataclass(frozen=True)
class StatusMsg(TelemetryMsg):
    """Companion status: phase, failsafe, counters and control-loop timing."""

    SCHEMA: ClassVar[str] = "tpf.Status"

    t_s: Annotated[float, "time [s], sender's mission clock"]
    vehicle: Annotated[str, "vehicle name, as in the key expression tpf/<vehicle>/..."]
    phase: Annotated[str, "mission phase (e.g. takeoff, follow, land)"]
    failsafe: Annotated[str | None, "active failsafe, or null"]
    counters: Annotated[dict[str, int], "event counters by name"]
    loop: Annotated[
        dict[str, float],
        "control-loop timing: period_p50_ms, period_p99_ms, period_max_ms [ms], overruns",
    ]
    drops: Annotated[int, "telemetry samples dropped by the publisher queue"]


@dataclass(frozen=True)
class MissionMsg(TelemetryMsg):
    """The mission being flown, with its path sampled for display."""

    SCHEMA: ClassVar[str] = "tpf.Mission"

    name: Annotated[str, "mission name"]
    path_points_m: Annotated[tuple[Vec3, ...], "path samples [m], world ENU, shape (N, 3), N ~ 300"]
    max_thrust_n: Annotated[float, "thrust limit [N]"]
    max_torque_nm: Annotated[float, "torque limit per axis [N m]"]
    cable_length_m: Annotated[float, "cable length [m]"]
    raw: Annotated[str, "the mission YAML text"]


@dataclass(frozen=True)
class EventMsg(TelemetryMsg):
    """A discrete event: phase transition, failsafe, warning."""

    SCHEMA: ClassVar[str] = "tpf.Event"

    t_s: Annotated[float, "time [s], sender's mission clock"]
    kind: Annotated[str, '"phase", "failsafe", "warning", "info", ...']
    text: Annotated[str, "human-readable description"]


#: every message class by schema name
MESSAGE_TYPES: Final[dict[str, type[TelemetryMsg]]] = {
    cls.SCHEMA: cls
    for cls in (StateMsg, TruthMsg, TransverseMsg, SetpointMsg, StatusMsg, MissionMsg, EventMsg)
}


def decode(schema: str, payload: bytes | str) -> TelemetryMsg:
    """Decodes a payload whose schema name is known (``KeyError`` for an unknown schema).

    Parameters
    ----------
    schema : str
        The schema name (a key of :data:`MESSAGE_TYPES`, as in the Zenoh encoding).
    payload : bytes or str
        The JSON text.

    Returns
    -------
    TelemetryMsg
        The decoded message.
    """
    return MESSAGE_TYPES[schema].from_json(payload)


def json_schema_text(cls: type[TelemetryMsg]) -> bytes:
    """The JSON Schema as bytes (for MCAP schema records).

    Parameters
    ----------
    cls : type
        A :class:`TelemetryMsg` subclass.

    Returns
    -------
    bytes
        The indented JSON Schema.
    """
    return orjson.dumps(cls.json_schema(), option=orjson.OPT_INDENT_2)

