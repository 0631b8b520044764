"""Configuration of the transverse controller and its law: the reference along the path, the
poles of each chain, the reference shaping, the guards, and the feedback gains derived from them.

Kept apart from :mod:`tpf_offboard.control.transverse` (the controller) and
:mod:`tpf_offboard.control.law` (the one casadi Function of the control step) so that both read
the same frozen values and neither imports the other's internals.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Final

import numpy as np

from tpf_offboard.control.gains import chain_gains
from tpf_offboard.core import state as S
from tpf_offboard.core.rotations import rotation_zyx_rows


class RefMode(StrEnum):
    """Which eta reference of G3 is enforced (eq. 21)."""

    SPEED = "speed"  # eta2 -> speed, k1 = 0
    STOP = "stop"  # eta1 -> a point on the path
    ACCELERATION = "acceleration"  # eta3 -> acceleration, k1 = k2 = 0


#: the shaped references start from the chain's value and its first JET - 1 derivatives (rate
#: and acceleration); the higher ones are mostly sensor noise, which the reference must not copy
JET = 3

#: number of eta states under feedback for each mode (the rest have zero gain)
ETA_ORDER = {RefMode.STOP: 6, RefMode.SPEED: 5, RefMode.ACCELERATION: 4}

#: the law's integrators: xi1, zeta1 and the eta chain's lowest tracked state (their errors
#: against the references, integrated over time)
N_INTEGRATORS: Final = 3


@dataclass(frozen=True)
class Reference:
    """Targets along the path (units of the path's along coordinate) and for the heading."""

    mode: RefMode = RefMode.SPEED
    speed: float = 1.0  # along-units/s (m/s for arc-length paths)
    stop_at: float = 0.0  # along-units
    acceleration: float = 0.0  # along-units/s^2
    heading_rad: float = 0.0


@dataclass(frozen=True)
class Poles:
    """Closed-loop poles of each chain [1/s]; eta has as many poles as its mode's order."""

    # the transverse defaults are the bundled missions' (chosen by scripts/pole_sweep.py:
    # against -2..-4.5 they halve the settled error on the rigid plant, see
    # docs/control-in-the-large.md); eta keeps the gentler -2..-4.5 family
    xi: tuple[float, ...] = (-3.0, -3.5, -4.0, -4.5, -5.0, -5.5)
    zeta: tuple[float, ...] = (-3.0, -3.5, -4.0, -4.5, -5.0, -5.5)
    eta: tuple[float, ...] = (-2.0, -2.5, -3.0, -3.5, -4.0)
    mu: tuple[float, ...] = (-3.0, -4.0)


@dataclass(frozen=True)
class Shaping:
    """Smooth transitions of the chain references (see :mod:`tpf_offboard.control.shaping`): the
    approach
    to the path (xi, zeta from their initial values to 0), the speed ramp and the move to a stop
    point, each as fast as ``max_accel_mps2`` allows but no faster than ``min_duration_s``."""

    enabled: bool = True
    max_accel_mps2: float = 1.0
    min_duration_s: float = 2.0


@dataclass(frozen=True)
class Guards:
    """Where the controller refuses to act (and why)."""

    max_condition: float = 1e8  # of the decoupling matrix D
    max_tilt_rad: float = math.radians(80.0)  # |roll|, |pitch|
    min_thrust_n: float = 0.1


@dataclass(frozen=True)
class Recovery:
    """The supervisor's envelope and the recovery law's tuning (mission ``recovery:``).

    Leave path following when the chain position error ``hypot(xi1 - r, zeta1 - r)`` exceeds
    ``trigger_error_m``, the tilt exceeds ``trigger_tilt_rad`` or the estimated force on the
    payload departs from its slow mean by more than ``trigger_force_n``. Come back when the
    payload is within ``reentry_error_m`` of the path (not of the recovery's hold point on
    it), slower than ``reentry_speed_m_s``, the tilt below ``reentry_tilt_rad``, the chains'
    velocity and acceleration errors below ``reentry_chain_rate_m_s`` and
    ``reentry_chain_accel_m_s2``, all for ``reentry_hold_s``.
    """

    enabled: bool = True
    trigger_error_m: float = 0.10
    #: the chain-error trigger is armed once the error has been below this [m] after the
    #: shaped approach (a hand-over right after take-off leaves a transient of centimetres)
    arm_error_m: float = 0.03
    #: the recovery law gives up (the controller refuses: the flight's failsafe) with the
    #: payload this far from its target and from the path [m]
    abort_error_m: float = 1.0
    trigger_tilt_rad: float = math.radians(20.0)
    #: the force trigger [N] (None: off): the estimator's payload force (unfiltered by the
    #: law's low-pass) against its mean over ``trigger_force_mean_s``. A 0.5 N push shows there
    #: 0.04-0.11 s after it starts, about 0.15 s before the chain error reaches
    #: ``trigger_error_m``, and every 0.05 s sooner is about 3 cm less of the sine's push
    #: (section 22 of docs/control-in-the-large.md); the estimate's noise stayed within
    #: 0.03 N in the suite's flights, wind and gusts move it slowly. It counts only where the
    #: planner flies the recovery (the chain, handed a push that early, did worse than the
    #: paper's law)
    trigger_force_n: float | None = 0.15
    #: the time constant [s] of the force's slow mean (a first-order low-pass)
    trigger_force_mean_s: float = 1.0
    #: the tilt trigger looks this far ahead along the current roll and pitch rates [s]; 0.25
    #: (0.15 before) hands a hard push over sooner (the vehicle's 1 N push 10.5 cm, was 15.9;
    #: docs/control-in-the-large.md section 16)
    tilt_horizon_s: float = 0.25
    #: poles of the horizontal chain (integrator, y, y', y'', y''') in units of the
    #: pendulum's frequency sqrt(g / L) (a longer cable swings slower: the same factors fit)
    horizontal_pole_factors: tuple[float, ...] = (-0.2, -0.6, -0.7, -0.8, -0.9)
    #: poles [1/s] of the vertical PID (integrator, z, z')
    vertical_poles: tuple[float, ...] = (-1.0, -2.5, -3.0)
    #: the thrust vector's clamp; the attitude loop overshoots it by a few degrees under a hard
    #: push, and 28 keeps that within the issue's 35 deg (docs/control-in-the-large.md, 16)
    max_tilt_rad: float = math.radians(28.0)
    #: the integrators take the whole error only within this distance of the target [m],
    #: horizontally and vertically (None: everywhere); outside it they stand still, except
    #: that vertically, once the payload is held and slow, they take the band's worth
    #: (``RecoveryLaw._integral_weight``). The observer carries the push; integrating the
    #: arrest's decimetres wound the integrators up, and they unwound after the push at the
    #: holding chain's slowest pole (0.6 1/s): the x 0.5 N push was back within 2 cm 4.45 s
    #: after it, 1.85 s with the bands (docs/control-in-the-large.md, section 17)
    integral_band_horizontal_m: float | None = 0.03
    integral_band_vertical_m: float | None = 0.02
    #: the disturbance observer's double pole [rad/s] (0: none, the force estimate or the
    #: integrators alone); at 10 rad/s the arrest lagged the push it was learning and swung the
    #: tilt from clamp to clamp (docs/control-in-the-large.md, section 16)
    observer_rad_s: float = 30.0
    #: attitude loop: body rate [rad/s] per rad of attitude error (PX4's MC_ROLL_P), into the
    #: vehicle's rate loop of gains ``rate_p`` (``flight.rate_p``, normalized torque per rad/s)
    attitude_gain_1_s: float = 12.0
    rate_p: tuple[float, float, float] = (0.5, 0.5, 0.6)
    #: the attitude loop's body-rate bound [rad/s]
    max_rate_rad_s: float = 6.0
    #: once the payload is arrested the law holds it on a horizontal chain slower than the
    #: attitude loop under it: the poles scaled down, where needed, so that their sum (the
    #: gain [1/s] with which the law feeds the vehicle's velocity back, through the payload's
    #: jerk) is at most this times ``attitude_gain_1_s``. As fast as the arrest, a large tilt
    #: saturates the rate bound, whose phase lag sustains an oscillation that never let the
    #: law hand back (docs/control-in-the-large.md section 14). None: hold on the arrest's poles.
    #: 1.1 (0.8 before) with the velocity lead and the holding clamp below: the x 0.5 N push at
    #: nine moments back within 2 cm after 1.93 s (median; 2.94 s before; section 18)
    max_velocity_gain_ratio: float | None = 1.1
    #: the law takes the vehicle's velocity this far ahead [s] along the vehicle's present
    #: acceleration (its body axis, the last thrust, the cable): the vehicle answers a new
    #: thrust direction only through its attitude loop (about 1 / ``attitude_gain_1_s``), and
    #: without the lead the velocity feedback of the arrest (15.8 1/s on the circle's cable) had
    #: a few degrees of phase margin left: the tilt swung from clamp to clamp at 2.5-3 Hz (0:
    #: the measured velocity; 0.075 returned the circle's pushes as fast and the sine's slower:
    #: docs/control-in-the-large.md, section 18)
    vehicle_velocity_lead_s: float = 0.05
    #: the tilt clamp [rad] once the payload is held (None: ``max_tilt_rad``); a swing between
    #: wider clamps at the holding chain's frequency outruns ``max_rate_rad_s``, and the rate
    #: bound's lag sustained it (a ground-start 0.2 N push held 7 cm off to the end)
    hold_max_tilt_rad: float | None = math.radians(20.0)
    #: the payload counts as arrested (the law switches to the holding poles, once per
    #: recovery) when its horizontal speed is below ``hold_speed_m_s`` [m/s] and the external
    #: acceleration its observer sees below ``hold_external_accel_m_s2`` [m/s^2] (the push is
    #: over: the 0.5 N push on the 0.13 kg payload is 3.8 m/s^2)
    hold_speed_m_s: float = 0.1
    hold_external_accel_m_s2: float = 1.5
    reentry_error_m: float = 0.02
    reentry_speed_m_s: float = 0.1
    reentry_tilt_rad: float = math.radians(10.0)
    reentry_chain_rate_m_s: float = 0.1
    reentry_chain_accel_m_s2: float = 0.5
    #: 1 s, not 0.5: the force trigger hands over early enough that a 0.2 N push was handed
    #: back while it still acted, its end a second recovery and the paper's law's re-entry
    #: surge on top (the y 0.2 N push back after 4.28 s, 1.00 s with 1 s; section 24 of
    #: docs/control-in-the-large.md)
    reentry_hold_s: float = 1.0
    #: start the recovery law's disturbance observer from the estimator's payload force (else
    #: from zero: it learns the push only after the hand-over); on since it turned the 0.5 N y
    #: push's cross-track failsafe into a recovery (docs/control-in-the-large.md, section 9)
    use_force_estimate: bool = True
    #: while the recovery lasts, the thrust vector comes from a receding-horizon planner
    #: (:mod:`tpf_offboard.control.planner`: the rigid cable, the path, the estimated forces and
    #: the tilt bound in one optimal control problem) instead of the per-axis chain (the sine's
    #: push at its crest and trough: no longer the cross-track failsafe; section 21 of
    #: docs/control-in-the-large.md). Off: the chain throughout
    planner_enabled: bool = True
    #: the planner's horizon [s] and its control interval [s] (it re-plans every interval)
    planner_horizon_s: float = 1.5
    planner_interval_s: float = 0.05
    #: the planner's tilt bound on the thrust vector [rad] (the attitude loop follows it
    #: within a degree or two)
    planner_max_tilt_rad: float = math.radians(33.0)
    #: the planner's cost per second: the payload's squared distance from its point on the
    #: path [1/m^2], its velocity against the path's tangent at the planned progress
    #: [s^2/m^2], the progress rate (towards a stop), and the thrust vector's rate of change
    #: [s^2/N^2 per s]
    planner_cross_weight: float = 1000.0
    planner_velocity_weight: float = 10.0
    planner_progress_weight: float = 1.0
    planner_smooth_weight: float = 0.002
    #: the planned tension stays above this fraction of the payload's weight (the cable taut)
    planner_min_tension_fraction: float = 0.3
    #: IPOPT's iteration limit per plan (a plan that does not converge within it is not
    #: flown: the last one flies on its timeline, then the chain)
    planner_max_iter: int = 100
    #: a plan flies at most this long [s] after the state it starts from; past it (the
    #: planner's thread late on a loaded machine: in real time beside two lockstep workers and a
    #: CPU hog, 3 of 4 flights flew stale plans open-loop into the cross-track failsafe) the
    #: chain flies, its target the path's point nearest to the payload, until a fresh plan
    #: comes. Inline (lockstep, offline) every plan is younger than an interval
    planner_max_age_s: float = 0.2
    #: the planner flies until the hand-back; False: until the payload is arrested, then the
    #: holding chain at the point where it stopped (which its observer's bias left 5.8 cm off
    #: for seconds: the sine's push back after 3.98 s, 2.25 s throughout;
    #: docs/control-in-the-large.md section 21)
    planner_throughout: bool = True
    #: plan in real time too (on a worker thread); off by default: under a loaded machine the
    #: thread's plans came late and the real-time push ended in a failsafe in 2 of about 6
    #: whole test runs (docs/control-in-the-large.md section 21); off, real time flies the chain
    planner_realtime: bool = False


@dataclass(frozen=True)
class Envelope:
    """The attitude envelope of the law (see :mod:`tpf_offboard.control.law`): roll and pitch
    stay within ``max_tilt_rad``. Near the limit the law's angular acceleration towards it is
    replaced by a barrier: the Euler rate towards the limit may be at most
    ``approach_rate_1_s`` times the margin left, and the rate error is removed with
    ``rate_gain_1_s``. Far from the limit the law is the paper's, untouched."""

    enabled: bool = False
    max_tilt_rad: float = math.radians(35.0)
    approach_rate_1_s: float = 4.0
    rate_gain_1_s: float = 25.0
    #: slow the transverse chains' poles as the tilt nears the limit (low-gain scheduling)
    schedule: bool = True
    schedule_onset: float = 0.5
    min_bandwidth_scale: float = 0.4
    #: the supervisor and its recovery law (:mod:`tpf_offboard.control.recovery`)
    recovery: Recovery = field(default_factory=Recovery)


@dataclass(frozen=True)
class Compensation:
    """Which run-time estimates replace the design model's constants in the law (see
    :meth:`~tpf_offboard.control.transverse.TransverseController.compensate`): the cable tension
    (``m_l g`` in the paper), the external forces on the payload and on the vehicle (none in
    the paper), the cable length. All off: the paper's law."""

    tension: bool = False
    #: the external force on the payload (from its motion-capture fixes): on by default. SITL,
    #: lockstep, from the ground (docs/control-in-the-large.md section 8): circle settled
    #: 0.077 cm (0.103 without), sine RMS 0.44 cm (0.88), wind 2 m/s + 0.5 m/s gusts settled
    #: 1.65 cm (4.86)
    payload_force: bool = True
    #: the external force on the vehicle (from its accelerometer), its part across the thrust
    #: axis, low-passed at ``vehicle_force_time_constant_s``; None (the default): each law's
    #: own default (:meth:`takes_vehicle_force`): on in the transverse law, where without it
    #: the wind's drag on the vehicle, which nothing else in the law models, stopped the
    #: circle's payload on the path in 2 m/s of wind (speed error RMS 0.49 m/s of the 0.5 m/s
    #: reference; docs/control-in-the-large.md section 15); off in the geometric law, whose
    #: nominal sine from the ground then ended 2.7 cm off the path (SITL, seed 1). True or
    #: False: that, in either law
    vehicle_force: bool | None = None
    #: the vehicle force's part along the thrust axis is left out: its estimate takes in the
    #: motors' lag, which the model leaves out, and fed back the law chases its own thrust
    #: (SITL, hover start, a 0.1 s low-pass and integral action along the path: nominal circle
    #: settled 0.19 cm with the whole force, 0.11 cm with this part alone)
    vehicle_force_across_thrust: bool = True
    #: time constant of the vehicle force's low-pass [s] (0: none; section 15: 0.1 s let the
    #: y 0.5 N push on the payload end in the cross-track failsafe, 1 s left wind 2 m/s with
    #: gusts at 1.02 cm settled)
    vehicle_force_time_constant_s: float = 0.3
    cable_length: bool = True
    #: the tension estimate is floored at this fraction of ``m_l g``: a slack or nearly slack
    #: cable has no tension to cancel, and D carries T^3 (it would go singular)
    min_tension_fraction: float = 0.25
    #: time constant of the low-pass on the estimates [s] (0: none)
    filter_time_constant_s: float = 0.1
    #: the estimator fuses the vehicle's accelerometer (HIGHRES_IMU) into the force estimates:
    #: faster and quieter (docs/estimation.md); SITL, hover start, nominal: circle settled
    #: 0.123 cm (0.160 cm without), sine RMS 0.70 cm (0.84 cm). Its divergence at the
    #: lift-off (the cable's jerk, one sample of hundreds of m/s^2, fused by the quick re-lock)
    #: is fixed. Off, the companion's filter is the earlier one
    #: (``estimation.config.WITHOUT_ACCELEROMETER``: slower force walks, no agility). The
    #: payload force's agility comes only with ``payload_force`` (``WITHOUT_AGILITY``)
    accelerometer: bool = True

    def takes_vehicle_force(self, law_default: bool) -> bool:
        """Whether a law takes the vehicle force: ``vehicle_force`` where the mission set it,
        else the law's own default.

        Parameters
        ----------
        law_default : bool
            The law's default (transverse: True, geometric: False).

        Returns
        -------
        bool
            Whether the vehicle force enters the law.
        """
        return law_default if self.vehicle_force is None else self.vehicle_force

    def vehicle_force_in(self, x18: np.ndarray, force_n: np.ndarray) -> np.ndarray:
        """The vehicle force as a law takes it: its part across the thrust axis where
        ``vehicle_force_across_thrust`` (:func:`across_thrust`), else the whole of it.

        Parameters
        ----------
        x18 : numpy.ndarray, shape (18,)
            The state (its ZYX Euler angles [rad]).
        force_n : numpy.ndarray, shape (3,)
            The estimated external force on the vehicle [N], world z-up.

        Returns
        -------
        numpy.ndarray, shape (3,)
            The force the law cancels [N], world z-up.
        """
        if self.vehicle_force_across_thrust:
            return across_thrust(x18, force_n)
        return np.asarray(force_n, dtype=float)

    def low_pass_gain(self, dt_s: float, vehicle: bool = False) -> float:
        """The first-order low-pass's gain per control period ``dt_s`` [s] (1: no filter).

        Parameters
        ----------
        dt_s : float
            The control period [s].
        vehicle : bool
            The vehicle force's low-pass (``vehicle_force_time_constant_s``) instead of the
            estimates' (``filter_time_constant_s``).

        Returns
        -------
        float
            ``1 - exp(-dt_s / tau)``, in (0, 1].
        """
        tau_s = self.vehicle_force_time_constant_s if vehicle else self.filter_time_constant_s
        return 1.0 if tau_s <= 0.0 else 1.0 - math.exp(-dt_s / tau_s)


def across_thrust(x18: np.ndarray, force_n: np.ndarray) -> np.ndarray:
    """``force_n`` without its component along the vehicle's thrust axis (body z).

    Parameters
    ----------
    x18 : numpy.ndarray, shape (18,)
        The state (its ZYX Euler angles [rad]).
    force_n : numpy.ndarray, shape (3,)
        A force [N], world z-up.

    Returns
    -------
    numpy.ndarray, shape (3,)
        Its part normal to the body z axis [N], world z-up.
    """
    rows = rotation_zyx_rows(*(float(v) for v in x18[S.EULER]))
    b3 = np.array([rows[0][2], rows[1][2], rows[2][2]])  # R's third column: body z in the world
    f = np.asarray(force_n, dtype=float)
    return f - float(f @ b3) * b3


def split_along_cable(x18: np.ndarray, force_bias_n: np.ndarray) -> tuple[float, np.ndarray]:
    """The payload force's component along the cable, moved to the vehicle.

    An equal and opposite pull along the cable cannot be told from a change of tension, so the
    estimator leaves it wherever its prior put it; on a taut cable it acts on the pair the same
    on either body.

    Parameters
    ----------
    x18 : numpy.ndarray, shape (18,)
        The state (world z-up); the cable direction is from the vehicle to the payload.
    force_bias_n : numpy.ndarray, shape (6,)
        External forces on the payload then the vehicle, world z-up [N].

    Returns
    -------
    along_n : float
        The payload force's component along the cable (towards the payload) [N].
    forces_n : numpy.ndarray, shape (6,)
        The forces with that component taken from the payload and given to the vehicle [N].
    """
    d_lq = x18[S.LOAD_POS] - x18[S.QUAD_POS]
    rho = d_lq / max(float(np.linalg.norm(d_lq)), 1e-9)
    along = float(force_bias_n[:3] @ rho)
    return along, np.r_[force_bias_n[:3] - along * rho, force_bias_n[3:6] + along * rho]


@dataclass(frozen=True)
class IntegralSchedule:
    """Faster integral poles where the link to the vehicle is fast.

    The integrators reject what the law's model leaves out (the wind's drag on the vehicle
    above all): poles -3 settle 2 m/s of wind with 0.5 m/s gusts at 0.7 cm against 1.6 cm at
    -1, but take phase margin that a slow link does not leave (50 ms each way: tilt failsafe
    at -2 and -3; docs/control-in-the-large.md sections 8 and 13). So the law starts with
    ``poles`` [1/s] (xi, zeta) when the link's one-way delay (its high quantile, see
    :meth:`~tpf_offboard.estimation.predict.LinkClock.one_way_delay_high_s`; zero in
    lockstep, where the plant waits for each setpoint) is at most ``max_delay_s`` [s], and
    with the mission's ``integral.poles`` otherwise or while the delay is unknown. The choice
    is made where the law (re)starts with its integrators at zero: the start of path
    following and each return from the recovery law; and a law flying these poles restarts on
    the mission's (re-planned from the state then) once the delay exceeds twice the limit
    (:data:`~tpf_offboard.control.transverse.SLOW_LINK_RESTART_FACTOR`)."""

    poles: tuple[float, float] = (-3.0, -3.0)
    max_delay_s: float = 0.010


@dataclass(frozen=True)
class LawGains:
    """Feedback gains of the linear controllers (20)-(22), lowest derivative first.

    ``k_xi``/``k_zeta`` (6,) [s^-6 .. s^-1], ``k_eta`` (6,) (zero where the mode leaves a state
    free), ``k_mu`` (2,), ``ki`` (:data:`N_INTEGRATORS`,) the integral gains of the xi and zeta
    chains [s^-7] and of the eta chain (on the integral of its lowest tracked state, see
    :func:`law_gains`) (zero without integral action).
    """

    k_xi: np.ndarray
    k_zeta: np.ndarray
    k_eta: np.ndarray
    k_mu: np.ndarray
    ki: np.ndarray


def law_gains(mode: RefMode, poles: Poles, integral: bool,
              integral_poles: tuple[float, float],
              along_pole: float | None = None) -> LawGains:
    """Pole placement of every chain (:func:`~tpf_offboard.control.gains.chain_gains`).

    Parameters
    ----------
    mode : RefMode
        Which eta reference is enforced; it sets how many eta poles there are.
    poles : Poles
        Closed-loop poles [1/s] of each chain.
    integral : bool
        Integral action on the xi and zeta chains (one more pole each, ``integral_poles``).
    integral_poles : tuple of float
        The extra pole [1/s] of the xi and of the zeta chain.
    along_pole : float, optional
        With ``integral``: the extra pole [1/s] of the eta chain, whose integrator integrates
        the error of the lowest state the mode tracks (the along-path speed in speed mode, the
        stop point's error in stop mode, the acceleration in acceleration mode). None: no
        integral action along the path (the paper's eq. 21).

    Returns
    -------
    LawGains
        The gains.

    Raises
    ------
    ValueError
        When ``poles.eta`` does not have the mode's order (:data:`ETA_ORDER`).
    """
    order = ETA_ORDER[mode]
    if len(poles.eta) != order:
        raise ValueError(f"eta needs {order} poles in mode {mode.value}, got {len(poles.eta)}")
    k_eta = np.zeros(6)
    k_mu = chain_gains(poles.mu)
    ki = np.zeros(N_INTEGRATORS)
    if integral and along_pole is not None:
        ke = chain_gains((*poles.eta, along_pole))
        k_eta[6 - order:] = ke[1:]
        ki[2] = ke[0]
    else:
        k_eta[6 - order:] = chain_gains(poles.eta)
    if integral:
        kx = chain_gains((*poles.xi, integral_poles[0]))
        kz = chain_gains((*poles.zeta, integral_poles[1]))
        ki[0], ki[1] = kx[0], kz[0]
        return LawGains(k_xi=kx[1:], k_zeta=kz[1:], k_eta=k_eta, k_mu=k_mu, ki=ki)
    return LawGains(k_xi=chain_gains(poles.xi), k_zeta=chain_gains(poles.zeta), k_eta=k_eta,
                    k_mu=k_mu, ki=ki)
