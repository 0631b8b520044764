"""The PX4-like vehicle: the plant (physics), its rate loop and fallback position controller, the
autopilot's state machine, the MAVLink protocol it answers, and its telemetry streams.

No I/O: :meth:`SimVehicle.handle` takes decoded messages, :meth:`SimVehicle.advance` runs the
physics, :meth:`SimVehicle.pop_due` gives the messages whose (plant-time) release has come. The
asyncio runner (:mod:`tpf_sim.runner`) moves them over a link.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Final, Literal

import casadi as ca
import numpy as np

from tpf_offboard.control.position import PositionController
from tpf_offboard.core import state as S
from tpf_offboard.core.compiled import CompiledFunction, try_compile
from tpf_offboard.core.params import VehicleParams
from tpf_offboard.dynamics.disturbance import Disturbances, Push, WindConfig, drag_function
from tpf_offboard.dynamics.plant import (
    N_ACTUATION_PARAMETERS,
    PAPER_PARAMETERS,
    CablePlant,
    PlantModel,
    paper_parameters,
    paper_step_function,
)
from tpf_offboard.mavlink.px4 import EVAL_MARKER, LOCKSTEP_RELEASE
from tpf_offboard.mavlink.transport import mavlink2 as M

from .autopilot import Autopilot, Decision
from .gcs import STATUSTEXT_ID_MAX, data_stream_messages, ftp_reply, statustext_chunks
from .parameters import ParamError, ParameterSet, decode_value, encode_value
from .px4 import CAPABILITIES, FLIGHT_SW_VERSION, FlightMode, base_mode
from .rate_control import RateGains, RatePid, rate_pid_function
from .setpoints import (
    Setpoint,
    SetpointRejected,
    decode_actuator_target,
    decode_attitude_target,
)
from .streams import (
    DEFAULT_RATES_HZ,
    PAYLOAD_RATES_HZ,
    LinkQuality,
    Outbox,
    Outgoing,
    StreamScheduler,
)
from .telemetry import MOCAP_COMPONENT, SensorNoise, TelemetryBuilder, VehicleStatus
from .truth import TruthSample, TruthSink

StartKind = Literal["ground", "hover"]
#: MAV_CMD_COMPONENT_ARM_DISARM param2 that forces arming/disarming (PX4)
FORCE_MAGIC: Final = 21196
#: MAV_CMD_COMPONENT_ARM_DISARM param1: disarm, arm
DISARM_PARAM: Final = 0.0
ARM_PARAM: Final = 1.0
#: PX4 casts MAV_CMD_DO_SET_MODE's main/sub mode params to uint8
UINT8_MASK: Final = 0xFF
#: the fallback position loop runs every this many physics steps (250 Hz at 1 kHz)
POSITION_LOOP_DIVIDER: Final = 4
#: tolerance of "the control rate divides the physics rate" (a ratio of floats)
RATE_RATIO_TOLERANCE: Final = 1e-9
US_PER_S: Final = 1_000_000
US_PER_MS: Final = 1000
NS_PER_US: Final = 1000
#: offsets of the run's seed for the plant's independent random streams (gusts, sensor noise,
#: telemetry dropout, the keepalive snapshots' noise)
SEED_DISTURBANCES: Final = 1
SEED_TELEMETRY: Final = 2
SEED_OUTBOX: Final = 3
SEED_KEEPALIVE: Final = 4
#: the snapshot's generator key of the payload's messages (message ids are below 2**24)
SNAPSHOT_PAYLOAD_KEY: Final = 1 << 24
#: release time [us] that frees every queued message (a clock standing still)
STANDING_RELEASE_US: Final = 1 << 62
# EVAL_MARKER (tpf_offboard.mavlink.px4) marks the evaluation window of the truth summary: a
# client's path-following segment; without it, all of OFFBOARD counts
#: the marker's stamp is whole milliseconds: samples up to this after it belong to the window
EVAL_STAMP_TOL_S = 0.0005
#: a first open marker heard later than this after its stamp came late (its three copies lost,
#: a heartbeat's repeat brought it, up to 1 s on): the samples from its stamp on are kept instead
#: of reset. Above any latency flown (a stamp is the companion's telemetry time, older than the
#: plant's by the downlink's delay: in time, the samples before the open are dropped as before) [s]
EVAL_LATE_OPEN_S = 0.25
ID = M  # message ids read as ID.MAVLINK_MSG_ID_...


@dataclass(frozen=True)
class VehicleConfig:
    """Everything about the simulated vehicle that is not its physical parameters."""

    plant: PlantModel = "rigid"
    physics_rate_hz: float = 1000.0
    control_rate_hz: float = 200.0
    start: StartKind = "ground"
    ground_z_m: float = 0.0
    motor_time_constant_s: float = 0.015
    saturate: bool = True
    rate_gains: RateGains = field(default_factory=RateGains)
    noise: SensorNoise = field(default_factory=SensorNoise)
    autopilot_link: LinkQuality = field(default_factory=LinkQuality)
    mocap_link: LinkQuality = field(default_factory=lambda: LinkQuality(latency_s=0.005))
    rates_hz: dict[int, float] = field(default_factory=dict)  # overrides of DEFAULT_RATES_HZ
    mocap_rate_hz: float | None = None  # both mocap streams
    system_id: int = 1
    component_id: int = 1
    payload_system_id: int = 2
    wind: WindConfig = field(default_factory=WindConfig)
    pushes: tuple[Push, ...] = ()
    param_overrides: dict[str, float] = field(default_factory=dict)
    seed: int = 0
    #: fault of the payload's mocap stream from a plant time on: ("lost", T) the stream stops,
    #: ("frozen", T) it repeats its last fix before T verbatim (same timestamp), as a tracker
    #: that has lost the marker and resends its last frame
    payload_fault: tuple[Literal["lost", "frozen"], float] | None = None


@dataclass
class VehicleCounters:
    """What came in, and what was refused or ignored."""

    received: Counter[str] = field(default_factory=Counter)
    setpoints_accepted: int = 0
    setpoints_rejected: Counter[str] = field(default_factory=Counter)
    #: lockstep: accepted setpoints that answered an earlier period (:meth:`SimVehicle.handle`)
    setpoints_late: int = 0
    other_target: int = 0
    unhandled: Counter[str] = field(default_factory=Counter)
    commands: Counter[str] = field(default_factory=Counter)
    param_errors: int = 0
    #: MAVLink FTP requests refused (the plant has no file system)
    ftp_naks: int = 0
    last_rejection: str = ""

    def as_dict(self) -> dict[str, object]:
        """The counters as plain values (the plant's summary)."""
        return {
            "received": dict(self.received),
            "setpoints_accepted": self.setpoints_accepted,
            "setpoints_rejected": dict(self.setpoints_rejected),
            "setpoints_late": self.setpoints_late,
            "other_target": self.other_target,
            "unhandled": dict(self.unhandled),
            "commands": dict(self.commands),
            "param_errors": self.param_errors,
            "ftp_naks": self.ftp_naks,
        }


FusedKind = Literal["taut", "paper", "pieces"]


@dataclass
class _Kernel:
    """One fused Function, compiled at its first use, and where its outputs lie."""

    function: ca.Function
    outputs: dict[str, slice]
    what: str
    #: length of the inputs that change every step; the constants (gains, limits, drag and
    #: model parameters) follow them in the packed input
    n_varying: int
    compiled: CompiledFunction | None = None
    unavailable: bool = False
    #: the rate loop's parameter list the constants were written with (a new list on new gains)
    written_with: list[float] | None = None

    def get(self) -> CompiledFunction | None:
        if self.compiled is None and not self.unavailable:
            self.compiled = try_compile(self.function, self.what)
            self.unavailable = self.compiled is None
        return self.compiled


class FusedStep:
    """One physics step under the rate loop as one compiled call: rate loop, actuation, drag
    and pushes, and (where the plant's mode allows) the RK4 step.

    The step's Python parts (a few numpy calls each) cost several times its arithmetic, so the
    pieces run in one call. The pieces are the very Functions the step by step path evaluates
    (:func:`~tpf_sim.rate_control.rate_pid_function`,
    :func:`~tpf_offboard.dynamics.plant.actuation_function`,
    :func:`~tpf_offboard.dynamics.disturbance.drag_function`), composed symbolically, so the
    results are that path's. Three kernels:

    * ``taut`` (rigid cable, taut, payload airborne: most of a flight): the pieces and
      :attr:`CablePlant.taut_step_function` (RK4 and cable projection);
    * ``paper`` (the paper plant, whose spring has one mode): the pieces and its RK4 step;
    * ``pieces`` (the rigid cable's other modes: slack, payload on the floor): the pieces
      alone; the plant then picks and evaluates its step.

    The plant's hybrid logic (slack, floor, counters) runs on the result in
    :meth:`CablePlant.step_evaluated`. Each kernel is compiled at its first use; without a C
    compiler every step takes the step by step path.

    Parameters
    ----------
    plant : CablePlant
        The plant (its Functions and state).
    pid : RatePid
        The rate loop (its gains and memory).
    disturbances : Disturbances
        Wind, gusts and pushes (their drag Function and state).
    """

    def __init__(self, plant: CablePlant, pid: RatePid, disturbances: Disturbances) -> None:
        self._plant = plant
        self._pid = pid
        self._disturbances = disturbances
        self._paper_parameters = paper_parameters(plant.params).tolist()
        self._kernels: dict[FusedKind, _Kernel] = {}
        kinds: tuple[FusedKind, ...] = (("paper",) if plant.model == "paper"
                                        else ("taut", "pieces"))
        for kind in kinds:
            self._kernels[kind] = self._build(kind)

    def _build(self, kind: FusedKind) -> _Kernel:
        plant = self._plant
        varying = {"x": S.N_PLANT, "rate_sp": 3, "thrust": 1, "freeze": 1,
                   "pid_state": RatePid.N_STATE, "applied": S.N_INPUT, "wind": 3,
                   "push_load": 3, "push_quad": 3}
        sizes = {**varying, "pid_params": RatePid.N_PARAMETERS,
                 "actuation": N_ACTUATION_PARAMETERS, "drag": 2}
        if kind == "paper":
            sizes["paper_params"] = len(PAPER_PARAMETERS)
        z = ca.SX.sym("z", sum(sizes.values()))
        parts: dict[str, ca.SX] = {}
        k = 0
        for name, n in sizes.items():
            parts[name] = z[k:k + n]
            k += n
        x = parts["x"]
        torque, integral = rate_pid_function()(parts["rate_sp"], x[S.RATE], parts["freeze"],
                                               parts["pid_params"], parts["pid_state"])
        ua, saturated = plant.actuation_expression(ca.vertcat(torque, parts["thrust"]),
                                                   parts["applied"], parts["actuation"])
        fl, fq = drag_function(self._disturbances.has_drag)(
            x[S.LOAD_VEL], x[S.QUAD_VEL], parts["wind"], parts["push_load"],
            parts["push_quad"], parts["drag"])
        outputs = {"applied": ua, "integral": integral, "saturated": saturated, "f_load": fl,
                   "f_quad": fq}
        if kind == "taut":
            outputs["x"], outputs["tension"] = plant.taut_step_function(x, ua, fl, fq)
        elif kind == "paper":
            outputs["x"] = paper_step_function(plant.dt_s)(x, ua, fl, fq, parts["paper_params"])
        slices: dict[str, slice] = {}
        k = 0
        for name, e in outputs.items():
            slices[name] = slice(k, k + e.numel())
            k += e.numel()
        # one packed input and one packed output: a single buffer copy each way per step
        fn = ca.Function(f"fused_{kind}_step", [z], [ca.vertcat(*outputs.values())],
                         {"cse": True})
        return _Kernel(fn, slices, f"plant fused {kind} step (steps go one by one)",
                       sum(varying.values()))

    @classmethod
    def build(cls, plant: CablePlant, pid: RatePid,
              disturbances: Disturbances) -> FusedStep | None:
        """The fused step of a plant integrated in compiled C, else None.

        Parameters
        ----------
        plant : CablePlant
            The plant.
        pid : RatePid
            The rate loop.
        disturbances : Disturbances
            The disturbance forces.

        Returns
        -------
        FusedStep or None
            The fused step.
        """
        if not plant.compiled:
            return None
        return cls(plant, pid, disturbances)

    def step(self, rate_sp_flu_rad_s: Any, thrust_n: float) -> bool:
        """One plant step under the rate loop's demand (rate setpoint FLU [rad/s], thrust
        [N]); False, with nothing changed, where no compiled kernel is available (then the
        caller takes the step by step path).

        Parameters
        ----------
        rate_sp_flu_rad_s : array_like, shape (3,)
            The rate setpoint [rad/s], body FLU.
        thrust_n : float
            The thrust demand [N].

        Returns
        -------
        bool
            True if the step was taken.
        """
        plant = self._plant
        kind: FusedKind = ("paper" if plant.model == "paper"
                           else "taut" if plant.taut_free() else "pieces")
        kernel = self._kernels[kind]
        cf = kernel.get()
        if cf is None:
            return False
        dist = self._disturbances
        pid = self._pid
        buf, n = cf.inputs[0], kernel.n_varying
        gains = pid.parameters()
        if kernel.written_with is not gains:  # the constants: once, and after new gains
            buf[n:] = [*gains, *plant.actuation_parameters(), *dist.drag_coefficients(),
                       *(self._paper_parameters if kind == "paper" else ())]
            kernel.written_with = gains
        wind, push_load, push_quad = dist.wind_and_pushes(plant.t_s)
        x = plant.state.tolist()
        buf[:n] = [*x, *rate_sp_flu_rad_s, thrust_n, float(plant.quad_grounded), *pid.state(),
                   *plant.applied_input.tolist(), *wind, *push_load, *push_quad]
        cf.call()
        out, o = cf.outputs[0], kernel.outputs
        i = out[o["integral"]].tolist()
        rate = x[S.RATE]
        pid.set_state((i[0], i[1], i[2]), (rate[0], rate[1], rate[2]))
        evaluated = None
        if kind != "pieces":
            tension = float(out[o["tension"]][0]) if kind == "taut" else 0.0
            evaluated = (out[o["x"]].copy(), tension)
        # copies: the output buffer is overwritten by the next call
        plant.step_evaluated(out[o["applied"]].copy(), bool(out[o["saturated"]][0]),
                             out[o["f_load"]].copy(), out[o["f_quad"]].copy(), evaluated)
        return True


def _ignore(msg: Any) -> bool:
    return False


def _attitude_target_stamp_us(msg: Any) -> int:
    return int(msg.time_boot_ms) * US_PER_MS


def _actuator_target_stamp_us(msg: Any) -> int:
    return int(msg.time_usec)


#: setpoint message id -> (its time stamp [us], its decoder)
_SETPOINT_DECODERS: Final[dict[int, tuple[Callable[[Any], int], Callable[..., Setpoint]]]] = {
    ID.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET: (_attitude_target_stamp_us, decode_attitude_target),
    ID.MAVLINK_MSG_ID_SET_ACTUATOR_CONTROL_TARGET: (_actuator_target_stamp_us,
                                                     decode_actuator_target),
}


class SimVehicle:
    """One vehicle + payload, stepped on the plant clock (``t_us``, integer microseconds).

    Parameters
    ----------
    cfg : VehicleConfig
        Plant model, rates [Hz], noise, link quality, disturbances, MAVLink ids.
    params : VehicleParams
        The true vehicle.
    x0 : numpy.ndarray, shape (18,)
        The initial state (world ENU z-up, body FLU).
    truth_sinks : tuple of TruthSink
        Where each control period's truth goes.
    metrics : FlightMetrics, optional
        The truth's path-following metrics (in OFFBOARD).

    Raises
    ------
    ValueError
        A control rate that does not divide the physics rate.
    """

    def __init__(
        self,
        cfg: VehicleConfig,
        params: VehicleParams,
        x0: np.ndarray,
        truth_sinks: tuple[TruthSink, ...] = (),
        metrics: Any | None = None,
    ) -> None:
        self.cfg = cfg
        self.params = params
        self.dt_us = round(US_PER_S / cfg.physics_rate_hz)
        self.dt_s = self.dt_us / US_PER_S
        steps = cfg.physics_rate_hz / cfg.control_rate_hz
        if abs(steps - round(steps)) > RATE_RATIO_TOLERANCE or round(steps) < 1:
            raise ValueError(f"control rate {cfg.control_rate_hz:g} Hz must divide the physics "
                             f"rate {cfg.physics_rate_hz:g} Hz")
        self.control_steps = round(steps)
        self.plant = CablePlant(
            params, model=cfg.plant, dt_s=self.dt_s, state=x0, ground_z_m=cfg.ground_z_m,
            motor_time_constant_s=cfg.motor_time_constant_s, saturate=cfg.saturate,
        )
        self.disturbances = Disturbances(cfg.wind, cfg.pushes, self.dt_s,
                                         cfg.seed + SEED_DISTURBANCES)
        self.param_set = ParameterSet(cfg.param_overrides)
        self.rate_pid = RatePid(self._gains_from_params(), params.max_torque_nm, self.dt_s)
        self._fused = FusedStep.build(self.plant, self.rate_pid, self.disturbances)
        self.pos_ctrl = PositionController(params)
        self._pos_every = POSITION_LOOP_DIVIDER
        self._pos_cmd = self.pos_ctrl.update(self.plant.state, self._pos_every * self.dt_s)
        self.autopilot = Autopilot(self.param_set, on_mode_change=self._mode_changed,
                                   on_status=self._statustext)
        self.counters = VehicleCounters()
        self._handlers = self._build_handlers()
        self._streamed = self._build_streams()
        #: id of the last multi-chunk STATUSTEXT (1..STATUSTEXT_ID_MAX, then round again)
        self._statustext_id = 0
        self._enc: Any = M.MAVLink(None, srcSystem=cfg.system_id, srcComponent=cfg.component_id)
        self.telemetry = TelemetryBuilder(self._enc, cfg.noise, cfg.seed + SEED_TELEMETRY)
        rates = dict(DEFAULT_RATES_HZ)
        rates.update(cfg.rates_hz)
        payload_rates = dict(PAYLOAD_RATES_HZ)
        if cfg.mocap_rate_hz is not None:
            rates[ID.MAVLINK_MSG_ID_ODOMETRY] = cfg.mocap_rate_hz
            payload_rates[ID.MAVLINK_MSG_ID_ODOMETRY] = cfg.mocap_rate_hz
        self.streams = StreamScheduler(rates)
        self.payload_streams = StreamScheduler(payload_rates)
        self.outbox = Outbox(seed=cfg.seed + SEED_OUTBOX)
        self.truth_sinks = truth_sinks
        self.metrics = metrics
        self.steps = 0
        self.tension_min_n: float | None = None
        #: None until a client has sent an EVAL_MARKER; then whether the window is open
        self.eval_window: bool | None = None
        #: (plant time [s], "OLD -> NEW") of every flight-mode change
        self.mode_log: list[tuple[float, str]] = []
        #: slack events counted while the evaluation window was open (the plant's counter at
        #: the previous record tells which are new)
        self.slack_events_in_window = 0
        self._slack_events_seen = 0
        self.eval_windows = 0
        self.home_enu_m = np.asarray(self.plant.state[S.QUAD_POS], dtype=float).copy()
        self._frozen_fix: Any = None
        #: newest setpoint time stamp [us] (time_boot_ms or time_usec; 0 = none)
        self._last_setpoint_stamp_us = 0
        #: the clock runs in lockstep (set by :mod:`sim.runner`): a setpoint then answers the
        #: period whose marker time it carries
        self.lockstep = False
        #: the companion sent the lockstep release (it exits): the runner runs free at once
        #: (cleared by the runner)
        self.lockstep_released = False
        self._u = np.zeros(S.N_INPUT)
        self._hold_target()
        if cfg.start == "hover":
            self.autopilot.armed = True
            self.autopilot.mode = FlightMode.POSITION
            hover = np.zeros(S.N_INPUT)
            hover[S.U_THRUST] = params.hover_thrust_n
            self.plant.reset_actuators(hover)
            self._pos_cmd = self.pos_ctrl.update(self.plant.state, self._pos_every * self.dt_s)
        self._record()

    # --- clock and status ---------------------------------------------------------------

    @property
    def t_us(self) -> int:
        """Plant time [us]."""
        return self.steps * self.dt_us

    @property
    def t_s(self) -> float:
        """Plant time [s]."""
        return self.t_us / US_PER_S

    @property
    def in_air(self) -> bool:
        """Whether the vehicle is off the floor."""
        return not self.plant.quad_grounded

    def status(self) -> VehicleStatus:
        """What the HEARTBEAT and EXTENDED_SYS_STATE report now.

        Returns
        -------
        VehicleStatus
            Base and custom mode, system status, landed state.
        """
        ap = self.autopilot
        if not ap.armed:
            sys_state = M.MAV_STATE_STANDBY
        elif ap.failsafe_active:
            sys_state = M.MAV_STATE_CRITICAL
        else:
            sys_state = M.MAV_STATE_ACTIVE
        if not self.in_air:
            landed = M.MAV_LANDED_STATE_ON_GROUND
        elif ap.mode is FlightMode.LAND:
            landed = M.MAV_LANDED_STATE_LANDING
        else:
            landed = M.MAV_LANDED_STATE_IN_AIR
        return VehicleStatus(base_mode(ap.mode, ap.armed), ap.mode.custom_mode, sys_state, landed)

    def _gains_from_params(self) -> RateGains:
        p = self.param_set
        axes = ("MC_ROLLRATE_", "MC_PITCHRATE_", "MC_YAWRATE_")

        def g(suffix: str) -> tuple[float, float, float]:
            return (p[axes[0] + suffix], p[axes[1] + suffix], p[axes[2] + suffix])

        return RateGains(p=g("P"), i=g("I"), d=g("D"), ff=g("FF"),
                         int_limit=self.cfg.rate_gains.int_limit)

    # --- outgoing -----------------------------------------------------------------------

    def _emit(self, msg: Any, mocap: bool = False, system: int | None = None,
              component: int | None = None) -> None:
        quality = self.cfg.mocap_link if mocap else self.cfg.autopilot_link
        out = Outgoing(msg, self.cfg.system_id if system is None else system,
                       self.cfg.component_id if component is None else component)
        self.outbox.put(out, self.t_us, quality)

    def _reply(self, msg: Any) -> None:
        """Answers to requests: not subject to dropout, released at once."""
        self.outbox.put(Outgoing(msg, self.cfg.system_id, self.cfg.component_id), self.t_us,
                        LinkQuality(latency_s=self.cfg.autopilot_link.latency_s))

    def _statustext(self, severity: int, text: str) -> None:
        """STATUSTEXT, whole: a text longer than one message goes in MAVLink 2 chunks (one
        ``id``, ``chunk_seq`` 0, 1, ...) that ground stations reassemble."""
        chunks = statustext_chunks(text, self._statustext_id % STATUSTEXT_ID_MAX + 1)
        if len(chunks) > 1:
            self._statustext_id = chunks[0].text_id
        for c in chunks:
            self._reply(self._enc.statustext_encode(severity, c.text, c.text_id, c.chunk_seq))

    def pop_due(self, *, standing: bool = False) -> list[Outgoing]:
        """The telemetry whose release time (after the link's latency) has come.

        Parameters
        ----------
        standing : bool
            The clock stands still (lockstep, before the first setpoint): everything queued
            goes now, since no latency could ever pass (a ``--latency-ms`` plant's HEARTBEAT
            and command answers never reached the companion, which waited for them).

        Returns
        -------
        list of Outgoing
            The messages, in order.
        """
        return self.outbox.pop_due(STANDING_RELEASE_US if standing else self.t_us)

    def lockstep_marker(self) -> Outgoing:
        """TIMESYNC (tc1 = 0, ts1 = plant time [ns]) closing a control period's telemetry.

        Returns
        -------
        Outgoing
            The marker, from the vehicle's system.
        """
        return Outgoing(self._enc.timesync_encode(0, self.t_us * NS_PER_US), self.cfg.system_id,
                        self.cfg.component_id)

    def _build_streams(self) -> dict[int, Callable[[], Any]]:
        """Message id -> builder of that message (the dispatch table of
        :meth:`_stream_message`): each call reads the plant's state, clock and telemetry
        builder (``self.telemetry``, swapped for keepalives) at that moment."""
        return {
            ID.MAVLINK_MSG_ID_HEARTBEAT: lambda: self.telemetry.heartbeat(self.status()),
            ID.MAVLINK_MSG_ID_SYS_STATUS: lambda: self.telemetry.sys_status(),
            ID.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
                lambda: self.telemetry.extended_sys_state(self.status()),
            ID.MAVLINK_MSG_ID_ATTITUDE:
                lambda: self.telemetry.attitude(self.t_us, self.plant.state),
            ID.MAVLINK_MSG_ID_ATTITUDE_QUATERNION:
                lambda: self.telemetry.attitude_quaternion(self.t_us, self.plant.state),
            ID.MAVLINK_MSG_ID_HIGHRES_IMU: lambda: self.telemetry.highres_imu(
                self.t_us, self.plant.state, self.plant.quad_accel_m_s2, self.params.gravity_m_s2),
            ID.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
                lambda: self.telemetry.local_position_ned(self.t_us, self.plant.state),
            ID.MAVLINK_MSG_ID_ODOMETRY:
                lambda: self.telemetry.mocap_vehicle(self.t_us, self.plant.state),
            ID.MAVLINK_MSG_ID_HOME_POSITION:
                lambda: self.telemetry.home_position(self.t_us, self.home_enu_m),
            ID.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
                lambda: self.telemetry.autopilot_version(CAPABILITIES, FLIGHT_SW_VERSION),
        }

    def _stream_message(self, mid: int) -> Any | None:
        """Message ``mid`` built now from the plant's state (None: the plant has none)."""
        build = self._streamed.get(mid)
        return None if build is None else build()

    def _snapshot_builder(self, key: int) -> TelemetryBuilder:
        """A telemetry builder whose noise depends only on the seed and ``key`` (a stream)."""
        return TelemetryBuilder(self._enc, self.cfg.noise, [self.cfg.seed + SEED_KEEPALIVE, key])

    def snapshot(self) -> None:
        """Emit one message of every enabled stream now (lockstep keepalive), outside the
        schedule, so that however many keepalives a run needs, the rest of its telemetry is the
        same. Each stream's noise comes from a generator seeded for that stream alone, so every
        snapshot of a standing clock is the same samples whichever of them the companion hears
        first and whichever streams were enabled in between: the flight does not depend on how
        long the companion took to start (a second snapshot with fresh noise did)."""
        t, x = self.t_us, self.plant.state
        main = self.telemetry
        try:
            for mid in self.streams.enabled():
                self.telemetry = self._snapshot_builder(mid)
                msg = self._stream_message(mid)
                if msg is not None:
                    mocap = mid == ID.MAVLINK_MSG_ID_ODOMETRY
                    self._emit(msg, mocap=mocap, component=MOCAP_COMPONENT if mocap else None)
            pay = self.cfg.payload_system_id
            self.telemetry = self._snapshot_builder(SNAPSHOT_PAYLOAD_KEY)
            self._emit(self.telemetry.payload_heartbeat(), True, pay, MOCAP_COMPONENT)
            fix = self._payload_fix(t, x)
            if fix is not None:
                self._emit(fix, True, pay, MOCAP_COMPONENT)
        finally:
            self.telemetry = main

    def _telemetry(self, t: int) -> None:
        """Emit the streams due at plant time ``t`` [us] (now)."""
        for mid in self.streams.due(t):
            msg = self._stream_message(mid)
            if msg is None:
                continue
            if mid == ID.MAVLINK_MSG_ID_ODOMETRY:
                self._emit(msg, mocap=True, component=MOCAP_COMPONENT)
            else:
                self._emit(msg)
        for mid in self.payload_streams.due(t):
            if mid == ID.MAVLINK_MSG_ID_HEARTBEAT:
                self._emit(self.telemetry.payload_heartbeat(), mocap=True,
                           system=self.cfg.payload_system_id, component=MOCAP_COMPONENT)
            else:
                fix = self._payload_fix(t, self.plant.state)
                if fix is not None:
                    self._emit(fix, mocap=True, system=self.cfg.payload_system_id,
                               component=MOCAP_COMPONENT)

    def _payload_fix(self, t_us: int, x: np.ndarray) -> Any:
        """The payload's mocap ODOMETRY at ``t_us``, or None (``payload_fault``)."""
        fault = self.cfg.payload_fault
        if fault is not None and t_us >= round(fault[1] * US_PER_S):
            if fault[0] == "lost":
                return None
            return self._frozen_fix
        msg = self.telemetry.mocap_payload(t_us, x)
        self._frozen_fix = msg
        return msg

    # --- physics ------------------------------------------------------------------------

    def _mode_changed(self, old: FlightMode, new: FlightMode) -> None:
        self.mode_log.append((self.t_s, f"{old.name} -> {new.name}"))
        if new is FlightMode.LAND:
            x = self.plant.state
            self.pos_ctrl.land(x[S.QUAD_POS], float(x[S.YAW]), self.param_set["MPC_LAND_SPEED"])
        elif new in (FlightMode.HOLD, FlightMode.POSITION):
            self._hold_target()

    def _hold_target(self) -> None:
        x = self.plant.state
        self.pos_ctrl.hold(x[S.QUAD_POS], float(x[S.YAW]))

    def _demand(self) -> tuple[Any, float] | None:
        """The rate loop's demand for this physics step: (rate setpoint FLU [rad/s], thrust
        [N]); None when the input is set directly (disarmed, idle on the ground, torque
        setpoints), then ``self._u`` holds it."""
        ap = self.autopilot
        u = self._u
        if not ap.armed:
            u[:] = 0.0
            self.rate_pid.reset()
            self.pos_ctrl.reset()
            return None
        sp: Setpoint | None = ap.last_setpoint if ap.mode is FlightMode.OFFBOARD else None
        if sp is not None and sp.kind == "torque":
            assert sp.torque_flu_nm is not None
            u[S.TORQUE] = sp.torque_flu_nm
            u[S.U_THRUST] = sp.thrust_n
            return None
        if sp is not None:
            assert sp.rate_sp_flu_rad_s is not None
            return sp.rate_sp_flu_rad_s, sp.thrust_n
        if self.steps % self._pos_every == 0:
            self._pos_cmd = self.pos_ctrl.update(self.plant.state, self._pos_every * self.dt_s)
        if self.plant.quad_grounded and ap.mode is not FlightMode.OFFBOARD:
            # armed on the ground outside offboard: motors idle (PX4 needs sticks to lift)
            u[:] = 0.0
            self.rate_pid.reset()
            self.pos_ctrl.reset()
            return None
        return self._pos_cmd.rate_sp_flu_rad_s, self._pos_cmd.thrust_n

    def advance(self, n_steps: int) -> None:
        """Run ``n_steps`` physics steps: control, disturbances, physics, telemetry, truth.

        Parameters
        ----------
        n_steps : int
            Physics steps (of ``dt_s``).
        """
        plant = self.plant
        forces = self.disturbances.forces
        check = self.autopilot.check
        fused = self._fused
        for _ in range(n_steps):
            demand = self._demand()
            if demand is None or fused is None or not fused.step(demand[0], demand[1]):
                u = self._control_of(demand)
                fl, fq = forces(plant.t_s, plant.state)
                plant.step(u, fl, fq)
            self.steps += 1
            t_us = self.steps * self.dt_us
            check(t_us, not plant.quad_grounded)
            self._telemetry(t_us)
            if self.steps % self.control_steps == 0:
                self._record()

    def _control_of(self, demand: tuple[Any, float] | None) -> np.ndarray:
        """Input (tau FLU [N m], thrust [N]) for this physics step: the rate loop's output for
        a demand of :meth:`_demand`, or ``self._u`` as :meth:`_demand` set it."""
        u = self._u
        if demand is not None:
            u[S.TORQUE] = self.rate_pid.update(demand[0], self.plant.state[S.RATE],
                                               freeze_integral=self.plant.quad_grounded)
            u[S.U_THRUST] = demand[1]
        return u

    def _record(self) -> None:
        p = self.plant
        ap = self.autopilot
        if self.truth_sinks:
            sample = TruthSample(self.t_s, p.state.copy(), p.applied_input.copy(), p.tension_n,
                                 p.taut, p.load_grounded, p.quad_grounded, ap.armed,
                                 ap.mode.name)
            for sink in self.truth_sinks:
                sink.write(sample)
        in_window = self.eval_window is None or self.eval_window
        new_slack = p.counters.slack_events - self._slack_events_seen
        self._slack_events_seen = p.counters.slack_events
        if in_window:
            # only while the window is open (the lowering after it closes slackens the cable)
            self.slack_events_in_window += new_slack
        if ap.armed and ap.mode is FlightMode.OFFBOARD and in_window:
            self.tension_min_n = (p.tension_n if self.tension_min_n is None
                                  else min(self.tension_min_n, p.tension_n))
            if self.metrics is not None:
                self.metrics.add(self.t_s, p.state, float(p.applied_input[S.U_THRUST]),
                                 p.applied_input[S.TORQUE], p.saturated)

    # --- incoming -----------------------------------------------------------------------

    def _for_me(self, msg: Any) -> bool:
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        if ts not in (0, self.cfg.system_id) or tc not in (0, self.cfg.component_id):
            self.counters.other_target += 1
            return False
        return True

    def handle(self, msg: Any) -> bool:
        """Process one received message; True if it was a setpoint that ends a lockstep
        period's wait (a stale one does not, nor in lockstep a late one: :meth:`_on_setpoint`).

        Dispatched on the message id through :attr:`_handlers`; each handler returns whether
        the message was a setpoint. Messages for another target are counted and dropped (a
        setpoint among them still ends a lockstep period's wait); ids without a handler are
        counted as unhandled.

        Parameters
        ----------
        msg : pymavlink message
            A message from the link.

        Returns
        -------
        bool
            True if it was a setpoint that ends a lockstep period's wait.
        """
        self.counters.received[msg.get_type()] += 1
        mid = msg.get_msgId()
        if mid == ID.MAVLINK_MSG_ID_HEARTBEAT:
            return False
        if not self._for_me(msg):
            return mid in _SETPOINT_DECODERS
        handler = self._handlers.get(mid)
        if handler is None:
            self.counters.unhandled[msg.get_type()] += 1
            return False
        return handler(msg)

    def _build_handlers(self) -> dict[int, Callable[[Any], bool]]:
        """Message id -> handler (the dispatch table of :meth:`handle`)."""
        ignore: Callable[[Any], bool] = _ignore
        return {
            ID.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET: self._on_setpoint,
            ID.MAVLINK_MSG_ID_SET_ACTUATOR_CONTROL_TARGET: self._on_setpoint,
            ID.MAVLINK_MSG_ID_COMMAND_LONG: self._on_command,
            ID.MAVLINK_MSG_ID_COMMAND_INT: self._on_command,
            ID.MAVLINK_MSG_ID_PARAM_REQUEST_LIST: self._on_param_request_list,
            ID.MAVLINK_MSG_ID_PARAM_REQUEST_READ: self._on_param_read,
            ID.MAVLINK_MSG_ID_PARAM_SET: self._on_param_set,
            ID.MAVLINK_MSG_ID_MISSION_REQUEST_LIST: self._on_mission_request_list,
            ID.MAVLINK_MSG_ID_MISSION_CLEAR_ALL: self._on_mission_clear_all,
            ID.MAVLINK_MSG_ID_PING: self._on_ping,
            ID.MAVLINK_MSG_ID_NAMED_VALUE_INT: self._on_named_value_int,
            ID.MAVLINK_MSG_ID_TIMESYNC: self._on_timesync,
            ID.MAVLINK_MSG_ID_FILE_TRANSFER_PROTOCOL: self._on_ftp,
            ID.MAVLINK_MSG_ID_REQUEST_DATA_STREAM: self._on_request_data_stream,
            # acknowledged elsewhere or of no consequence to the plant
            ID.MAVLINK_MSG_ID_MISSION_ACK: ignore,
            ID.MAVLINK_MSG_ID_SYSTEM_TIME: ignore,
        }

    def _on_setpoint(self, msg: Any) -> bool:
        # a setpoint stamped no later than the last one is a duplicated or reordered datagram:
        # ignored and counted (a zero stamp, as MAVSDK sends, is never stale); in lockstep it
        # does not count as this period's setpoint either
        stamp_us, decode = _SETPOINT_DECODERS[msg.get_msgId()]
        stamp = stamp_us(msg)
        if stamp != 0 and stamp <= self._last_setpoint_stamp_us:
            self.counters.setpoints_rejected["stale"] += 1
            return False
        if stamp != 0:
            self._last_setpoint_stamp_us = stamp
        self._setpoint(msg, decode)
        # in lockstep, one stamped more than half a period before the clock answers an earlier
        # marker: a companion that stalled (a loaded machine) answers, after the plant timed
        # out and ran on, the markers queued meanwhile. Applied above (the newest command, as
        # PX4 applies a late setpoint) and counted, but it does not end this period's wait:
        # taken as the answer, it kept the companion as many periods behind as the stall for
        # the rest of the flight, a loop delay that grew with every stall (0.3 s of it grew the
        # swing into the tilt failsafe). A zero stamp is never late
        if self.lockstep and stamp != 0 and \
                2 * (self.t_us - stamp) > self.control_steps * self.dt_us:
            self.counters.setpoints_late += 1
            return False
        return True

    def _on_command(self, msg: Any) -> bool:
        self._command(msg)
        return False

    def _on_param_request_list(self, msg: Any) -> bool:
        for i in range(len(self.param_set)):
            self._param_value(i)
        return False

    def _on_param_read(self, msg: Any) -> bool:
        self._param_read(msg)
        return False

    def _on_param_set(self, msg: Any) -> bool:
        self._param_set(msg)
        return False

    def _on_mission_request_list(self, msg: Any) -> bool:
        self._reply(self._enc.mission_count_encode(msg.get_srcSystem(), msg.get_srcComponent(),
                                                   0, msg.mission_type))
        return False

    def _on_mission_clear_all(self, msg: Any) -> bool:
        self._reply(self._enc.mission_ack_encode(msg.get_srcSystem(), msg.get_srcComponent(),
                                                 M.MAV_MISSION_ACCEPTED, msg.mission_type))
        return False

    def _on_ping(self, msg: Any) -> bool:
        if msg.target_system == 0:  # a request (an answer names its requester)
            self._reply(self._enc.ping_encode(msg.time_usec, msg.seq, msg.get_srcSystem(),
                                              msg.get_srcComponent()))
        return False

    def _on_named_value_int(self, msg: Any) -> bool:
        name = str(msg.name).rstrip("\x00")
        if name == LOCKSTEP_RELEASE and msg.value == 0 and self.lockstep:
            self.lockstep_released = True
            return False
        if name == EVAL_MARKER:
            opened = bool(msg.value)
            if opened and self.eval_window is None:
                # the first window replaces the default (all of OFFBOARD) evaluation
                self.tension_min_n = None
                self.slack_events_in_window = 0
                stamp_s = int(msg.time_boot_ms) * US_PER_MS / US_PER_S
                if self.metrics is not None and self.t_s - stamp_s > EVAL_LATE_OPEN_S:
                    # heard late: what was counted since the switch is path following
                    self.metrics.truncate_before(stamp_s - EVAL_STAMP_TOL_S)
                elif self.metrics is not None:
                    self.metrics.reset()
            if opened and not self.eval_window:
                self.eval_windows += 1
            if not opened and self.eval_window and self.metrics is not None:
                # the close stamped earlier than now came late (its copies lost on the way):
                # what was counted after the switch (the lowering) is not path following
                self.metrics.truncate_after(int(msg.time_boot_ms) * US_PER_MS / US_PER_S
                                            + EVAL_STAMP_TOL_S)
            self.eval_window = opened
        return False

    def _on_timesync(self, msg: Any) -> bool:
        if msg.tc1 == 0:  # a request: answer with the plant clock [ns]
            self._reply(self._enc.timesync_encode(self.t_us * NS_PER_US, msg.ts1))
        return False

    def _on_ftp(self, msg: Any) -> bool:
        """MAVLink FTP: the plant has no file system; every request gets its ACK or NAK at once
        (:func:`tpf_sim.gcs.ftp_reply`), so a ground station falls back instead of timing out."""
        reply = ftp_reply(msg.payload)
        if reply is not None:
            self.counters.ftp_naks += not reply.acked
            self._reply(self._enc.file_transfer_protocol_encode(
                msg.target_network, msg.get_srcSystem(), msg.get_srcComponent(), reply.payload))
        return False

    def _on_request_data_stream(self, msg: Any) -> bool:
        """REQUEST_DATA_STREAM (deprecated, still sent: MAVProxy asks for MAV_DATA_STREAM_ALL
        at 4 Hz every 15 s), mapped onto the plant's PX4 streams (:data:`tpf_sim.gcs.
        DATA_STREAM_GROUPS`): start raises the group's streams to at least the rate asked
        for, never slowing one; stop returns them to their PX4 defaults."""
        mids = data_stream_messages(int(msg.req_stream_id))
        if mids is None:
            self.counters.unhandled[f"REQUEST_DATA_STREAM {msg.req_stream_id}"] += 1
            return False
        rate_hz = int(msg.req_message_rate)
        for mid in mids:
            if mid not in self.streams:
                continue
            if not msg.start_stop:
                self.streams.restore_default(mid, self.t_us)
            elif rate_hz > 0:
                self.streams.at_least(mid, max(self.dt_us, round(US_PER_S / rate_hz)), self.t_us)
        return False

    def _setpoint(self, msg: Any, decode: Any) -> None:
        try:
            sp: Setpoint = decode(msg, self.params)
        except SetpointRejected as exc:
            self.counters.setpoints_rejected[exc.reason] += 1
            self.counters.last_rejection = str(exc)
            return
        self.counters.setpoints_accepted += 1
        self.autopilot.on_setpoint(sp, self.t_us)

    def _ack(self, msg: Any, command: int, d: Decision) -> None:
        self._reply(self._enc.command_ack_encode(command, d.result, 0, 0, msg.get_srcSystem(),
                                                 msg.get_srcComponent()))

    def _command(self, msg: Any) -> None:
        cmd = int(msg.command)
        self.counters.commands[str(cmd)] += 1
        params = [float(getattr(msg, f"param{i}")) for i in range(1, 5)]
        after: Any | None = None
        if cmd == M.MAV_CMD_COMPONENT_ARM_DISARM:
            if params[0] not in (DISARM_PARAM, ARM_PARAM):
                d = Decision(M.MAV_RESULT_DENIED, f"param1 {params[0]} is not 0 or 1")
            else:
                d = self.autopilot.request_arm(params[0] == ARM_PARAM, params[1] == FORCE_MAGIC,
                                               self.t_us, self.in_air)
        elif cmd == M.MAV_CMD_DO_SET_MODE:
            if not all(math.isfinite(v) for v in params[:3]) or (
                    int(params[0]) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED) == 0:
                d = Decision(M.MAV_RESULT_DENIED, "custom mode flag not set")
            else:
                mode = FlightMode.from_main_sub(int(params[1]) & UINT8_MASK,
                                                int(params[2]) & UINT8_MASK)
                d = self.autopilot.request_mode(mode, self.t_us, self.in_air)
        elif cmd == M.MAV_CMD_NAV_LAND:
            d = self.autopilot.request_mode(FlightMode.LAND, self.t_us, self.in_air)
        elif cmd == M.MAV_CMD_NAV_LOITER_UNLIM:
            d = self.autopilot.request_mode(FlightMode.HOLD, self.t_us, self.in_air)
        elif cmd == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            d = self._set_interval(params[0], params[1])
        elif cmd == M.MAV_CMD_REQUEST_MESSAGE:
            mid = int(params[0]) if math.isfinite(params[0]) else -1
            after = self._stream_message(mid)
            d = Decision(M.MAV_RESULT_ACCEPTED if after is not None else
                         M.MAV_RESULT_UNSUPPORTED)
        elif cmd == M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            after = self._stream_message(ID.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
            d = Decision(M.MAV_RESULT_ACCEPTED)
        elif cmd == M.MAV_CMD_GET_HOME_POSITION:
            after = self._stream_message(ID.MAVLINK_MSG_ID_HOME_POSITION)
            d = Decision(M.MAV_RESULT_ACCEPTED)
        else:
            d = Decision(M.MAV_RESULT_UNSUPPORTED, "command not supported")
        self._ack(msg, cmd, d)
        if after is not None:
            self._reply(after)

    def _set_interval(self, msg_id_f: float, interval_f: float) -> Decision:
        if not (math.isfinite(msg_id_f) and math.isfinite(interval_f)):
            return Decision(M.MAV_RESULT_DENIED, "non-finite parameter")
        mid, interval = int(msg_id_f), int(interval_f)
        if mid not in self.streams:
            return Decision(M.MAV_RESULT_UNSUPPORTED, f"message {mid} is not streamed")
        if 0 < interval < self.dt_us:
            interval = self.dt_us
        self.streams.set_interval_us(mid, interval, self.t_us)
        return Decision(M.MAV_RESULT_ACCEPTED)

    def _param_value(self, index: int) -> None:
        ps = self.param_set
        name = ps.name_at(index)
        if name is None:
            return
        spec = ps.spec(name)
        self._reply(self._enc.param_value_encode(name.encode(), encode_value(ps[name], spec.type),
                                                 spec.type, len(ps), index))

    def _param_read(self, msg: Any) -> None:
        name = msg.param_id.decode(errors="replace") if isinstance(msg.param_id, bytes) \
            else str(msg.param_id)
        ps = self.param_set
        if msg.param_index >= 0:
            self._param_value(int(msg.param_index))
        elif name in ps.names():
            self._param_value(ps.index(name))
        else:
            self.counters.param_errors += 1

    def _param_set(self, msg: Any) -> None:
        name = msg.param_id.decode(errors="replace") if isinstance(msg.param_id, bytes) \
            else str(msg.param_id)
        ps = self.param_set
        try:
            spec = ps.spec(name)
        except KeyError:
            self.counters.param_errors += 1
            return
        try:
            ps.set(name, decode_value(float(msg.param_value), spec.type))
        except ParamError as exc:
            self.counters.param_errors += 1
            self.counters.last_rejection = str(exc)
        if name.startswith("MC_") and "RATE_" in name:
            self.rate_pid.set_gains(self._gains_from_params())
        self._param_value(ps.index(name))  # PX4 answers with the (possibly unchanged) value

    # --- summary ------------------------------------------------------------------------

    def plant_summary(self) -> dict[str, object]:
        """The plant's side of the summary: tension, cable events, modes, failsafes, counters.

        Returns
        -------
        dict
            Least tension [N], slack, re-taut and lift-off events, mode changes and
            failsafes (plant time [s]), the last setpoint's time [s], steps and counters.
        """
        ap = self.autopilot
        return {
            "tension_min_n": self.tension_min_n,
            "slack_events": self.plant.counters.slack_events,
            "slack_events_in_window": self.slack_events_in_window,
            "offboard_losses": ap.offboard_losses,
            "final_mode": ap.mode.name,
            "armed_at_end": ap.armed,
            "mode_changes": [f"{t:.3f} {text}" for t, text in self.mode_log],
            "failsafe": ap.failsafe_action,
            "failsafe_events": [[t, a] for t, a in ap.failsafe_events],
            "last_setpoint_s": (None if ap.last_setpoint_us is None
                                else ap.last_setpoint_us / US_PER_S),
            "retaut_events": self.plant.counters.retaut_events,
            "liftoff_events": self.plant.counters.liftoff_events,
            "plant_time_s": self.t_s,
            "evaluation_window": "offboard" if self.eval_window is None else
            f"marked ({self.eval_windows} window(s) by {EVAL_MARKER})",
            "plant_steps": self.steps,
            "telemetry_dropped": self.outbox.dropped,
            "setpoints_accepted": self.counters.setpoints_accepted,
            "setpoints_rejected": dict(self.counters.setpoints_rejected),
        }
