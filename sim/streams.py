"""Telemetry scheduling on the plant clock: per-message intervals (SET_MESSAGE_INTERVAL) and an
outbox that applies latency and dropout, in plant time (integer microseconds)."""

from __future__ import annotations

import heapq
import itertools
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from tpf_offboard.mavlink.transport import mavlink2 as M

#: streams of the vehicle (system 1) and their default rates [Hz]
DEFAULT_RATES_HZ: dict[int, float] = {
    M.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    M.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 5.0,
    M.MAVLINK_MSG_ID_ATTITUDE: 250.0,
    M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 250.0,
    M.MAVLINK_MSG_ID_HIGHRES_IMU: 250.0,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 50.0,
    M.MAVLINK_MSG_ID_ODOMETRY: 120.0,  # the mocap's vehicle pose
    M.MAVLINK_MSG_ID_HOME_POSITION: 0.0,  # on request, or when a client sets an interval
}
#: the payload's own system: mocap position and a heartbeat
PAYLOAD_RATES_HZ: dict[int, float] = {
    M.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    M.MAVLINK_MSG_ID_ODOMETRY: 120.0,
}
MOCAP_MSG_IDS = frozenset({M.MAVLINK_MSG_ID_ODOMETRY})


@dataclass
class _Stream:
    interval_us: int
    default_us: int
    next_due_us: int = 0


def _interval_us(rate_hz: float) -> int:
    return round(1e6 / rate_hz) if rate_hz > 0 else 0


class StreamScheduler:
    """Which streams are due at a plant time. An interval of 0 means off.

    Parameters
    ----------
    rates_hz : dict of int to float
        Message id -> default rate [Hz] (0: off until asked for).
    """

    def __init__(self, rates_hz: dict[int, float]) -> None:
        self._streams = {
            mid: _Stream(_interval_us(hz), _interval_us(hz)) for mid, hz in rates_hz.items()
        }
        self._update_next()

    def _update_next(self) -> None:
        """The earliest due time of an enabled stream [us] (None: all off): :meth:`due` runs at
        the physics rate, and most steps nothing is due."""
        self._next_us = min((s.next_due_us for s in self._streams.values() if s.interval_us > 0),
                            default=None)

    def __contains__(self, msg_id: int) -> bool:
        return msg_id in self._streams

    def interval_us(self, msg_id: int) -> int:
        """The current interval of a stream.

        Parameters
        ----------
        msg_id : int
            The message id.

        Returns
        -------
        int
            The interval [us] (0: off).
        """
        return self._streams[msg_id].interval_us

    def set_interval_us(self, msg_id: int, interval_us: int, now_us: int) -> None:
        """MAV_CMD_SET_MESSAGE_INTERVAL semantics: -1 off, 0 default, else the interval.

        Parameters
        ----------
        msg_id : int
            The message id.
        interval_us : int
            -1 off, 0 the default, else the interval [us].
        now_us : int
            Plant time [us]: the stream is next due now.
        """
        s = self._streams[msg_id]
        s.interval_us = 0 if interval_us < 0 else (s.default_us if interval_us == 0
                                                    else interval_us)
        s.next_due_us = now_us
        self._update_next()

    def at_least(self, msg_id: int, interval_us: int, now_us: int) -> bool:
        """Run stream ``msg_id`` at least every ``interval_us`` [us] (> 0): a stream that is
        off or slower takes this interval, a faster one is left alone (REQUEST_DATA_STREAM:
        a ground station's 4 Hz never slows the 250 Hz a companion flies on). True if the
        interval changed.

        Parameters
        ----------
        msg_id : int
            The message id.
        interval_us : int
            The longest interval wanted [us].
        now_us : int
            Plant time [us].

        Returns
        -------
        bool
            True if the interval changed.
        """
        s = self._streams[msg_id]
        if 0 < s.interval_us <= interval_us:
            return False
        s.interval_us = interval_us
        s.next_due_us = now_us
        self._update_next()
        return True

    def restore_default(self, msg_id: int, now_us: int) -> None:
        """Back to the stream's default interval (SET_MESSAGE_INTERVAL with 0).

        Parameters
        ----------
        msg_id : int
            The message id.
        now_us : int
            Plant time [us].
        """
        self.set_interval_us(msg_id, 0, now_us)

    def enabled(self) -> list[int]:
        """Message ids with an interval > 0."""
        return [mid for mid, s in self._streams.items() if s.interval_us > 0]

    def due(self, now_us: int) -> list[int]:
        """Message ids due at ``now_us`` (in the order of the rates given), each then scheduled
        one interval later.

        Parameters
        ----------
        now_us : int
            Plant time [us].

        Returns
        -------
        list of int
            The message ids to send now.
        """
        if self._next_us is None or now_us < self._next_us:
            return []
        out = []
        nxt: int | None = None  # the new earliest due time
        for mid, s in self._streams.items():
            if s.interval_us > 0:
                if now_us >= s.next_due_us:
                    out.append(mid)
                    s.next_due_us += s.interval_us
                    if s.next_due_us <= now_us:  # fell behind (e.g. a new interval): resync
                        s.next_due_us = now_us + s.interval_us
                if nxt is None or s.next_due_us < nxt:
                    nxt = s.next_due_us
        self._next_us = nxt
        return out


@dataclass(frozen=True)
class LinkQuality:
    """Latency [s] and dropout probability of one group of messages."""

    latency_s: float = 0.0
    dropout: float = 0.0


@dataclass
class Outgoing:
    """A message to send and the source (system, component) it is sent as."""

    msg: Any
    source_system: int
    source_component: int


@dataclass
class Outbox:
    """Messages waiting for their release time (creation time + latency)."""

    seed: int = 0
    dropped: int = 0
    _heap: list[tuple[int, int, Outgoing]] = field(default_factory=list)

    def __post_init__(self) -> None:
        self._rng = np.random.default_rng(self.seed)
        self._order = itertools.count()

    def put(self, out: Outgoing, now_us: int, quality: LinkQuality) -> None:
        """Queue a message for release after the link's latency, or drop it (dropout).

        Parameters
        ----------
        out : Outgoing
            The message.
        now_us : int
            Plant time [us].
        quality : LinkQuality
            The link's latency [s] and dropout probability.
        """
        if quality.dropout > 0.0 and self._rng.random() < quality.dropout:
            self.dropped += 1
            return
        release = now_us + round(quality.latency_s * 1e6)
        heapq.heappush(self._heap, (release, next(self._order), out))

    def pop_due(self, now_us: int) -> list[Outgoing]:
        """The messages whose release time has come, in order.

        Parameters
        ----------
        now_us : int
            Plant time [us].

        Returns
        -------
        list of Outgoing
            The messages.
        """
        out = []
        while self._heap and self._heap[0][0] <= now_us:
            out.append(heapq.heappop(self._heap)[2])
        return out

    def __len__(self) -> int:
        return len(self._heap)
