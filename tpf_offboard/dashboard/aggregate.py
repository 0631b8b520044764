"""What the dashboard keeps per vehicle and sends to browsers (no I/O here).

Samples come in at the control rate; the browser gets at most one row per channel per tick
(the latest sample: downsampling to the dashboard rate, 20 Hz by default), plus the mission,
status, events and liveliness whenever they change. Rows are compact arrays (see ``ROW_FIELDS``)
so a 20 Hz update for several vehicles stays a few kB.
"""

from __future__ import annotations

import collections
from dataclasses import dataclass, field
from typing import Any, Final

import orjson

from tpf_offboard.telemetry import keys
from tpf_offboard.telemetry.zenoh_io import Received

#: columns of the rows sent to the browser, per channel (t in s on the sender's clock,
#: positions in m world ENU, roll/pitch/yaw in rad (ZYX, body FLU), thrust in N, torques in N m)
ROW_FIELDS: Final[dict[str, tuple[str, ...]]] = {
    "state": ("t", "load_x", "load_y", "load_z", "quad_x", "quad_y", "quad_z", "roll", "pitch",
              "yaw"),
    "truth": ("t", "load_x", "load_y", "load_z"),
    "transverse": ("t", "cross_track", "along_speed", "eta1", "eta2", "eta3", "eta4", "eta5",
                   "eta6", "mu1", "mu2"),
    "setpoint": ("t", "thrust", "tau1", "tau2", "tau3", "max_thrust", "max_torque", "saturated"),
}
_CHANNEL_OF: Final = {keys.STATE: "state", keys.TRUTH: "truth", keys.TRANSVERSE: "transverse",
                      keys.SETPOINT: "setpoint"}
MAX_EVENTS: Final = 50


def _row(channel: str, d: dict[str, Any]) -> list[Any]:
    if channel == "state":
        return [d["t_s"], *d["load_pos_m"], *d["quad_pos_m"], *d["euler_rad"]]
    if channel == "truth":
        return [d["t_s"], *d["load_pos_m"]]
    if channel == "transverse":
        return [d["t_s"], d["cross_track_m"], d["along_speed"], *d["eta"], *d["mu"]]
    return [d["t_s"], d["thrust_n"], *d["torque_nm"], d["max_thrust_n"], d["max_torque_nm"],
            1 if d["saturated"] else 0]


@dataclass
class VehicleView:
    """One vehicle as the dashboard knows it."""

    name: str
    history_len: int
    alive: bool = False
    mission: dict[str, Any] | None = None
    status: dict[str, Any] | None = None
    events: collections.deque[dict[str, Any]] = field(
        default_factory=lambda: collections.deque(maxlen=MAX_EVENTS))
    history: dict[str, collections.deque[list[Any]]] = field(default_factory=dict)
    pending: dict[str, list[Any]] = field(default_factory=dict)
    changed: set[str] = field(default_factory=set)
    new_events: list[dict[str, Any]] = field(default_factory=list)
    samples: int = 0

    def hist(self, channel: str) -> collections.deque[list[Any]]:
        """The kept history of one channel (created empty on first use).

        Parameters
        ----------
        channel : str
            The channel (``state``, ``transverse``, ``setpoint``, ...).

        Returns
        -------
        collections.deque of list
            Rows of :data:`ROW_FIELDS`' channel, at most ``history_len`` of them.
        """
        h = self.history.get(channel)
        if h is None:
            h = self.history[channel] = collections.deque(maxlen=self.history_len)
        return h


class Aggregator:
    """Folds received samples into per-vehicle views; ``tick()`` yields the browser update.

    Parameters
    ----------
    history_len : int
        Rows of history kept per vehicle and channel.
    """

    def __init__(self, history_len: int = 1200) -> None:
        self.history_len = history_len
        self.vehicles: dict[str, VehicleView] = {}
        self.bad_samples = 0

    def _view(self, name: str) -> VehicleView:
        v = self.vehicles.get(name)
        if v is None:
            v = self.vehicles[name] = VehicleView(name, self.history_len)
            v.changed.add("alive")
        return v

    def ingest(self, r: Received) -> None:
        """One sample, liveliness change or query reply (keys outside ``tpf/`` are ignored).

        Parameters
        ----------
        r : Received
            The sample as the subscriber got it.
        """
        vehicle, suffix = r.vehicle, r.suffix
        if vehicle is None or suffix is None:
            return
        v = self._view(vehicle)
        if r.kind in ("alive", "gone"):
            if suffix == keys.ALIVE:  # the companion's token; alive/<role> are helpers
                v.alive = r.kind == "alive"
                v.changed.add("alive")
            return
        if r.kind == "delete":
            return
        try:
            d = orjson.loads(r.payload)
            channel = _CHANNEL_OF.get(suffix)
            if channel is not None:
                v.pending[channel] = _row(channel, d)
                v.samples += 1
            elif suffix == keys.STATUS:
                v.status = d
                v.changed.add("status")
            elif suffix == keys.MISSION:
                if v.mission != d:
                    v.mission = d
                    v.changed.add("mission")
            elif suffix == keys.EVENT and r.kind != "reply":
                v.events.append(d)
                v.new_events.append(d)
        except (orjson.JSONDecodeError, KeyError, TypeError):
            self.bad_samples += 1

    def tick(self) -> dict[str, Any] | None:
        """The update since the last tick (``None`` if nothing changed)."""
        out: dict[str, Any] = {}
        for name, v in self.vehicles.items():
            upd: dict[str, Any] = {}
            if v.pending:
                for ch, row in v.pending.items():
                    v.hist(ch).append(row)
                upd["rows"] = {ch: [row] for ch, row in v.pending.items()}
                v.pending = {}
            if "mission" in v.changed:
                upd["mission"] = _mission_view(v.mission)
            if "status" in v.changed:
                upd["status"] = v.status
            if "alive" in v.changed:
                upd["alive"] = v.alive
            if v.new_events:
                upd["events"] = v.new_events
                v.new_events = []
            v.changed.clear()
            if upd:
                out[name] = upd
        return {"type": "update", "vehicles": out} if out else None

    def snapshot(self) -> dict[str, Any]:
        """Everything a newly connected browser needs, including the kept history."""
        return {
            "type": "snapshot",
            "fields": ROW_FIELDS,
            "vehicles": {
                name: {
                    "alive": v.alive,
                    "mission": _mission_view(v.mission),
                    "status": v.status,
                    "events": list(v.events),
                    "rows": {ch: list(h) for ch, h in v.history.items()},
                }
                for name, v in self.vehicles.items()
            },
        }


def _mission_view(mission: dict[str, Any] | None) -> dict[str, Any] | None:
    """The mission without its YAML text (the page does not show it)."""
    if mission is None:
        return None
    return {k: val for k, val in mission.items() if k != "raw"}
