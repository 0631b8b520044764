"""The offline closed loop: plant (RK4) + the mission's path-following controller, no network."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tpf_offboard.control.factory import ControllerKind, make_controller
from tpf_offboard.control.metrics import FlightMetrics
from tpf_offboard.control.transverse import ControllerRefusal
from tpf_offboard.core import state as S
from tpf_offboard.dynamics.noise import NO_NOISE
from tpf_offboard.dynamics.plant import CablePlant, PlantModel
from tpf_offboard.mission.schema import Mission


@dataclass(frozen=True)
class SimOptions:
    plant: PlantModel = "paper"
    duration_s: float | None = None  # default: the mission's
    seed: int = 0
    ideal: bool = False  # no parameter perturbation and no noise
    plant_substeps: int = 5  # plant steps per control period
    controller: ControllerKind | None = None  # default: the mission's


@dataclass
class SimResult:
    summary: dict[str, object]
    t_s: np.ndarray
    states: np.ndarray  # (n, 18) true states at the control instants
    thrust_n: np.ndarray
    torque_nm: np.ndarray  # (n, 3)
    eta: np.ndarray  # (n, 6)
    mu: np.ndarray  # (n, 2)
    refusal: str | None


def simulate(mission: Mission, opts: SimOptions) -> SimResult:
    rng = np.random.default_rng(opts.seed)
    nominal = mission.vehicle
    true = nominal if opts.ideal else nominal.perturbed(rng)
    noise = NO_NOISE if opts.ideal else mission.noise
    dt = 1.0 / mission.control_rate_hz
    ctrl = make_controller(mission, opts.controller, params=nominal)
    x0 = mission.initial_state(true)
    plant = CablePlant(true, model=opts.plant, dt_s=dt / opts.plant_substeps, state=x0)
    metrics = FlightMetrics(mission.path, mission.reference)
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
        try:
            cmd = ctrl.step(seen)
        except ControllerRefusal as exc:
            refusal = f"t = {k * dt:.3f} s: {exc}"
            break
        u[S.TORQUE] = cmd.torque_nm
        u[S.U_THRUST] = cmd.thrust_n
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
        plant.step_held(u, substeps)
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
