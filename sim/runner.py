"""The plant's clock and I/O: moves messages between a :class:`~tpf_sim.vehicle.SimVehicle` and a
MAVLink link, in real time, K times faster, or in lockstep.

Lockstep contract: after the telemetry of each control period the plant sends TIMESYNC
(``tc1 = 0``, ``ts1`` = plant time [ns]); it then consumes incoming messages in order, up to and
including one setpoint (SET_ATTITUDE_TARGET or SET_ACTUATOR_CONTROL_TARGET, valid or not), and
only then advances one control period. Before the first setpoint ever arrives the plant clock
stands still and the telemetry is repeated every ``lockstep_timeout_s`` (so that a client can
discover the vehicle). Once engaged, a wall-clock timeout counts as setpoint loss: the plant
stops waiting and runs on at ``speed`` (the offboard-loss failsafe then comes after COM_OF_LOSS_T
of plant time) until a setpoint arrives again.
"""

from __future__ import annotations

import asyncio
import contextlib
from dataclasses import dataclass
from typing import Protocol

from .streams import Outgoing
from .vehicle import SimVehicle

#: exit after disarm: a companion still streaming setpoints this long [s, plant time] after the
#: disarm has not heard of it. Only HEARTBEAT carries the armed state, once a second (the first
#: within a second of the disarm), and a companion that hears it streams only a fraction of a
#: second more (tpf-offboard: 0.2 s of wall time, 1.2 s of a lockstep plant's time measured on
#: a 2-core machine); a lossy link can lose several in a row (20 % loss: four once in 625
#: flights). The plant then stays on, sending its HEARTBEATs as a real vehicle does, until the
#: stream stops
DISARM_HEARD_WITHIN_S = 3.0


class Link(Protocol):
    """What the runner needs of :class:`tpf_offboard.mavlink.transport.MavLink`."""

    def send(self, msg: object, *, source_system: int | None = None,
             source_component: int | None = None) -> None:
        """Encode and send one message (:meth:`MavLink.send`).

        Parameters
        ----------
        msg : pymavlink message
            The message.
        source_system, source_component : int, optional
            Send it as another system or component.
        """
        ...

    def recv_nowait(self) -> object | None:
        """The next received message, or None."""
        ...

    def batch(self) -> contextlib.AbstractContextManager[None]:
        """A block whose sends go out together."""
        ...

    async def recv(self, timeout_s: float | None = None) -> object:
        """The next received message.

        Parameters
        ----------
        timeout_s : float, optional
            Wall-clock wait [s]; None: no limit.

        Returns
        -------
        pymavlink message
            The message.
        """
        ...


@dataclass(frozen=True)
class ClockConfig:
    """How the plant's clock runs: speed (x real time), lockstep and its timeout [s], stop times
    [s]."""

    speed: float = 1.0
    lockstep: bool = False
    lockstep_timeout_s: float = 0.5
    #: lockstep, before the first setpoint: repeat the standing telemetry this often [s, wall]
    #: (None: every ``lockstep_timeout_s``)
    keepalive_s: float | None = None
    #: real-time mode: physics run in batches of this length between I/O [s]
    tick_s: float = 0.002
    #: stop after this much plant time [s] (None: until stopped)
    duration_s: float | None = None
    #: stop this long [s, plant time] after the vehicle disarms at the end of a flight (from
    #: DISARM_HEARD_WITHIN_S on: later, while a companion unaware of the disarm streams on)
    exit_after_disarm_s: float | None = None


@dataclass
class RunStats:
    """The clock's figures of a run: wall time [s], overruns, lockstep periods, timeouts and
    releases."""

    wall_s: float = 0.0
    overruns: int = 0
    lockstep_periods: int = 0
    lockstep_timeouts: int = 0
    #: the companion's lockstep releases (it left; the clock then ran free at once)
    lockstep_releases: int = 0
    keepalives: int = 0
    #: plant time [s] the exit after disarm waited beyond ``exit_after_disarm_s`` for a
    #: companion that streamed on, not having heard the disarm (DISARM_HEARD_WITHIN_S)
    exit_held_s: float = 0.0

    def as_dict(self) -> dict[str, float]:
        """The figures as a dict (the plant's summary)."""
        return dict(self.__dict__)


class Runner:
    """Runs a vehicle's clock (real time, K times faster, or lockstep) and moves its messages.

    Parameters
    ----------
    vehicle : SimVehicle
        The vehicle to step.
    link : Link
        The MAVLink link to the companion.
    clock : ClockConfig
        How the clock runs.
    stop : asyncio.Event
        Set to end the run.

    Raises
    ------
    ValueError
        A speed that is not positive.
    """

    def __init__(self, vehicle: SimVehicle, link: Link, clock: ClockConfig,
                 stop: asyncio.Event) -> None:
        if clock.speed <= 0:
            raise ValueError(f"speed {clock.speed} must be positive")
        self.v = vehicle
        self.link = link
        self.clock = clock
        self.stop = stop
        self.stats = RunStats()
        #: lockstep, before the first setpoint: the clock stands still (see SimVehicle.pop_due)
        self._standing = False
        self._tick_steps = max(1, round(clock.tick_s / vehicle.dt_s))
        self._flew = False
        self._disarmed_at_s: float | None = None
        #: the exit after disarm waited for a companion unaware of the disarm
        self._exit_held = False

    def _send(self, items: list[Outgoing]) -> None:
        if not items:
            return
        with self.link.batch():
            for o in items:
                self.link.send(o.msg, source_system=o.source_system,
                               source_component=o.source_component)

    def _flush(self) -> None:
        self._send(self.v.pop_due(standing=self._standing))

    def _done(self) -> bool:
        d = self.clock.duration_s
        if self.clock.exit_after_disarm_s is not None and self._disarmed_long_enough(
                self.clock.exit_after_disarm_s):
            return True
        return self.stop.is_set() or (d is not None and self.v.t_s >= d - 1e-12)

    def _disarmed_long_enough(self, linger_s: float) -> bool:
        """Whether the vehicle, disarmed after a flight, has lingered ``linger_s`` [s, plant
        time] and no companion streams setpoints on, unaware of the disarm (the autopilot's
        :meth:`~tpf_sim.autopilot.Autopilot.streaming`, from :data:`DISARM_HEARD_WITHIN_S` after
        the disarm on)."""
        ap = self.v.autopilot
        if ap.armed:
            self._flew = True
            self._disarmed_at_s = None
            self._exit_held = False
            return False
        if not self._flew:
            return False
        if self._disarmed_at_s is None:
            self._disarmed_at_s = self.v.t_s
        since_s = self.v.t_s - self._disarmed_at_s
        if since_s < linger_s:
            return False
        if since_s >= DISARM_HEARD_WITHIN_S and ap.streaming(self.v.t_us):
            # still streaming: it has not heard the disarm (DISARM_HEARD_WITHIN_S)
            self._exit_held = True
            return False
        if self._exit_held:
            self.stats.exit_held_s = since_s - linger_s
        return True

    def _drain(self) -> bool:
        """Handle every queued message; True if one of them was a setpoint."""
        got = False
        while (m := self.link.recv_nowait()) is not None:
            got = self.v.handle(m) or got
        self._flush()
        return got

    async def run(self) -> RunStats:
        """Run until ``stop`` is set, the duration is reached or (``exit_after_disarm_s``) the
        vehicle has disarmed after a flight (and no companion streams on unaware of it).

        Returns
        -------
        RunStats
            The clock's figures.
        """
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        try:
            if self.clock.lockstep:
                await self._run_lockstep()
            else:
                await self._run_paced()
        finally:
            self.stats.wall_s = loop.time() - t0
        return self.stats

    async def _pace(self, wall0: float, plant0_s: float) -> None:
        loop = asyncio.get_running_loop()
        delay = wall0 + (self.v.t_s - plant0_s) / self.clock.speed - loop.time()
        if delay > 0:
            await asyncio.sleep(delay)
        else:
            if delay < -0.05:
                self.stats.overruns += 1
            await asyncio.sleep(0)

    async def _run_paced(self) -> None:
        loop = asyncio.get_running_loop()
        wall0, plant0 = loop.time(), self.v.t_s
        self._flush()
        while not self._done():
            self._drain()
            self.v.advance(self._tick_steps)
            self._flush()
            await self._pace(wall0, plant0)

    async def _await_setpoint(self, timeout_s: float) -> bool:
        """Consume messages in order up to one setpoint; False on timeout (or stop).

        Once the clock runs, the answers to what was consumed (COMMAND_ACKs, ...) go out with
        the period's telemetry, ahead of its marker: sent at once, an ACK raced the next
        period's datagram to the companion, which then acted on it one period earlier or later
        depending on the machine's load (a lockstep flight that was not reproducible)."""
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        while not self.stop.is_set():
            remaining = deadline - loop.time()
            if remaining <= 0:
                return False
            try:
                m = await self._recv(min(remaining, 0.1))
            except TimeoutError:
                continue
            is_setpoint = self.v.handle(m)
            if self._standing:
                # no period to ride with: answers (stream requests' ACKs) go at once
                self._flush()
            if is_setpoint:
                return True
            if self.v.lockstep_released and not self._standing:
                return False  # no setpoint will come: the companion has left
        return False

    async def _recv(self, timeout_s: float) -> object:
        """The next message: a queued one at once, else the next to arrive within
        ``timeout_s`` [s] (``TimeoutError``). Awaited under :func:`asyncio.timeout` rather than
        the link's ``wait_for``, which costs a task per message (twice per lockstep period)."""
        m = self.link.recv_nowait()
        if m is not None:
            return m
        async with asyncio.timeout(timeout_s):
            return await self.link.recv()

    def _end_period(self) -> None:
        # the marker goes out in the period's last telemetry datagram: one send and one wake-up
        # of the companion per period (it follows the telemetry in the datagram, so the
        # companion has the whole period's samples when it sees the marker)
        self._send([*self.v.pop_due(standing=self._standing), self.v.lockstep_marker()])

    async def _run_lockstep(self) -> None:
        v = self.v
        v.lockstep = True
        period = v.control_steps
        self._standing = True  # until the first setpoint
        v.snapshot()
        self._end_period()
        keepalive_s = self.clock.keepalive_s or self.clock.lockstep_timeout_s
        while not self._done():
            wait_s = keepalive_s if self._standing else self.clock.lockstep_timeout_s
            if await self._await_setpoint(wait_s):
                self._standing = False
            elif self.stop.is_set():
                break
            elif self._standing:
                self.stats.keepalives += 1
                v.snapshot()
                self._end_period()
                continue
            else:
                if v.lockstep_released:
                    self.stats.lockstep_releases += 1
                    v.lockstep_released = False
                else:
                    self.stats.lockstep_timeouts += 1
                await self._free_run()
                if self._done():
                    break
            v.advance(period)
            self.stats.lockstep_periods += 1
            self._end_period()

    async def _free_run(self) -> None:
        """After a lockstep timeout: run paced until a setpoint comes back."""
        loop = asyncio.get_running_loop()
        wall0, plant0 = loop.time(), self.v.t_s
        while not self._done():
            if self._drain():
                return
            self.v.advance(self.v.control_steps)
            self._end_period()
            await self._pace(wall0, plant0)
