"""The mission runner: a state machine around the estimator and the path-following controller
(the transverse one or the geometric baseline, from
:func:`~tpf_offboard.control.factory.make_controller`).

wait for telemetry and a converged estimate -> stream setpoints -> arm -> OFFBOARD -> take off
(payload on the ground, cable slack) -> lift the payload (tension detected) -> damp the swing ->
path following -> the mission's end -> put the payload down -> autopilot LAND -> disarmed.

Every transition is logged. Failsafes (stale telemetry, estimator divergence or lost payload
track, controller refusal near a singularity, large roll/pitch, payload too far from the path,
geofence) command the autopilot's HOLD or LAND (the mission's ``flight.failsafe_action``) and end
the run with a non-zero status and the reason. Ctrl-C and SIGTERM do the same.

Time is the vehicle's clock (telemetry timestamps): in lockstep, each TIMESYNC marker of the
plant triggers one control step; otherwise a wall-clock timer at the control rate does, on the
vehicle clock measured by TIMESYNC round trips (:mod:`tpf_offboard.predict`; the newest
telemetry's stamp extrapolated until the first answer). In real time each setpoint is stamped
with the vehicle time it will act at (now + the measured one-way delay), and the control law
runs on the state predicted to that moment through the inputs already sent.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import math
import signal
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Final, Literal

import numpy as np

from tpf_offboard.companion.adapter import TelemetryAdapter
from tpf_offboard.companion.flight import GROUND_Z_M, FlightStateMachine
from tpf_offboard.companion.lockstep import ClockCheck
from tpf_offboard.companion.monitor import FailsafeMonitor, VehicleFacts
from tpf_offboard.companion.phases import (
    EXIT_FAILSAFE,
    EXIT_INTERRUPTED,
    EXIT_LINK,
    EXIT_OK,
    EXIT_REFUSED,
    EXIT_USAGE,
    Phase,
)
from tpf_offboard.companion.vehicle import CommandFailed, VehicleLink
from tpf_offboard.control.config import Compensation
from tpf_offboard.control.factory import ControllerKind, PathFollowingController, make_controller
from tpf_offboard.control.metrics import FlightMetrics
from tpf_offboard.control.position import PositionController, PositionGains
from tpf_offboard.control.rates import TorqueToRate
from tpf_offboard.control.recovery import Mode
from tpf_offboard.control.transverse import ControllerRefusal, TransverseController
from tpf_offboard.core import state as S
from tpf_offboard.core.compiled import fast_call
from tpf_offboard.estimation.config import WITHOUT_ACCELEROMETER, WITHOUT_AGILITY
from tpf_offboard.estimation.ekf import (
    EstimatorConfig,
    InputSample,
    Measurement,
    PayloadEKF,
    StateEstimate,
)
from tpf_offboard.estimation.predict import (
    MAX_PREDICTION_S,
    ClockSample,
    LinkClock,
    StatePredictor,
)
from tpf_offboard.mavlink.px4 import FlightMode
from tpf_offboard.mavlink.transport import mavlink2 as M
from tpf_offboard.mission.schema import Mission

SetpointMode = Literal["rates", "torque"]
#: a lockstep marker up to this much [s] older than the last step is a duplicate or reordered
#: datagram and is not stepped on (further back: a restarted plant)
STALE_TICK_WINDOW_S = 0.1
#: samples kept while the kernels are being prepared at start-up (about 1 s of telemetry)
MAX_PENDING_SAMPLES = 2000
#: streams the companion asks for [Hz]
STREAMS_HZ = {M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 250.0, M.MAVLINK_MSG_ID_HIGHRES_IMU: 250.0,
              M.MAVLINK_MSG_ID_ODOMETRY: 120.0, M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 5.0}
#: the link watchdog in lockstep [s, wall clock]: the plant waits for the companion there, so a
#: machine that stalls both (a loaded CI host) is not a lost link; the plant's own lockstep
#: timeout bounds the wait on its side
LOCKSTEP_LINK_TIMEOUT_S = 15.0
#: events kept in the summary JSON (the newest; every one is on stderr and in the log)
MAX_SUMMARY_EVENTS = 1000
#: body-rate setpoints are clamped to this [rad/s] (the plant's and PX4's rate-loop range)
MAX_RATE_SETPOINT_RAD_S = 6.0
#: real time: TIMESYNC requests per second (the link clock's round trips)
TIMESYNC_HZ = 20.0
#: TIMESYNC requests still awaiting their answer (older ones are forgotten)
MAX_PENDING_TIMESYNC = 64
#: MAV_LANDED_STATE (EXTENDED_SYS_STATE): undefined (also: none heard yet), in the air, landing
LANDED_UNDEFINED = 0
LANDED_IN_AIR = 2
LANDED_LANDING = 4
#: the phases flown by the position controller (:meth:`Companion._flies_position`)
_POSITION_PHASES = frozenset({Phase.TAKEOFF, Phase.LIFT, Phase.DAMP, Phase.LOWER})
#: the phases that command the autopilot's own mode (HOLD or LAND): until its HEARTBEAT shows
#: it has left OFFBOARD the companion holds the vehicle where it is
_HANDED_TO_AUTOPILOT = frozenset({Phase.FAILSAFE, Phase.LAND})
#: the phases before the companion's first OFFBOARD (the vehicle's own controller flies it)
_BEFORE_OFFBOARD = frozenset({Phase.CONNECT, Phase.ESTIMATE, Phase.ARM, Phase.OFFBOARD})
#: the one-way delay [s] from which the companion compensates it, and below which it stops
COMPENSATE_ON_S = 0.005
COMPENSATE_OFF_S = 0.003
#: how far [s] beyond its round trip the TIMESYNC clock may run ahead of the newest telemetry
CLOCK_SLACK_S = 0.005
#: setpoint stamps are whole milliseconds (time_boot_ms): consecutive ones at least this apart
STAMP_RESOLUTION_S = 0.001
#: after OFFBOARD is acknowledged, the HEARTBEATs heard for this long [s, vehicle time] must
#: show it, or the switch did not happen (PX4 sends HEARTBEAT at 1 Hz)
OFFBOARD_CONFIRM_S = 3.0
#: ... and when none is heard at all (a lossy link: 20 % loss loses three in a row about once
#: in 125 switches), the switch is given up this long [s, vehicle time] after the ACK
OFFBOARD_CONFIRM_NO_HEARTBEAT_S = 10.0


@dataclass(frozen=True)
class CompanionOptions:
    """How the companion runs: setpoint mode, lockstep, system ids, timeouts [s], controller."""

    mode: SetpointMode = "rates"
    lockstep: bool = False
    target_system: int = 1
    payload_system: int = 2
    #: wall-clock seconds without a message from the vehicle after which the link counts as
    #: lost (:data:`LOCKSTEP_LINK_TIMEOUT_S` in lockstep)
    link_timeout_s: float = 3.0
    #: wall-clock seconds to wait for the vehicle at start
    connect_timeout_s: float = 30.0
    #: wall-clock seconds, once the vehicle is heard, to wait for a converged estimate (both
    #: motion-capture streams); nothing is armed and no setpoint is sent before it
    estimate_timeout_s: float = 30.0
    status_line: bool = True
    #: the path-following law (default: the mission's ``controller``)
    controller: ControllerKind | None = None


@dataclass
class Event:
    """One event of the flight at vehicle time ``t_s`` [s]: its ``kind`` and ``text``."""

    t_s: float
    kind: str
    text: str


@dataclass
class LoopTiming:
    """Wall-clock periods between control steps [s] and the step's own duration."""

    period_s: float = 0.005
    periods: list[float] = field(default_factory=list)
    compute: list[float] = field(default_factory=list)
    overruns: int = 0  # steps whose computation took longer than the period
    #: lockstep: from the TIMESYNC marker's datagram (parsed) to the setpoint's sendto() call [s]
    latency: list[float] = field(default_factory=list)
    latency_follow: list[float] = field(default_factory=list)  # the same, path following only
    _last: float | None = None

    def mark(self, start: float, end: float) -> None:
        """Record one control step's wall-clock start and end.

        Parameters
        ----------
        start, end : float
            ``time.perf_counter()`` at the step's start and end [s].
        """
        if end - start > self.period_s:
            self.overruns += 1
        if self._last is not None:
            self.periods.append(start - self._last)
        self._last = start
        self.compute.append(end - start)
        if len(self.periods) > 20000:
            del self.periods[:10000]
            del self.compute[:10000]

    def period_figures(self) -> tuple[float, float, float]:
        """The periods' p50, p99 and maximum [ms] (the status message's loop figures; the same
        numbers as :meth:`summary`'s ``period_*_ms``, without the other percentiles).

        Returns
        -------
        tuple of float
            ``(period_p50_ms, period_p99_ms, period_max_ms)``; NaN before the second step.
        """
        if not self.periods:
            return (math.nan, math.nan, math.nan)
        a = np.asarray(self.periods)
        p50, p99 = _percentiles_ms(a, 50, 99)
        return (p50, p99, float(a.max() * 1000))

    def summary(self) -> dict[str, float]:
        """The timing figures of the flight for its summary.

        Returns
        -------
        dict of str to float
            Period and compute-time percentiles [ms], and the lockstep marker -> setpoint
            latencies (``e2e_*`` [ms]; all, and path following only) with their count.
        """
        period_p50, period_p99, period_max = self.period_figures()
        compute_p50, compute_p99 = _percentiles_ms(self.compute, 50, 99)
        e2e_p50, e2e_p99 = _percentiles_ms(self.latency, 50, 99)
        (e2e_follow_p99,) = _percentiles_ms(self.latency_follow, 99)
        return {
            "period_p50_ms": period_p50,
            "period_p99_ms": period_p99,
            "period_max_ms": period_max,
            "compute_p50_ms": compute_p50,
            "compute_p99_ms": compute_p99,
            "e2e_n": float(len(self.latency)),
            "e2e_p50_ms": e2e_p50,
            "e2e_p99_ms": e2e_p99,
            "e2e_max_ms": float(max(self.latency) * 1000) if self.latency else float("nan"),
            "e2e_follow_p99_ms": e2e_follow_p99,
        }


#: the companion's take-off, lift and landing loop: the soft defaults with a horizontal integral
#: (wind: SITL lockstep, circle, 3 m/s, the lift ended 0.21 m from the hand-over point without it)
#: and, in the damping phase, swing damping (without it the circle's swing stayed near
#: 0.12 m/s and every flight handed over at the 6 s damp timeout; with it, after 2.9 s)
COMPANION_POSITION_GAINS: Final = PositionGains(ki_xy=0.3, k_swing_xy=1.5)


def _percentiles_ms(a: list[float] | np.ndarray, *q: float) -> list[float]:
    """Percentiles ``q`` of ``a`` [s] in ms, from one pass over the samples (the same numbers as
    one ``np.percentile`` call for each); NaN for no samples."""
    if len(a) == 0:
        return [math.nan] * len(q)
    return [float(v) for v in np.percentile(a, q) * 1000]


def solve_figures_ms(solve_s: list[float]) -> dict[str, float]:
    """The planner's solve wall times [s] as the summary's figures [ms]: median, 90th
    percentile and most (NaN for no solve).

    Parameters
    ----------
    solve_s : list of float
        The solves' wall times [s].

    Returns
    -------
    dict of str to float
        ``solve_p50_ms``, ``solve_p90_ms``, ``solve_max_ms``.
    """
    p50, p90 = _percentiles_ms(solve_s, 50, 90)
    return {"solve_p50_ms": p50, "solve_p90_ms": p90,
            "solve_max_ms": max(solve_s) * 1e3 if solve_s else math.nan}


def solve_times(solve_s: list[float]) -> str:
    """The planner's solve wall times for the log: median, 90th percentile and most.

    Parameters
    ----------
    solve_s : list of float
        The solves' wall times [s].

    Returns
    -------
    str
        ``"solves 21 ms median, 34 ms p90, 52 ms at most"`` (or that none was solved). In real
        time a plan flies from when it is ready: this is how far the plans lag their states.
    """
    if not solve_s:
        return "no plan solved"
    f = solve_figures_ms(solve_s)
    return (f"solves {f['solve_p50_ms']:.0f} ms median, {f['solve_p90_ms']:.0f} ms p90, "
            f"{f['solve_max_ms']:.0f} ms at most")


def estimator_config(comp: Compensation, max_payload_age_s: float) -> EstimatorConfig:
    """The companion's filter for the mission's ``compensation:``.

    Parameters
    ----------
    comp : Compensation
        ``accelerometer`` fuses HIGHRES_IMU's specific force (off: the earlier filter,
        ``WITHOUT_ACCELEROMETER``); ``payload_force`` (the law takes the payload's force
        estimate) keeps the payload force's agility (off: ``WITHOUT_AGILITY``).
    max_payload_age_s : float
        The flight's payload-track age limit [s].

    Returns
    -------
    EstimatorConfig
        With the ground at ``GROUND_Z_M`` (world z-up [m]).
    """
    overrides: dict[str, float | bool] = {}
    if not comp.accelerometer:
        overrides |= WITHOUT_ACCELEROMETER
    if not comp.payload_force:
        overrides |= WITHOUT_AGILITY
    return dataclasses.replace(
        EstimatorConfig(ground_z_m=GROUND_Z_M, max_payload_age_s=max_payload_age_s),
        **overrides)  # type: ignore[arg-type]


class Companion:
    """Flies one mission on one vehicle; :meth:`run` returns the exit status.

    Parameters
    ----------
    mission : Mission
        The validated mission.
    vehicle : VehicleLink
        The vehicle's MAVLink link (not yet running; :meth:`run` starts it).
    options : CompanionOptions
        Setpoint mode, lockstep, system ids, timeouts, controller.
    on_event : callable, optional
        Called with each :class:`Event` (the telemetry outputs).
    on_step : callable, optional
        Called after each control step with the companion and the vehicle time [s].
    """

    def __init__(
        self,
        mission: Mission,
        vehicle: VehicleLink,
        options: CompanionOptions,
        on_event: Callable[[Event], None] | None = None,
        on_step: Callable[[Companion, float], None] | None = None,
    ) -> None:
        self.mission = mission
        self.vehicle = vehicle
        self.opts = options
        self.flight = mission.flight
        p = mission.vehicle
        self.params = p
        self.dt_s = 1.0 / mission.control_rate_hz
        self.adapter = TelemetryAdapter(options.target_system, options.payload_system)
        self.estimator = PayloadEKF(p, estimator_config(
            mission.compensation, max_payload_age_s=self.flight.max_payload_age_s))
        self.controller_kind: ControllerKind = options.controller or mission.controller
        self.controller: PathFollowingController = make_controller(mission, self.controller_kind)
        self.position = PositionController(p, COMPANION_POSITION_GAINS)
        self.monitor = FailsafeMonitor(self.flight)
        self.flight_sm = FlightStateMachine(mission)
        self.torque_to_rate = TorqueToRate(p, self.flight.rate_p)
        self.metrics = FlightMetrics(mission.path, mission.reference)
        self.distance = self.metrics.distance
        #: the along-path coordinate alpha3 of a payload position [m], compiled (every step of
        #: path following reads it)
        self._along_of = fast_call(mission.path.along, "along-path coordinate")
        self.phase = Phase.CONNECT
        self.phase_since_s = 0.0
        self.events: list[Event] = []
        #: every phase change, for the summary: {t_s, from, to, why}
        self.transitions: list[dict[str, Any]] = []
        self.on_event = on_event
        self.on_step = on_step
        self.failsafe_reason: str | None = None
        self.exit_status: int | None = None
        self.timing = LoopTiming(period_s=self.dt_s)
        self.t_s = 0.0
        self.last_estimate: StateEstimate | None = None
        self.last_command: dict[str, Any] = {}
        self.steps = 0
        #: lockstep markers not stepped on (duplicated or reordered datagrams)
        self.ticks_ignored = 0
        self._follow_start_dist = 0.0
        self.last_transverse: Any = None
        self.last_transverse_t_s = -1.0
        self.cross_track_m = math.nan
        #: the law's integral poles as last logged (the schedule's choice, at each (re)start)
        self._integral_poles_logged: tuple[float, float] | None = None
        self._recovery_holding_logged = False
        self._done = asyncio.Event()
        self._tasks: set[asyncio.Task[Any]] = set()
        #: set after every control step and telemetry message (what the waits below watch)
        self._changed = asyncio.Event()
        self._pending_tick: float | None = None
        #: lockstep: markers step the loop from the telemetry callback (set by _clock)
        self._direct_ticks = False
        self._tick_rx_ns = 0  # perf_counter_ns() when the last lockstep marker came in
        self._telemetry_wall_s = 0.0
        #: the evaluation window marker last sent (None: never)
        self._eval_state: bool | None = None
        #: vehicle time [s] of the last evaluation-window switch
        self._eval_t_s = 0.0
        #: wall time of the newest message of any kind from the vehicle [s, monotonic]
        self._vehicle_heard_wall_s = 0.0
        self._last_sample_t_s = -math.inf
        self._heard_payload = False
        #: the start-up's stream requests are answered (or gave up)
        self._streams_requested = False
        #: the vehicle was in the air when the companion took it (a pilot's hover): from ARM on
        #: it streams a hold where the vehicle is, not the idle zero thrust
        self._airborne_handover = False
        #: FAILSAFE / LAND before the autopilot has taken over: the height held [m, world z-up]
        #: and the start of the phase it was taken in [s]
        self._hold_height_m = 0.0
        self._hold_height_since_s: float | None = None
        #: lockstep: telemetry samples not fused, having come before that (:meth:`_flush_samples`)
        self.samples_before_streams = 0
        #: real time: the vehicle clock and link delay (TIMESYNC), the state predicted to the
        #: moment a setpoint acts
        self.link_clock = LinkClock()
        self.predictor: StatePredictor | None = (None if options.lockstep
                                                 else StatePredictor(p))
        self._timesync_sent: dict[int, float] = {}
        #: the last setpoint stamp [s] (never backwards)
        self._last_stamp_s = -math.inf
        #: the vehicle time [s] at which the setpoint of this step acts
        self.act_t_s = 0.0
        #: real time, on a link slower than a control period: the law runs on the predicted
        #: state (:meth:`_update_compensating`)
        self.compensating = False
        #: samples of the messages received since the last flush (one datagram's, typically),
        #: offered to the estimator together: one replay per datagram for late mocap fixes
        self._pending: list[Measurement] = []
        self._flush_scheduled = False
        #: False while :meth:`run` has :meth:`prepare` load the compiled kernels in a thread:
        #: samples wait meanwhile (without run() the kernels load at their first use)
        self._prepared = True
        #: whether the plant's clock runs as we were started (lockstep or not)
        self._clock_check = ClockCheck(self.opts.lockstep)
        vehicle.on_telemetry.append(self._on_telemetry)
        vehicle.on_heartbeat.append(self._changed.set)
        vehicle.on_command_retry.append(self._on_command_retry)

    # --- events and phases ----------------------------------------------------------

    def event(self, kind: str, text: str) -> None:
        """Record, print and forward one event at the current vehicle time.

        Parameters
        ----------
        kind : str
            The event's kind (``phase``, ``failsafe``, ``warning``, ...).
        text : str
            What happened, one line.
        """
        ev = Event(self.t_s, kind, text)
        self.events.append(ev)
        print(f"[{self.t_s:8.3f} s] {kind}: {text}", file=sys.stderr, flush=True)
        if self.on_event is not None:
            self.on_event(ev)

    def _on_command_retry(self, command: int, attempt: int, attempts: int) -> None:
        self.event("warning", f"command {command} not acknowledged within "
                   f"{self.vehicle.command_timeout_s:g} s; resending (try {attempt} of {attempts})")

    def _enter(self, phase: Phase, why: str) -> None:
        self.transitions.append({"t_s": self.t_s, "from": self.phase.value, "to": phase.value,
                                 "why": why})
        self.event("phase", f"{self.phase.value} -> {phase.value}: {why}")
        self.phase = phase
        self.phase_since_s = self.t_s

    def fail(self, reason: str, command: bool = True) -> None:
        """Take the failsafe: command HOLD or LAND (unless ``command`` is False: the autopilot
        has already taken over), end with EXIT_FAILSAFE.

        Parameters
        ----------
        reason : str
            Why, one line (kept as ``failsafe_reason`` in the summary).
        command : bool
            Command the failsafe action (HOLD or LAND per the mission); False when the autopilot
            already owns the vehicle.
        """
        if self.phase in (Phase.FAILSAFE, Phase.DONE):
            return
        if self.phase is Phase.FOLLOW:
            self._mark_eval(False)
        self.failsafe_reason = reason
        if not command:
            self._enter(Phase.FAILSAFE, f"{reason}; the autopilot has the vehicle")
            self.exit_status = EXIT_FAILSAFE
            self._done.set()
            return
        action = self.flight.failsafe_action
        self._enter(Phase.FAILSAFE, f"{reason}; commanding {action.upper()}")
        self._spawn(self._failsafe_action(action, EXIT_FAILSAFE))

    def _clock_mismatch(self, reason: str) -> None:
        """The plant's clock does not run as we were started: stop at once with the reason
        (before take-off: disarm and exit, status EXIT_USAGE; later: the failsafe)."""
        if self.phase in (Phase.FAILSAFE, Phase.DONE) or self.exit_status is not None:
            return
        if self.phase in (Phase.CONNECT, Phase.ESTIMATE, Phase.ARM):
            self.event("clock", f"{reason}; exiting")
            self.failsafe_reason = reason
            self.exit_status = EXIT_USAGE
            self._spawn(self._disarm_and_exit())
            return
        self.fail(reason)

    def _mark_eval(self, active: bool) -> None:
        """Open/close the SITL plant's evaluation window: sent three times now and repeated
        with every heartbeat, so that a lossy link does not lose it; every copy carries the
        time of the switch (a plant that hears the close late drops what it counted after)."""
        self._eval_state = active
        self._eval_t_s = self.t_s
        for _ in range(3):
            self.vehicle.send_eval_marker(self.t_s, active)

    async def _failsafe_action(self, action: str, status: int) -> None:
        mode = FlightMode.HOLD if action == "hold" else FlightMode.LAND
        for _ in range(3):
            try:
                await self.vehicle.set_mode(mode)
                self.event("failsafe", f"vehicle acknowledged {mode.name}")
                break
            except CommandFailed as exc:
                self.event("failsafe", f"{mode.name} not acknowledged: {exc}")
        else:
            self.event("failsafe", "no mode change acknowledged: setpoints stop, the vehicle's "
                       "offboard-loss failsafe (COM_OF_LOSS_T, COM_OBL_RC_ACT) takes over")
        self.exit_status = status
        self._done.set()

    def _spawn(self, coro: Any) -> None:
        task = asyncio.get_running_loop().create_task(coro)
        self._tasks.add(task)
        task.add_done_callback(self._task_done)

    def _task_done(self, task: asyncio.Task[Any]) -> None:
        self._tasks.discard(task)
        if not task.cancelled() and task.exception() is not None:
            exc = task.exception()
            self.fail(f"internal error in {task.get_coro()!r}: {exc!r}")

    # --- telemetry ------------------------------------------------------------------

    def _on_telemetry(self, msg: Any) -> None:
        kind = msg.get_type()
        if msg.get_srcSystem() == self.opts.target_system:
            self._vehicle_heard_wall_s = time.monotonic()
        # a plant whose clock stands at 0 answers our own TIMESYNC requests with tc1 = 0: those
        # echo our ts1 and are not its markers
        if (kind == "TIMESYNC" and msg.tc1 == 0
                and msg.get_srcSystem() == self.opts.target_system
                and int(msg.ts1) not in self._timesync_sent
                and (why := self._clock_check.on_marker(msg.ts1 * 1e-9)) is not None):
            self._clock_mismatch(why)
        if (self.opts.lockstep and kind == "TIMESYNC" and msg.tc1 == 0
                and msg.get_srcSystem() == self.opts.target_system):
            t_tick = msg.ts1 * 1e-9
            if (self._pending_tick is None or t_tick > self._pending_tick
                    or t_tick < self._pending_tick - STALE_TICK_WINDOW_S):
                self._pending_tick = t_tick  # the newest of several pending markers
            self._tick_rx_ns = time.perf_counter_ns()
            if self._direct_ticks:
                # step here, in the datagram's callback: the marker ends the period's datagram
                # (its samples came before it), and a wake-up of a clock task per period costs
                # about as much as the control step itself
                self._lockstep_tick()
            return
        if (kind == "TIMESYNC" and msg.tc1 != 0
                and msg.get_srcSystem() == self.opts.target_system):
            sent = self._timesync_sent.pop(int(msg.ts1), None)
            if sent is not None:  # an answer to one of ours (a router may pass others')
                self.link_clock.add(ClockSample(sent, msg.tc1 * 1e-9, time.monotonic()))
            return
        samples = self.adapter.convert(msg)
        if samples:
            if msg.get_srcSystem() == self.opts.payload_system:
                self._heard_payload = True
            self._pending.extend(samples)
            if not self._flush_scheduled:
                # after the rest of this datagram's messages (the transport delivers a
                # datagram's messages in one callback of the event loop)
                self._flush_scheduled = True
                asyncio.get_running_loop().call_soon(self._flush_samples)
        self._changed.set()

    def _flush_samples(self) -> None:
        self._flush_scheduled = False
        if not self._prepared:
            # prepare() is compiling the estimator's kernels in a thread: keep the newest
            if len(self._pending) > MAX_PENDING_SAMPLES:
                del self._pending[: len(self._pending) - MAX_PENDING_SAMPLES // 2]
            return
        if not self._pending:
            return
        batch, self._pending = self._pending, []
        if self.opts.lockstep and not self._streams_requested:
            # the standing plant's telemetry before our stream requests are answered (and what
            # came while the kernels were prepared): the filter starts from the first full set
            # after them. Initialised from whichever partial set the load let through first,
            # two runs of one lockstep flight differed in the 7th digit of their RMS
            self.samples_before_streams += len(batch)
        else:
            self.estimator.add_batch(batch)
        self._last_sample_t_s = max(self._last_sample_t_s, max(s.t_s for s in batch))
        if (why := self._clock_check.on_sample(self._last_sample_t_s)) is not None:
            self._clock_mismatch(why)
        self._telemetry_wall_s = time.monotonic()
        self._changed.set()

    async def _wait_until(self, predicate: Callable[[], bool]) -> None:
        """Until ``predicate()`` holds, checked after each step or telemetry message."""
        while not predicate():
            self._changed.clear()
            await self._changed.wait()

    def vehicle_time_s(self) -> float:
        """The companion's clock [s]: the newest telemetry timestamp plus the wall time since
        it came. It follows a vehicle that runs slower than the wall clock (a SITL plant on a
        loaded machine), so it can step back when a batch of samples comes late; the setpoint
        stamps are kept increasing on their own (:meth:`_send`). Phases, timeouts and the
        payload's age run on it; the act time of a setpoint (:meth:`_act_time_s`) on the
        TIMESYNC clock.

        Returns
        -------
        float
            Vehicle time [s]; 0 before the first telemetry sample.
        """
        if not math.isfinite(self._last_sample_t_s):
            return 0.0
        return self._last_sample_t_s + (time.monotonic() - self._telemetry_wall_s)

    def _act_time_s(self, t_s: float) -> float:
        """The vehicle time [s] at which a setpoint sent now acts: ``t_s`` in lockstep (the
        plant waits for it); in real time the vehicle's now by the TIMESYNC clock (not before
        ``t_s``, not later than ``t_s`` + a round trip: a vehicle that falls behind real time,
        like a SITL plant on a loaded machine, drifts from an offset measured earlier) plus the
        one-way delay."""
        if self.opts.lockstep:
            return t_s
        d = self.link_clock.one_way_delay_s()
        now = self.link_clock.now_s(time.monotonic())
        if now is None:
            return t_s
        return min(max(now, t_s), t_s + 2.0 * d + CLOCK_SLACK_S) + d

    def _update_compensating(self) -> None:
        """Compensate (real time) while the link's one-way delay is at least
        COMPENSATE_ON_S, until it drops below COMPENSATE_OFF_S: on a link faster than a control
        period the setpoints go out as they are computed, as without the compensation."""
        if self.predictor is None:
            return
        d = self.link_clock.one_way_delay_s()
        if d >= COMPENSATE_ON_S:
            self.compensating = True
        elif d < COMPENSATE_OFF_S:
            self.compensating = False

    def _predicted(self, est: StateEstimate) -> StateEstimate:
        """``est`` with its state predicted to :attr:`act_t_s` through the inputs already sent
        (real time only; the covariance and the rest stay the estimate's)."""
        if self.predictor is None:
            return est
        # the payload fix ages on the telemetry's clock (as before the filter's estimate was
        # taken at the newest telemetry): a stream that stops trips the failsafe in time
        age = est.payload_age_s + max(self.t_s - est.t_s, 0.0)
        est = dataclasses.replace(est, payload_age_s=age,
                                  payload_lost=age > self.flight.max_payload_age_s)
        if self.act_t_s <= est.t_s or self.vehicle.status.mode is not FlightMode.OFFBOARD:
            # before OFFBOARD the setpoints do not act: nothing to predict through
            return est
        target = min(self.act_t_s, est.t_s + MAX_PREDICTION_S)
        x = self.predictor.predict(est.x, est.t_s, target, est.taut, est.force_bias_n,
                                   ground_z_m=GROUND_Z_M)
        if not np.all(np.isfinite(x)):
            return est
        x.flags.writeable = False
        return dataclasses.replace(est, x=x)

    # --- the control step -----------------------------------------------------------

    def step(self, t_s: float) -> None:
        """One control period at vehicle time ``t_s``: estimate -> phase logic -> setpoint.

        Parameters
        ----------
        t_s : float
            Vehicle time [s] of this period.
        """
        start = time.perf_counter()
        self._flush_samples()  # everything received before this step
        self.t_s = t_s
        self.steps += 1
        # real time: the filter's estimate at the newest telemetry (its covariance is not
        # carried through the link delay); the predictor bridges the rest to the act time
        self._update_compensating()
        est = self.estimator.estimate(min(t_s, self._last_sample_t_s) if self.compensating
                                      else t_s)
        self.act_t_s = self._act_time_s(t_s) if self.compensating else t_s
        if est is not None and self.compensating:
            est = self._predicted(est)
        self.last_estimate = est
        thrust, rate, torque = 0.0, np.zeros(3), np.zeros(3)
        saturated = False
        if self.phase not in (Phase.FAILSAFE, Phase.DONE, Phase.LAND):
            self._checks(est)
        if est is not None and self.phase is Phase.FOLLOW:
            thrust, torque, rate, saturated = self._follow_step(est)
        elif est is not None and self._flies_position():
            if self.phase in _HANDED_TO_AUTOPILOT:
                # until the autopilot has taken over: hold position ourselves, braking where the
                # vehicle is and at the height it had when the phase began (re-targeted every
                # period, the height crept with the position loop's integrator: 10 cm up in the
                # 34 s of a lost LAND command's retry)
                if self._hold_height_since_s != self.phase_since_s:
                    self._hold_height_since_s = self.phase_since_s
                    self._hold_height_m = float(est.x[S.QUAD_POS][2])
                target = np.array(est.x[S.QUAD_POS], dtype=float)
                target[2] = self._hold_height_m
                self.position.hold(target, est.x[S.YAW])
            thrust, rate = self._position_step(est)
            torque = self._rate_to_torque(est, rate)
        self._send(t_s, thrust, rate, torque, saturated)
        if self.on_step is not None:
            self.on_step(self, t_s)
        self._changed.set()
        self.timing.mark(start, time.perf_counter())

    def _send(self, t_s: float, thrust_n: float, rate: np.ndarray, torque: np.ndarray,
              saturated: bool) -> None:
        p = self.params
        thrust_n = _clamp_finite(float(thrust_n), 0.0, p.max_thrust_n)
        rate = np.array([_clamp_finite(float(v), -MAX_RATE_SETPOINT_RAD_S, MAX_RATE_SETPOINT_RAD_S)
                         for v in rate])
        torque = np.array([_clamp_finite(float(v), -p.max_torque_nm, p.max_torque_nm)
                           for v in torque])
        thrust_norm = thrust_n / p.max_thrust_n
        # the latency ends as the setpoint is handed to the socket: on a loopback with the plant
        # on the same core, sendto() itself can return only after the woken plant has run
        # stamped with the time it acts, strictly increasing at the stamp's resolution (the
        # vehicle drops a setpoint stamped no later than the last as a duplicate)
        # (lockstep: the marker's time, as the plant expects)
        act = self.act_t_s
        stamp = act if self.opts.lockstep else max(act, self._last_stamp_s + STAMP_RESOLUTION_S)
        self._last_stamp_s = stamp
        sent_ns = time.perf_counter_ns()
        if not self._may_send_setpoints():
            pass
        elif self.opts.mode == "rates":
            self.vehicle.send_rates(stamp, thrust_norm, rate)
        else:
            self.vehicle.send_torque(stamp, thrust_norm, torque / p.max_torque_nm)
        if self._tick_rx_ns:
            lat = (sent_ns - self._tick_rx_ns) * 1e-9
            self._tick_rx_ns = 0
            self.timing.latency.append(lat)
            if self.phase is Phase.FOLLOW:
                self.timing.latency_follow.append(lat)
            if len(self.timing.latency) > 40000:
                del self.timing.latency[:20000]
        in_effect = self._input_in_effect(thrust_n, torque)
        if in_effect is not None:
            model_thrust, model_torque = in_effect
            self.estimator.add(InputSample(act, model_thrust, (float(model_torque[0]),
                                                               float(model_torque[1]),
                                                               float(model_torque[2]))))
            if self.predictor is not None:
                self.predictor.sent(act, model_thrust, model_torque)
        self.last_command = {"t_s": t_s, "thrust_n": thrust_n, "rate_flu_rad_s": rate,
                             "torque_nm": torque, "thrust_norm": thrust_norm,
                             "saturated": saturated}

    def _may_send_setpoints(self) -> bool:
        """No setpoint reaches a vehicle before it is known to be ours: not before its first
        HEARTBEAT said it is not armed in OFFBOARD (a vehicle another companion flies would
        take our idle zero-thrust setpoints), and in real time not before ARM (PX4 needs them
        streaming only from then on). In lockstep the plant's clock advances on each period's
        setpoint, so they go out from ESTIMATE on (a SITL contract; the plant ignores them while
        disarmed)."""
        if self.opts.lockstep and not self._streams_requested and self.phase in (
                Phase.CONNECT, Phase.ESTIMATE):
            # the plant's clock stands still until the first setpoint and answers commands
            # meanwhile: with the streams set up at plant time 0, the run does not depend on
            # which lockstep period a request reaches the plant in (that depended on the load)
            return False
        if self.phase is Phase.CONNECT:
            vs = self.vehicle.status
            return self.opts.lockstep and vs.heard and not _flown_by_another(vs.armed, vs.mode)
        return self.opts.lockstep or self.phase is not Phase.ESTIMATE

    def _input_in_effect(
        self, thrust_n: float, torque: np.ndarray
    ) -> tuple[float, np.ndarray] | None:
        """The input the vehicle acts on, for the estimator's and the predictor's model: the
        setpoint once the vehicle is in OFFBOARD; before that (real time) its own controller
        flies it: hover thrust in the air, nothing on the ground. (A setpoint streamed before
        OFFBOARD taken as acting makes the model fall freely through the link delay. In
        lockstep too, until the first OFFBOARD: a vehicle taken over in the air hovers on its
        own controller, and the idle setpoints of the first periods taken as acting read as a
        free fall, learnt as forces that took 30 s to unwind; from the ground those setpoints
        are zero, as the input.) None (no input to record) before the vehicle is heard and the
        estimator has started."""
        vs = self.vehicle.status
        if not vs.heard:
            # its arming is not known before its first HEARTBEAT (once a second), and nothing
            # is sent to it: a companion that joined a vehicle already hovering took its idle
            # zero thrust as acting, and the model fell for up to a second (the cable read
            # slack, the tension 0 or 8 N at the take-over, and 2 of 7 real-time flights
            # ended in the cross-track failsafe); the fixes tell a payload hanging in the air
            est = self.last_estimate
            if est is None:
                return None
            hangs = self.estimator.config.payload_hangs(est.x[S.LOAD_POS], est.x[S.QUAD_POS])
            return (self.params.hover_thrust_n if hangs else 0.0), np.zeros(3)
        if vs.mode is FlightMode.OFFBOARD:
            return thrust_n, torque
        in_air = self._in_air()
        if self.compensating or (in_air and self.phase in _BEFORE_OFFBOARD):
            return (self.params.hover_thrust_n if in_air else 0.0), np.zeros(3)
        return thrust_n, torque

    def _flies_position(self) -> bool:
        """Whether this period's setpoint is the position controller's: take-off, lift,
        damping and lowering; a failsafe until the autopilot has taken over; and, for a
        vehicle taken over in the air, ARM and OFFBOARD (OFFBOARD takes the setpoints streaming
        when it engages, before its HEARTBEAT confirms it, up to a second: the idle zero thrust
        of a ground start would be a free fall until then, so the vehicle is held where it was
        taken over); and LAND, too, until the vehicle has switched (a LAND command lost on the
        link leaves it in OFFBOARD, where the idle zero thrust would drop it)."""
        phase = self.phase
        if phase in _POSITION_PHASES:
            return True
        if phase in _HANDED_TO_AUTOPILOT:
            return self.vehicle.status.mode is FlightMode.OFFBOARD
        return self._airborne_handover and phase in (Phase.ARM, Phase.OFFBOARD)

    def _in_air(self) -> bool:
        """Whether the vehicle flies: its EXTENDED_SYS_STATE says in the air or landing, or,
        before the first one, its HEARTBEAT says armed. (Armed on the ground is not in the air:
        a hover thrust there would lift the vehicle off its resting payload.)"""
        vs = self.vehicle.status
        return vs.landed_state in (LANDED_IN_AIR, LANDED_LANDING) or (
            vs.landed_state == LANDED_UNDEFINED and vs.armed)

    def _rate_to_torque(self, est: StateEstimate, rate_sp: np.ndarray) -> np.ndarray:
        """Torque that the vehicle's rate loop would apply (what the plant applies in torque
        mode, and the estimator's input model in rate mode)."""
        return self.torque_to_rate.torque_for(est.x[S.RATE], rate_sp)

    def _position_step(self, est: StateEstimate) -> tuple[float, np.ndarray]:
        cmd = self.position.update(est.x, self.dt_s, damp_swing=self.phase is Phase.DAMP)
        return cmd.thrust_n, cmd.rate_sp_flu_rad_s

    def _follow_step(
        self, est: StateEstimate
    ) -> tuple[float, np.ndarray, np.ndarray, bool]:
        # the estimator's tension, external forces and cable length replace the design
        # model's constants, so that the feedback cancels them (each law takes what it models)
        self.controller.compensate(est.x, est.tension_n, est.force_bias_n,
                                   self.estimator.cable_length_m)
        # in lockstep the plant waits for each setpoint: no delay
        delay_s = 0.0 if self.opts.lockstep else self.link_clock.one_way_delay_high_s()
        self.controller.set_link_delay(delay_s)
        try:
            cmd = self.controller.step(est.x)
        except ControllerRefusal as exc:
            self.fail(f"controller refused: {exc}")
            return 0.0, np.zeros(3), np.zeros(3), False
        if isinstance(self.controller, TransverseController):
            # the supervisor's hand-overs between the paper's law and the recovery law
            rec = self.controller.recovery_law
            for sw in self.controller.take_switches():
                plans = (f" ({rec.plans} plans so far, {rec.plans_not_flown} not flown; "
                         f"{solve_times(rec.plan_solve_s)})"
                         if rec.planner is not None and sw.to is Mode.FOLLOW else "")
                self.event("recovery", f"{sw.to.value}: {sw.why}{plans}")
            if rec.holding != self._recovery_holding_logged:
                self._recovery_holding_logged = rec.holding
                if rec.holding:
                    hold = ", ".join(f"{p:.2f}" for p in rec.hold_poles)
                    self.event("recovery", f"hold: payload arrested; horizontal poles {hold} 1/s")
            poles = self.controller.integral_poles_in_use
            if poles != self._integral_poles_logged:
                self._integral_poles_logged = poles
                d = "unknown" if delay_s is None else f"{delay_s * 1e3:.1f} ms"
                self.event("law", f"integral poles {poles[0]:g}, {poles[1]:g} 1/s (link "
                                  f"delay {d})")
        rate = self.torque_to_rate(est.x[S.RATE], cmd.torque_nm)
        self.metrics.add(self.t_s, est.x, cmd.thrust_n, cmd.torque_nm, cmd.saturated)
        self.cross_track_m = self.metrics.cross[-1]
        self.last_transverse = cmd.coords
        self.last_transverse_t_s = self.t_s
        return cmd.thrust_n, cmd.torque_nm, rate, cmd.saturated

    # --- phase logic ----------------------------------------------------------------

    def _checks(self, est: StateEstimate | None) -> None:
        """The failsafe monitor's verdict, then (no failsafe) the flight state machine."""
        vs = self.vehicle.status
        mode = vs.mode.name if vs.mode is not None else hex(vs.custom_mode)
        facts = VehicleFacts(heard=vs.heard, offboard=vs.mode is FlightMode.OFFBOARD,
                             armed=vs.armed, mode_name=mode)
        cross = math.nan
        if est is not None and self.phase is Phase.FOLLOW:
            cross = self.cross_track_m if math.isfinite(self.cross_track_m) else \
                self.distance(est.x[S.LOAD_POS])
        verdict = self.monitor.check(self.t_s, self.phase, facts, self._last_sample_t_s, est,
                                     cross, self.controller.planned_offset())
        if verdict is not None:
            self.fail(verdict.reason, command=verdict.command)
            return
        if est is not None:
            self._advance(est)

    def _advance(self, est: StateEstimate) -> None:
        """Apply the state machine's decision: the position target, then the transition."""
        along = float(self._along_of(est.x[S.LOAD_POS])) if self.phase is Phase.FOLLOW else None
        d = self.flight_sm.advance(self.phase, self.phase_since_s, self.t_s, est, along)
        if d.hold_m is not None:
            self.position.hold(d.hold_m, d.hold_yaw_rad)
        if d.next_phase is None:
            return
        if d.next_phase is Phase.FOLLOW:
            self._start_follow(est, d.why)
        elif d.next_phase is Phase.LOWER:
            q = est.x[S.QUAD_POS]
            self.position.reset()
            self.position.land(np.array([q[0], q[1], q[2]]), est.x[S.YAW],
                               self.flight.land_descent_m_s)
            self._mark_eval(False)
            self._enter(Phase.LOWER, d.why)
        elif d.next_phase is Phase.LAND:
            self._enter(Phase.LAND, d.why)
            self._spawn(self._land())
        elif d.next_phase is Phase.FAILSAFE:
            self.fail(d.why)
        else:
            self._enter(d.next_phase, d.why)

    def _start_follow(self, est: StateEstimate, why: str) -> None:
        self.controller.reset(thrust_n=self.last_command.get("thrust_n"))
        self._follow_start_dist = self.distance(est.x[S.LOAD_POS])
        self.flight_sm.follow_started(self.t_s, float(self._along_of(est.x[S.LOAD_POS])))
        self._mark_eval(True)
        self._enter(Phase.FOLLOW, f"{why}; path following from "
                    f"{self._follow_start_dist:.3f} m off the path")

    # --- the async parts: start-up sequence, landing, clock -------------------------

    async def _startup(self) -> None:
        v = self.vehicle
        try:
            async with asyncio.timeout(self.opts.connect_timeout_s):
                await self._wait_until(lambda: v.status.heard)
        except TimeoutError:
            self.event("link", f"no HEARTBEAT from system {self.opts.target_system} in "
                       f"{self.opts.connect_timeout_s:g} s")
            self.exit_status = EXIT_LINK
            self._done.set()
            return
        mode_name = v.status.mode.name if v.status.mode else hex(v.status.custom_mode)
        if _flown_by_another(v.status.armed, v.status.mode):
            # armed in OFFBOARD: another offboard controller (a second companion) flies it; the
            # companion sends nothing (no streams, no setpoints, no commands) to it. Armed in
            # another mode (a pilot hovering it in POSITION, tpf-sim --start hover) is a
            # hand-over: the companion takes it into OFFBOARD as from the ground
            self.failsafe_reason = (f"vehicle {self.opts.target_system} is already armed (mode "
                                    f"{mode_name}): another offboard controller has it; not "
                                    "taking over")
            self.event("refused", self.failsafe_reason)
            self.exit_status = EXIT_REFUSED
            self._done.set()
            return
        self._enter(Phase.ESTIMATE, f"vehicle {self.opts.target_system} heard (mode {mode_name})")

        def ready() -> bool:
            e = self.last_estimate
            return e is not None and e.converged and self._heard_payload

        # the stream requests first, outside the timeout: on a lossy link their retries alone
        # can take longer than it (20 % loss: tens of seconds); the link watchdog covers them
        for mid, hz in STREAMS_HZ.items():
            try:
                await v.request_interval(mid, hz)
            except CommandFailed as exc:
                self.event("warning", f"stream {mid} at {hz:g} Hz: {exc}")
        self._streams_requested = True
        try:
            async with asyncio.timeout(self.opts.estimate_timeout_s):
                await self._wait_until(ready)
        except TimeoutError:
            # e.g. another sender's HEARTBEAT took the vehicle's pin first, so the vehicle's own
            # telemetry is dropped: without this the run would wait here for ever
            self.event("link", self._estimate_missing())
            self.failsafe_reason = "no converged estimate"
            self.exit_status = EXIT_LINK
            self._done.set()
            return
        assert self.last_estimate is not None
        x = self.last_estimate.x
        self._airborne_handover = self._in_air()
        if self._airborne_handover:
            self.position.reset()
            self.position.hold(x[S.QUAD_POS], x[S.YAW])
        self._enter(Phase.ARM, f"estimate converged: payload at ({x[0]:.2f}, {x[1]:.2f}, "
                    f"{x[2]:.2f}) m; streaming "
                    f"{'a hold where the vehicle is' if self._airborne_handover else 'setpoints'}")
        t0 = self.t_s
        await self._wait_until(lambda: self.t_s - t0 >= 0.5)  # PX4 wants setpoints streaming
        try:
            # on a lossy link the ACK can be lost although the command took effect (a retry
            # then costs the command timeout, and five lost round trips fail the flight): a
            # HEARTBEAT showing the effect answers the command as well (as for LAND)
            await v.arm(True, seen=lambda: v.status.armed)
            self._enter(Phase.OFFBOARD, "armed; requesting OFFBOARD")
            self.position.reset()
            q = self.last_estimate.x if self.last_estimate is not None else x
            self.position.hold(q[S.QUAD_POS], q[S.YAW])
            await v.set_mode(FlightMode.OFFBOARD,
                             seen=lambda: v.status.mode is FlightMode.OFFBOARD)
            t1, beats = self.t_s, v.status.heartbeats

            def answered() -> bool:
                waited_s = self.t_s - t1
                heard = v.status.heartbeats > beats
                return (v.status.mode is FlightMode.OFFBOARD
                        or (heard and waited_s > OFFBOARD_CONFIRM_S)
                        or waited_s > OFFBOARD_CONFIRM_NO_HEARTBEAT_S)

            await self._wait_until(answered)
            if v.status.mode is not FlightMode.OFFBOARD:
                if v.status.heartbeats > beats:
                    raise CommandFailed("OFFBOARD acknowledged but not in HEARTBEAT after "
                                        f"{OFFBOARD_CONFIRM_S:g} s")
                raise CommandFailed("OFFBOARD acknowledged but no HEARTBEAT heard in the "
                                    f"{OFFBOARD_CONFIRM_NO_HEARTBEAT_S:g} s after")
        except CommandFailed as exc:
            self.event("error", str(exc))
            with contextlib.suppress(CommandFailed):
                await v.arm(False)
            self.exit_status = EXIT_FAILSAFE
            self.failsafe_reason = str(exc)
            self._done.set()
            return
        self._enter(Phase.TAKEOFF, "OFFBOARD confirmed from HEARTBEAT; taking off")

    def _estimate_missing(self) -> str:
        """One line: what kept the estimate from converging at start-up."""
        e = self.last_estimate
        if not self._heard_payload:
            what = f"nothing from the payload's system {self.opts.payload_system}"
        elif e is None:
            what = "no vehicle attitude or pose sample"
        else:
            what = "the estimate has not converged"
        return (f"no converged estimate {self.opts.estimate_timeout_s:g} s after vehicle "
                f"{self.opts.target_system} was heard ({what}; the pinned addresses are in the "
                "'link:' lines above); nothing was armed and no setpoint was sent")

    async def _land(self) -> None:
        v = self.vehicle
        try:
            # on a lossy link the ACK can be lost while the vehicle lands and disarms (a SITL
            # plant then exits before the retry: "link lost" after a good landing), so a
            # HEARTBEAT in LAND, or disarmed, answers the command as well
            await v.set_mode(FlightMode.LAND,
                             seen=lambda: v.status.mode is FlightMode.LAND or not v.status.armed)
        except CommandFailed as exc:
            self.fail(f"LAND refused: {exc}")
            return
        t0 = self.t_s
        await self._wait_until(lambda: not v.status.armed or self.t_s - t0 > 60.0)
        if v.status.armed:
            self.event("warning", "not disarmed 60 s after LAND; sending disarm")
            with contextlib.suppress(CommandFailed):
                await v.arm(False)
        self._enter(Phase.DONE, "landed and disarmed")
        self.exit_status = EXIT_OK
        self._done.set()

    def _stale_tick(self, t_s: float) -> bool:
        """A lockstep marker no later than the last step, in flight: a duplicated or reordered
        datagram (stepping on it would run the controller's integrators twice). Before take-off
        the plant repeats its marker while its clock stands still, and a jump back of more than
        STALE_TICK_WINDOW_S is a restarted plant: those are stepped on."""
        airborne = self.phase in (Phase.TAKEOFF, Phase.LIFT, Phase.DAMP, Phase.FOLLOW,
                                  Phase.LOWER)
        return airborne and self.steps > 0 and self.t_s - STALE_TICK_WINDOW_S < t_s <= self.t_s

    def _lockstep_tick(self) -> None:
        """Step on the pending lockstep marker (unless it is stale)."""
        if self._pending_tick is None:
            return
        t, self._pending_tick = self._pending_tick, None
        if self._stale_tick(t):
            self.ticks_ignored += 1
            return
        try:
            self.step(t)
        except Exception as exc:
            # as when the clock task dies: no more steps, the failsafe (HOLD/LAND) is commanded
            self._direct_ticks = False
            self.fail(f"internal error in the control step: {exc!r}")

    async def _clock(self) -> None:
        if self.opts.lockstep:
            self._direct_ticks = True
            self._lockstep_tick()  # a marker that came before the clock started
            return
        else:
            next_t = time.monotonic()
            while True:
                next_t += self.dt_s
                delay = next_t - time.monotonic()
                if delay > 0:
                    await asyncio.sleep(delay)
                else:
                    next_t = time.monotonic()  # overrun: do not try to catch up
                    # ... and let the other tasks run: steps that keep overrunning (a loaded
                    # machine; a stale estimate predicted ever further) starved the failsafe's
                    # LAND retries, and the companion spun on after the vehicle had gone
                    await asyncio.sleep(0)
                if math.isfinite(self._last_sample_t_s):
                    self.step(self.vehicle_time_s())

    async def _timesync(self) -> None:
        """Real time: TIMESYNC requests (tc1 = 0, ts1 = our monotonic clock [ns]); the answers
        feed :attr:`link_clock` (:meth:`_on_telemetry`)."""
        while True:
            ns = time.monotonic_ns()
            self._timesync_sent[ns] = ns * 1e-9
            if len(self._timesync_sent) > MAX_PENDING_TIMESYNC:
                del self._timesync_sent[next(iter(self._timesync_sent))]
            self.vehicle.send_timesync(ns)
            await asyncio.sleep(1.0 / TIMESYNC_HZ)

    async def _heartbeats(self) -> None:
        while True:
            self.vehicle.send_heartbeat()
            if self._eval_state is not None:
                self.vehicle.send_eval_marker(self._eval_t_s, self._eval_state)
            if (self.phase not in (Phase.CONNECT, Phase.DONE, Phase.FAILSAFE)
                    and self.vehicle.status.heard
                    and time.monotonic() - max(self.vehicle.status.last_heartbeat_wall_s,
                                               self._vehicle_heard_wall_s)
                    > self.opts.link_timeout_s):
                # any message of the vehicle proves the link (in lockstep, HEARTBEATs come at
                # 1 Hz of plant time, which a slow or lossy link stretches in wall time)
                action = ("the vehicle's offboard-loss failsafe takes over"
                          if self.phase not in (Phase.ESTIMATE, Phase.ARM)
                          else "nothing was armed")
                self.event("link", f"nothing from the vehicle for {self.opts.link_timeout_s:g} "
                           f"s: link lost; {action}")
                self.failsafe_reason = "link lost"
                self.exit_status = EXIT_LINK
                self._done.set()
            await asyncio.sleep(1.0)

    async def _status_line(self) -> None:
        while True:
            await asyncio.sleep(1.0)
            est = self.last_estimate
            if est is None:
                continue
            d = self.distance(est.x[S.LOAD_POS])
            (compute_p50_ms,) = _percentiles_ms(self.timing.compute, 50)
            print(f"[{self.t_s:8.2f} s] {self.phase.value:8s} cross-track {d * 100:6.2f} cm  "
                  f"payload speed {np.linalg.norm(est.x[S.LOAD_VEL]):5.2f} m/s  "
                  f"step p50 {compute_p50_ms:.2f} ms"
                  + ("" if est.converged else "  (estimate not converged)"),
                  file=sys.stderr, flush=True)

    def interrupt(self, signame: str) -> None:
        """Take the defined safe action for a signal.

        Before take-off: disarm and exit; airborne: the mission's failsafe action (HOLD or LAND),
        then exit with EXIT_INTERRUPTED.

        Parameters
        ----------
        signame : str
            The signal's name (``SIGINT``, ``SIGTERM``), for the log.
        """
        if self.phase in (Phase.CONNECT, Phase.ESTIMATE, Phase.ARM):
            self.event("interrupt", f"{signame} before take-off: disarming and exiting")
            self.failsafe_reason = f"interrupted by {signame}"
            self.exit_status = EXIT_INTERRUPTED
            self._spawn(self._disarm_and_exit())
            return
        self.failsafe_reason = f"interrupted by {signame}"
        action = self.flight.failsafe_action
        self._enter(Phase.FAILSAFE, f"{signame}: commanding {action.upper()}")
        self._spawn(self._failsafe_action(action, EXIT_INTERRUPTED))

    async def _disarm_and_exit(self) -> None:
        with contextlib.suppress(CommandFailed):
            if self.vehicle.status.armed:
                await self.vehicle.arm(False)
        self._done.set()

    def prepare(self) -> None:
        """Compile (or load from the cache) every compiled kernel the flight will call, so that
        none stalls a control step the first time it is needed (the estimator's slack step at
        take-off, the figures at the start of path following). Blocking: run off the loop."""
        self.estimator.prepare()
        self.metrics.prepare()  # its path distance too
        self._along_of.prepare()
        if self.predictor is not None:
            self.predictor.prepare()
        if isinstance(self.controller, TransverseController):
            # the recovery's planner: its solver built now; in real time it plans on a thread
            # (a plan's tens of milliseconds would stall the loop; in lockstep the plant waits)
            rec = self.controller.recovery_law
            if self.opts.lockstep or rec.cfg.planner_realtime:
                rec.prepare()
                rec.plan_in_background(not self.opts.lockstep)
            else:
                rec.drop_planner()

    async def run(self) -> int:
        """Fly the mission: connect, estimate, arm, offboard, the phases, then stop.

        SIGINT and SIGTERM go to :meth:`interrupt`; every exit path takes a defined safe action.

        Returns
        -------
        int
            The exit status (0: mission complete; the ``EXIT_*`` codes otherwise).
        """
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            with contextlib.suppress(NotImplementedError, RuntimeError):
                loop.add_signal_handler(sig, self.interrupt, sig.name)
        try:
            # before the clock starts (a cold cache runs the C compiler for seconds): Ctrl-C
            # during it ends the run through interrupt(), like any moment before take-off
            self._prepared = False
            await asyncio.to_thread(self.prepare)
            self._prepared = True
            self._flush_samples()
            self._tick_rx_ns = 0  # a marker that came while preparing is no latency sample
            self.event("start", f"mission {self.mission.name}, {self.opts.mode} mode, "
                       f"{'lockstep' if self.opts.lockstep else 'real time'}")
            runners = [self._clock(), self._heartbeats(), self._startup()]
            if not self.opts.lockstep:
                runners.append(self._timesync())
            if self.opts.status_line:
                runners.append(self._status_line())
            for coro in runners:
                self._spawn(coro)
            await self._done.wait()
            # keep streaming a little so the last mode change is seen by the autopilot
            await asyncio.sleep(0.2)
        finally:
            for t in list(self._tasks):
                t.cancel()
            for t in list(self._tasks):
                with contextlib.suppress(asyncio.CancelledError):
                    await t
            for sig in (signal.SIGINT, signal.SIGTERM):
                with contextlib.suppress(NotImplementedError, RuntimeError):
                    loop.remove_signal_handler(sig)
            if isinstance(self.controller, TransverseController):
                self.controller.recovery_law.close()
        status = self.exit_status if self.exit_status is not None else EXIT_FAILSAFE
        self.event("exit", f"status {status}" + (f": {self.failsafe_reason}"
                                                 if self.failsafe_reason else ""))
        return status

    def leave_lockstep(self) -> None:
        """After :meth:`run` (lockstep only): stop stepping on the plant's markers and send the
        lockstep release, so that a SITL plant runs on by its own clock at once (a LAND
        commanded by a failsafe then lands without waiting out the plant's lockstep timeout).
        A companion that never sent a setpoint never drove the plant's clock and sends none:
        another companion may be flying on that plant (one that refused to take over released
        the first one's lockstep, and on a loaded machine that flight failed safe)."""
        if not self.opts.lockstep:
            return
        self._direct_ticks = False
        self._pending_tick = None
        if self.vehicle.stats.setpoints_sent > 0:
            self.vehicle.send_lockstep_release(self.t_s)

    def counters(self) -> dict[str, int]:
        """Counters for the status message: rejections, saturation, link, estimator.

        Returns
        -------
        dict of str to int
            Steps, saturations, setpoints sent, link and estimator counters.
        """
        out: dict[str, int] = {"steps": self.steps,
                               "saturated_thrust": self.controller.counters.thrust,
                               "saturated_torque": self.controller.counters.torque,
                               "setpoints_sent": self.vehicle.stats.setpoints_sent,
                               "other_system": self.vehicle.stats.other_system}
        out.update({f"link_{k}": v for k, v in self.vehicle.link.counters.as_dict().items()})
        out.update({f"estimator_{k}": int(v) for k, v in
                    dataclasses.asdict(self.estimator.counters).items()})
        out["adapter_rejected"] = sum(self.adapter.counters.rejected.values())
        return out

    def summary(self) -> dict[str, Any]:
        """The flight's summary (printed and written by ``tpf-offboard fly``).

        Returns
        -------
        dict
            The flight metrics (errors [m], speeds [m/s], ...) of the estimate, mission, mode,
            controller, final phase, failsafe reason, exit status, counters and loop timing [ms].
        """
        s: dict[str, Any] = dict(self.metrics.summary() if self.metrics.t else
                                 {"converged": False})
        s.update(
            mission=self.mission.name,
            source="estimate",
            mode=self.opts.mode,
            controller=self.controller_kind,
            phase=self.phase.value,
            failsafe=self.failsafe_reason,
            exit_status=self.exit_status,
            steps=self.steps,
            ticks_ignored=self.ticks_ignored,
            samples_before_streams=self.samples_before_streams,
            estimator=dataclasses.asdict(self.estimator.counters),
            link=self.vehicle.link.counters.as_dict(),
            adapter_rejected=dict(self.adapter.counters.rejected),
            saturation={"thrust": self.controller.counters.thrust,
                        "torque": self.controller.counters.torque},
            loop=self.timing.summary(),
            transitions=self.transitions,
            # the newest events (phases, warnings, failsafe acknowledgements), structured
            events=[{"t_s": e.t_s, "kind": e.kind, "text": e.text}
                    for e in self.events[-MAX_SUMMARY_EVENTS:]],
            link_clock={"synced": self.link_clock.synced, "compensating": self.compensating,
                        "one_way_delay_ms": self.link_clock.one_way_delay_s() * 1e3,
                        **self.link_clock.rtt_stats_ms()},
        )
        if isinstance(self.controller, TransverseController):
            rec = self.controller.recovery_law
            if rec.plans:
                # the recovery's planner: how many plans, and how long they took [ms]
                s["planner"] = {"plans": rec.plans, "not_flown": rec.plans_not_flown,
                                **solve_figures_ms(rec.plan_solve_s)}
        return s


def _flown_by_another(armed: bool, mode: FlightMode | None) -> bool:
    """An armed vehicle in OFFBOARD at connect is another offboard controller's."""
    return armed and mode is FlightMode.OFFBOARD


def _clamp_finite(v: float, lo: float, hi: float) -> float:
    """``v`` clamped to [lo, hi], NaN as 0 and +-inf as the bounds (what np.nan_to_num and
    np.clip give, on a float)."""
    if v != v:  # NaN
        v = 0.0
    return min(max(v, lo), hi)
