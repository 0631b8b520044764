"""The autopilot's state machine, as PX4's commander does it: arming, flight modes, the offboard
signal and its loss failsafe, auto-disarm after landing. Plant time only (integer microseconds);
no MAVLink here (see :mod:`tpf_sim.vehicle`)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

from tpf_offboard.mavlink.transport import mavlink2 as M

from .parameters import ParameterSet
from .px4 import OBL_ACTIONS, FlightMode
from .setpoints import Setpoint

#: a setpoint stream counts as "streaming" (OFFBOARD may be entered) if the last valid setpoint
#: is younger than this [us] (PX4 wants more than 2 Hz)
STREAMING_MAX_AGE_US = 500_000


@dataclass
class Decision:
    """The answer to a command: a MAV_RESULT and a one-line reason for the log."""

    result: int
    reason: str = ""

    @property
    def accepted(self) -> bool:
        """Whether the command was accepted (MAV_RESULT_ACCEPTED)."""
        return self.result == M.MAV_RESULT_ACCEPTED


@dataclass
class Autopilot:
    """The commander: armed state, flight mode, the last setpoint, the offboard-loss failsafe.

    Mode changes and arming are answered with a :class:`Decision`; :meth:`check` runs the
    failsafes once per physics step. Times are plant time [us].
    """

    params: ParameterSet
    armed: bool = False
    mode: FlightMode = FlightMode.POSITION
    #: called with (old, new) after every mode change (the vehicle sets its hold target there)
    on_mode_change: Callable[[FlightMode, FlightMode], None] | None = None
    #: called with a STATUSTEXT line (severity, text)
    on_status: Callable[[int, str], None] | None = None
    last_setpoint: Setpoint | None = None
    last_setpoint_us: int | None = None
    failsafe_active: bool = False
    failsafe_action: str | None = None
    failsafe_events: list[tuple[float, str]] = field(default_factory=list)
    offboard_losses: int = 0
    _landed_since_us: int | None = None

    # --- inputs -------------------------------------------------------------------------

    def on_setpoint(self, sp: Setpoint, now_us: int) -> None:
        """Record a valid setpoint (the offboard signal).

        Parameters
        ----------
        sp : Setpoint
            The setpoint (body FLU, SI).
        now_us : int
            Plant time [us].
        """
        self.last_setpoint = sp
        self.last_setpoint_us = now_us

    def streaming(self, now_us: int) -> bool:
        """Whether setpoints are streaming (the last one younger than :data:`STREAMING_MAX_AGE_US`).

        Parameters
        ----------
        now_us : int
            Plant time [us].

        Returns
        -------
        bool
            True if OFFBOARD may be entered (or armed in).
        """
        return (self.last_setpoint_us is not None
                and now_us - self.last_setpoint_us <= STREAMING_MAX_AGE_US)

    def _set_mode(self, mode: FlightMode) -> None:
        old = self.mode
        self.mode = mode
        if mode is not old and self.on_mode_change is not None:
            self.on_mode_change(old, mode)

    def _status(self, severity: int, text: str) -> None:
        if self.on_status is not None:
            self.on_status(severity, text)

    def request_mode(self, mode: FlightMode | None, now_us: int, in_air: bool) -> Decision:
        """A mode change, accepted or refused as PX4 does.

        Parameters
        ----------
        mode : FlightMode or None
            The requested mode (None: one this vehicle does not know).
        now_us : int
            Plant time [us].
        in_air : bool
            Whether the vehicle is airborne.

        Returns
        -------
        Decision
            The MAV_RESULT and the reason.
        """
        if mode is None or mode is FlightMode.MANUAL:
            return Decision(M.MAV_RESULT_UNSUPPORTED, "mode not supported by this vehicle")
        if mode is FlightMode.OFFBOARD and not self.streaming(now_us):
            self._status(M.MAV_SEVERITY_CRITICAL, "Switching to Offboard is currently not "
                         "available: no setpoints streaming")
            return Decision(M.MAV_RESULT_TEMPORARILY_REJECTED, "offboard refused: no setpoints")
        if mode is FlightMode.LAND and not in_air:
            self._set_mode(mode)
            return Decision(M.MAV_RESULT_ACCEPTED)
        self.failsafe_active = False
        self._set_mode(mode)
        return Decision(M.MAV_RESULT_ACCEPTED)

    def request_arm(self, arm: bool, force: bool, now_us: int, in_air: bool) -> Decision:
        """Arming or disarming, accepted or refused as PX4 does.

        Parameters
        ----------
        arm : bool
            True to arm, False to disarm.
        force : bool
            The magic 21196: disarm in the air, arm in LAND.
        now_us : int
            Plant time [us].
        in_air : bool
            Whether the vehicle is airborne.

        Returns
        -------
        Decision
            The MAV_RESULT and the reason.
        """
        if arm:
            if self.armed:
                return Decision(M.MAV_RESULT_ACCEPTED, "already armed")
            if self.mode is FlightMode.OFFBOARD and not self.streaming(now_us):
                return Decision(M.MAV_RESULT_DENIED, "arming denied: offboard not available")
            if self.mode is FlightMode.LAND and not force:
                return Decision(M.MAV_RESULT_DENIED, "arming denied in LAND")
            self.armed = True
            self._landed_since_us = None
            self._status(M.MAV_SEVERITY_INFO, "Armed by external command")
            return Decision(M.MAV_RESULT_ACCEPTED)
        if not self.armed:
            return Decision(M.MAV_RESULT_ACCEPTED, "already disarmed")
        if in_air and not force:
            return Decision(M.MAV_RESULT_DENIED, "disarm denied in the air (force with 21196)")
        self.disarm("Disarmed by external command")
        return Decision(M.MAV_RESULT_ACCEPTED)

    def disarm(self, why: str) -> None:
        """Disarm now (auto-disarm, failsafe), with a STATUSTEXT.

        Parameters
        ----------
        why : str
            The status line.
        """
        self.armed = False
        self._status(M.MAV_SEVERITY_INFO, why)

    # --- time ---------------------------------------------------------------------------

    def check(self, now_us: int, in_air: bool) -> None:
        """Offboard loss (COM_OF_LOSS_T, action COM_OBL_RC_ACT) and auto-disarm after landing
        (COM_DISARM_LAND); call once per physics step.

        Parameters
        ----------
        now_us : int
            Plant time [us].
        in_air : bool
            Whether the vehicle is airborne.
        """
        if self.mode is FlightMode.OFFBOARD and self.armed:
            loss_us = int(self.params["COM_OF_LOSS_T"] * 1e6)
            last = self.last_setpoint_us
            if last is None or now_us - last > loss_us:
                self._offboard_lost(now_us, in_air)
        if self.armed and not in_air and self.mode in (FlightMode.LAND,):
            if self._landed_since_us is None:
                self._landed_since_us = now_us
            delay = self.params["COM_DISARM_LAND"]
            if delay >= 0 and now_us - self._landed_since_us >= int(delay * 1e6):
                self.disarm("Disarmed after landing")
                self._landed_since_us = None
        elif in_air:
            self._landed_since_us = None

    def _offboard_lost(self, now_us: int, in_air: bool) -> None:
        code = int(self.params["COM_OBL_RC_ACT"])
        name = OBL_ACTIONS.get(code, "hold")
        self.offboard_losses += 1
        self.failsafe_active = True
        if name == "land":
            action, mode = "land", FlightMode.LAND
        elif name in ("terminate", "disarm"):
            action, mode = name, FlightMode.HOLD
        elif name == "hold":
            action, mode = "hold", FlightMode.HOLD
        else:  # position, altitude, manual, rtl: no sticks and no RTL here -> hold position
            action, mode = "hold", FlightMode.POSITION
        self.failsafe_action = action
        self.failsafe_events.append((now_us / 1e6, action))
        self._status(M.MAV_SEVERITY_WARNING, f"Failsafe: offboard signal lost, {action}")
        if action in ("terminate", "disarm"):
            self.armed = False
        self._set_mode(mode)
