"""Message schemas: valid JSON Schemas, round trips, non-finite floats, key helpers."""

from __future__ import annotations

import math
from typing import Any, cast

import jsonschema
import numpy as np
import orjson
import pytest

from tpf_offboard.core import state as S
from tpf_offboard.telemetry import keys, synthetic
from tpf_offboard.telemetry.schemas import (
    MESSAGE_TYPES,
    EventMsg,
    StateMsg,
    StatusMsg,
    TelemetryMsg,
    TruthMsg,
    decode,
)


def _examples() -> list[TelemetryMsg]:
    out: list[TelemetryMsg] = list(synthetic.sample(3.2).values())
    out += [synthetic.status(3.2, "v1", 4, 640), synthetic.mission(),
            EventMsg(3.2, "failsafe", "payload estimate lost")]
    out.append(StatusMsg(1.0, "v1", "failsafe", "estimate lost", {"resets": 2},
                         {"period_p50_ms": 5.0, "period_p99_ms": 5.3, "period_max_ms": 7.0,
                          "overruns": 1.0}, 3))
    return out


def test_every_schema_is_a_valid_json_schema_with_units() -> None:
    assert set(MESSAGE_TYPES) == {"tpf.State", "tpf.Truth", "tpf.Transverse", "tpf.Setpoint",
                                  "tpf.Status", "tpf.Mission", "tpf.Event"}
    assert {c.SCHEMA for c in keys.CHANNELS.values()} == set(MESSAGE_TYPES)
    for name, cls in MESSAGE_TYPES.items():
        schema = cls.json_schema()
        jsonschema.Draft202012Validator.check_schema(schema)
        assert schema["title"] == name
        assert all(p.get("description") for p in schema["properties"].values()), name


def test_round_trip_and_validation() -> None:
    seen = set()
    for msg in _examples():
        data = orjson.loads(msg.to_json())
        jsonschema.validate(data, type(msg).json_schema())
        assert decode(msg.SCHEMA, msg.to_json()) == msg
        seen.add(msg.SCHEMA)
    assert seen == set(MESSAGE_TYPES)


def test_numpy_fields_and_non_finite_floats() -> None:
    x = np.arange(20, dtype=float)
    msg = StateMsg.from_state_vector(1.5, x, tension_n=math.nan, pos_std_m=math.inf)
    assert msg.load_pos_m == (0.0, 1.0, 2.0) and msg.rate_flu_rad_s == (15.0, 16.0, 17.0)
    assert msg.euler_rad == tuple(float(v) for v in x[S.EULER])
    data = orjson.loads(msg.to_json())
    assert data["tension_n"] is None and data["pos_std_m"] is None  # JSON has no NaN/inf
    jsonschema.validate(data, StateMsg.json_schema())
    back = StateMsg.from_dict(data)
    assert math.isnan(back.tension_n) and back.quad_vel_m_s == (9.0, 10.0, 11.0)
    # numpy arrays in fields serialize too
    z, o = cast(Any, np.zeros(3)), cast(Any, np.ones(3))
    raw = StateMsg(0.0, z, o, z, z, z, z, 1.0, 0.0)
    assert orjson.loads(raw.to_json())["load_vel_m_s"] == [1.0, 1.0, 1.0]
    truth = TruthMsg.from_state_vector(2.0, x, 3.0, True)
    assert truth.taut is True and truth.quad_pos_m == (6.0, 7.0, 8.0)


def test_keys() -> None:
    assert keys.key("v1", keys.STATE) == "tpf/v1/telemetry/state"
    assert keys.latest_key("v1", keys.STATUS) == "tpf/v1/latest/telemetry/status"
    assert keys.split_key("tpf/v1/latest/mission") == ("v1", "mission")
    assert keys.split_key("tpf/v1/truth/state") == ("v1", "truth/state")
    assert keys.split_key("other/v1/x") is None
    for bad in ("", "a/b", "*", "v 1", "$x"):
        with pytest.raises(ValueError):
            keys.check_vehicle(bad)
