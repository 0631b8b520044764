"""Payload estimator: a model-based extended Kalman filter of the vehicle and its payload.

It fuses motion-capture positions of the vehicle and of the payload, the autopilot's attitude
quaternion and the gyro, and predicts with the shared casadi dynamics of
:mod:`tpf_offboard.dynamics.models` driven by the commanded inputs. Everything arrives already in
the
internal frames (world z-up ENU-like, body FLU, w-first quaternions FLU -> world); the MAVLink
adapter converts NED/FRD before calling :meth:`PayloadEKF.add`.

Filter state (``n`` = 18, or 24 with the force bias): the plant state x1..x18 of
:mod:`tpf_offboard.core.state`, then optionally a slowly varying external force on the payload and
one
on the vehicle (world frame [N], first-order Gauss-Markov). The force bias absorbs a wrong payload
or vehicle mass, a thrust offset and steady wind, and enters the taut-cable tension consistently,
so :attr:`StateEstimate.tension_n` follows the real tension.

Time: every sample carries its own timestamp (the vehicle's clock). The filter keeps a short
history of (event, state, covariance, input) nodes; a sample older than the newest node is fused
by rewinding to the node just before it and re-processing the later events, so latency, jitter
and out-of-order delivery cost accuracy only through the prediction horizon. Samples older than
the history, non-finite samples, Mahalanobis outliers and duplicates are rejected and counted.

The rigid model is hybrid like the plant: taut (constraint tension, state projected back onto
``|x_l - x_q| = L`` keeping the centre of mass and momentum) or slack (free flight) when the
tension would go negative or the measured distance is clearly shorter than the cable.
"""

from __future__ import annotations

import bisect
import collections
import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Final, Literal, TypeAlias

import casadi as ca
import numpy as np

from tpf_offboard.core import state as S
from tpf_offboard.core.compiled import FastCall, fast_call
from tpf_offboard.core.params import VehicleParams
from tpf_offboard.dynamics.integrate import rk4_step
from tpf_offboard.dynamics.models import (
    cable_projection,
    cable_rhs,
    paper_rhs,
    rigid_tension,
)

Vec3: TypeAlias = tuple[float, float, float]
Quat: TypeAlias = tuple[float, float, float, float]
EstimatorModel = Literal["rigid", "paper"]

#: indices of the force-bias states in the augmented filter state
BIAS_LOAD: Final = slice(18, 21)
BIAS_QUAD: Final = slice(21, 24)
N_BIAS: Final = 6
#: the cable length is learnt from the fused positions while taut, within this fraction of the
#: nominal length, with this gain per position update (about 1 s at 120 Hz mocap)
CABLE_LENGTH_TOLERANCE: Final = 0.15
CABLE_LENGTH_GAIN: Final = 0.01

_LOAD_POS_IDX: Final = np.arange(S.LOAD_POS.start, S.LOAD_POS.stop)
_QUAD_POS_IDX: Final = np.arange(S.QUAD_POS.start, S.QUAD_POS.stop)
_POS_VEL_IDX: Final = np.r_[_LOAD_POS_IDX, _QUAD_POS_IDX]
_VEL_IDX: Final = np.r_[
    np.arange(S.LOAD_VEL.start, S.LOAD_VEL.stop), np.arange(S.QUAD_VEL.start, S.QUAD_VEL.stop)
]


# --- samples (internal frames) -----------------------------------------------------------------


@dataclass(frozen=True)
class QuadPoseSample:
    """Motion capture of the vehicle at ``t_s`` [s, vehicle clock].

    ``pos_m`` world z-up [m]; attitude either ``quat_wxyz`` (w-first, body FLU -> world) or
    ``euler_zyx_rad`` (roll, pitch, yaw) or neither (position only).
    """

    t_s: float
    pos_m: Vec3
    quat_wxyz: Quat | None = None
    euler_zyx_rad: Vec3 | None = None


@dataclass(frozen=True)
class PayloadPositionSample:
    """Motion capture of the payload: ``pos_m`` world z-up [m] at ``t_s`` [s]."""

    t_s: float
    pos_m: Vec3


@dataclass(frozen=True)
class AttitudeSample:
    """Autopilot attitude: w-first unit quaternion body FLU -> world z-up, at ``t_s`` [s]."""

    t_s: float
    quat_wxyz: Quat


@dataclass(frozen=True)
class GyroSample:
    """Body rates in the body FLU frame [rad/s] at ``t_s`` [s]."""

    t_s: float
    rate_flu_rad_s: Vec3


@dataclass(frozen=True)
class InputSample:
    """Commanded input from ``t_s`` [s] on (zero-order hold): thrust [N] along +b3 and the body
    FLU torque [N m]."""

    t_s: float
    thrust_n: float
    torque_nm: Vec3


Sample: TypeAlias = (
    QuadPoseSample | PayloadPositionSample | AttitudeSample | GyroSample | InputSample
)


# --- configuration and outputs -------------------------------------------------------------------


@dataclass(frozen=True)
class EstimatorConfig:
    """Noise levels, gates and thresholds. Process-noise densities are per sqrt(Hz)."""

    mocap_pos_std_m: float = 0.001
    mocap_angle_std_rad: float = math.radians(0.2)
    attitude_std_rad: float = math.radians(0.2)
    gyro_std_rad_s: float = 0.01
    #: white acceleration on both bodies (unmodelled forces) [m/s^2/sqrt(Hz)]
    accel_noise_m_s2_rt_hz: float = 0.1
    #: white angular acceleration (torque and inertia error, rate-loop mismatch) [rad/s^2/sqrt(Hz)]
    angular_accel_noise_rad_s2_rt_hz: float = 3.0
    pos_noise_m_rt_hz: float = 1e-4
    angle_noise_rad_rt_hz: float = 1e-3
    #: estimate the external force on the payload and on the vehicle (6 extra states, world [N])
    estimate_force_bias: bool = True
    #: prior std of each force-bias component [N]. An equal and opposite pull along the cable is
    #: unobservable from positions (it only changes the tension): the prior decides which body
    #: gets a vertical bias, and the payload's mass is the usual unknown, so it gets the most
    load_force_bias_init_std_n: float = 0.5
    quad_force_bias_init_std_n: float = 0.1
    #: random-walk densities of the force bias [N/sqrt(Hz)]
    load_force_bias_noise_n_rt_hz: float = 0.02
    quad_force_bias_noise_n_rt_hz: float = 0.005
    #: the bias decays to zero with this time constant [s]: it bounds the one unobservable
    #: combination (an internal pull along the cable, which only changes the tension)
    force_bias_time_constant_s: float = 20.0
    init_vel_std_m_s: float = 0.5
    init_rate_std_rad_s: float = 0.5
    #: longest RK4 step of the prediction [s]
    max_step_s: float = 0.005
    #: how far back a late sample can still be fused [s]
    history_s: float = 0.5
    #: the payload track is lost when the last payload fix is older than this [s]
    max_payload_age_s: float = 0.3
    #: Mahalanobis gate on each 3-D innovation (chi-square, 3 dof; 16.27 is 99.9 %)
    gate_chi2: float = 16.27
    #: after this many consecutive gated samples of one stream, accept anyway (re-lock)
    gate_max_consecutive: int = 30
    converged_pos_std_m: float = 0.005
    converged_vel_std_m_s: float = 0.05
    #: after an update the cable counts as taut when |x_l - x_q| >= L - this [m]
    taut_band_m: float = 0.01
    #: optional floor (world z) neither body falls through in the prediction [m]
    ground_z_m: float | None = None
    #: thrust assumed before the first InputSample [N]; None = hover thrust
    initial_thrust_n: float | None = None


@dataclass(frozen=True)
class EstimatorCounters:
    """What happened to the samples (each counted once, when it was first offered)."""

    fused: int = 0
    inputs: int = 0
    rejected_nonfinite: int = 0
    rejected_outlier: int = 0
    rejected_too_old: int = 0
    duplicates: int = 0
    before_init: int = 0
    forced_accepts: int = 0
    rewinds: int = 0
    replayed_events: int = 0


@dataclass(frozen=True)
class StateEstimate:
    """The estimate at ``t_s`` [s].

    ``x`` (18) is the state of :mod:`tpf_offboard.core.state` (world z-up, ZYX Euler, body FLU
    rates),
    ``covariance`` (18x18) its covariance, ``force_bias_n`` (6) the estimated external forces on
    the payload then the vehicle (world [N], zeros without the bias states), ``tension_n`` the
    cable tension [N] (0 when slack), ``payload_age_s`` the age of the last fused payload fix [s].
    """

    t_s: float
    x: np.ndarray
    covariance: np.ndarray
    tension_n: float
    payload_age_s: float
    payload_lost: bool
    converged: bool
    taut: bool
    force_bias_n: np.ndarray


# --- helpers -------------------------------------------------------------------------------------


def quat_wxyz_to_euler_zyx(q_wxyz: Quat | np.ndarray) -> np.ndarray:
    """(roll, pitch, yaw) [rad] of R = Rz(yaw) Ry(pitch) Rx(roll) from a w-first quaternion
    (normalised here); pitch in [-pi/2, pi/2], roll and yaw in (-pi, pi]."""
    w, x, y, z = (float(c) for c in q_wxyz)
    n = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return np.array([roll, pitch, yaw])


def _finite(*values: object) -> bool:
    for v in values:
        if v is None:
            continue
        if isinstance(v, tuple):
            # the samples' usual form: a tuple of floats is checked 10x faster in pure Python
            try:
                if not all(map(math.isfinite, v)):
                    return False
                continue
            except TypeError:
                pass
        arr = np.asarray(v, dtype=float)
        if not np.all(np.isfinite(arr)):
            return False
    return True


# --- casadi functions (built once per estimator) -----------------------------------------------


@dataclass(frozen=True)
class _FilterFunctions:
    """The filter's numerical kernels, each one compiled casadi Function (C where a compiler is
    available: the filter calls them thousands of times a second, and one call per event step
    costs less than a dozen numpy operations).

    * ``steps["taut"](x[n], u[4], h, L) -> (x_next[n], F[n, n], T)``: one RK4 step (rigid model:
      then projected onto the cable of length ``L`` [m]), the covariance transition
      ``F = I + hA + (hA)^2/2`` with ``A = df/dx`` at the start, and the tension ``T`` [N] at the
      start (the spring force for the paper model);
    * ``steps["slack"](x, u, h, L) -> (x_next, F, distance, x_next_projected)`` (rigid model): free
      flight; ``distance`` = |x_l - x_q| after the step [m], and the state projected onto the
      cable for when that reaches ``L`` (the inelastic jerk);
    * ``updates[stream](x[n], P[n, n], z[3]) -> (x_new, P_new, d2)``: the linear update of the
      stream's three states with its noise (angles wrapped to [-pi, pi)), and the squared
      Mahalanobis distance ``d2`` of the innovation for the gate;
    * ``constrain(x[n], L) -> (x_out, taut, L_new)`` (rigid model): after a position update,
      whether the cable is taut, the learnt length, and the state projected when taut;
    * ``tension(x[n], u[4]) -> T [N]``.
    """

    n: int
    steps: dict[str, FastCall]
    updates: dict[str, FastCall]
    constrain: FastCall | None
    tension: FastCall


def _build_filter_functions(
    p: VehicleParams, model: EstimatorModel, cfg: EstimatorConfig
) -> _FilterFunctions:
    with_bias, bias_tau_s = cfg.estimate_force_bias, cfg.force_bias_time_constant_s
    n = S.N_PLANT + (N_BIAS if with_bias else 0)
    xa = ca.SX.sym("x", n)
    u = ca.SX.sym("u", S.N_INPUT)
    h = ca.SX.sym("h")
    length = ca.SX.sym("L")
    ml, mq, L = p.payload_mass_kg, p.quad_mass_kg, p.cable_length_m
    zero3 = ca.SX.zeros(3)

    def parts(x: ca.SX) -> tuple[ca.SX, ca.SX, ca.SX]:
        if with_bias:
            return x[: S.N_PLANT], x[BIAS_LOAD], x[BIAS_QUAD]
        return x[: S.N_PLANT], zero3, zero3

    def with_bias_rhs(xdot: ca.SX, x: ca.SX) -> ca.SX:
        return ca.vertcat(xdot, -x[S.N_PLANT:] / bias_tau_s) if with_bias else xdot

    def rigid_T(x: ca.SX) -> ca.SX:
        xp, fl, fq = parts(x)
        # a force on the vehicle enters the tension like -(m_l/m_q) of it on the payload
        return ca.SX(rigid_tension(xp, u, p, fl, fq))

    def rhs_rigid(x: ca.SX) -> ca.SX:
        xp, fl, fq = parts(x)
        return with_bias_rhs(ca.SX(cable_rhs(xp, u, p, rigid_T(x), fl, fq)), x)

    def rhs_slack(x: ca.SX) -> ca.SX:
        xp, fl, fq = parts(x)
        return with_bias_rhs(ca.SX(cable_rhs(xp, u, p, ca.SX(0), fl, fq)), x)

    def rhs_paper(x: ca.SX) -> ca.SX:
        xp, fl, fq = parts(x)
        xdot = ca.SX(paper_rhs(xp, u, p))
        xdot[S.LOAD_VEL] += fl / ml
        xdot[S.QUAD_VEL] += fq / mq
        return with_bias_rhs(xdot, x)

    def spring_T(x: ca.SX) -> ca.SX:
        d = x[S.LOAD_POS] - x[S.QUAD_POS]
        return p.hover_tension_n * ca.norm_2(d) / L

    def distance(x: ca.SX) -> ca.SX:
        return ca.norm_2(x[S.LOAD_POS] - x[S.QUAD_POS])

    opts = {"cse": True}

    def rk4(rhs: Callable[[ca.SX], ca.SX]) -> tuple[ca.SX, ca.SX]:
        """The RK4 step and F; the Jacobian is that of the right-hand side at the start of the
        step, not of the RK4 step: 4x fewer instructions, and accurate enough for P."""
        xn, k1 = rk4_step(rhs, xa, h)
        hA = h * ca.jacobian(k1, xa)
        F = ca.SX.eye(n) + hA + 0.5 * ca.mtimes(hA, hA)
        return xn, ca.densify(F)

    step_in = [xa, u, h, length]
    if model == "rigid":
        xn, F = rk4(rhs_rigid)
        xs, Fs = rk4(rhs_slack)
        steps = {
            "taut": ca.Function("ekf_rigid_step", step_in,
                                [cable_projection(xn, p, length), F, rigid_T(xa)], opts),
            "slack": ca.Function("ekf_slack_step", step_in,
                                 [xs, Fs, distance(xs), cable_projection(xs, p, length)], opts),
        }
        tension = ca.Function("ekf_tension", [xa, u], [rigid_T(xa)], opts)
        # taut after a position update when |x_l - x_q| >= L - band; the length is learnt
        # while taut within the tolerance of the nominal one (see CABLE_LENGTH_GAIN)
        d = distance(xa)
        taut = d >= length - cfg.taut_band_m
        learn = ca.logic_and(taut, ca.fabs(d / L - 1.0) < CABLE_LENGTH_TOLERANCE)
        new_length = ca.if_else(learn, length + CABLE_LENGTH_GAIN * (d - length), length)
        x_out = ca.if_else(taut, cable_projection(xa, p, new_length), xa)
        constrain: ca.Function | None = ca.Function(
            "ekf_constrain", [xa, length], [x_out, taut, new_length], opts)
    else:
        xn, F = rk4(rhs_paper)
        steps = {"taut": ca.Function("ekf_paper_step", step_in, [xn, F, spring_T(xa)], opts)}
        tension = ca.Function("ekf_tension", [xa, u], [spring_T(xa)], opts)
        constrain = None

    P = ca.SX.sym("P", n, n)
    z = ca.SX.sym("z", 3)

    def update(name: str, idx: slice, std: float, angles: bool) -> ca.Function:
        nu = z - xa[idx]
        if angles:
            # yaw (and roll) wrap: the state keeps a continuous yaw
            nu = nu - 2.0 * math.pi * ca.floor((nu + math.pi) / (2.0 * math.pi))
        Pxz = P[:, idx]
        Sm = Pxz[idx, :] + std**2 * ca.SX.eye(3)
        Sinv = _inv3(Sm)
        d2 = ca.dot(nu, ca.mtimes(Sinv, nu))
        K = ca.mtimes(Pxz, Sinv)
        Pn = P - ca.mtimes(K, Pxz.T)
        return ca.Function(f"ekf_update_{name}", [xa, P, z],
                           [xa + ca.mtimes(K, nu), 0.5 * (Pn + Pn.T), d2], opts)

    updates = {
        "quad_pos": update("quad_pos", S.QUAD_POS, cfg.mocap_pos_std_m, False),
        "quad_att": update("quad_att", S.EULER, cfg.mocap_angle_std_rad, True),
        "payload": update("payload", S.LOAD_POS, cfg.mocap_pos_std_m, False),
        "attitude": update("attitude", S.EULER, cfg.attitude_std_rad, True),
        "gyro": update("gyro", S.RATE, cfg.gyro_std_rad_s, False),
    }
    return _FilterFunctions(
        n=n, steps={k: fast_call(f, f"estimator {k} step") for k, f in steps.items()},
        updates={k: fast_call(f, f"estimator {k} update") for k, f in updates.items()},
        constrain=None if constrain is None else fast_call(constrain, "estimator constraint"),
        tension=fast_call(tension, "estimator tension"),
    )


def _inv3(m: ca.SX) -> ca.SX:
    """Inverse of a 3x3 matrix by cofactors (closed form: no pivoting branches in the C)."""
    c = ca.SX(3, 3)
    for i in range(3):
        for j in range(3):
            r = [k for k in range(3) if k != i]
            q = [k for k in range(3) if k != j]
            c[j, i] = (-1) ** (i + j) * (m[r[0], q[0]] * m[r[1], q[1]]
                                         - m[r[0], q[1]] * m[r[1], q[0]])
    det = m[0, 0] * c[0, 0] + m[0, 1] * c[1, 0] + m[0, 2] * c[2, 0]
    return c / det


# --- the filter ----------------------------------------------------------------------------------

#: streams with a Mahalanobis gate: vehicle position, vehicle attitude (mocap), payload,
#: autopilot attitude, gyro
_STREAMS: Final = ("quad_pos", "quad_att", "payload", "attitude", "gyro")


@dataclass
class _Node:
    """Filter state after one measurement event (never mutated once stored)."""

    t_s: float
    x: np.ndarray
    P: np.ndarray
    taut: bool
    last_payload_t_s: float
    reject_run: tuple[int, ...]
    #: the cable length [m] the constraint projection uses, learnt while taut (part of the
    #: node so that a rewind replays it too)
    cable_m: float = 0.0


Measurement: TypeAlias = QuadPoseSample | PayloadPositionSample | AttitudeSample | GyroSample
_RANK: Final[dict[type, int]] = {
    QuadPoseSample: 0, PayloadPositionSample: 1, AttitudeSample: 2, GyroSample: 3,
}


@dataclass
class PayloadEKF:
    """Extended Kalman filter of the vehicle + payload (see the module docstring).

    ``model`` chooses the prediction model: ``"rigid"`` (default, inextensible hybrid cable, the
    physical truth) or ``"paper"`` (the spring model of the controller's design).

    History: measurements and the filter nodes after each of them live in one time-ordered
    window; the commanded inputs live in their own timeline (an input holds from its timestamp
    until the next). A late measurement rewinds to the node before it; a late input rewinds to
    the node at or before its time. With the same latency on every sensor nothing is replayed.
    """

    params: VehicleParams
    config: EstimatorConfig = field(default_factory=EstimatorConfig)
    model: EstimatorModel = "rigid"

    def __post_init__(self) -> None:
        cfg = self.config
        self._fns = _build_filter_functions(self.params, self.model, cfg)
        n = self._fns.n
        self._n = n
        q = np.zeros(n)
        q[S.LOAD_POS] = q[S.QUAD_POS] = cfg.pos_noise_m_rt_hz**2
        q[S.LOAD_VEL] = q[S.QUAD_VEL] = cfg.accel_noise_m_s2_rt_hz**2
        q[S.EULER] = cfg.angle_noise_rad_rt_hz**2
        q[S.RATE] = cfg.angular_accel_noise_rad_s2_rt_hz**2
        if cfg.estimate_force_bias:
            q[BIAS_LOAD] = cfg.load_force_bias_noise_n_rt_hz**2
            q[BIAS_QUAD] = cfg.quad_force_bias_noise_n_rt_hz**2
        #: continuous process-noise density (diagonal), Q_d = diag(q) h
        self._q_density = q
        self._diag = np.arange(n) * (n + 1)  # flat indices of P's diagonal
        thrust0 = (
            self.params.hover_thrust_n if cfg.initial_thrust_n is None else cfg.initial_thrust_n
        )
        #: input in effect before the first input of the timeline
        self._u_base = np.array([0.0, 0.0, 0.0, thrust0])
        self._first_pose: QuadPoseSample | None = None
        self._first_payload: PayloadPositionSample | None = None
        self._last_attitude: AttitudeSample | None = None
        self._last_gyro: GyroSample | None = None
        # measurement history: _times[k], _samples[k] (None for the base), _nodes[k] after it
        self._times: list[float] = []
        self._keys: list[tuple[float, int]] = []
        self._samples: list[Measurement | None] = []
        self._nodes: list[_Node] = []
        # input timeline
        self._u_times: list[float] = []
        self._u_values: list[np.ndarray] = []
        # the last forward prediction of estimate(), continued while no event comes in
        self._forecast: _Node | None = None
        self._forecast_base: _Node | None = None
        #: the counts behind :attr:`counters`, by EstimatorCounters field name
        self._count: collections.Counter[str] = collections.Counter()

    # -- public API ----------------------------------------------------------------------------

    @property
    def initialized(self) -> bool:
        return bool(self._nodes)

    def prepare(self) -> None:
        """Compile (or load) every kernel now: the slack step, say, is first needed mid-flight,
        when the cable first goes slack. Blocking (runs the C compiler): call it off the event
        loop."""
        fns = self._fns
        for fc in (*fns.steps.values(), *fns.updates.values(), fns.constrain, fns.tension):
            if fc is not None:
                fc.prepare()

    @property
    def counters(self) -> EstimatorCounters:
        return EstimatorCounters(**{f.name: self._count[f.name]
                                    for f in dataclasses.fields(EstimatorCounters)})

    @property
    def state_size(self) -> int:
        """Size of the filter state (18, or 24 with the force bias)."""
        return self._n

    def add(self, sample: Sample) -> bool:
        """Offer one sample (any order, any delay within ``history_s``). True if it was used."""
        if not self._is_finite(sample):
            self._count["rejected_nonfinite"] += 1
            return False
        if isinstance(sample, InputSample):
            return self._add_input(sample)
        if not self._nodes:
            return self._add_before_init(sample)
        i = self._insert(sample)
        if i is None:
            return False
        used = self._replay(i, new={id(sample)})
        self._trim()
        return bool(used)

    def add_batch(self, samples: Sequence[Measurement]) -> int:
        """Offer measurements that arrived together (one datagram's); returns how many were used.

        The filter ends where adding them one by one would (its result never depends on the
        order of arrival), but replays the history once, from the oldest of them, instead of once
        per late sample: a mocap fix that is 5 ms late then costs one replay per datagram, not
        one per fix and per attitude sample that came before it."""
        if not self._nodes or len(samples) < 2:
            return sum(self.add(s) for s in samples)
        first: int | None = None
        new: set[int] = set()
        for s in samples:
            if not self._is_finite(s):
                self._count["rejected_nonfinite"] += 1
                continue
            i = self._insert(s)
            if i is None:
                continue
            new.add(id(s))
            # an insertion before an earlier one's index shifts it: the oldest wins either way
            first = i if first is None else min(first, i)
        if first is None:
            return 0
        used = self._replay(first, new=new)
        self._trim()
        return used

    def _insert(self, sample: Measurement) -> int | None:
        """Put ``sample`` into the history (with a placeholder node); its index, or None if it
        is too old or a duplicate (counted)."""
        t = float(sample.t_s)
        if t < self._times[0]:
            self._count["rejected_too_old"] += 1
            return None
        # samples with equal timestamps are processed in a fixed order of kinds, so that the
        # result does not depend on the order of arrival (the cable projection is nonlinear)
        key = (t, _RANK[type(sample)])
        i = bisect.bisect_left(self._keys, key)
        if i < len(self._keys) and self._keys[i] == key and i > 0:
            self._count["duplicates"] += 1
            return None
        i = max(i, 1)  # never before the base
        self._keys.insert(i, key)
        self._times.insert(i, t)
        self._samples.insert(i, sample)
        self._nodes.insert(i, self._nodes[i - 1])  # placeholder, recomputed by _replay
        return i

    def estimate(self, t_s: float) -> StateEstimate | None:
        """The estimate at ``t_s`` [s]: the newest node at or before ``t_s`` predicted forward
        through the commanded inputs. Before the history it is the oldest node."""
        if not self._nodes:
            return None
        k = max(bisect.bisect_right(self._times, t_s) - 1, 0)
        base = self._nodes[k]
        node = base
        if t_s > base.t_s:
            start = base
            fc = self._forecast
            if self._forecast_base is base and fc is not None and base.t_s <= fc.t_s <= t_s:
                start = fc  # continue the previous forecast: same base, later time
            node = self._predict(start, t_s)
            self._forecast, self._forecast_base = node, base
        return self._output(node, max(t_s, base.t_s))

    # -- internals -----------------------------------------------------------------------------

    @staticmethod
    def _is_finite(s: Sample) -> bool:
        if not math.isfinite(float(s.t_s)):
            return False
        if isinstance(s, QuadPoseSample):
            if not _finite(s.pos_m, s.quat_wxyz, s.euler_zyx_rad):
                return False
            return s.quat_wxyz is None or math.hypot(*s.quat_wxyz) > 1e-6
        if isinstance(s, PayloadPositionSample):
            return _finite(s.pos_m)
        if isinstance(s, AttitudeSample):
            return _finite(s.quat_wxyz) and math.hypot(*s.quat_wxyz) > 1e-6
        if isinstance(s, GyroSample):
            return _finite(s.rate_flu_rad_s)
        return _finite(s.thrust_n, s.torque_nm)

    def _add_input(self, s: InputSample) -> bool:
        t = float(s.t_s)
        if self._nodes and t < self._times[0]:
            self._count["rejected_too_old"] += 1
            return False
        i = bisect.bisect_left(self._u_times, t)
        if i < len(self._u_times) and self._u_times[i] == t:
            self._count["duplicates"] += 1
            return False
        self._u_times.insert(i, t)
        self._u_values.insert(i, _input_vector(s))
        self._count["inputs"] += 1
        if self._nodes and t < self._times[-1]:
            # nodes after t were predicted with the old input: replay them
            k = bisect.bisect_right(self._times, t)
            self._replay(k)
        if not self._nodes:
            self._trim_inputs(t - self.config.history_s)
        self._forecast = None
        return True

    def _replay(self, i: int, new: frozenset[int] | set[int] = frozenset()) -> int:
        """Recompute nodes ``i..`` from node ``i-1``; ``new``: ids of the samples offered now
        (counted as fused or rejected; the others as replayed). Returns how many of the new ones
        were used."""
        if i < len(self._times) - len(new):
            self._count["rewinds"] += 1
        used = 0
        for k in range(i, len(self._times)):
            s = self._samples[k]
            assert s is not None
            is_new = id(s) in new
            node, ok = self._process(self._nodes[k - 1], s, first=is_new)
            self._nodes[k] = node
            if is_new:
                used += ok
            else:
                self._count["replayed_events"] += 1
        self._forecast = None
        return used

    def _add_before_init(self, s: Measurement) -> bool:
        if isinstance(s, QuadPoseSample):
            self._first_pose = s
        elif isinstance(s, PayloadPositionSample):
            self._first_payload = s
        elif isinstance(s, AttitudeSample):
            self._last_attitude = s
        else:
            self._last_gyro = s
        pose, payload = self._first_pose, self._first_payload
        if pose is None or payload is None or (
            pose.quat_wxyz is None and pose.euler_zyx_rad is None and self._last_attitude is None
        ):
            # an attitude is needed too: a yaw guessed wrong by pi would be gated for ever
            self._count["before_init"] += 1
            return False
        self._initialize(pose, payload)
        self._count["fused"] += 1
        return True

    def _initialize(self, pose: QuadPoseSample, payload: PayloadPositionSample) -> None:
        cfg, n = self.config, self._n
        x = np.zeros(n)
        x[S.QUAD_POS] = pose.pos_m
        x[S.LOAD_POS] = payload.pos_m
        sig = np.zeros(n)
        sig[S.LOAD_POS] = sig[S.QUAD_POS] = cfg.mocap_pos_std_m
        sig[S.LOAD_VEL] = sig[S.QUAD_VEL] = cfg.init_vel_std_m_s
        sig[S.RATE] = cfg.init_rate_std_rad_s
        if n > S.N_PLANT:
            sig[BIAS_LOAD] = cfg.load_force_bias_init_std_n
            sig[BIAS_QUAD] = cfg.quad_force_bias_init_std_n
        if pose.quat_wxyz is not None:
            x[S.EULER] = quat_wxyz_to_euler_zyx(pose.quat_wxyz)
            sig[S.EULER] = cfg.mocap_angle_std_rad
        elif pose.euler_zyx_rad is not None:
            x[S.EULER] = pose.euler_zyx_rad
            sig[S.EULER] = cfg.mocap_angle_std_rad
        else:
            assert self._last_attitude is not None
            x[S.EULER] = quat_wxyz_to_euler_zyx(self._last_attitude.quat_wxyz)
            sig[S.EULER] = cfg.attitude_std_rad
        if self._last_gyro is not None:
            x[S.RATE] = self._last_gyro.rate_flu_rad_s
            sig[S.RATE] = cfg.gyro_std_rad_s
        x, taut, cable = self._constrain(x, self.params.cable_length_m)
        t0 = max(float(pose.t_s), float(payload.t_s))
        node = _Node(
            t_s=t0, x=x, P=np.diag(sig**2), taut=taut, last_payload_t_s=float(payload.t_s),
            reject_run=(0,) * len(_STREAMS), cable_m=cable,
        )
        self._times = [t0]
        self._keys = [(t0, -1)]
        self._samples = [None]
        self._nodes = [node]
        self._trim_inputs(t0)

    def _constrain(self, x: np.ndarray, cable_m: float) -> tuple[np.ndarray, bool, float]:
        """After a position update: the state (projected onto the cable when taut), whether the
        cable is taut, and the learnt cable length [m] (the true cable is known to about 1 %:
        learnt from the fused positions, or the projection onto the nominal length fights the
        mocap and biases the velocities)."""
        fn = self._fns.constrain
        if fn is None:
            return x, True, cable_m
        xo, taut, cable = fn(x, cable_m)
        return np.asarray(xo, dtype=float).ravel(), bool(float(taut)), float(cable)

    @property
    def cable_length_m(self) -> float:
        """The cable length [m] learnt so far (the nominal one before initialisation)."""
        nodes = getattr(self, "_nodes", None)
        return nodes[-1].cable_m if nodes else self.params.cable_length_m

    def _trim(self) -> None:
        horizon = self._times[-1] - self.config.history_s
        # keep the newest node at or before the horizon as the base
        k = bisect.bisect_right(self._times, horizon) - 1
        if k > 0:
            del self._times[:k]
            del self._keys[:k]
            del self._samples[:k]
            del self._nodes[:k]
            self._samples[0] = None
            self._trim_inputs(self._times[0])

    def _trim_inputs(self, t_s: float) -> None:
        """Drop inputs before ``t_s`` except the one in effect at ``t_s`` (it becomes the base)."""
        k = bisect.bisect_right(self._u_times, t_s) - 1
        if k > 0:
            del self._u_times[:k]
            del self._u_values[:k]

    def _input_at(self, t_s: float) -> np.ndarray:
        k = bisect.bisect_right(self._u_times, t_s) - 1
        return self._u_values[k] if k >= 0 else self._u_base

    def _process(self, prev: _Node, s: Measurement, first: bool) -> tuple[_Node, bool]:
        node = self._predict(prev, float(s.t_s))
        ok = True
        if isinstance(s, QuadPoseSample):
            ok = self._update(node, "quad_pos", s.pos_m, first)
            euler: Vec3 | np.ndarray | None = None
            if s.quat_wxyz is not None:
                euler = quat_wxyz_to_euler_zyx(s.quat_wxyz)
            elif s.euler_zyx_rad is not None:
                euler = s.euler_zyx_rad
            if euler is not None:
                ok_att = self._update(node, "quad_att", euler, first)
                ok = ok or ok_att
        elif isinstance(s, PayloadPositionSample):
            ok = self._update(node, "payload", s.pos_m, first)
            if ok:
                node.last_payload_t_s = max(node.last_payload_t_s, float(s.t_s))
        elif isinstance(s, AttitudeSample):
            ok = self._update(node, "attitude", quat_wxyz_to_euler_zyx(s.quat_wxyz), first)
        else:
            ok = self._update(node, "gyro", s.rate_flu_rad_s, first)
        if ok and first:
            self._count["fused"] += 1
        if ok and self.model == "rigid" and not isinstance(s, GyroSample):
            node.x, node.taut, node.cable_m = self._constrain(node.x, node.cable_m)
        return node, ok

    def _update(self, node: _Node, stream: str, z: Vec3 | np.ndarray, first: bool) -> bool:
        """Linear update of the stream's three states with ``z`` (3), gated; replaces
        ``node``'s arrays."""
        x_new, P_new, d2 = self._fns.updates[stream](node.x, node.P, z)
        si = _STREAMS.index(stream)
        run = list(node.reject_run)
        # the payload re-locks by time too: counted in samples alone, a run of gated fixes
        # under packet loss outlasts max_payload_age_s and trips a false "payload lost"
        relock = stream == "payload" and \
            node.t_s - node.last_payload_t_s >= 0.5 * self.config.max_payload_age_s
        if float(d2) > self.config.gate_chi2:
            run[si] += 1
            if run[si] <= self.config.gate_max_consecutive and not relock:
                node.reject_run = tuple(run)
                if first:
                    self._count["rejected_outlier"] += 1
                return False
            if first:
                self._count["forced_accepts"] += 1
        run[si] = 0
        node.reject_run = tuple(run)
        node.x = np.asarray(x_new, dtype=float).ravel()
        node.P = np.asarray(P_new, dtype=float)
        return True

    def _predict(self, prev: _Node, t_s: float) -> _Node:
        """New node at ``t_s`` >= ``prev.t_s``: RK4 steps of at most ``max_step_s``, split at
        every input change in between (each input holds from its timestamp on)."""
        x, P, taut = prev.x, prev.P, prev.taut
        t = prev.t_s
        k = bisect.bisect_right(self._u_times, t)
        while t < t_s:
            t_end = self._u_times[k] if k < len(self._u_times) else t_s
            t_end = min(t_end, t_s)
            u = self._u_values[k - 1] if k > 0 else self._u_base
            dt = t_end - t
            if dt > 0.0:
                steps = max(1, math.ceil(dt / self.config.max_step_s - 1e-9))
                h = dt / steps
                for _ in range(steps):
                    x, P, taut = self._step(x, P, u, taut, h, prev.cable_m)
            t = t_end
            k += 1
        return _Node(t_s=t_s, x=x, P=P, taut=taut, last_payload_t_s=prev.last_payload_t_s,
                     reject_run=prev.reject_run, cable_m=prev.cable_m)

    def _step(
        self, x: np.ndarray, P: np.ndarray, u: np.ndarray, taut: bool, h: float, cable_m: float
    ) -> tuple[np.ndarray, np.ndarray, bool]:
        rigid = self.model == "rigid"
        steps = self._fns.steps
        xn: np.ndarray | None = None
        if taut or not rigid:
            xt, F, tension = steps["taut"](x, u, h, cable_m)
            if not rigid or float(tension) >= 0.0:
                xn = xt
            else:
                taut = False  # the cable would push: it goes slack, like the plant
        if xn is None:
            xs, F, dist, xp = steps["slack"](x, u, h, cable_m)
            xn = xs
            if float(dist) >= cable_m:
                xn, taut = xp, True  # inelastic jerk
        xn = np.asarray(xn, dtype=float).ravel()
        gz = self.config.ground_z_m
        if gz is not None:
            for pos, vel in ((S.LOAD_POS, S.LOAD_VEL), (S.QUAD_POS, S.QUAD_VEL)):
                if xn[pos.start + 2] < gz:
                    xn[pos.start + 2] = gz
                    xn[vel.start + 2] = max(xn[vel.start + 2], 0.0)
        F = np.asarray(F, dtype=float)
        Pn = F @ P @ F.T
        Pn.flat[self._diag] += self._q_density * h
        return xn, Pn, taut

    def _output(self, node: _Node, t_s: float) -> StateEstimate:
        x, P, cfg = node.x, node.P, self.config
        tension = 0.0
        if node.taut:
            tension = max(float(np.asarray(self._fns.tension(x, self._input_at(t_s))).ravel()[0]),
                          0.0)
        std = np.sqrt(np.diag(P))
        converged = bool(
            np.all(std[_POS_VEL_IDX] < cfg.converged_pos_std_m)
            and np.all(std[_VEL_IDX] < cfg.converged_vel_std_m_s)
        )
        age = t_s - node.last_payload_t_s
        xo = x[: S.N_PLANT].copy()
        Po = P[: S.N_PLANT, : S.N_PLANT].copy()
        bias = x[S.N_PLANT :].copy() if self._n > S.N_PLANT else np.zeros(N_BIAS)
        for a in (xo, Po, bias):
            a.flags.writeable = False
        return StateEstimate(
            t_s=t_s, x=xo, covariance=Po, tension_n=tension, payload_age_s=age,
            payload_lost=age > cfg.max_payload_age_s, converged=converged, taut=node.taut,
            force_bias_n=bias,
        )


def _input_vector(s: InputSample) -> np.ndarray:
    u = np.empty(S.N_INPUT)
    u[S.TORQUE] = s.torque_nm
    u[S.U_THRUST] = s.thrust_n
    return u
