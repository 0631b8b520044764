"""An in-process bench for the estimator's disturbance estimate: the rigid plant hovering open
loop (hover thrust, no torque), a scripted push, and the SITL's sensors (rates and white noise of
:class:`tpf_sim.telemetry.SensorNoise`) handed to :class:`PayloadEKF` as samples in the internal
frames, in time order. No network: the MAVLink conversion is tested on its own."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tpf_offboard.core import rotations as rot
from tpf_offboard.core import state as S
from tpf_offboard.core.params import VehicleParams
from tpf_offboard.dynamics.disturbance import Disturbances, Push, WindConfig
from tpf_offboard.dynamics.models import hover_state
from tpf_offboard.dynamics.plant import CablePlant
from tpf_offboard.estimation.ekf import (
    AccelSample,
    AttitudeSample,
    EstimatorConfig,
    GyroSample,
    InputSample,
    Measurement,
    PayloadEKF,
    PayloadPositionSample,
    QuadPoseSample,
)

PLANT_DT_S = 0.001
#: the SITL's stream rates [Hz] (tpf_sim.streams) and the companion's control rate
MOCAP_HZ = 120
IMU_HZ = 250
CONTROL_HZ = 200
#: the SITL's default sensor noise (tpf_sim.telemetry.SensorNoise)
POS_STD_M = 0.001
ANGLE_STD_RAD = math.radians(0.2)
GYRO_STD_RAD_S = 0.01
ACCEL_STD_M_S2 = 0.05
#: the SITL vehicle's motor time constant [s]
MOTOR_TAU_S = 0.015


@dataclass(frozen=True)
class ProbeRun:
    """Times at the control rate (N) [s], the filter's external-force estimates (N x 6: payload
    then vehicle, world z-up [N]) with the payload's component along the cable moved into the
    vehicle's (as the law takes them), the true forces (N x 6) and the estimated and true
    tensions (N) [N]."""

    t_s: np.ndarray
    force_n: np.ndarray
    true_force_n: np.ndarray
    tension_n: np.ndarray
    true_tension_n: np.ndarray


def along_cable_moved(x18: np.ndarray, force_bias_n: np.ndarray) -> np.ndarray:
    """The force estimates as the law uses them: the payload's component along the cable goes
    to the vehicle (an equal and opposite pull along the cable is unobservable)."""
    d = x18[S.LOAD_POS] - x18[S.QUAD_POS]
    rho = d / np.linalg.norm(d)
    along = float(force_bias_n[:3] @ rho)
    return np.r_[force_bias_n[:3] - along * rho, force_bias_n[3:6] + along * rho]


def _quat_of_euler(e: np.ndarray) -> tuple[float, float, float, float]:
    return rot.quat_of_rows(rot.rotation_zyx_rows(*e.tolist()))


class _Sensors:
    """The SITL's sensors on the plant: mocap of both bodies at ``MOCAP_HZ``, attitude, gyro and
    accelerometer at ``IMU_HZ`` (the accelerometer reads the vehicle's acceleration over the
    last plant step, as tpf_sim's HIGHRES_IMU does), white noise of the SITL's levels.
    ``imu_phase_ms``: the plant step [ms] within the IMU period at which the IMU samples."""

    def __init__(self, rng: np.random.Generator, gravity_m_s2: float, imu_phase_ms: int = 0):
        self.rng, self.g, self.imu_phase_ms = rng, gravity_m_s2, imu_phase_ms
        self.next_mocap_us = 0

    def samples(self, k: int, plant: CablePlant) -> list[Measurement]:
        """What the sensors send at plant step ``k`` (time ``k * PLANT_DT_S`` [s])."""
        rng, x, t = self.rng, plant.state, k * PLANT_DT_S
        out: list[Measurement] = []
        if k * 1000 >= self.next_mocap_us:
            self.next_mocap_us += round(1e6 / MOCAP_HZ)
            ql = x[S.QUAD_POS] + rng.normal(0.0, POS_STD_M, 3)
            ll = x[S.LOAD_POS] + rng.normal(0.0, POS_STD_M, 3)
            e = x[S.EULER] + rng.normal(0.0, ANGLE_STD_RAD, 3)
            out.append(QuadPoseSample(t, (ql[0], ql[1], ql[2]), quat_wxyz=_quat_of_euler(e)))
            out.append(PayloadPositionSample(t, (ll[0], ll[1], ll[2])))
        if k % (1000 // IMU_HZ) == self.imu_phase_ms:
            e = x[S.EULER] + rng.normal(0.0, ANGLE_STD_RAD, 3)
            out.append(AttitudeSample(t, _quat_of_euler(e)))
            w = x[S.RATE] + rng.normal(0.0, GYRO_STD_RAD_S, 3)
            out.append(GyroSample(t, (w[0], w[1], w[2])))
            R = np.asarray(rot.euler_zyx_to_rotation(*x[S.EULER].tolist()))
            sf = R.T @ (plant.quad_accel_m_s2 + np.array([0.0, 0.0, self.g]))
            sf = sf + rng.normal(0.0, ACCEL_STD_M_S2, 3)
            out.append(AccelSample(t, (sf[0], sf[1], sf[2])))
        return out


def run_probe(
    config: EstimatorConfig,
    duration_s: float,
    pushes: tuple[Push, ...] = (),
    wind: WindConfig | None = None,
    seed: int = 0,
    params: VehicleParams | None = None,
    true_params: VehicleParams | None = None,
) -> ProbeRun:
    """Hover open loop for ``duration_s`` [s] under ``pushes``/``wind``; the EKF sees every
    sensor sample as it is taken and the input at each control period."""
    p = params or VehicleParams()
    tp = true_params or p
    rng = np.random.default_rng(seed)
    x0 = hover_state(tp, (0.0, 0.0, 1.0))
    plant = CablePlant(tp, model="rigid", dt_s=PLANT_DT_S, state=x0,
                       motor_time_constant_s=MOTOR_TAU_S)
    u = np.array([0.0, 0.0, 0.0, tp.hover_thrust_n])
    plant.reset_actuators(u)
    dist = Disturbances(wind or WindConfig(), pushes, PLANT_DT_S, seed + 1)
    ekf = PayloadEKF(p, config)
    sensors = _Sensors(rng, tp.gravity_m_s2)
    n = round(duration_s / PLANT_DT_S)
    t_out, f_out, f_true, T_out, T_true = [], [], [], [], []
    for k in range(n + 1):
        t = k * PLANT_DT_S
        x = plant.state
        if k % (1000 // CONTROL_HZ) == 0:
            ekf.add(InputSample(t, float(u[S.U_THRUST]), (0.0, 0.0, 0.0)))
        samples = sensors.samples(k, plant)
        if samples:
            ekf.add_batch(samples)
        fl, fq = dist.forces(t, x)
        if k % (1000 // CONTROL_HZ) == 0:
            est = ekf.estimate(t)
            if est is not None:
                t_out.append(t)
                f_out.append(along_cable_moved(est.x, est.force_bias_n))
                f_true.append(np.r_[fl, fq])
                T_out.append(est.tension_n)
                T_true.append(plant.tension_n)
        plant.step(u, fl, fq)
    return ProbeRun(np.array(t_out), np.array(f_out), np.array(f_true), np.array(T_out),
                    np.array(T_true))


@dataclass(frozen=True)
class LiftoffRun:
    """The lift-off bench's figures: as :class:`ProbeRun` (forces as the filter has them, not
    moved along the cable; no true forces: there are none), and the largest deviation [m/s^2]
    of an accelerometer sample from 1 g (the cable's jerk, if a sample fell on it)."""

    t_s: np.ndarray
    force_n: np.ndarray
    tension_n: np.ndarray
    true_tension_n: np.ndarray
    max_accel_jump_m_s2: float
    liftoff_s: float


def run_liftoff(
    config: EstimatorConfig, duration_s: float, *, imu_phase_ms: int = 0, seed: int = 0,
    slack_m: float = 0.1, thrust_fraction: float = 1.3,
) -> LiftoffRun:
    """A lift-off open loop: the payload rests on the ground (z = 0) right below the vehicle,
    whose cable is ``slack_m`` [m] slack; from rest, a thrust of ``thrust_fraction`` of the
    hover thrust pulls the cable taut (the rigid plant's inelastic jerk: with the payload on
    the ground the vehicle loses its climb rate within one plant step), then lifts the payload.
    ``imu_phase_ms`` chooses which plant step of each IMU period the IMU samples: one of the
    four samples the jerk."""
    p = VehicleParams()
    rng = np.random.default_rng(seed)
    x0 = np.zeros(S.N_PLANT)
    x0[S.QUAD_POS] = (0.0, 0.0, p.cable_length_m - slack_m)
    plant = CablePlant(p, model="rigid", dt_s=PLANT_DT_S, state=x0,
                       motor_time_constant_s=MOTOR_TAU_S, ground_z_m=0.0)
    u = np.array([0.0, 0.0, 0.0, thrust_fraction * p.hover_thrust_n])
    plant.reset_actuators(u)
    ekf = PayloadEKF(p, config)
    sensors = _Sensors(rng, p.gravity_m_s2, imu_phase_ms)
    jump, liftoff_s = 0.0, math.nan
    t_out, f_out, T_out, T_true = [], [], [], []
    for k in range(round(duration_s / PLANT_DT_S) + 1):
        t = k * PLANT_DT_S
        if k % (1000 // CONTROL_HZ) == 0:
            ekf.add(InputSample(t, float(u[S.U_THRUST]), (0.0, 0.0, 0.0)))
        samples = sensors.samples(k, plant)
        for s in samples:
            if isinstance(s, AccelSample):
                sf = np.asarray(s.specific_force_flu_m_s2)
                jump = max(jump, float(np.linalg.norm(sf - [0.0, 0.0, p.gravity_m_s2])))
        if samples:
            ekf.add_batch(samples)
        if k % (1000 // CONTROL_HZ) == 0:
            est = ekf.estimate(t)
            if est is not None:
                t_out.append(t)
                f_out.append(np.asarray(est.force_bias_n))
                T_out.append(est.tension_n)
                T_true.append(plant.tension_n)
        if math.isnan(liftoff_s) and plant.counters.liftoff_events:
            liftoff_s = t
        plant.step(u)
    return LiftoffRun(np.array(t_out), np.array(f_out), np.array(T_out), np.array(T_true),
                      jump, liftoff_s)
