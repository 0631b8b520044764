"""The companion's outputs besides MAVLink: Zenoh telemetry and the MCAP flight log.

Both sinks take the same messages (:mod:`tpf_offboard.telemetry.schemas`); both are optional and
neither can delay the control step: the publisher drops its oldest sample when its queue is
full, the log writer only queues (its thread writes and flushes at least twice a second).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING, TypeAlias

import numpy as np

from tpf_offboard.core import state as S
from tpf_offboard.telemetry import keys
from tpf_offboard.telemetry.schemas import (
    EventMsg,
    MissionMsg,
    SetpointMsg,
    StateMsg,
    StatusMsg,
    TelemetryMsg,
    TransverseMsg,
)

if TYPE_CHECKING:
    from tpf_offboard.companion.runner import Companion, Event
    from tpf_offboard.mission.schema import Mission

#: status messages per second
STATUS_RATE_HZ = 4.0


#: a publisher's or a log's write: one message for one key suffix, never blocking
Sink: TypeAlias = Callable[[str, TelemetryMsg], None]


def mission_message(mission: Mission, raw_yaml: str) -> MissionMsg:
    """The mission as a telemetry message: the path sampled at 300 points and the vehicle's limits.

    Parameters
    ----------
    mission : Mission
        The validated mission.
    raw_yaml : str
        The mission file's text, kept in the message for the flight log.

    Returns
    -------
    MissionMsg
        Name, path points (world ENU [m], 300 of them), max thrust [N], max torque [N m],
        cable length [m] and the raw YAML.
    """
    pts = mission.path.sample(300)
    return MissionMsg(
        name=mission.name,
        path_points_m=tuple((float(p[0]), float(p[1]), float(p[2])) for p in pts),
        max_thrust_n=mission.vehicle.max_thrust_n,
        max_torque_nm=mission.vehicle.max_torque_nm,
        cable_length_m=mission.vehicle.cable_length_m,
        raw=raw_yaml,
    )


class FlightOutputs:
    """Turns the companion's steps and events into telemetry messages for every sink.

    Parameters
    ----------
    vehicle : str
        The vehicle's name in the key expressions (:mod:`tpf_offboard.telemetry.keys`).
    sinks : list of Sink
        The writers (Zenoh publisher, flight log); none: nothing is built.
    drops : list, optional
        Objects whose ``dropped`` counts go into the status messages (the publishers' queues).
    """

    def __init__(self, vehicle: str, sinks: list[Sink], drops: list[object] | None = None) -> None:
        self.vehicle = vehicle
        self.sinks = sinks
        self._last_status_s = -math.inf
        self._drop_sources = drops or []

    def emit(self, suffix: str, msg: TelemetryMsg) -> None:
        """Write one message to every sink.

        Parameters
        ----------
        suffix : str
            The key suffix (:mod:`tpf_offboard.telemetry.keys`), e.g. ``keys.STATE``.
        msg : TelemetryMsg
            The message.
        """
        for sink in self.sinks:
            sink(suffix, msg)

    def on_event(self, ev: Event) -> None:
        """Publish a companion event (phase change, failsafe, warning).

        Parameters
        ----------
        ev : Event
            The event: vehicle time [s], kind and text.
        """
        self.emit(keys.EVENT, EventMsg(ev.t_s, ev.kind, ev.text))

    def on_step(self, c: Companion, t_s: float) -> None:
        """Publish one control period: estimate, setpoint, transverse state, status.

        The status message goes out at :data:`STATUS_RATE_HZ`, the others every period.

        Parameters
        ----------
        c : Companion
            The companion after its step (its last estimate and command).
        t_s : float
            The step's vehicle time [s].
        """
        if not self.sinks:
            return  # no log, no Zenoh: nothing to build the messages for
        est = c.last_estimate
        if est is not None:
            std = math.sqrt(max(float(np.max(np.diag(est.covariance)[S.LOAD_POS])), 0.0))
            self.emit(keys.STATE, StateMsg.from_state_vector(t_s, est.x, est.tension_n, std))
        cmd = c.last_command
        if cmd:
            p = c.params
            self.emit(keys.SETPOINT, SetpointMsg(
                t_s=t_s, mode=c.opts.mode, thrust_n=cmd["thrust_n"],
                thrust_norm=cmd["thrust_norm"], torque_nm=_v3(cmd["torque_nm"]),
                rate_flu_rad_s=_v3(cmd["rate_flu_rad_s"]), saturated=bool(cmd["saturated"]),
                max_thrust_n=p.max_thrust_n, max_torque_nm=p.max_torque_nm))
        co = c.last_transverse
        if co is not None and c.last_transverse_t_s == t_s and est is not None:
            self.emit(keys.TRANSVERSE, TransverseMsg(
                t_s=t_s, xi=_v6(co.xi), zeta=_v6(co.zeta), eta=_v6(co.eta),
                mu=(float(co.mu[0]), float(co.mu[1])), cross_track_m=c.cross_track_m,
                along_speed=float(co.eta[1]), condition=co.condition))
        if t_s - self._last_status_s >= 1.0 / STATUS_RATE_HZ:
            self._last_status_s = t_s
            # the period figures only (the summary's other percentiles cost a pass each)
            p50_ms, p99_ms, max_ms = c.timing.period_figures()
            drops = sum(int(getattr(d, "drops", 0)) for d in self._drop_sources)
            self.emit(keys.STATUS, StatusMsg(
                t_s=t_s, vehicle=self.vehicle, phase=c.phase.value,
                failsafe=c.failsafe_reason, counters=c.counters(),
                loop={"period_p50_ms": p50_ms, "period_p99_ms": p99_ms,
                      "period_max_ms": max_ms, "overruns": float(c.timing.overruns)},
                drops=drops))


def _v3(a: np.ndarray) -> tuple[float, float, float]:
    return (float(a[0]), float(a[1]), float(a[2]))


def _v6(a: np.ndarray) -> tuple[float, float, float, float, float, float]:
    return (float(a[0]), float(a[1]), float(a[2]), float(a[3]), float(a[4]), float(a[5]))
