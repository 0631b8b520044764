"""The estimator's configuration: noise levels, gates, thresholds, and the layout of the
force-bias states."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Final, Literal

import numpy as np

EstimatorModel = Literal["rigid", "paper"]

#: indices of the force-bias states in the augmented filter state: payload then vehicle,
#: world z-up [N]
BIAS_LOAD: Final = slice(18, 21)
BIAS_QUAD: Final = slice(21, 24)
N_BIAS: Final = 6
#: the cable length is learnt from the fused positions while taut, within this fraction of the
#: nominal length, with a gain per position update. 0.4: a mission's cable 30 % off is learnt
#: (at 0.15 a cable 30 % long was taken for 0.41 m of 0.52 m, the projection onto it read as
#: phantom payload forces of 0.6-1.0 N: the cross-track failsafe); the two mocap streams
#: measure the length, the bound only keeps out what no cable of the mission's can be
CABLE_LENGTH_TOLERANCE: Final = 0.4
#: the gain once the cable has been taut with the payload hanging. It moves the length towards
#: the fused distance, which itself takes only part of each fix: at 0.01 a cable 30 % long,
#: lifted from the ground, was still taken for 0.467 m of 0.52 m when path following began 8.6 s
#: later, and the model error read as payload-force noise that fired the recovery's force
#: trigger four times without a push; at 0.05 it is 0.520 m by then (within 0.2 mm after)
#: and no false hand-over (docs/estimation.md, "The cable's length")
CABLE_LENGTH_GAIN: Final = 0.05
#: the gain before that, while the cable lifts the payload off the ground: the jerk stretches
#: the fused distance (0.4046 m on a 0.40 m cable), which 0.05 learnt, so the cable read slack
#: for a moment, the payload dropped back and the lift was seen 0.9 s later
CABLE_LENGTH_GAIN_LIFTING: Final = 0.01
#: until the cable was first taut with the payload hanging, a payload off the ground, below the
#: vehicle and rising faster than this [m/s] is being lifted by the cable: its distance is the
#: cable's length (a cable shorter than the mission's is never taut by the nominal length; a
#: payload resting on something above the ground does not rise)
LIFT_OFF_RISE_M_S: Final = 0.05


@dataclass(frozen=True)
class EstimatorConfig:
    """Noise levels, gates and thresholds. Process-noise densities are per sqrt(Hz)."""

    mocap_pos_std_m: float = 0.001
    mocap_angle_std_rad: float = math.radians(0.2)
    attitude_std_rad: float = math.radians(0.2)
    gyro_std_rad_s: float = 0.01
    #: accelerometer (specific force) noise per sample [m/s^2], model mismatch included (the
    #: thrust acts through the motors' lag, which the model leaves out)
    accel_std_m_s2: float = 0.05
    #: fuse the accelerometer (AccelSample); off, they are counted as rejected
    use_accel: bool = True
    #: let the accelerometer correct the plant states too, not only the force biases
    accel_corrects_state: bool = False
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
    load_force_bias_noise_n_rt_hz: float = 0.1
    quad_force_bias_noise_n_rt_hz: float = 0.1
    #: agility: a force that starts shows as a run of large innovations (the payload's fixes
    #: for its force, the accelerometer's for the vehicle's). While the running mean of a
    #: stream's squared Mahalanobis distance (3 dof: 3 on average) is above its trigger, and for
    #: the hold time after, that body's force bias walks with the agile density instead: quiet
    #: in steady flight, fast when pushed
    agile_load_force_noise_n_rt_hz: float = 0.5
    agile_quad_force_noise_n_rt_hz: float = 0.3
    agile_load_trigger_chi2: float = 9.0
    #: the vehicle's bias needs no agility: the accelerometer sees its push at once and
    #: re-locks after ``accel_gate_max_consecutive`` samples (0.5 N to 90 % in about 0.05 s);
    #: agile, it would also take the motors' lag (left out of the model) into the bias and from
    #: there into the predicted motion (SITL nominal circle 0.18 cm against 0.12 cm)
    agile_quad_trigger_chi2: float = math.inf
    #: weight of the newest squared distance in the running mean
    agile_innovation_weight: float = 0.3
    agile_hold_s: float = 0.3
    #: when a body's bias turns agile, its covariance grows by this std per component [N] (the
    #: push started before it was detected), and the stream's gate widens to
    #: ``agile_gate_chi2`` while it is agile (its large innovations are the push; a mocap glitch
    #: of centimetres is still refused, and feeds neither the running mean)
    agile_load_jump_std_n: float = 0.3
    agile_quad_jump_std_n: float = 0.3
    agile_gate_chi2: float = 400.0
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
    #: ... and of the accelerometer: a force that starts is a run of large innovations (a
    #: 0.5 N push on the vehicle is 12 sigma at once), so it re-locks after a few samples; a
    #: run is of alike innovations (within ``gate_chi2`` of each other), so that a shock (the
    #: cable's jerk at a lift-off, one sample of hundreds of m/s^2) is never fused by it
    accel_gate_max_consecutive: int = 2
    converged_pos_std_m: float = 0.005
    converged_vel_std_m_s: float = 0.05
    #: after an update the cable counts as taut when |x_l - x_q| >= L - this [m]
    taut_band_m: float = 0.01
    #: optional floor (world z) neither body falls through in the prediction [m]
    ground_z_m: float | None = None
    #: at the first fixes, a payload below the vehicle and this far above ``ground_z_m`` [m]
    #: hangs on a taut cable: the filter starts with the measured distance as the cable's
    #: length (within ``CABLE_LENGTH_TOLERANCE`` of the nominal one) instead of projecting the
    #: payload onto the nominal length (a hand-over in the air with the cable 10 % off: the
    #: projection 4 cm off the mocap read as a force, a tension of 9 N against 1.3 N, and the
    #: length took 6 s to learn)
    hanging_above_ground_m: float = 0.05
    #: thrust assumed before the first InputSample [N]; None = hover thrust
    initial_thrust_n: float | None = None

    def payload_hangs(self, load_pos_m: Sequence[float] | np.ndarray,
                      quad_pos_m: Sequence[float] | np.ndarray) -> bool:
        """Whether these positions show the payload hanging in the air: below the vehicle and
        at least ``hanging_above_ground_m`` above ``ground_z_m`` (never where the ground is not
        known).

        Parameters
        ----------
        load_pos_m, quad_pos_m : sequence of 3 float or numpy.ndarray, shape (3,)
            The payload's and the vehicle's positions [m], world z-up.

        Returns
        -------
        bool
        """
        gz = self.ground_z_m
        load_z, quad_z = float(load_pos_m[2]), float(quad_pos_m[2])
        return gz is not None and quad_z > load_z > gz + self.hanging_above_ground_m


#: what a filter without the accelerometer changes from the defaults above (the companion's
#: with ``compensation.accelerometer: false``): the slower force walks and no agility of the
#: earlier filter. The agile gate and the faster walks were tuned with the accelerometer;
#: without it they cost the paper-plant flights their convergence (tilt failsafe 1.6 s into
#: path following on the spring cable)
WITHOUT_ACCELEROMETER: dict[str, float | bool] = {
    "use_accel": False,
    "load_force_bias_noise_n_rt_hz": 0.02,
    "quad_force_bias_noise_n_rt_hz": 0.005,
    "agile_load_trigger_chi2": math.inf,
}

#: a filter whose payload force never turns agile (the companion's when the law does not take
#: the force estimates, ``compensation.forces: false``): the agility makes the force estimate
#: fast after a push, which only the law's force compensation uses; without it the agile walk
#: only lets model errors into the predicted motion. On the paper (spring) plant, with the
#: accelerometer on, the agility cost 3 of 13 SITL flights their convergence (after 23.7 s,
#: 24.1 s, never); without it the paper circles converged after 7.2-8.2 s (8 of 8)
WITHOUT_AGILITY: dict[str, float | bool] = {
    "agile_load_trigger_chi2": math.inf,
}
