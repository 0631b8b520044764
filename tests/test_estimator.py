"""The payload EKF against CablePlant truth: accuracy, latency, dropouts, bad samples, and the
agreement of its prediction with the plant's integration (one model, one source of truth)."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass

import numpy as np
import pytest

from tpf_offboard.core import state as S
from tpf_offboard.core.compiled import find_compiler
from tpf_offboard.core.params import VehicleParams
from tpf_offboard.dynamics.models import hover_state
from tpf_offboard.dynamics.plant import CablePlant
from tpf_offboard.estimation.ekf import (
    AttitudeSample,
    EstimatorConfig,
    GyroSample,
    InputSample,
    PayloadEKF,
    PayloadPositionSample,
    QuadPoseSample,
    Sample,
    StateEstimate,
    quat_wxyz_to_euler_zyx,
)
from tpf_offboard.mavlink import frames as F

PLANT_DT_S = 0.001
CONTROL_DT_S = 0.005
MOCAP_HZ = 120.0
ATTITUDE_HZ = 250.0
POS_STD_M = 0.001
ANGLE_STD_RAD = math.radians(0.2)
GYRO_STD_RAD_S = 0.01
SETTLE_S = 1.0


@dataclass(frozen=True)
class Truth:
    """Plant trajectory at the plant step: times (N), states (N x 18), tension (N); and the
    commanded inputs at the control rate: times (M), inputs (M x 4)."""

    t_s: np.ndarray
    x: np.ndarray
    tension_n: np.ndarray
    u_t_s: np.ndarray
    u: np.ndarray

    def at(self, t_s: float) -> np.ndarray:
        return np.asarray(self.x[round(t_s / PLANT_DT_S)])


def _attitude_ref(scenario: str, t_s: float) -> np.ndarray:
    if scenario == "maneuver":
        # rocking in roll and pitch, yaw turning through +-pi (wrap)
        return np.array([
            math.radians(5.0) * math.sin(2 * math.pi * 0.3 * t_s),
            math.radians(8.0) * math.sin(2 * math.pi * 0.5 * t_s),
            3.0 + 0.6 * t_s,
        ])
    return np.zeros(3)


def simulate_truth(
    p: VehicleParams,
    scenario: str,
    duration_s: float = 5.0,
    plant_params: VehicleParams | None = None,
    inputs: Truth | None = None,
    model: str = "rigid",
) -> Truth:
    """Closed-loop truth (attitude PD + altitude hold computed from the true state) or, with
    ``inputs``, the open-loop replay of another truth's command sequence."""
    x0 = hover_state(p, (0.0, 0.0, 2.0))
    if scenario == "hover_swing":
        a = math.radians(15.0)  # released at rest 15 deg off the vertical
        x0[S.LOAD_POS] = x0[S.QUAD_POS] + p.cable_length_m * np.array(
            [math.sin(a), 0.0, -math.cos(a)])
    else:
        x0[S.YAW] = 3.0
    plant = CablePlant(plant_params or p, model, PLANT_DT_S, x0)  # type: ignore[arg-type]
    J = np.array(p.inertia_kg_m2)
    n = round(duration_s / PLANT_DT_S)
    per = round(CONTROL_DT_S / PLANT_DT_S)
    ts, xs, tens, uts, us = [], [], [], [], []
    u = np.zeros(4)
    for k in range(n + 1):
        t = k * PLANT_DT_S
        x = plant.state
        if k % per == 0:
            if inputs is not None:
                u = inputs.u[k // per]
            else:
                e = _attitude_ref(scenario, t) - x[S.EULER]
                e[2] = (e[2] + math.pi) % (2 * math.pi) - math.pi
                tau = J * (100.0 * e - 20.0 * x[S.RATE])
                thrust = (p.hover_thrust_n / (math.cos(x[S.ROLL]) * math.cos(x[S.PITCH]))
                          + 4.0 * (2.0 + p.cable_length_m - x[S.QUAD_POS][2])
                          - 3.0 * x[S.QUAD_VEL][2])
                u = np.r_[tau, thrust]
            uts.append(t)
            us.append(u.copy())
        ts.append(t)
        xs.append(x.copy())
        if k < n:
            plant.step(u)
        tens.append(plant.tension_n)
    return Truth(np.array(ts), np.array(xs), np.array(tens), np.array(uts), np.array(us))


def sensor_samples(
    truth: Truth, rng: np.random.Generator, noise: bool = True
) -> list[Sample]:
    """Mocap of both bodies at 120 Hz, attitude and gyro at 250 Hz, time-stamped at the plant
    step they were taken."""
    ps = POS_STD_M if noise else 0.0
    ang = ANGLE_STD_RAD if noise else 0.0
    gy = GYRO_STD_RAD_S if noise else 0.0
    end = float(truth.t_s[-1])
    out: list[Sample] = []

    def snap(t: float) -> float:
        return round(t / PLANT_DT_S) * PLANT_DT_S

    for t in np.arange(0.0, end, 1.0 / MOCAP_HZ):
        ts = snap(float(t))
        x = truth.at(ts)
        out.append(QuadPoseSample(ts, _v3(x[S.QUAD_POS] + rng.normal(0, ps, 3))))
        out.append(PayloadPositionSample(ts, _v3(x[S.LOAD_POS] + rng.normal(0, ps, 3))))
    for t in np.arange(0.0, end, 1.0 / ATTITUDE_HZ):
        ts = snap(float(t))
        x = truth.at(ts)
        q = F.quat_enu_flu_from_euler(x[S.EULER] + rng.normal(0, ang, 3))
        out.append(AttitudeSample(ts, (float(q[0]), float(q[1]), float(q[2]), float(q[3]))))
        out.append(GyroSample(ts, _v3(x[S.RATE] + rng.normal(0, gy, 3))))
    return out


def _v3(a: np.ndarray) -> tuple[float, float, float]:
    return (float(a[0]), float(a[1]), float(a[2]))


@dataclass(frozen=True)
class Run:
    t_s: np.ndarray
    err: np.ndarray  # N x 18, estimate - truth (angles wrapped)
    estimates: list[StateEstimate]
    ekf: PayloadEKF
    tension_err_n: np.ndarray

    def rms(self, sl: slice, after_s: float = SETTLE_S) -> float:
        e = self.err[self.t_s > after_s][:, sl]
        return float(math.sqrt(np.mean(np.sum(e**2, axis=1))))

    def max_abs(self, sl: slice, after_s: float = SETTLE_S) -> float:
        return float(np.max(np.abs(self.err[self.t_s > after_s][:, sl])))


def run_filter(
    truth: Truth,
    samples: Sequence[Sample],
    delivery_s: Sequence[float] | None = None,
    config: EstimatorConfig | None = None,
    params: VehicleParams | None = None,
    model: str = "rigid",
    restamp: Callable[[Sample, float], Sample] | None = None,
    batch: bool = False,
) -> Run:
    """Deliver ``samples`` at ``delivery_s`` (default: their timestamps) to a filter running with
    the control loop: at each control tick, the due samples (``batch``: in one add_batch), the
    commanded input, estimate()."""
    p = params or VehicleParams()
    ekf = PayloadEKF(p, config or EstimatorConfig(), model)  # type: ignore[arg-type]
    deliv = list(delivery_s) if delivery_s is not None else [s.t_s for s in samples]
    order = np.argsort(np.asarray(deliv), kind="stable")
    j = 0
    ts, errs, ests, terr = [], [], [], []
    for k, tc in enumerate(truth.u_t_s):
        due: list[Sample] = []
        while j < len(order) and deliv[order[j]] <= tc + 1e-9:
            s = samples[order[j]]
            due.append(restamp(s, deliv[order[j]]) if restamp else s)
            j += 1
        if batch:
            ekf.add_batch(due)  # type: ignore[arg-type]
        else:
            for s in due:
                ekf.add(s)
        u = truth.u[k]
        ekf.add(InputSample(float(tc), float(u[3]), _v3(u[:3])))
        est = ekf.estimate(float(tc))
        if est is None:
            continue
        d = est.x - truth.at(float(tc))
        d[S.EULER] = (d[S.EULER] + math.pi) % (2 * math.pi) - math.pi
        ts.append(tc)
        errs.append(d)
        ests.append(est)
        terr.append(est.tension_n - truth.tension_n[round(tc / PLANT_DT_S)])
    return Run(np.array(ts), np.array(errs), ests, ekf, np.array(terr))


@pytest.fixture(scope="module")
def params() -> VehicleParams:
    return VehicleParams()


@pytest.fixture(scope="module")
def truths(params: VehicleParams) -> dict[str, Truth]:
    return {sc: simulate_truth(params, sc) for sc in ("hover_swing", "maneuver")}


# --- helpers -----------------------------------------------------------------------------------


def test_quat_to_euler_matches_frames() -> None:
    rng = np.random.default_rng(1)
    for _ in range(200):
        e = np.array(
            [rng.uniform(-1.2, 1.2), rng.uniform(-1.4, 1.4), rng.uniform(-math.pi, math.pi)])
        q = F.quat_enu_flu_from_euler(e)
        got = quat_wxyz_to_euler_zyx(q)
        assert np.allclose(got, e, atol=1e-9)
        # a non-unit quaternion is normalised; -q is the same rotation
        assert np.allclose(quat_wxyz_to_euler_zyx(-3.0 * q), e, atol=1e-9)


# --- one source of truth -------------------------------------------------------------------------


@pytest.mark.parametrize("model", ["rigid", "paper"])
def test_prediction_equals_plant_integration(
    params: VehicleParams, truths: dict[str, Truth], model: str
) -> None:
    """Initialised exactly and fed only the inputs, the filter's prediction is the plant's RK4
    integration of the same model (same step) over the same command sequence."""
    ref = simulate_truth(params, "maneuver", 2.0, inputs=truths["maneuver"], model=model)
    x0 = ref.x[0]
    cfg = EstimatorConfig(max_step_s=PLANT_DT_S)
    ekf = PayloadEKF(params, cfg, model)  # type: ignore[arg-type]
    q = F.quat_enu_flu_from_euler(x0[S.EULER])
    ekf.add(AttitudeSample(0.0, (float(q[0]), float(q[1]), float(q[2]), float(q[3]))))
    ekf.add(GyroSample(0.0, _v3(x0[S.RATE])))
    ekf.add(QuadPoseSample(0.0, _v3(x0[S.QUAD_POS])))
    ekf.add(PayloadPositionSample(0.0, _v3(x0[S.LOAD_POS])))
    assert ekf.initialized
    worst = 0.0
    for k, tc in enumerate(ref.u_t_s):
        u = ref.u[k]
        ekf.add(InputSample(float(tc), float(u[3]), _v3(u[:3])))
        est = ekf.estimate(float(tc))
        assert est is not None
        worst = max(worst, float(np.max(np.abs(est.x - ref.at(float(tc))))))
    # the trajectory moves by metres and radians; the two integrations agree to rounding
    assert worst < 1e-9
    assert float(np.max(np.abs(ref.x[-1] - ref.x[0]))) > 0.5


# --- accuracy ------------------------------------------------------------------------------------


@pytest.mark.parametrize("scenario", ["hover_swing", "maneuver"])
def test_tracking_accuracy(truths: dict[str, Truth], scenario: str) -> None:
    truth = truths[scenario]
    run = run_filter(truth, sensor_samples(truth, np.random.default_rng(2)))
    assert run.rms(S.LOAD_POS) < 0.003
    assert run.rms(S.LOAD_VEL) < 0.03
    assert run.rms(S.QUAD_POS) < 0.003
    assert run.rms(S.QUAD_VEL) < 0.03
    assert math.degrees(run.max_abs(S.EULER)) < 0.5
    assert run.rms(S.RATE) < 0.03
    # tension (truth 1.1..1.5 N as the payload swings)
    settled = run.t_s > SETTLE_S
    assert float(np.sqrt(np.mean(run.tension_err_n[settled] ** 2))) < 0.05
    last = run.estimates[-1]
    assert last.converged and last.taut and not last.payload_lost
    assert not run.estimates[0].converged  # zero initial velocities are uncertain
    assert np.all(np.isfinite(last.covariance))
    c = run.ekf.counters
    assert c.rejected_nonfinite == 0 and c.rejected_too_old == 0
    assert c.rejected_outlier < 0.005 * c.fused  # the gate (99.9 %) hardly bites good data


def test_yaw_wraps_and_state_yaw_stays_continuous(truths: dict[str, Truth]) -> None:
    truth = truths["maneuver"]
    assert float(truth.x[-1, S.YAW]) > math.pi + 0.5  # the truth crossed +pi
    run = run_filter(truth, sensor_samples(truth, np.random.default_rng(3)))
    yaw = np.array([e.x[S.YAW] for e in run.estimates])
    assert float(np.max(np.abs(np.diff(yaw)))) < 0.05  # no 2 pi jumps
    assert math.degrees(run.max_abs(slice(S.YAW, S.YAW + 1))) < 0.5


# --- latency -------------------------------------------------------------------------------------


def test_latency_with_jitter_and_reordering(truths: dict[str, Truth]) -> None:
    """Every sample 20 ms late plus 0..10 ms jitter (so they arrive out of order)."""
    truth = truths["maneuver"]
    rng = np.random.default_rng(4)
    samples = sensor_samples(truth, rng)
    deliv = [s.t_s + 0.020 + rng.uniform(0.0, 0.010) for s in samples]
    comp = run_filter(truth, samples, deliv)
    ignored = run_filter(
        truth, samples, deliv, restamp=lambda s, t: dataclasses.replace(s, t_s=t))
    assert comp.ekf.counters.rewinds > 100  # reordering really happened
    assert comp.rms(S.LOAD_POS) < 0.003
    assert comp.rms(S.LOAD_VEL) < 0.03
    assert math.degrees(comp.max_abs(S.EULER)) < 0.5
    # ignoring the delay is several times worse
    assert ignored.rms(S.LOAD_POS) > 4.0 * comp.rms(S.LOAD_POS)
    assert ignored.rms(S.QUAD_POS) > 4.0 * comp.rms(S.QUAD_POS)


def test_out_of_order_delivery_gives_the_in_order_result(truths: dict[str, Truth]) -> None:
    truth = truths["hover_swing"]
    rng = np.random.default_rng(5)
    samples = sensor_samples(truth, rng)
    in_order = run_filter(truth, samples)
    # 30..60 ms late, so shuffled (the history is 0.5 s); the initialising samples come first
    deliv = [s.t_s + 0.030 + rng.uniform(0.0, 0.030) if s.t_s > 0.01 else s.t_s
             for s in samples]
    late = run_filter(truth, samples, deliv)
    assert late.ekf.counters.rewinds > 1000
    # everything up to 4.9 s has arrived in both runs
    a = in_order.ekf.estimate(4.9)
    b = late.ekf.estimate(4.9)
    assert a is not None and b is not None
    assert float(np.max(np.abs(a.x - b.x))) < 1e-9
    assert float(np.max(np.abs(a.covariance - b.covariance))) < 1e-12


def test_batches_give_the_one_by_one_result_with_fewer_replays(
        truths: dict[str, Truth]) -> None:
    """The plant's datagrams: each control period's samples together, the mocap 5 ms late."""
    truth = truths["maneuver"]
    rng = np.random.default_rng(8)
    samples = sensor_samples(truth, rng)
    deliv = [s.t_s + (0.005 if isinstance(s, (QuadPoseSample, PayloadPositionSample)) else 0.0)
             for s in samples]
    one = run_filter(truth, samples, deliv)
    many = run_filter(truth, samples, deliv, batch=True)
    a, b = one.ekf.counters, many.ekf.counters
    assert a.fused == b.fused > 0.9 * len(samples)
    assert (a.rejected_outlier, a.duplicates, a.rejected_too_old) == \
        (b.rejected_outlier, b.duplicates, b.rejected_too_old)
    assert float(np.max(np.abs(one.err - many.err))) < 1e-9
    assert b.rewinds < a.rewinds
    # each late fix replayed the newer attitude/gyro events one by one; a batch replays once
    assert b.replayed_events < 0.6 * a.replayed_events, (a, b)


# --- dropouts ------------------------------------------------------------------------------------


def test_payload_dropout_predicts_through_the_model(truths: dict[str, Truth]) -> None:
    truth = truths["hover_swing"]
    gap = (3.0, 3.3)
    samples = [
        s for s in sensor_samples(truth, np.random.default_rng(6))
        if not (isinstance(s, PayloadPositionSample) and gap[0] <= s.t_s < gap[1])
    ]
    cfg = EstimatorConfig(max_payload_age_s=0.2)
    run = run_filter(truth, samples, config=cfg)
    in_gap = (run.t_s >= gap[0]) & (run.t_s < gap[1])
    err = np.linalg.norm(run.err[in_gap][:, S.LOAD_POS], axis=1)
    assert float(np.max(err)) < 0.02
    ages = np.array([e.payload_age_s for e in run.estimates])
    lost = np.array([e.payload_lost for e in run.estimates])
    assert float(np.max(ages[in_gap])) > 0.29
    assert np.all(np.diff(ages[in_gap]) > 0)  # grows through the gap
    assert not lost[run.t_s < gap[0]].any()
    assert lost[in_gap & (run.t_s > gap[0] + 0.21)].all()
    assert not lost[run.t_s > gap[1] + 0.02].any()  # back once the track returns
    assert run.rms(S.LOAD_POS, after_s=gap[1] + 0.2) < 0.003


def test_all_sensors_lost_estimate_stays_finite(truths: dict[str, Truth]) -> None:
    truth = truths["hover_swing"]
    samples = [s for s in sensor_samples(truth, np.random.default_rng(7)) if s.t_s < 2.0]
    run = run_filter(truth, samples)
    last = run.estimates[-1]
    assert np.all(np.isfinite(last.x)) and np.all(np.isfinite(last.covariance))
    assert last.payload_lost and not last.converged
    assert last.payload_age_s > 2.9


# --- bad samples ---------------------------------------------------------------------------------


def test_bad_samples_rejected_and_counted(truths: dict[str, Truth]) -> None:
    truth = truths["maneuver"]
    good = sensor_samples(truth, np.random.default_rng(8))
    nan = math.nan
    bad: list[Sample] = [
        PayloadPositionSample(2.0005, (nan, 0.0, 0.0)),
        QuadPoseSample(2.1005, (0.0, math.inf, 0.0)),
        AttitudeSample(2.2005, (0.0, 0.0, 0.0, 0.0)),
        GyroSample(2.3005, (0.0, 0.0, -math.inf)),
        PayloadPositionSample(nan, (0.0, 0.0, 0.0)),
        InputSample(2.4005, nan, (0.0, 0.0, 0.0)),
    ]
    outliers: list[Sample] = []
    for s in good:
        if isinstance(s, PayloadPositionSample) and 3.0 <= s.t_s < 3.05:
            outliers.append(dataclasses.replace(s, t_s=s.t_s + 0.0005,
                                                pos_m=(s.pos_m[0] + 0.3, s.pos_m[1], s.pos_m[2])))
    too_old = [dataclasses.replace(s, t_s=s.t_s - 1.0) for s in good if 4.0 <= s.t_s < 4.02]
    dups = [s for s in good if 1.5 <= s.t_s < 2.5]
    samples = good + bad + outliers + too_old + dups
    deliv = [s.t_s if math.isfinite(s.t_s) else 2.5 for s in good + bad + outliers]
    deliv += [s.t_s + 1.0 for s in too_old] + [s.t_s + 0.003 for s in dups]
    run = run_filter(truth, samples, deliv)
    c = run.ekf.counters
    assert c.rejected_nonfinite == len(bad)
    assert c.rejected_too_old == len(too_old)
    assert c.duplicates == len(dups)
    assert c.rejected_outlier >= len(outliers)
    assert c.forced_accepts == 0
    assert all(np.all(np.isfinite(e.x)) for e in run.estimates)
    assert run.rms(S.LOAD_POS) < 0.003
    assert run.max_abs(S.LOAD_POS, after_s=2.0) < 0.01
    clean = run_filter(truth, good)
    # duplicates and rejected samples change nothing
    assert abs(run.rms(S.LOAD_POS) - clean.rms(S.LOAD_POS)) < 2e-4


# --- model mismatch and the force bias -----------------------------------------------------------


def test_force_bias_absorbs_a_heavier_payload(params: VehicleParams) -> None:
    """The payload is 20 % heavier than the filter believes. Positions alone cannot tell extra
    weight on the payload from extra weight on the vehicle (an internal pull along the cable is
    unobservable), so what is asserted is the observable part: the total vertical force bias
    is the missing weight, and the state stays accurate. The tension keeps the model's mass error
    (documented limitation: no online mass estimate)."""
    heavy = params.replace(payload_mass_kg=params.payload_mass_kg * 1.2)
    truth = simulate_truth(params, "hover_swing", plant_params=heavy)
    samples = sensor_samples(truth, np.random.default_rng(9))
    run = run_filter(truth, samples)
    missing_weight_n = 0.2 * params.hover_tension_n  # about 0.26 N
    bias = run.estimates[-1].force_bias_n
    assert abs(bias[2] + bias[5] + missing_weight_n) < 0.08
    assert run.rms(S.LOAD_POS, after_s=2.0) < 0.003
    assert run.rms(S.LOAD_VEL, after_s=2.0) < 0.03
    settled = run.t_s > 2.0
    assert float(np.sqrt(np.mean(run.tension_err_n[settled] ** 2))) < 0.3


# --- initialisation and the cable modes ----------------------------------------------------------


def test_initialisation_needs_pose_payload_and_attitude(params: VehicleParams) -> None:
    ekf = PayloadEKF(params)
    assert ekf.estimate(0.0) is None
    assert not ekf.add(QuadPoseSample(0.0, (0.0, 0.0, 3.0)))
    assert not ekf.add(PayloadPositionSample(0.0, (0.0, 0.0, 2.0)))
    assert ekf.estimate(0.0) is None  # no attitude yet
    assert ekf.add(AttitudeSample(0.01, (1.0, 0.0, 0.0, 0.0)))
    est = ekf.estimate(0.01)
    assert est is not None and est.taut
    assert est.tension_n == pytest.approx(params.hover_tension_n, rel=1e-6)
    assert np.allclose(est.x[S.LOAD_VEL], 0.0) and np.allclose(est.x[S.QUAD_VEL], 0.0)
    assert not est.converged
    assert ekf.counters.before_init == 2


@pytest.mark.parametrize("scale", [0.7, 0.9, 1.0, 1.1, 1.3])
def test_a_hanging_payload_starts_from_the_measured_cable_length(params: VehicleParams,
                                                                 scale: float) -> None:
    """The first fixes show the payload hanging (below the vehicle, off the ground) at a
    distance within the tolerance of the nominal cable: the filter starts with that distance as
    the length, the payload where the mocap put it, and the hover tension. (Projected onto the
    nominal length, a cable 10 % long put the payload 4 cm off its fix.) Off the tolerance, or
    with the floor unknown, it starts from the nominal length as before (and learns from
    there)."""
    nominal = params.cable_length_m
    quad, load = (0.0, 0.0, 3.0), (0.0, 0.0, 3.0 - scale * nominal)
    ekf = PayloadEKF(params, EstimatorConfig(ground_z_m=0.0))
    ekf.add(QuadPoseSample(0.0, quad, quat_wxyz=(1.0, 0.0, 0.0, 0.0)))
    ekf.add(PayloadPositionSample(0.0, load))
    est = ekf.estimate(0.0)
    assert est is not None and est.taut
    assert ekf.cable_length_m == pytest.approx(scale * nominal, abs=1e-12)
    assert np.allclose(est.x[S.LOAD_POS], load, atol=1e-12)
    assert est.tension_n == pytest.approx(params.hover_tension_n, rel=1e-6)
    for cfg in (EstimatorConfig(), EstimatorConfig(ground_z_m=0.0)):
        far = PayloadEKF(params, cfg)
        far.add(QuadPoseSample(0.0, quad, quat_wxyz=(1.0, 0.0, 0.0, 0.0)))
        far.add(PayloadPositionSample(0.0, (0.0, 0.0, 3.0 - (scale if cfg.ground_z_m is None
                                                              else 1.5) * nominal)))
        # the nominal length (one learning step from it at most), not the measured one
        assert abs(far.cable_length_m - nominal) <= 0.01 * abs(scale - 1.0) * nominal + 1e-12


#: the lift-off tests' climb: from this height above the payload on the floor [m], at this
#: rate [m/s]
LIFT_START_Z_M = 0.1
LIFT_CLIMB_M_S = 0.3


def _lift_off(ekf: PayloadEKF, params: VehicleParams, true_m: float, end_s: float, seed: int,
              hold_z_m: float = math.inf) -> Iterator[tuple[float, float]]:
    """Feed ``ekf`` a vehicle climbing straight above its payload on the floor (from
    ``LIFT_START_Z_M`` at ``LIFT_CLIMB_M_S``, up to ``hold_z_m`` [m]) on a cable ``true_m``
    [m] long: the thrust, then both mocap streams at 120 Hz with noise, until ``end_s`` [s];
    after each instant yield its time [s] and the payload's true height [m]."""
    rng = np.random.default_rng(seed)
    for k in range(round(end_s * 120.0) + 1):
        t = k / 120.0
        qz = min(LIFT_START_Z_M + LIFT_CLIMB_M_S * t, hold_z_m)
        lz = max(0.0, qz - true_m)
        ekf.add(InputSample(t - 1e-4, params.hover_thrust_n + params.hover_tension_n
                            * (lz > 0.0), (0.0, 0.0, 0.0)))
        ekf.add(QuadPoseSample(t, _v3(np.array([0.0, 0.0, qz]) + rng.normal(0, POS_STD_M, 3)),
                               quat_wxyz=(1.0, 0.0, 0.0, 0.0)))
        ekf.add(PayloadPositionSample(t, _v3(np.array([0.0, 0.0, lz])
                                             + rng.normal(0, POS_STD_M, 3))))
        yield t, lz


@pytest.mark.parametrize("scale", [0.7, 1.0])
def test_a_lift_off_measures_a_cable_shorter_than_the_missions(params: VehicleParams,
                                                               scale: float) -> None:
    """The vehicle climbs at 0.3 m/s above its payload on the floor; the true cable is
    ``scale`` times the nominal one. Slack while the payload rests; once the payload rises off
    the floor with the vehicle the filter calls the cable taut and has learnt its length (the
    nominal length alone never calls a 30 % shorter cable taut: the payload was never "lifted").
    """
    true_m = scale * params.cable_length_m
    ekf = PayloadEKF(params, EstimatorConfig(ground_z_m=0.0))
    lift_s = (true_m - LIFT_START_Z_M) / LIFT_CLIMB_M_S
    states = []
    for t, lz in _lift_off(ekf, params, true_m, lift_s + 1.0, seed=3):
        est = ekf.estimate(t)
        if est is not None:
            states.append((t, lz, est.taut, ekf.cable_length_m))
    resting = [taut for t, lz, taut, _ in states if t < lift_s - 0.05]
    assert resting and not any(resting)
    _, lz_end, taut_end, cable_end = states[-1]
    assert lz_end > 0.25 and taut_end, states[-1]
    assert cable_end == pytest.approx(true_m, abs=0.01), states[-1]


def test_a_cable_longer_than_the_missions_is_learnt_soon_after_the_lift(
        params: VehicleParams) -> None:
    """The vehicle climbs at 0.3 m/s above its payload on the floor and holds 0.3 m above the
    lift; the true cable is 5 % longer than the mission's. Once the payload hangs the filter
    learns the length by ``CABLE_LENGTH_GAIN``: within 1 cm 3 s after the lift (measured 2.5
    mm short). At the lifting gain throughout (before) it was 3.7 cm short then, and in SITL a
    cable 1-5 cm short read as payload-force noise that fired the recovery's force trigger
    without a push (docs/estimation.md, "The cable's length")."""
    true_m = 1.05 * params.cable_length_m
    ekf = PayloadEKF(params, EstimatorConfig(ground_z_m=0.0))
    end_s = (true_m - LIFT_START_Z_M) / LIFT_CLIMB_M_S + 3.0
    for _ in _lift_off(ekf, params, true_m, end_s, seed=5, hold_z_m=true_m + 0.3):
        pass
    est = ekf.estimate(end_s)
    assert est is not None and est.taut
    assert ekf.cable_length_m == pytest.approx(true_m, abs=0.01)


def test_slack_cable_payload_on_the_ground(params: VehicleParams) -> None:
    """Vehicle resting beside its payload on the floor: slack cable, zero tension, and with the
    floor configured nothing falls through it."""
    ekf = PayloadEKF(params, EstimatorConfig(ground_z_m=0.0, initial_thrust_n=0.0))
    ekf.add(QuadPoseSample(0.0, (0.5, 0.0, 0.0), quat_wxyz=(1.0, 0.0, 0.0, 0.0)))
    ekf.add(PayloadPositionSample(0.0, (0.0, 0.0, 0.0)))
    rng = np.random.default_rng(10)
    for k in range(1, 241):
        t = k / 120.0
        ekf.add(InputSample(t - 1e-4, 0.0, (0.0, 0.0, 0.0)))
        ekf.add(QuadPoseSample(t, _v3(np.array([0.5, 0.0, 0.0]) + rng.normal(0, POS_STD_M, 3)),
                               quat_wxyz=(1.0, 0.0, 0.0, 0.0)))
        ekf.add(PayloadPositionSample(t, _v3(rng.normal(0, POS_STD_M, 3))))
    est = ekf.estimate(2.0)
    assert est is not None
    assert not est.taut and est.tension_n == 0.0
    assert abs(est.x[S.LOAD_POS][2]) < 0.003 and abs(est.x[S.QUAD_POS][2]) < 0.003
    assert float(np.max(np.abs(est.x[S.LOAD_VEL]))) < 0.03


def test_prepare_loads_every_kernel_before_the_first_sample(params: VehicleParams) -> None:
    """So that no control step pays for a compile (the slack step is first needed at take-off,
    mid-flight)."""
    ekf = PayloadEKF(params)
    fns = ekf._fns
    kernels = [*fns.steps.values(), *fns.updates.values(), fns.constrain, fns.tension]
    assert all(k is not None and k._cf is None for k in kernels)  # lazily, by default
    ekf.prepare()
    if find_compiler() is None:  # TPF_NO_COMPILE: decided for casadi's virtual machine
        assert all(k is not None and k._fallback for k in kernels)
    else:
        assert all(k is not None and k._cf is not None for k in kernels)
