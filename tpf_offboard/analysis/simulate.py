"""The offline closed loop: plant (RK4) + the mission's path-following controller, no network.

Disturbances are the SITL plant's own model (:mod:`tpf_offboard.dynamics.disturbance`):
scripted pushes, steady wind and gusts with quadratic drag, evaluated every plant step;
``delay_ms`` delays what the controller sees and what it commands by that much each way (whole
control periods), as a link would."""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from tpf_offboard.control.factory import ControllerKind, make_controller
from tpf_offboard.control.metrics import FlightMetrics
from tpf_offboard.control.transverse import ControllerRefusal
from tpf_offboard.core import state as S
from tpf_offboard.dynamics.disturbance import Disturbances, Push, WindConfig
from tpf_offboard.dynamics.noise import NO_NOISE
from tpf_offboard.dynamics.plant import CablePlant, PlantModel
from tpf_offboard.estimation.predict import StatePredictor
from tpf_offboard.mission.schema import Mission


@dataclass(frozen=True)
class SimOptions:
    """How :func:`simulate` flies: plant, seed, perturbation, disturbances, link delay, law."""

    plant: PlantModel = "paper"
    duration_s: float | None = None  # default: the mission's
    seed: int = 0
    ideal: bool = False  # no parameter perturbation and no noise
    plant_substeps: int = 5  # plant steps per control period
    controller: ControllerKind | None = None  # default: the mission's
    #: scripted forces (world ENU [N]) on the payload or the vehicle
    pushes: tuple[Push, ...] = ()
    #: steady wind, world ENU [m/s], and the gusts' std per axis [m/s] (drag on both bodies)
    wind_enu_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_std_m_s: float = 0.0
    #: link delay each way [ms]: the controller sees the state this much late and its command
    #: acts this much later (rounded to whole control periods)
    delay_ms: float = 0.0
    #: compensate the delay as the companion does: the law runs on the state predicted
    #: (:class:`~tpf_offboard.estimation.predict.StatePredictor`) from the delayed observation
    #: to the moment its command acts, through the commands already sent
    compensate: bool = False

    @property
    def disturbed(self) -> bool:
        """Whether any push, wind or gust is set."""
        return bool(self.pushes) or any(self.wind_enu_m_s) or self.gust_std_m_s > 0


def delay_periods(delay_ms: float, dt_s: float) -> int:
    """``delay_ms`` [ms] in whole control periods of ``dt_s`` [s] (nearest).

    Parameters
    ----------
    delay_ms : float
        The link delay [ms].
    dt_s : float
        The control period [s].

    Returns
    -------
    int
        Periods, >= 0.
    """
    return max(0, round(delay_ms * 1e-3 / dt_s))


@dataclass
class SimResult:
    """One offline closed loop, sampled at the control instants (n of them, until a refusal).

    ``states`` are the true plant states (x1..x18, z-up world ENU, body FLU); ``thrust_n`` [N]
    and ``torque_nm`` [N m, body FLU] what the controller commanded; ``eta`` and ``mu`` its
    transverse coordinates (NaN for a controller without them); ``summary`` the flight metrics
    (:class:`tpf_offboard.control.metrics.FlightMetrics`), ``refusal`` why the law stopped.
    """

    summary: dict[str, object]
    t_s: np.ndarray
    states: np.ndarray  # (n, 18) true states at the control instants
    thrust_n: np.ndarray
    torque_nm: np.ndarray  # (n, 3)
    eta: np.ndarray  # (n, 6)
    mu: np.ndarray  # (n, 2)
    refusal: str | None


def simulate(mission: Mission, opts: SimOptions) -> SimResult:
    """Fly ``mission`` offline: the controller against the RK4 plant, no network.

    Parameters
    ----------
    mission : Mission
        The validated mission (path, reference, poles, vehicle; the design parameters).
    opts : SimOptions
        Plant model, seed (parameter perturbation and sensor noise), disturbances (pushes,
        wind [m/s, ENU], gust std [m/s]), link delay [ms], controller kind, duration [s].

    Returns
    -------
    SimResult
        The records at each control instant and the flight summary. A refusal of the law
        ends the loop early; it is reported in ``refusal``, never raised.
    """
    rng = np.random.default_rng(opts.seed)
    nominal = mission.vehicle
    true = nominal if opts.ideal else nominal.perturbed(rng)
    noise = NO_NOISE if opts.ideal else mission.noise
    dt = 1.0 / mission.control_rate_hz
    ctrl = make_controller(mission, opts.controller, params=nominal)
    # the link's delay as the companion measures it (here exact): the law's integral poles
    # are scheduled on it (control.config.IntegralSchedule)
    ctrl.set_link_delay(opts.delay_ms * 1e-3)
    x0 = mission.initial_state(true)
    plant = CablePlant(true, model=opts.plant, dt_s=dt / opts.plant_substeps, state=x0)
    window = ((min(p.start_s for p in opts.pushes),
               max(p.start_s + p.duration_s for p in opts.pushes)) if opts.pushes else None)
    metrics = FlightMetrics(mission.path, mission.reference, disturbance_s=window)
    dist = (Disturbances(WindConfig(steady_m_s=opts.wind_enu_m_s,
                                    gust_std_m_s=opts.gust_std_m_s),
                         opts.pushes, dt / opts.plant_substeps, opts.seed + 1)
            if opts.disturbed else None)
    lag = delay_periods(opts.delay_ms, dt)
    # what the controller sees (oldest first) and the commands on their way to the vehicle
    seen_fifo: deque[np.ndarray] = deque(maxlen=lag + 1)
    cmd_fifo: deque[np.ndarray] = deque()
    predictor = StatePredictor(nominal) if opts.compensate and lag else None
    duration = mission.duration_s if opts.duration_s is None else opts.duration_s
    n = round(duration / dt)
    sig = noise.sigma_vector()
    # the records, preallocated (rows 0..done-1 are kept)
    xs = np.empty((n, S.N_PLANT))
    th = np.empty(n)
    tq = np.empty((n, 3))
    etas = np.empty((n, 6))
    mus = np.empty((n, 2))
    done = 0
    refusal: str | None = None
    u = np.zeros(S.N_INPUT)
    seen = np.empty(S.N_PLANT)
    substeps = opts.plant_substeps
    for k in range(n):
        x = plant.state
        rng.standard_normal(S.N_PLANT, out=seen)
        np.multiply(sig, seen, out=seen)
        np.add(x, seen, out=seen)  # x + sig * N(0, 1)
        obs = seen
        if lag:
            seen_fifo.append(seen.copy())
            obs = seen_fifo[0]  # lag periods old (the first sample until the queue is full)
            if predictor is not None:
                t_obs = max(k - len(seen_fifo) + 1, 0) * dt
                obs = predictor.predict(obs, t_obs, (k + lag) * dt, taut=True)
        try:
            cmd = ctrl.step(obs)
        except ControllerRefusal as exc:
            refusal = f"t = {k * dt:.3f} s: {exc}"
            break
        u_new = np.empty(S.N_INPUT)
        u_new[S.TORQUE] = cmd.torque_nm
        u_new[S.U_THRUST] = cmd.thrust_n
        if predictor is not None:
            predictor.sent(0.0 if k == 0 else (k + lag) * dt, cmd.thrust_n, cmd.torque_nm)
        if lag:
            cmd_fifo.append(u_new)
            if len(cmd_fifo) > lag:
                u[:] = cmd_fifo.popleft()
            elif k == 0:
                u[:] = u_new  # before the first command arrives: the first one (hover)
        else:
            u[:] = u_new
        metrics.add(k * dt, x, cmd.thrust_n, cmd.torque_nm, cmd.saturated)
        xs[k] = x
        th[k] = cmd.thrust_n
        tq[k] = cmd.torque_nm
        co = cmd.coords
        if co is not None:
            etas[k] = co.eta
            mus[k] = co.mu
        else:  # a law without transverse coordinates
            etas[k] = math.nan
            mus[k] = math.nan
        done = k + 1
        if dist is None:
            plant.step_held(u, substeps)
        else:
            for _ in range(substeps):
                fl, fq = dist.forces(plant.t_s, plant.state)
                plant.step(u, fl, fq)
        xn = plant.state
        # a finite x.x means every element is finite (a NaN or inf would propagate); the
        # elementwise check only where it overflows or is not
        if not math.isfinite(xn @ xn) and not np.all(np.isfinite(xn)):
            refusal = f"t = {k * dt:.3f} s: plant state diverged"
            break
    summary = metrics.summary()
    summary.update(
        plant=opts.plant,
        mission=mission.name,
        controller=opts.controller or mission.controller,
        seed=opts.seed,
        ideal=opts.ideal,
        simulated_s=done * dt,
        refusal=refusal,
        tension_min_n=None,
        slack_events=plant.counters.slack_events,
        pushes=[f"{p.body}:{p.start_s:g}:{p.duration_s:g}:{','.join(f'{v:g}' for v in p.force_n)}"
                for p in opts.pushes],
        wind_enu_m_s=list(opts.wind_enu_m_s),
        gust_std_m_s=opts.gust_std_m_s,
        delay_ms=opts.delay_ms,
        compensated=opts.compensate,
    )
    if refusal is not None:
        summary["converged"] = False
    return SimResult(
        summary=summary,
        t_s=np.arange(done) * dt,
        states=xs[:done].copy(),
        thrust_n=th[:done].copy(),
        torque_nm=tq[:done].copy(),
        eta=etas[:done].copy(),
        mu=mus[:done].copy(),
        refusal=refusal,
    )
