"""The companion's view of the autopilot over MAVLink: heartbeats, commands with their
COMMAND_ACKs, modes confirmed from HEARTBEAT, stream rates, setpoints.

Frames: everything leaving or entering here is converted between the internal z-up frames
(world ENU, body FLU) and MAVLink's NED/FRD by :mod:`tpf_offboard.mavlink.frames`.
"""

from __future__ import annotations

import asyncio
import functools
import math
import sys
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Final

import numpy as np

from tpf_offboard.mavlink import frames
from tpf_offboard.mavlink.px4 import EVAL_MARKER, LOCKSTEP_RELEASE, FlightMode
from tpf_offboard.mavlink.transport import MavLink, SourceEvent, format_address
from tpf_offboard.mavlink.transport import mavlink2 as M

#: a companion computer's identity (MAV_COMP_ID_ONBOARD_COMPUTER)
COMPANION_COMPONENT: Final = M.MAV_COMP_ID_ONBOARD_COMPUTER
RATE_TYPE_MASK: Final = 128  # SET_ATTITUDE_TARGET: ignore attitude, use body rates + thrust



#: a COMMAND_ACK is an immediate reply: retry after this long [s, wall clock]
COMMAND_TIMEOUT_S = 0.5
#: in lockstep the ACK comes with the next period's telemetry whatever the wall clock does; a
#: retry there would only make the flight depend on the machine's load (a duplicate command
#: consumed a period later), so the wait is long and a retry means a broken link
LOCKSTEP_COMMAND_TIMEOUT_S = 10.0

class CommandFailed(RuntimeError):
    """A command the vehicle refused or never acknowledged; the message says which."""


@dataclass
class VehicleStatus:
    """What the last HEARTBEAT (and EXTENDED_SYS_STATE) of the vehicle said."""

    heard: bool = False
    armed: bool = False
    custom_mode: int = 0
    system_status: int = 0
    landed_state: int = 0
    heartbeats: int = 0
    last_heartbeat_wall_s: float = 0.0

    @property
    def mode(self) -> FlightMode | None:
        """The PX4 flight mode of ``custom_mode``, or None for an unknown one."""
        return _mode_of(self.custom_mode)


@functools.lru_cache(maxsize=64)
def _mode_of(custom_mode: int) -> FlightMode | None:
    # read several times a control period: the enum scan, once per distinct value
    return FlightMode.from_custom_mode(custom_mode)


@dataclass
class LinkStats:
    """Counts of the vehicle link: messages by name, other systems, ACKs, setpoints sent."""

    received: Counter[str] = field(default_factory=Counter)
    other_system: int = 0
    acks: Counter[str] = field(default_factory=Counter)
    setpoints_sent: int = 0


class VehicleLink:
    """Talks to one vehicle (``target_system``) on a started :class:`MavLink`.

    Incoming messages from the vehicle update :attr:`status`; COMMAND_ACKs resolve pending
    commands; everything else from the vehicle or the payload system is passed to
    ``on_telemetry``.

    Parameters
    ----------
    link : MavLink
        The started MAVLink transport.
    target_system, target_component : int
        The vehicle's MAVLink system and component ids.
    payload_system : int
        The system id of the payload's motion-capture stream.
    """

    def __init__(
        self,
        link: MavLink,
        target_system: int = 1,
        target_component: int = 1,
        payload_system: int = 2,
    ) -> None:
        self.link = link
        self.target_system = target_system
        self.target_component = target_component
        self.payload_system = payload_system
        #: wall-clock seconds to wait for a COMMAND_ACK before a retry (the app sets
        #: :data:`LOCKSTEP_COMMAND_TIMEOUT_S` in lockstep)
        self.command_timeout_s = COMMAND_TIMEOUT_S
        #: called (MAV_CMD id, the try about to be sent, of how many) before each resend of an
        #: unanswered command, so that the log says why a command took long
        self.on_command_retry: list[Callable[[int, int, int], None]] = []
        self.status = VehicleStatus()
        self.stats = LinkStats()
        self._acks: dict[int, asyncio.Future[int]] = {}
        #: per pending command: the effect whose HEARTBEAT answers it as well as its ACK does
        self._effects: dict[int, Callable[[], bool]] = {}
        self._heartbeat_event = asyncio.Event()
        self.on_telemetry: list[Any] = []
        #: ``(kind, text)`` of notable link events (source pins, conflicting sources); the
        #: companion logs them as events
        self.on_notice: list[Callable[[str, str], None]] = []
        #: called after each HEARTBEAT of the vehicle has updated :attr:`status` (the companion
        #: re-checks what it waits for: a HEARTBEAT may be the only message that comes)
        self.on_heartbeat: list[Callable[[], None]] = []
        link.add_callback(self._on_message)
        link.on_source_event = self._on_source_event

    def pin_sources(self) -> None:
        """Pin the vehicle and the payload's mocap system to the addresses they are first
        heard from (see :class:`tpf_offboard.mavlink.transport.SourcePins`)."""
        self.link.pin_sources({self.target_system, self.payload_system})

    def _who(self, system: int) -> str:
        return "the vehicle" if system == self.target_system else "the payload's mocap"

    def _on_source_event(self, ev: SourceEvent) -> None:
        here = format_address(ev.address)
        if ev.kind == "pinned":
            text = f"system {ev.system} ({self._who(ev.system)}) pinned to {here}"
            kind = "link"
        elif ev.kind == "moved":
            text = (f"system {ev.system} ({self._who(ev.system)}) moved from "
                    f"{format_address(ev.pinned_address)} to {here} (signed {ev.msg_type})")
            kind = "link"
        else:
            text = (f"{ev.msg_type} claiming system {ev.system} ({self._who(ev.system)}) from "
                    f"{here}, pinned to {format_address(ev.pinned_address)}: dropped; every "
                    "such message is counted in conflicting_source (a forger, or the vehicle "
                    "back from another address: see --allow-any-source)")
            kind = "warning"
        if not self.on_notice:
            print(f"tpf-offboard: {kind}: {text}", file=sys.stderr, flush=True)
        for cb in self.on_notice:
            cb(kind, text)

    # --- receiving ------------------------------------------------------------------

    def _on_message(self, msg: Any) -> None:
        src = msg.get_srcSystem()
        kind = msg.get_type()
        if src not in (self.target_system, self.payload_system):
            self.stats.other_system += 1
            return
        self.stats.received[kind] += 1
        if src == self.target_system and kind == "HEARTBEAT":
            if msg.get_srcComponent() != self.target_component:
                return
            s = self.status
            s.heard = True
            s.armed = bool(msg.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
            s.custom_mode = int(msg.custom_mode)
            s.system_status = int(msg.system_status)
            s.heartbeats += 1
            s.last_heartbeat_wall_s = time.monotonic()
            self._heartbeat_event.set()
            self._answer_by_effect()
            for hb_cb in self.on_heartbeat:
                hb_cb()
            return
        if src == self.target_system and kind == "COMMAND_ACK":
            fut = self._acks.get(int(msg.command))
            self.stats.acks[f"{msg.command}:{msg.result}"] += 1
            if fut is not None and not fut.done() and msg.result != M.MAV_RESULT_IN_PROGRESS:
                fut.set_result(int(msg.result))
            return
        if src == self.target_system and kind == "EXTENDED_SYS_STATE":
            self.status.landed_state = int(msg.landed_state)
        for cb in self.on_telemetry:
            cb(msg)

    async def wait_heartbeat(self) -> None:
        """Until the next HEARTBEAT of the vehicle."""
        self._heartbeat_event.clear()
        await self._heartbeat_event.wait()

    # --- sending --------------------------------------------------------------------

    def send_heartbeat(self) -> None:
        """Send our HEARTBEAT (an onboard controller, active): PX4 requires one at >= 1 Hz."""
        self.link.send(self.link.mav.heartbeat_encode(
            M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE))

    def _answer_by_effect(self) -> None:
        """A HEARTBEAT that shows a pending command's effect answers it (as accepted), in the
        same callback that updated :attr:`status`: the awaiting task wakes as on an ACK."""
        for command, effect in self._effects.items():
            fut = self._acks.get(command)
            if fut is not None and not fut.done() and effect():
                fut.set_result(M.MAV_RESULT_ACCEPTED)

    async def command(
        self, command: int, *params: float, timeout_s: float | None = None, retries: int = 4,
        seen: Callable[[], bool] | None = None,
    ) -> None:
        """COMMAND_LONG, retried until a COMMAND_ACK; raises :class:`CommandFailed` unless it is
        MAV_RESULT_ACCEPTED. Timeouts are wall-clock: an ACK is an immediate reply. With
        ``seen``, a HEARTBEAT after which ``seen()`` holds answers it too: on a lossy link the
        ACK can be lost although the command took effect (each retry costs the timeout, and
        ``retries + 1`` lost round trips would fail a command the vehicle carried out).

        Parameters
        ----------
        command : int
            The MAV_CMD id.
        *params : float
            Its parameters 1..7 (missing ones are 0).
        timeout_s : float, optional
            Wall-clock wait [s] for each ACK (default: ``command_timeout_s``).
        retries : int
            Resends after the first attempt.
        seen : callable, optional
            True once :attr:`status` (from HEARTBEAT) shows the command's effect.

        Raises
        ------
        CommandFailed
            The vehicle refused the command or never acknowledged it.
        """
        p = [float(v) for v in params] + [0.0] * (7 - len(params))
        timeout_s = self.command_timeout_s if timeout_s is None else timeout_s
        loop = asyncio.get_running_loop()
        if seen is not None:
            self._effects[command] = seen
        try:
            for attempt in range(retries + 1):
                fut: asyncio.Future[int] = loop.create_future()
                self._acks[command] = fut
                self.link.send(self.link.mav.command_long_encode(
                    self.target_system, self.target_component, command, attempt, *p))
                try:
                    # awaited directly (not through wait_for's extra callbacks): the task wakes
                    # in the loop iteration after the ACK's datagram, before the next one is
                    # read, so in lockstep it acts on the ACK at the same plant period every run
                    async with asyncio.timeout(timeout_s):
                        result = await fut
                except TimeoutError:
                    if attempt < retries:
                        for cb in self.on_command_retry:
                            cb(command, attempt + 2, retries + 1)
                    continue
                finally:
                    self._acks.pop(command, None)
                if result != M.MAV_RESULT_ACCEPTED:
                    raise CommandFailed(f"command {command} refused by the vehicle "
                                        f"(MAV_RESULT {result})")
                return
        finally:
            self._effects.pop(command, None)
        raise CommandFailed(f"command {command}: no COMMAND_ACK after {retries + 1} tries")

    async def arm(self, arm: bool = True, force: bool = False,
                  seen: Callable[[], bool] | None = None) -> None:
        """Arm (or disarm) the vehicle (MAV_CMD_COMPONENT_ARM_DISARM).

        Parameters
        ----------
        arm : bool
            True to arm, False to disarm.
        force : bool
            Force it (PX4's magic 21196: disarms in the air too).
        seen : callable, optional
            The effect whose HEARTBEAT answers the command as its ACK does (:meth:`command`).
        """
        await self.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0 if arm else 0.0,
                           21196.0 if force else 0.0, seen=seen)

    async def set_mode(self, mode: FlightMode, seen: Callable[[], bool] | None = None) -> None:
        """Switch the vehicle to a PX4 mode (MAV_CMD_DO_SET_MODE, custom mode).

        Parameters
        ----------
        mode : FlightMode
            The PX4 main and sub mode.
        seen : callable, optional
            The effect whose HEARTBEAT answers the command as its ACK does (:meth:`command`).
        """
        main, sub = mode.value
        await self.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub,
                           seen=seen)

    async def request_interval(self, msg_id: int, rate_hz: float) -> None:
        """Ask for a message stream at a rate (MAV_CMD_SET_MESSAGE_INTERVAL).

        Parameters
        ----------
        msg_id : int
            The MAVLink message id.
        rate_hz : float
            The rate [Hz]; <= 0 stops the stream.
        """
        interval_us = -1.0 if rate_hz <= 0 else 1e6 / rate_hz
        await self.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, interval_us)

    def send_timesync(self, ts1_ns: int) -> None:
        """TIMESYNC request (tc1 = 0, ts1 = our clock [ns]); the vehicle answers with its own
        time in tc1 and our ts1 (MAVLink's time synchronisation, as PX4).

        Parameters
        ----------
        ts1_ns : int
            Our clock [ns].
        """
        self.link.send(self.link.mav.timesync_encode(0, ts1_ns))

    def send_eval_marker(self, t_s: float, active: bool) -> None:
        """NAMED_VALUE_INT ``tpf_eval`` = 1/0: opens/closes the window that a SITL plant's truth
        summary evaluates (the path-following segment); a real autopilot ignores it.

        Parameters
        ----------
        t_s : float
            Vehicle time [s] (the message's ``time_boot_ms``).
        active : bool
            True opens the window, False closes it.
        """
        self.link.send(self.link.mav.named_value_int_encode(_ms(t_s), EVAL_MARKER.encode(),
                                                            1 if active else 0))

    def send_lockstep_release(self, t_s: float) -> None:
        """NAMED_VALUE_INT ``tpf_unlock`` = 0: the companion leaves the lockstep (it exits),
        so that a SITL plant runs on by its own clock at once rather than after its lockstep
        timeout; a real autopilot ignores it.

        Parameters
        ----------
        t_s : float
            Vehicle time [s] (the message's ``time_boot_ms``).
        """
        self.link.send(self.link.mav.named_value_int_encode(_ms(t_s), LOCKSTEP_RELEASE.encode(),
                                                            0))

    def send_rates(self, t_s: float, thrust_norm: float, rate_flu_rad_s: np.ndarray) -> None:
        """SET_ATTITUDE_TARGET, type_mask 128: body rates (FLU in, FRD on the wire), thrust 0..1.

        Parameters
        ----------
        t_s : float
            Vehicle time [s] (``time_boot_ms``).
        thrust_norm : float
            Collective thrust, normalised 0..1 of the vehicle's maximum.
        rate_flu_rad_s : numpy.ndarray, shape (3,)
            Body rates, FLU [rad/s].
        """
        r = frames.flu_to_frd(rate_flu_rad_s)
        self.link.send(self.link.mav.set_attitude_target_encode(
            _ms(t_s), self.target_system, self.target_component, RATE_TYPE_MASK,
            [1.0, 0.0, 0.0, 0.0], float(r[0]), float(r[1]), float(r[2]), float(thrust_norm)))
        self.stats.setpoints_sent += 1

    def send_torque(self, t_s: float, thrust_norm: float, torque_norm_flu: np.ndarray) -> None:
        """SET_ACTUATOR_CONTROL_TARGET group 0: torques normalized -1..1 (FLU in, FRD on the
        wire) in controls 0..2, thrust 0..1 in control 3 (this project's plant contract).

        Parameters
        ----------
        t_s : float
            Vehicle time [s] (``time_usec``).
        thrust_norm : float
            Collective thrust, normalised 0..1 of the vehicle's maximum.
        torque_norm_flu : numpy.ndarray, shape (3,)
            Body torques, FLU, normalised -1..1 of the vehicle's maximum torque.
        """
        t = frames.flu_to_frd(torque_norm_flu)
        controls = [float(t[0]), float(t[1]), float(t[2]), float(thrust_norm), 0, 0, 0, 0]
        self.link.send(self.link.mav.set_actuator_control_target_encode(
            int(t_s * 1e6), 0, self.target_system, self.target_component, controls))
        self.stats.setpoints_sent += 1


def _ms(t_s: float) -> int:
    return int(t_s * 1000.0) & 0xFFFFFFFF if math.isfinite(t_s) else 0
