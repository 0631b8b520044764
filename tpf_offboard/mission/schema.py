"""Mission files (YAML): schema, validation with file/line/key in every error, and the
:class:`Mission` the rest of the application uses.

Validation uses pydantic models with ``extra="forbid"``; errors are mapped back to the YAML node
that caused them, so a message reads ``missions/x.yaml:12: path.radius_m: must be > 0``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path as FsPath
from typing import Annotated, Any, Literal

import casadi as ca
import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from tpf_offboard.control.config import (
    ETA_ORDER,
    Compensation,
    Envelope,
    Guards,
    IntegralSchedule,
    Poles,
    Recovery,
    Reference,
    RefMode,
    Shaping,
)
from tpf_offboard.control.geometric import GeometricGains
from tpf_offboard.core import state as S
from tpf_offboard.core.expr import ExpressionError, parse_expression
from tpf_offboard.core.params import VEHICLE_FIELDS, VehicleParams, default_vehicle_dict
from tpf_offboard.dynamics.noise import Noise
from tpf_offboard.paths import geometry as P


class MissionError(ValueError):
    """A mission that cannot be used; ``str()`` names the file, line and key."""


PosFloat = Annotated[float, Field(gt=0, allow_inf_nan=False)]
Finite = Annotated[float, Field(allow_inf_nan=False)]
Vec3 = tuple[Finite, Finite, Finite]
Vec2 = tuple[Finite, Finite]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class VehicleSpec(_Strict):
    """``vehicle``: overrides of the bundled vehicle parameters (SI units, all > 0)."""

    quad_mass_kg: PosFloat | None = None
    payload_mass_kg: PosFloat | None = None
    inertia_kg_m2: tuple[PosFloat, PosFloat, PosFloat] | None = None
    cable_length_m: PosFloat | None = None
    gravity_m_s2: PosFloat | None = None
    max_thrust_n: PosFloat | None = None
    max_torque_nm: PosFloat | None = None


class LinePath(_Strict):
    """``path`` of type ``line``: from ``start_m`` [m, world ENU] along ``direction``
    (non-zero) for ``length_m``."""

    type: Literal["line"]
    start_m: Vec3 = (0.0, 0.0, 1.0)
    direction: Vec3 = (1.0, 0.0, 0.0)
    length_m: PosFloat = 10.0

    @field_validator("direction")
    @classmethod
    def _nonzero(cls, v: Vec3) -> Vec3:
        if math.hypot(*v) < 1e-9:
            raise ValueError("direction must not be the zero vector")
        return v


class SinePath(_Strict):
    """``path`` of type ``sine`` (the paper's eq. 23): ``y = A sin(k x)`` at height ``height_m``
    [m]."""

    type: Literal["sine"]
    amplitude_m: Finite = 1.0
    wavenumber_rad_m: PosFloat = 1.0
    height_m: Finite = 10.0
    x_range_m: Vec2 = (0.0, 40.0)


class CirclePath(_Strict):
    """``path`` of type ``circle``: radius [m] about ``center_m`` (x, y) [m] at ``height_m``."""

    type: Literal["circle"]
    radius_m: PosFloat = 1.0
    height_m: Finite = 0.3
    center_m: Vec2 = (0.0, 0.0)


class EllipsePath(_Strict):
    """``path`` of type ``ellipse``: semi-axes along x and y [m] about ``center_m``, a height
    [m]."""

    type: Literal["ellipse"]
    semi_axis_x_m: PosFloat = 1.5
    semi_axis_y_m: PosFloat = 1.0
    height_m: Finite = 1.0
    center_m: Vec2 = (0.0, 0.0)


class HelixPath(_Strict):
    """``path`` of type ``helix``: radius [m], climb per turn [m], start height [m], turns."""

    type: Literal["helix"]
    radius_m: PosFloat = 1.0
    climb_per_turn_m: PosFloat = 0.5
    start_height_m: Finite = 1.0
    turns: PosFloat = 3.0
    center_m: Vec2 = (0.0, 0.0)


class FigureEightPath(_Strict):
    """``path`` of type ``figure_eight``: half width [m], height and its swing [m] (lobes apart
    in z)."""

    type: Literal["figure_eight"]
    half_width_m: PosFloat = 1.5
    height_m: Finite = 1.2
    height_swing_m: PosFloat = 0.3
    center_m: Vec2 = (0.0, 0.0)


Expr = str | float


class GraphPath(_Strict):
    """``path`` of type ``graph``: two axes as expressions of the ``along`` axis over ``range_m``
    [m]."""

    type: Literal["graph"]
    along: Literal["x", "y", "z"] = "x"
    x: Expr | None = None
    y: Expr | None = None
    z: Expr | None = None
    range_m: Vec2


class ImplicitPath(_Strict):
    """``path`` of type ``implicit``: ``s`` and ``along`` in x, y, z; ``sigma`` in ``lam`` over
    ``domain``."""

    type: Literal["implicit"]
    s: tuple[Expr, Expr]
    along: Expr
    sigma: tuple[Expr, Expr, Expr]
    domain: Vec2
    along_period: PosFloat | None = None


PathSpec = Annotated[
    LinePath | SinePath | CirclePath | EllipsePath | HelixPath | FigureEightPath | GraphPath
    | ImplicitPath,
    Field(discriminator="type"),
]


class ReferenceSpec(_Strict):
    """``reference``: the along-path motion (speed, stop point or acceleration) and the heading
    [deg]."""

    mode: Literal["speed", "stop", "acceleration"] = "speed"
    speed: Finite = 0.5
    stop_at: Finite = 0.0
    acceleration: Finite = 0.0
    heading_deg: Finite = 0.0


Pole = Annotated[float, Field(lt=0, allow_inf_nan=False)]
_DEFAULT_POLES = Poles()
#: eta's default poles, the first ``order`` of these (the mode sets how many)
ETA_DEFAULT_POLES = (-2.0, -2.5, -3.0, -3.5, -4.0, -4.5)


class PolesSpec(_Strict):
    """``poles``: closed-loop poles [1/s], all < 0, of the xi, zeta, eta and mu chains."""

    xi: tuple[Pole, Pole, Pole, Pole, Pole, Pole] = _DEFAULT_POLES.xi  # type: ignore[assignment]
    zeta: tuple[Pole, Pole, Pole, Pole, Pole, Pole] = _DEFAULT_POLES.zeta  # type: ignore[assignment]
    eta: list[Pole] | None = None
    mu: tuple[Pole, Pole] = _DEFAULT_POLES.mu  # type: ignore[assignment]


_SCHEDULE = IntegralSchedule()


class IntegralSpec(_Strict):
    """``integral``: integral action on xi1 and zeta1, and the extra pole [1/s] of each chain
    (faster on a fast link: :class:`~tpf_offboard.control.config.IntegralSchedule`); optionally
    along the path too (``along_pole``)."""

    enabled: bool = True
    poles: tuple[Pole, Pole] = (-1.0, -1.0)
    #: the poles where the link's one-way delay is at most ``fast_link_max_delay_ms``
    #: (lockstep, a wired or local link); null: ``poles`` always
    fast_link_poles: tuple[Pole, Pole] | None = _SCHEDULE.poles
    fast_link_max_delay_ms: Annotated[float, Field(ge=0, le=1000, allow_inf_nan=False)] = \
        _SCHEDULE.max_delay_s * 1e3
    #: the extra pole [1/s] of the eta chain: integral action along the path (on the speed in
    #: speed mode, the stop point in stop mode, the acceleration in acceleration mode) against
    #: a steady force along the path that no estimate cancels (offline, where there is no
    #: estimator); null (the default): none, as in the paper's eq. (21). In SITL the vehicle
    #: force's estimate does that job better: the integrator winds up during a push
    #: (docs/control-in-the-large.md section 15)
    along_pole: Pole | None = None


class CompensationSpec(_Strict):
    """Which estimates replace the design model's constants in the law (companion flights;
    the offline loop has no estimator and flies the paper's law)."""

    tension: bool = Compensation.tension
    payload_force: bool = Compensation.payload_force
    #: null (the default): each law's own (on in the transverse law, off in the geometric)
    vehicle_force: bool | None = Compensation.vehicle_force
    vehicle_force_across_thrust: bool = Compensation.vehicle_force_across_thrust
    #: the low-pass on the vehicle force [s] (0: none)
    vehicle_force_time_constant_s: Annotated[float, Field(ge=0, le=10, allow_inf_nan=False)] = \
        Compensation.vehicle_force_time_constant_s
    #: shorthand for both forces at once (``payload_force`` and ``vehicle_force``); it may not
    #: be given with either of them
    forces: bool | None = None
    cable_length: bool = Compensation.cable_length
    #: the law's low-pass on the estimates [s] (0: none)
    filter_time_constant_s: Annotated[float, Field(ge=0, le=10, allow_inf_nan=False)] = \
        Compensation.filter_time_constant_s
    #: fuse the vehicle's accelerometer into the force estimates (see Compensation)
    accelerometer: bool = Compensation.accelerometer


class EnvelopeSpec(_Strict):
    """The roll/pitch barrier inside the law (off by default: see
    docs/control-in-the-large.md)."""

    enabled: bool = Envelope.enabled
    max_tilt_deg: Annotated[float, Field(gt=0, lt=90)] = math.degrees(Envelope.max_tilt_rad)


_RECOVERY = Recovery()
NegFloat = Annotated[float, Field(lt=0, allow_inf_nan=False)]
Tilt = Annotated[float, Field(gt=0, lt=90)]


class RecoverySpec(_Strict):
    """The large-signal supervisor and its recovery law (:mod:`tpf_offboard.control.recovery`,
    docs/control-in-the-large.md): on by default."""

    enabled: bool = _RECOVERY.enabled
    trigger_error_m: PosFloat = _RECOVERY.trigger_error_m
    arm_error_m: PosFloat = _RECOVERY.arm_error_m
    trigger_tilt_deg: Tilt = math.degrees(_RECOVERY.trigger_tilt_rad)
    trigger_force_n: PosFloat | None = _RECOVERY.trigger_force_n
    trigger_force_mean_s: PosFloat = _RECOVERY.trigger_force_mean_s
    tilt_horizon_s: Annotated[float, Field(ge=0, allow_inf_nan=False)] = \
        _RECOVERY.tilt_horizon_s
    abort_error_m: PosFloat = _RECOVERY.abort_error_m
    horizontal_pole_factors: tuple[NegFloat, NegFloat, NegFloat, NegFloat, NegFloat] = \
        _RECOVERY.horizontal_pole_factors  # type: ignore[assignment]
    vertical_poles: tuple[NegFloat, NegFloat, NegFloat] = \
        _RECOVERY.vertical_poles  # type: ignore[assignment]
    max_tilt_deg: Tilt = math.degrees(_RECOVERY.max_tilt_rad)
    integral_band_horizontal_m: PosFloat | None = _RECOVERY.integral_band_horizontal_m
    integral_band_vertical_m: PosFloat | None = _RECOVERY.integral_band_vertical_m
    observer_rad_s: Annotated[float, Field(ge=0, allow_inf_nan=False)] = \
        _RECOVERY.observer_rad_s
    attitude_gain_1_s: PosFloat = _RECOVERY.attitude_gain_1_s
    max_rate_rad_s: PosFloat = _RECOVERY.max_rate_rad_s
    max_velocity_gain_ratio: PosFloat | None = _RECOVERY.max_velocity_gain_ratio
    vehicle_velocity_lead_s: Annotated[float, Field(ge=0, allow_inf_nan=False)] = \
        _RECOVERY.vehicle_velocity_lead_s
    hold_max_tilt_deg: Tilt | None = (None if _RECOVERY.hold_max_tilt_rad is None
                                      else math.degrees(_RECOVERY.hold_max_tilt_rad))
    hold_speed_m_s: PosFloat = _RECOVERY.hold_speed_m_s
    hold_external_accel_m_s2: PosFloat = _RECOVERY.hold_external_accel_m_s2
    reentry_error_m: PosFloat = _RECOVERY.reentry_error_m
    reentry_speed_m_s: PosFloat = _RECOVERY.reentry_speed_m_s
    reentry_tilt_deg: Tilt = math.degrees(_RECOVERY.reentry_tilt_rad)
    reentry_chain_rate_m_s: PosFloat = _RECOVERY.reentry_chain_rate_m_s
    reentry_chain_accel_m_s2: PosFloat = _RECOVERY.reentry_chain_accel_m_s2
    reentry_hold_s: Annotated[float, Field(ge=0, allow_inf_nan=False)] = \
        _RECOVERY.reentry_hold_s
    use_force_estimate: bool = _RECOVERY.use_force_estimate
    planner_enabled: bool = _RECOVERY.planner_enabled
    planner_horizon_s: PosFloat = _RECOVERY.planner_horizon_s
    planner_interval_s: PosFloat = _RECOVERY.planner_interval_s
    planner_max_tilt_deg: Tilt = math.degrees(_RECOVERY.planner_max_tilt_rad)
    planner_cross_weight: PosFloat = _RECOVERY.planner_cross_weight
    planner_velocity_weight: Annotated[float, Field(ge=0, allow_inf_nan=False)] = \
        _RECOVERY.planner_velocity_weight
    planner_progress_weight: Annotated[float, Field(ge=0, allow_inf_nan=False)] = \
        _RECOVERY.planner_progress_weight
    planner_smooth_weight: Annotated[float, Field(ge=0, allow_inf_nan=False)] = \
        _RECOVERY.planner_smooth_weight
    planner_min_tension_fraction: Annotated[float, Field(ge=0, lt=1, allow_inf_nan=False)] = \
        _RECOVERY.planner_min_tension_fraction
    planner_max_iter: Annotated[int, Field(ge=1)] = _RECOVERY.planner_max_iter
    planner_max_age_s: PosFloat = _RECOVERY.planner_max_age_s
    planner_throughout: bool = _RECOVERY.planner_throughout
    planner_realtime: bool = _RECOVERY.planner_realtime

    def to_config(self, rate_p: tuple[float, float, float]) -> Recovery:
        """The control layer's :class:`Recovery`, with the vehicle's rate-loop gains.

        Parameters
        ----------
        rate_p : tuple of 3 float
            The vehicle's rate-loop proportional gains (roll, pitch, yaw).

        Returns
        -------
        Recovery
            The recovery settings, angles in [rad].
        """
        d = self.model_dump()
        d["rate_p"] = tuple(rate_p)
        for k in ("trigger_tilt", "max_tilt", "reentry_tilt", "hold_max_tilt",
                  "planner_max_tilt"):
            deg = d.pop(f"{k}_deg")
            d[f"{k}_rad"] = None if deg is None else math.radians(deg)
        return Recovery(**d)


class GuardsSpec(_Strict):
    """``guards``: refusal thresholds of the law: cond(D), tilt [deg], least thrust [N]."""

    max_condition: PosFloat = Guards.max_condition
    max_tilt_deg: Annotated[float, Field(gt=0, lt=90)] = math.degrees(Guards.max_tilt_rad)
    min_thrust_n: Annotated[float, Field(ge=0, allow_inf_nan=False)] = Guards.min_thrust_n


class ShapingSpec(_Strict):
    """``shaping``: smooth reference transitions: largest acceleration [m/s^2], least duration
    [s]."""

    enabled: bool = True
    max_accel_mps2: PosFloat = Shaping.max_accel_mps2
    min_duration_s: Annotated[float, Field(ge=0, allow_inf_nan=False)] = Shaping.min_duration_s


_GEOMETRIC = GeometricGains()


class GeometricSpec(_Strict):
    """Gains of the geometric baseline (units: see
    :class:`~tpf_offboard.control.geometric.GeometricGains`)."""

    kx: PosFloat = _GEOMETRIC.kx  # 1/s^2 (times m_q + m_l)
    kv: PosFloat = _GEOMETRIC.kv  # 1/s (times m_q + m_l)
    kq: PosFloat = _GEOMETRIC.kq  # 1/s^2 (times m_q L)
    kw: PosFloat = _GEOMETRIC.kw  # 1/s (times m_q L)
    kR: PosFloat = _GEOMETRIC.kR  # 1/s^2 (times the inertia)
    kOmega: PosFloat = _GEOMETRIC.kOmega  # 1/s (times the inertia)
    ki: PosFloat = _GEOMETRIC.ki  # 1/s^3 (times m_q + m_l; used where integral.enabled)


class StartSpec(_Strict):
    """``start``: the payload's start position [m, world ENU] (at rest, hanging) and yaw [deg]."""

    load_position_m: Vec3 = (0.0, 0.0, 1.0)
    yaw_deg: Finite = 0.0


class NoiseSpec(_Strict):
    """``noise``: sensor noise std of the offline loop: position [m], velocity [m/s], angle
    [deg], rate [rad/s]."""

    position_m: Annotated[float, Field(ge=0)] = Noise.position_m
    velocity_m_s: Annotated[float, Field(ge=0)] = Noise.velocity_m_s
    angle_deg: Annotated[float, Field(ge=0)] = math.degrees(Noise.angle_rad)
    rate_rad_s: Annotated[float, Field(ge=0)] = Noise.rate_rad_s


class GeofenceSpec(_Strict):
    """``flight.geofence``: the box [m, world ENU] vehicle and payload must stay in."""

    min_m: Vec3
    max_m: Vec3


class FlightSpec(_Strict):
    """How the companion flies the mission around the path following (SITL and real)."""

    takeoff_climb_m_s: PosFloat = 0.5
    lift_margin_m: Annotated[float, Field(ge=0, allow_inf_nan=False)] = 0.15
    damp_time_s: Annotated[float, Field(ge=0, allow_inf_nan=False)] = 2.0
    damp_max_swing_m_s: PosFloat = 0.15
    damp_timeout_s: PosFloat = 6.0
    #: past ``damp_timeout_s`` the path-following controller takes a swing over only below this
    #: [m/s] (the payload's speed): handed a 0.47 m/s swing, it tilted the vehicle past 45 deg in
    #: 0.4 s. Above it the damping goes on, until ``damp_give_up_s`` after the damping began:
    #: failsafe, path following never started
    handover_max_swing_m_s: PosFloat = 0.3
    damp_give_up_s: PosFloat = 12.0
    #: the payload not lifted (taut, off the ground) this long [s] after TAKEOFF began, or the
    #: vehicle not at the hand-over point this long after LIFT began: failsafe (a cable much
    #: shorter or longer than the mission's, a payload caught on the ground)
    takeoff_timeout_s: PosFloat = 15.0
    lift_timeout_s: PosFloat = 15.0
    end: Literal["time", "laps", "stop"] = "time"
    laps: PosFloat = 1.0
    land_descent_m_s: PosFloat = 0.4
    failsafe_action: Literal["hold", "land"] = "land"
    max_cross_track_m: PosFloat = 0.5
    max_tilt_deg: Annotated[float, Field(gt=0, lt=90)] = 45.0
    telemetry_timeout_s: PosFloat = 0.5
    max_payload_age_s: PosFloat = 0.3
    max_position_std_m: PosFloat = 0.05
    rate_p: tuple[PosFloat, PosFloat, PosFloat] = (0.5, 0.5, 0.6)
    geofence: GeofenceSpec | None = None


class MissionSpec(_Strict):
    """The whole mission file as validated (README's mission table); :class:`Mission` is what is
    used."""

    name: str | None = None
    description: str = ""
    vehicle: VehicleSpec = VehicleSpec()
    path: PathSpec
    controller: Literal["transverse", "geometric"] = "transverse"
    geometric: GeometricSpec = GeometricSpec()
    reference: ReferenceSpec = ReferenceSpec()
    poles: PolesSpec = PolesSpec()
    integral: IntegralSpec = IntegralSpec()
    compensation: CompensationSpec = CompensationSpec()
    envelope: EnvelopeSpec = EnvelopeSpec()
    recovery: RecoverySpec = RecoverySpec()
    guards: GuardsSpec = GuardsSpec()
    shaping: ShapingSpec = ShapingSpec()
    start: StartSpec = StartSpec()
    control_rate_hz: Annotated[float, Field(gt=0, le=2000)] = 200.0
    duration_s: PosFloat = 40.0
    noise: NoiseSpec = NoiseSpec()
    flight: FlightSpec = FlightSpec()


@dataclass(frozen=True)
class Mission:
    """A validated mission, ready for the controller."""

    name: str
    source: str
    description: str
    vehicle: VehicleParams
    path: P.Path
    path_check: P.PathCheck
    reference: Reference
    poles: Poles
    guards: Guards
    shaping: Shaping
    integral: bool
    integral_poles: tuple[float, float]
    integral_along_pole: float | None
    integral_schedule: IntegralSchedule | None
    compensation: Compensation
    envelope: Envelope
    start_load_position_m: tuple[float, float, float]
    start_yaw_rad: float
    control_rate_hz: float
    duration_s: float
    noise: Noise
    flight: FlightSpec
    spec: MissionSpec
    #: which law flies the path following ("transverse" or "geometric")
    controller: Literal["transverse", "geometric"] = "transverse"
    geometric: GeometricGains = _GEOMETRIC

    def initial_state(self, params: VehicleParams | None = None) -> np.ndarray:
        """Plant state (18) at rest with the payload at the start position, hanging a cable
        length (of ``params``, default the mission's vehicle) below the vehicle.

        Parameters
        ----------
        params : VehicleParams, optional
            The vehicle whose cable length is used (the true, perturbed one in a simulation).

        Returns
        -------
        numpy.ndarray, shape (18,)
            The state in the :mod:`tpf_offboard.core.state` layout (world ENU z-up, body FLU).

        Parameters
        ----------
        params : VehicleParams, optional
            The vehicle whose cable length is used (the true, perturbed one in a simulation).

        Returns
        -------
        numpy.ndarray, shape (18,)
            The state in the :mod:`tpf_offboard.core.state` layout (world ENU z-up, body FLU).

        Parameters
        ----------
        params : VehicleParams, optional
            The vehicle whose cable length is used (the true, perturbed one in a simulation).

        Returns
        -------
        numpy.ndarray, shape (18,)
            The state in the :mod:`tpf_offboard.core.state` layout (world ENU z-up, body FLU).

        Parameters
        ----------
        params : VehicleParams, optional
            The vehicle whose cable length is used (the true, perturbed one in a simulation).

        Returns
        -------
        numpy.ndarray, shape (18,)
            The state in the :mod:`tpf_offboard.core.state` layout (world ENU z-up, body FLU).
        """
        p = self.vehicle if params is None else params
        x = np.zeros(S.N_PLANT)
        x[S.LOAD_POS] = self.start_load_position_m
        x[S.QUAD_POS] = np.asarray(self.start_load_position_m) + np.array([0, 0, p.cable_length_m])
        x[S.YAW] = self.start_yaw_rad
        return x


# ---------------------------------------------------------------------------------------------
# YAML with line numbers


#: a mission is a few hundred nodes; more than this (alias bombs) is refused
MAX_YAML_NODES = 20_000
MAX_YAML_DEPTH = 32


class _Located:
    """Maps key paths (tuples of keys / indices) to 1-based line numbers."""

    def __init__(self) -> None:
        self.lines: dict[tuple[Any, ...], int] = {}
        self._nodes = 0

    def walk(self, node: yaml.Node, where: tuple[Any, ...], source: str) -> None:
        self.lines[where] = node.start_mark.line + 1
        self._nodes += 1
        if len(where) > MAX_YAML_DEPTH:  # also a recursive alias (a: &a [*a])
            dotted = ".".join(str(p) for p in where[:3])
            raise MissionError(f"{source}:{node.start_mark.line + 1}: {dotted}: nested more "
                               f"than {MAX_YAML_DEPTH} levels deep")
        if self._nodes > MAX_YAML_NODES:
            # aliases expand: a few lines of anchors can stand for billions of nodes
            dotted = ".".join(str(p) for p in where[:3]) or "(top level)"
            raise MissionError(f"{source}:{node.start_mark.line + 1}: {dotted}: more than "
                               f"{MAX_YAML_NODES} YAML nodes (after expanding aliases)")
        if isinstance(node, yaml.MappingNode):
            seen: dict[Any, int] = {}
            for k, v in node.value:
                key = k.value
                line = k.start_mark.line + 1
                if key in seen:
                    dotted = ".".join(str(p) for p in (*where, key))
                    raise MissionError(
                        f"{source}:{line}: {dotted}: duplicate key (first at line {seen[key]})"
                    )
                seen[key] = line
                self.lines[(*where, key)] = line
                self.walk(v, (*where, key), source)
                self.lines[(*where, key)] = line
        elif isinstance(node, yaml.SequenceNode):
            for i, v in enumerate(node.value):
                self.walk(v, (*where, i), source)

    def line_of(self, loc: Sequence[Any]) -> int:
        best = self.lines.get((), 1)
        prefix: tuple[Any, ...] = ()
        for part in loc:
            cand = (*prefix, part)
            if cand in self.lines:
                prefix = cand
                best = self.lines[cand]
            # parts that are not keys (union tags such as 'circle') are skipped
        return best


def _format_loc(loc: Sequence[Any], located: _Located) -> str:
    keys: list[str] = []
    prefix: tuple[Any, ...] = ()
    for part in loc:
        cand = (*prefix, part)
        if cand in located.lines or (isinstance(part, str) and part not in _UNION_TAGS):
            prefix = cand
            keys.append(f"[{part}]" if isinstance(part, int) else str(part))
    return ".".join(keys).replace(".[", "[") or "(top level)"


_UNION_TAGS = {
    "line", "sine", "circle", "ellipse", "helix", "figure_eight", "graph", "implicit",
    "function-after", "str", "float", "tagged-union[...]",
}


def load_mission(path: str | FsPath, check_path: bool = True) -> Mission:
    """Read, validate and build a mission.

    Parameters
    ----------
    path : str or pathlib.Path
        The mission YAML file.
    check_path : bool
        Also check the path's Assumption 2 / Lemma IV.4 conditions at sampled points.

    Returns
    -------
    Mission

    Raises
    ------
    MissionError
        One line naming the file, the line and the key that is wrong.
    """
    src = str(path)
    try:
        text = FsPath(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise MissionError(f"{src}: no such mission file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise MissionError(f"{src}: cannot read mission file: {exc}") from None
    return parse_mission(text, src, check_path=check_path)


def parse_mission(text: str, source: str = "<mission>", check_path: bool = True) -> Mission:
    """:func:`load_mission` of YAML text; ``source`` names it in error messages.

    Parameters
    ----------
    text : str
        The YAML text.
    source : str
        Its name in error messages (the file's path).
    check_path : bool
        Sample the path and verify the paper's assumptions on it (as :func:`load_mission`).

    Returns
    -------
    Mission
        The validated mission.

    Raises
    ------
    MissionError
        One line with the file, line, key and what is wrong.

    Parameters
    ----------
    text : str
        The YAML text.
    source : str
        Its name in error messages (the file's path).
    check_path : bool
        Sample the path and verify the paper's assumptions on it (as :func:`load_mission`).

    Returns
    -------
    Mission
        The validated mission.

    Raises
    ------
    MissionError
        One line with the file, line, key and what is wrong.

    Parameters
    ----------
    text : str
        The YAML text.
    source : str
        Its name in error messages (the file's path).
    check_path : bool
        Sample the path and verify the paper's assumptions on it (as :func:`load_mission`).

    Returns
    -------
    Mission
        The validated mission.

    Raises
    ------
    MissionError
        One line with the file, line, key and what is wrong.

    Parameters
    ----------
    text : str
        The YAML text.
    source : str
        Its name in error messages (the file's path).
    check_path : bool
        Sample the path and verify the paper's assumptions on it (as :func:`load_mission`).

    Returns
    -------
    Mission
        The validated mission.

    Raises
    ------
    MissionError
        One line with the file, line, key and what is wrong.
    """
    try:
        node = yaml.compose(text, Loader=yaml.SafeLoader)
        data = yaml.safe_load(text)
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        line = mark.line + 1 if mark is not None else 1
        raise MissionError(f"{source}:{line}: YAML syntax error: {exc.problem}") from None
    except yaml.YAMLError as exc:
        raise MissionError(f"{source}:1: YAML error: {str(exc).splitlines()[0]}") from None
    except RecursionError:
        raise MissionError(f"{source}:1: YAML error: nested too deeply") from None
    if node is None or not isinstance(data, dict):
        raise MissionError(f"{source}:1: (top level): a mission file must be a YAML mapping "
                           "(key: value)")
    located = _Located()
    located.walk(node, (), source)
    try:
        spec = MissionSpec.model_validate(data)
    except ValidationError as exc:
        err = exc.errors()[0]
        loc = err["loc"]
        more = f" (and {exc.error_count() - 1} more)" if exc.error_count() > 1 else ""
        msg = err["msg"]
        if err["type"] == "extra_forbidden":
            msg = "unknown key"
        if err["type"] == "union_tag_invalid":
            loc = (*loc, "type")
        raise MissionError(
            f"{source}:{located.line_of(loc)}: {_format_loc(loc, located)}: {msg}{more}"
        ) from None
    return _build(spec, source, located, check_path)


def _compensation(spec: CompensationSpec) -> Compensation:
    """The control layer's :class:`Compensation`; ``forces`` (if given) sets both forces."""
    values = spec.model_dump(exclude={"forces"})
    if spec.forces is not None:
        values["payload_force"] = values["vehicle_force"] = spec.forces
    return Compensation(**values)


def _vehicle(spec: VehicleSpec) -> VehicleParams:
    base = default_vehicle_dict()
    base.update({k: v for k, v in spec.model_dump().items() if v is not None})
    base["inertia_kg_m2"] = tuple(float(j) for j in base["inertia_kg_m2"])
    return VehicleParams(**{k: base[k] for k in VEHICLE_FIELDS})


def _path(spec: Any) -> P.Path:
    d = spec.model_dump()
    kind = d.pop("type")
    if kind == "graph":
        exprs = {a: d[a] for a in ("x", "y", "z") if d[a] is not None}
        if d["along"] in exprs:
            raise ExpressionError(f"a graph over {d['along']} must not give an expression for it")
        return P.graph(d["along"], exprs, d["range_m"])
    if kind == "implicit":
        return P.implicit(d["s"], d["along"], d["sigma"], d["domain"], d["along_period"])
    builder = P.BUILTIN_PATHS[kind]
    path: P.Path = builder(**d)
    return path


def _expression_keys(spec: Any) -> list[tuple[tuple[Any, ...], object, tuple[str, ...]]]:
    """(key path, expression, variable names) of every user expression of a path spec."""
    if isinstance(spec, GraphPath):
        return [(("path", a), getattr(spec, a), (spec.along,))
                for a in ("x", "y", "z") if getattr(spec, a) is not None]
    if isinstance(spec, ImplicitPath):
        xyz = ("x", "y", "z")
        return [
            *((("path", "s", i), e, xyz) for i, e in enumerate(spec.s)),
            (("path", "along"), spec.along, xyz),
            *((("path", "sigma", i), e, ("lam",)) for i, e in enumerate(spec.sigma)),
        ]
    return []


def _build(spec: MissionSpec, source: str, located: _Located, check_path: bool) -> Mission:
    def fail(loc: tuple[Any, ...], msg: str) -> MissionError:
        dotted = ".".join(f"[{p}]" if isinstance(p, int) else str(p) for p in loc)
        return MissionError(f"{source}:{located.line_of(loc)}: {dotted.replace('.[', '[')}: {msg}")

    for loc, text, names in _expression_keys(spec.path):
        try:
            parse_expression(text, {n: ca.SX.sym(n) for n in names})
        except ExpressionError as exc:
            raise fail(loc, f"bad path expression: {exc}") from None
    try:
        path = _path(spec.path)
    except ExpressionError as exc:
        raise fail(("path",), f"bad path expression: {exc}") from None
    result = P.check_path(path)
    if check_path and not result.ok:
        raise fail(("path",), f"path refused: {result.message}")
    vehicle = _vehicle(spec.vehicle)
    mode = RefMode(spec.reference.mode)
    order = ETA_ORDER[mode]
    default_eta = ETA_DEFAULT_POLES[:order]
    eta = tuple(spec.poles.eta) if spec.poles.eta is not None else default_eta
    if len(eta) != order:
        raise fail(("poles", "eta"), f"mode {mode.value} needs {order} eta poles, got {len(eta)}")
    if spec.envelope.enabled and spec.envelope.max_tilt_deg >= spec.flight.max_tilt_deg:
        raise fail(("envelope", "max_tilt_deg"),
                   f"{spec.envelope.max_tilt_deg} deg must be below flight.max_tilt_deg "
                   f"({spec.flight.max_tilt_deg} deg), whose failsafe it is meant to avoid")
    comp = spec.compensation
    if comp.forces is not None:
        for key in ("payload_force", "vehicle_force"):
            if key in comp.model_fields_set:
                raise fail(("compensation", "forces"),
                           f"give either forces (both at once) or {key}, not both")
    fl = spec.flight
    if fl.damp_give_up_s < fl.damp_timeout_s:
        raise fail(("flight", "damp_give_up_s"),
                   f"{fl.damp_give_up_s:g} s must not be below flight.damp_timeout_s "
                   f"({fl.damp_timeout_s:g} s), after which the damping may hand over")
    rec = spec.recovery
    if rec.enabled and rec.planner_enabled and \
            rec.planner_max_tilt_deg >= spec.flight.max_tilt_deg:
        raise fail(("recovery", "planner_max_tilt_deg"),
                   f"{rec.planner_max_tilt_deg:g} deg must be below flight.max_tilt_deg "
                   f"({spec.flight.max_tilt_deg} deg): the planner is to avoid its failsafe")
    if rec.enabled and rec.planner_enabled and \
            rec.planner_interval_s > rec.planner_horizon_s:
        raise fail(("recovery", "planner_interval_s"),
                   f"{rec.planner_interval_s:g} s must not exceed recovery.planner_horizon_s "
                   f"({rec.planner_horizon_s:g} s)")
    if rec.enabled and rec.max_tilt_deg >= spec.flight.max_tilt_deg:
        raise fail(("recovery", "max_tilt_deg"),
                   f"{rec.max_tilt_deg} deg must be below flight.max_tilt_deg "
                   f"({spec.flight.max_tilt_deg} deg): the recovery law is to avoid its failsafe")
    if rec.enabled and rec.trigger_tilt_deg >= spec.flight.max_tilt_deg:
        raise fail(("recovery", "trigger_tilt_deg"),
                   f"{rec.trigger_tilt_deg} deg must be below flight.max_tilt_deg "
                   f"({spec.flight.max_tilt_deg} deg)")
    if rec.arm_error_m >= rec.trigger_error_m:
        raise fail(("recovery", "arm_error_m"),
                   f"{rec.arm_error_m} m must be below trigger_error_m ({rec.trigger_error_m} m)")
    if rec.reentry_error_m >= rec.trigger_error_m:
        raise fail(("recovery", "reentry_error_m"),
                   f"{rec.reentry_error_m} m must be below trigger_error_m "
                   f"({rec.trigger_error_m} m), or the supervisor would switch back and forth")
    hover = vehicle.hover_thrust_n
    if hover >= vehicle.max_thrust_n:
        raise fail(("vehicle",), f"hover thrust {hover:.2f} N exceeds max_thrust_n "
                   f"{vehicle.max_thrust_n:.2f} N: the vehicle cannot lift the payload")
    n = spec.noise
    return Mission(
        name=spec.name or FsPath(source).stem,
        source=source,
        description=spec.description,
        vehicle=vehicle,
        path=path,
        path_check=result,
        reference=Reference(
            mode=mode,
            speed=spec.reference.speed,
            stop_at=spec.reference.stop_at,
            acceleration=spec.reference.acceleration,
            heading_rad=math.radians(spec.reference.heading_deg),
        ),
        poles=Poles(xi=spec.poles.xi, zeta=spec.poles.zeta, eta=eta, mu=spec.poles.mu),
        guards=Guards(
            max_condition=spec.guards.max_condition,
            max_tilt_rad=math.radians(spec.guards.max_tilt_deg),
            min_thrust_n=spec.guards.min_thrust_n,
        ),
        shaping=Shaping(**spec.shaping.model_dump()),
        integral=spec.integral.enabled,
        integral_poles=spec.integral.poles,
        integral_along_pole=spec.integral.along_pole,
        integral_schedule=None if spec.integral.fast_link_poles is None else IntegralSchedule(
            poles=spec.integral.fast_link_poles,
            max_delay_s=spec.integral.fast_link_max_delay_ms * 1e-3),
        compensation=_compensation(spec.compensation),
        envelope=Envelope(enabled=spec.envelope.enabled,
                          max_tilt_rad=math.radians(spec.envelope.max_tilt_deg),
                          recovery=spec.recovery.to_config(spec.flight.rate_p)),
        start_load_position_m=spec.start.load_position_m,
        start_yaw_rad=math.radians(spec.start.yaw_deg),
        control_rate_hz=spec.control_rate_hz,
        duration_s=spec.duration_s,
        noise=Noise(n.position_m, n.velocity_m_s, math.radians(n.angle_deg), n.rate_rad_s),
        flight=spec.flight,
        spec=spec,
        controller=spec.controller,
        geometric=GeometricGains(**spec.geometric.model_dump()),
    )
