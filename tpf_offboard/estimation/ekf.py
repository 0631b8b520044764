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

The package is in small rooms: :mod:`~tpf_offboard.estimation.samples` (the inputs),
:mod:`~tpf_offboard.estimation.config`, :mod:`~tpf_offboard.estimation.kernels` (the casadi
maths, built once and compiled), :mod:`~tpf_offboard.estimation.history` (the event window and
the input timeline) and this filter, which joins them. docs/estimation.md has the derivations.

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

import collections
import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from tpf_offboard.core import state as S
from tpf_offboard.core.params import VehicleParams

from .config import (
    BIAS_LOAD,
    BIAS_QUAD,
    CABLE_LENGTH_GAIN,
    CABLE_LENGTH_GAIN_LIFTING,
    CABLE_LENGTH_TOLERANCE,
    LIFT_OFF_RISE_M_S,
    N_BIAS,
    EstimatorConfig,
    EstimatorModel,
)
from .history import EventWindow, InputTimeline, Node
from .kernels import STREAMS, build_kernels
from .samples import (
    AccelSample,
    AttitudeSample,
    GyroSample,
    InputSample,
    Measurement,
    PayloadPositionSample,
    QuadPoseSample,
    Quat,
    Sample,
    Vec3,
    input_vector,
    is_finite,
    quat_wxyz_to_euler_zyx,
)

__all__ = [
    "BIAS_LOAD", "BIAS_QUAD", "CABLE_LENGTH_GAIN",
    "CABLE_LENGTH_GAIN_LIFTING", "CABLE_LENGTH_TOLERANCE", "N_BIAS",
    "AccelSample", "AttitudeSample", "EstimatorConfig", "EstimatorCounters", "EstimatorModel",
    "GyroSample", "InputSample", "Measurement", "PayloadEKF", "PayloadPositionSample",
    "QuadPoseSample", "Quat", "Sample", "StateEstimate", "Vec3", "quat_wxyz_to_euler_zyx",
]

_LOAD_POS_IDX = np.arange(S.LOAD_POS.start, S.LOAD_POS.stop)
_QUAD_POS_IDX = np.arange(S.QUAD_POS.start, S.QUAD_POS.stop)
_POS_VEL_IDX = np.r_[_LOAD_POS_IDX, _QUAD_POS_IDX]
_VEL_IDX = np.r_[
    np.arange(S.LOAD_VEL.start, S.LOAD_VEL.stop), np.arange(S.QUAD_VEL.start, S.QUAD_VEL.stop)
]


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
    rates), ``covariance`` (18x18) its covariance, ``force_bias_n`` (6) the estimated external
    forces on the payload then the vehicle (world [N], zeros without the bias states),
    ``tension_n`` the cable tension [N] (0 when slack), ``payload_age_s`` the age of the last
    fused payload fix [s].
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
        self._fns = build_kernels(self.params, self.model, cfg)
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
        #: continuous process-noise density (diagonal), Q_d = diag(q) h, by (payload agile,
        #: vehicle agile)
        self._q_density: dict[tuple[bool, bool], np.ndarray] = {}
        for agile_load in (False, True):
            for agile_quad in (False, True):
                qa = q.copy()
                if cfg.estimate_force_bias and agile_load:
                    qa[BIAS_LOAD] = cfg.agile_load_force_noise_n_rt_hz**2
                if cfg.estimate_force_bias and agile_quad:
                    qa[BIAS_QUAD] = cfg.agile_quad_force_noise_n_rt_hz**2
                self._q_density[agile_load, agile_quad] = qa
        thrust0 = (
            self.params.hover_thrust_n if cfg.initial_thrust_n is None else cfg.initial_thrust_n
        )
        #: the commanded inputs; the hover (or initial) thrust before the first
        self._inputs = InputTimeline(np.array([0.0, 0.0, 0.0, thrust0]))
        self._first_pose: QuadPoseSample | None = None
        self._first_payload: PayloadPositionSample | None = None
        self._last_attitude: AttitudeSample | None = None
        self._last_gyro: GyroSample | None = None
        #: the measurements and the node after each
        self._window = EventWindow()
        # the last forward prediction of estimate(), continued while no event comes in
        self._forecast: Node | None = None
        self._forecast_base: Node | None = None
        #: the counts behind :attr:`counters`, by EstimatorCounters field name
        self._count: collections.Counter[str] = collections.Counter()

    # -- public API ----------------------------------------------------------------------------

    @property
    def initialized(self) -> bool:
        """Whether the filter has its first vehicle pose, payload fix and attitude."""
        return bool(self._window)

    def prepare(self) -> None:
        """Compile (or load) every kernel now: the slack step, say, is first needed mid-flight,
        when the cable first goes slack. Blocking (runs the C compiler): call it off the event
        loop."""
        fns = self._fns
        for fc in (*fns.steps.values(), *fns.updates.values(), *fns.accel_updates.values(),
                   fns.constrain, fns.tension):
            if fc is not None:
                fc.prepare()

    @property
    def counters(self) -> EstimatorCounters:
        """How many samples were fused, rejected (and why), replayed."""
        return EstimatorCounters(**{f.name: self._count[f.name]
                                    for f in dataclasses.fields(EstimatorCounters)})

    @property
    def state_size(self) -> int:
        """Size of the filter state (18, or 24 with the force bias)."""
        return self._n

    def add(self, sample: Sample) -> bool:
        """Offer one sample (any order, any delay within ``history_s``).

        Parameters
        ----------
        sample : Sample
            A measurement or a commanded input, internal frames, vehicle clock [s].

        Returns
        -------
        bool
            True if it was used (fused, or the input stored).
        """
        if not is_finite(sample):
            self._count["rejected_nonfinite"] += 1
            return False
        if isinstance(sample, InputSample):
            return self._add_input(sample)
        if not self._window:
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
        one per fix and per attitude sample that came before it.

        Parameters
        ----------
        samples : sequence of Measurement
            The samples (internal frames, vehicle clock [s]), in any order.

        Returns
        -------
        int
            The number used (the others were too old, duplicates, non-finite or gated).
        """
        if not self._window or len(samples) < 2:
            return sum(self.add(s) for s in samples)
        first: int | None = None
        new: set[int] = set()
        for s in samples:
            if not is_finite(s):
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
        """Put ``sample`` into the window; its index, or None if it is too old or a duplicate
        (counted)."""
        i = self._window.insert(sample)
        if i == "too_old":
            self._count["rejected_too_old"] += 1
            return None
        if i == "duplicate":
            self._count["duplicates"] += 1
            return None
        return i

    def estimate(self, t_s: float) -> StateEstimate | None:
        """The estimate at ``t_s`` [s]: the newest node at or before ``t_s`` predicted forward
        through the commanded inputs. Before the history it is the oldest node.

        Parameters
        ----------
        t_s : float
            Vehicle time [s].

        Returns
        -------
        StateEstimate or None
            None before the filter is initialised.
        """
        w = self._window
        if not w:
            return None
        base = w.nodes[w.index_at(t_s)]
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

    def _add_input(self, s: InputSample) -> bool:
        t = float(s.t_s)
        w = self._window
        if w and t < w.times[0]:
            self._count["rejected_too_old"] += 1
            return False
        if not self._inputs.add(t, input_vector(s)):
            self._count["duplicates"] += 1
            return False
        self._count["inputs"] += 1
        if w and t < w.times[-1]:
            # nodes after t were predicted with the old input: replay them
            self._replay(w.first_after(t))
        if not w:
            self._inputs.trim(t - self.config.history_s)
        self._forecast = None
        return True

    def _replay(self, i: int, new: frozenset[int] | set[int] = frozenset()) -> int:
        """Recompute nodes ``i..`` from node ``i-1``; ``new``: ids of the samples offered now
        (counted as fused or rejected; the others as replayed). Returns how many of the new ones
        were used."""
        r = self._window.replay(i, self, new)
        if r.rewound:
            self._count["rewinds"] += 1
        self._count["replayed_events"] += r.replayed
        self._forecast = None
        return r.used

    def _add_before_init(self, s: Measurement) -> bool:
        if isinstance(s, QuadPoseSample):
            self._first_pose = s
        elif isinstance(s, PayloadPositionSample):
            self._first_payload = s
        elif isinstance(s, AttitudeSample):
            self._last_attitude = s
        elif isinstance(s, GyroSample):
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
        x, taut, cable = self._constrain(x, self._initial_cable_m(pose, payload), False)
        t0 = max(float(pose.t_s), float(payload.t_s))
        node = Node(
            t_s=t0, x=x, P=np.diag(sig**2), taut=taut, last_payload_t_s=float(payload.t_s),
            reject_run=(0,) * len(STREAMS), cable_m=cable,
            cable_known=taut and self.config.payload_hangs(x[S.LOAD_POS], x[S.QUAD_POS]),
        )
        self._window.reset(node)
        self._inputs.trim(t0)

    def _initial_cable_m(self, pose: QuadPoseSample, payload: PayloadPositionSample) -> float:
        """The cable length [m] the filter starts with: the measured distance when the first
        fixes show the payload hanging (see ``EstimatorConfig.hanging_above_ground_m``), else
        the nominal one (a payload on the ground, a slack cable)."""
        nominal = self.params.cable_length_m
        load, quad = payload.pos_m, pose.pos_m
        d = math.dist(load, quad)
        hanging = self.config.payload_hangs(load, quad) and self._plausible_cable(d)
        return d if hanging else nominal

    def _constrain(self, x: np.ndarray, cable_m: float,
                   known: bool) -> tuple[np.ndarray, bool, float]:
        """After a position update: the state (projected onto the cable when taut), whether the
        cable is taut, and the learnt cable length [m] (the true cable is known to about 1 %:
        learnt from the fused positions, or the projection onto the nominal length fights the
        mocap and biases the velocities); ``known``: the cable has been taut with the payload
        hanging (learnt by ``CABLE_LENGTH_GAIN``, else by ``CABLE_LENGTH_GAIN_LIFTING``)."""
        fn = self._fns.constrain
        if fn is None:
            return x, True, cable_m
        gain = CABLE_LENGTH_GAIN if known else CABLE_LENGTH_GAIN_LIFTING
        xo, taut, cable = fn(x, cable_m, gain)
        return np.asarray(xo, dtype=float).ravel(), bool(float(taut)), float(cable)

    @property
    def cable_length_m(self) -> float:
        """The cable length [m] learnt so far (the nominal one before initialisation)."""
        w = getattr(self, "_window", None)
        return w.nodes[-1].cable_m if w else self.params.cable_length_m

    def _trim(self) -> None:
        base_t = self._window.trim(self.config.history_s)
        if base_t is not None:
            self._inputs.trim(base_t)

    def process(self, prev: Node, s: Measurement, first: bool) -> tuple[Node, bool]:
        """The node after the measurement ``s`` from ``prev`` (the window's
        :class:`~tpf_offboard.estimation.history.NodeProcessor`), and whether ``s`` was used.

        Parameters
        ----------
        prev : Node
            The node before ``s``.
        s : Measurement
            The sample.
        first : bool
            Whether it is offered for the first time (not replayed).

        Returns
        -------
        tuple of (Node, bool)
            The new node and whether ``s`` was used.
        """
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
        elif isinstance(s, GyroSample):
            ok = self._update(node, "gyro", s.rate_flu_rad_s, first)
        else:
            ok = self._update_accel(node, s, first)
        if ok and first:
            self._count["fused"] += 1
        if ok and self.model == "rigid" and not isinstance(s, (GyroSample, AccelSample)):
            node.x, node.taut, node.cable_m = self._constrain(node.x, node.cable_m,
                                                              node.cable_known)
            if not node.taut and not node.cable_known and self._lifted(node.x):
                # the cable lifts the payload though the length says slack: a cable shorter
                # than the mission's, measured now by the payload's distance
                node.x, node.taut, node.cable_m = self._constrain(
                    node.x, math.dist(node.x[S.LOAD_POS], node.x[S.QUAD_POS]), False)
            node.cable_known = node.cable_known or (node.taut and self.config.payload_hangs(
                node.x[S.LOAD_POS], node.x[S.QUAD_POS]))
        return node, ok

    def _lifted(self, x: np.ndarray) -> bool:
        """Whether the state shows the payload being lifted by its cable: hanging (see
        ``EstimatorConfig.payload_hangs``), rising faster than ``LIFT_OFF_RISE_M_S``, at a
        distance within ``CABLE_LENGTH_TOLERANCE`` of the nominal length."""
        load, quad = x[S.LOAD_POS], x[S.QUAD_POS]
        d = math.dist(load, quad)
        return (self.config.payload_hangs(load, quad)
                and float(x[S.LOAD_VEL][2]) > LIFT_OFF_RISE_M_S and self._plausible_cable(d))

    def _plausible_cable(self, length_m: float) -> bool:
        """Whether a measured length [m] is within ``CABLE_LENGTH_TOLERANCE`` of the nominal
        cable (the kernels' learning applies the same bound)."""
        return abs(length_m / self.params.cable_length_m - 1.0) < CABLE_LENGTH_TOLERANCE

    def _update_accel(self, node: Node, s: AccelSample, first: bool) -> bool:
        """The accelerometer's update at ``node`` (the taut or slack model as the node's cable
        is), with the input in effect at the sample's time."""
        if not self.config.use_accel:
            if first:
                self._count["rejected_outlier"] += 1
            return False
        mode = "taut" if node.taut or self.model != "rigid" else "slack"
        x_new, P_new, d2, nu, s_inv = self._fns.accel_updates[mode](
            node.x, node.P, s.specific_force_flu_m_s2, self._inputs.at(node.t_s))
        nu = np.asarray(nu, dtype=float).ravel()
        # A force that starts is a run of alike innovations, which re-locks the accelerometer
        # after a few samples; a shock is one sample the model cannot have (the rigid cable's
        # inelastic jerk at a lift-off, a touchdown: the plant's velocity jumps within one
        # physics step, and the sample that falls on it reads hundreds of m/s^2). Counted in
        # that run, it was fused by the re-lock, full gain, and threw the force biases to
        # hundreds of newtons. So a gated sample unlike the run's last one (their difference,
        # of covariance about 2 S, beyond the gate) starts a run of its own.
        prev = node.accel_run_innovation
        alike = True
        if prev is not None:
            diff = nu - prev
            alike = 0.5 * float(diff @ np.asarray(s_inv, dtype=float) @ diff) <= \
                self.config.gate_chi2
        used = self._gated(node, "accel", (x_new, P_new, d2), first, run_alike=alike)
        node.accel_run_innovation = None if used else nu
        return used

    def _update(self, node: Node, stream: str, z: Vec3 | np.ndarray, first: bool) -> bool:
        """Linear update of the stream's three states with ``z`` (3), gated; replaces
        ``node``'s arrays."""
        return self._gated(node, stream, self._fns.updates[stream](node.x, node.P, z), first)

    def _agility(self, node: Node, load: bool, d2: float) -> None:
        """Follow the running mean of the stream's squared distances (gated or not: a push
        is gated at first) and keep that body's force bias agile while it is high."""
        cfg = self.config
        a = cfg.agile_innovation_weight
        if load:
            node.innovation_load += a * (d2 - node.innovation_load)
            if node.innovation_load > cfg.agile_load_trigger_chi2:
                if node.t_s >= node.agile_load_until_s:
                    self._inflate(node, BIAS_LOAD, cfg.agile_load_jump_std_n)
                node.agile_load_until_s = node.t_s + cfg.agile_hold_s
        else:
            node.innovation_quad += a * (d2 - node.innovation_quad)
            if node.innovation_quad > cfg.agile_quad_trigger_chi2:
                if node.t_s >= node.agile_quad_until_s:
                    self._inflate(node, BIAS_QUAD, cfg.agile_quad_jump_std_n)
                node.agile_quad_until_s = node.t_s + cfg.agile_hold_s

    def _inflate(self, node: Node, idx: slice, std_n: float) -> None:
        """Grow the covariance of the force bias ``idx`` by ``std_n`` [N] per component (a new
        array: stored nodes are never mutated)."""
        if self._n <= S.N_PLANT or std_n <= 0.0:
            return
        P = node.P.copy()
        k = np.arange(idx.start, idx.stop)
        P[k, k] += std_n**2
        node.P = P

    def _gated(self, node: Node, stream: str, out: Sequence[np.ndarray], first: bool,
               run_alike: bool = True) -> bool:
        """Apply an update's ``(x_new, P_new, d2)`` to ``node`` unless the gate refuses it;
        ``run_alike``: a gated sample continues the stream's run of gated samples (else it
        starts a new one)."""
        x_new, P_new, d2 = out
        si = STREAMS.index(stream)
        cfg = self.config
        if stream in ("payload", "accel") and float(d2) <= cfg.agile_gate_chi2:
            self._agility(node, stream == "payload", float(d2))
        run = list(node.reject_run)
        # the payload re-locks by time too: counted in samples alone, a run of gated fixes
        # under packet loss outlasts max_payload_age_s and trips a false "payload lost"
        relock = stream == "payload" and \
            node.t_s - node.last_payload_t_s >= 0.5 * self.config.max_payload_age_s
        agile = (stream == "payload" and node.t_s < node.agile_load_until_s) or \
            (stream == "accel" and node.t_s < node.agile_quad_until_s)
        if float(d2) > (cfg.agile_gate_chi2 if agile else cfg.gate_chi2):
            run[si] = run[si] + 1 if run_alike else 1
            limit = (self.config.accel_gate_max_consecutive if stream == "accel"
                     else self.config.gate_max_consecutive)
            if run[si] <= limit and not relock:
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

    def _predict(self, prev: Node, t_s: float) -> Node:
        """New node at ``t_s`` >= ``prev.t_s``: RK4 steps of at most ``max_step_s``, split at
        every input change in between (each input holds from its timestamp on)."""
        x, P, taut = prev.x, prev.P, prev.taut
        q = self._q_density[prev.t_s < prev.agile_load_until_s,
                            prev.t_s < prev.agile_quad_until_s]
        for dt, u in self._inputs.segments(prev.t_s, t_s):
            steps = max(1, math.ceil(dt / self.config.max_step_s - 1e-9))
            h = dt / steps
            for _ in range(steps):
                x, P, taut = self._step(x, P, u, taut, h, prev.cable_m, q)
        return Node(t_s=t_s, x=x, P=P, taut=taut, last_payload_t_s=prev.last_payload_t_s,
                    reject_run=prev.reject_run, cable_m=prev.cable_m,
                    innovation_load=prev.innovation_load, innovation_quad=prev.innovation_quad,
                    agile_load_until_s=prev.agile_load_until_s,
                    agile_quad_until_s=prev.agile_quad_until_s,
                    accel_run_innovation=prev.accel_run_innovation,
                    cable_known=prev.cable_known)

    def _step(
        self, x: np.ndarray, P: np.ndarray, u: np.ndarray, taut: bool, h: float, cable_m: float,
        q: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray, bool]:
        """One RK4 step of ``h`` [s] with the input ``u`` and the process-noise density ``q``
        (n,), switching the cable mode as the plant does."""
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
        # the diagonal as a strided view (fancy indexing of .flat costs 3x more)
        Pn.reshape(-1)[:: self._n + 1] += q * h
        return xn, Pn, taut

    def _output(self, node: Node, t_s: float) -> StateEstimate:
        x, P, cfg = node.x, node.P, self.config
        tension = 0.0
        if node.taut:
            tension = max(float(np.asarray(self._fns.tension(x, self._inputs.at(t_s))).ravel()[0]),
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
