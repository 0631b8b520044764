"""Offline probe behind docs/control-in-the-large.md: the rigid plant with a push, the
controller on the true state plus noise, optionally given the *true* tension, external force
and cable length ("oracle": what a perfect estimator would hand the law; not a product figure).

Examples (the doc's section 1)::

    python scripts/oracle_probe.py missions/circle.yaml --push 26:2:0.5,0,0 --noise
    python scripts/oracle_probe.py missions/circle.yaml --push 26:2:0.5,0,0 --noise --oracle
    python scripts/oracle_probe.py missions/circle.yaml --push 26:2:0.5,0,0 --noise --oracle \\
        --no-tension
    python scripts/oracle_probe.py missions/circle.yaml --noise --oracle --cable 1.1 --length \\
        --scale 1.6 --integral 0

Prints one JSON line: refusal, envelope steps, peak cross-track from the push on [cm], time back
within 2 cm after it [s], max tilt [deg], mean cross-track over the last 10 s [cm].
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math

import numpy as np

from tpf_offboard.control.config import Envelope
from tpf_offboard.control.metrics import FlightMetrics
from tpf_offboard.control.transverse import ControllerRefusal, TransverseController
from tpf_offboard.core import state as S
from tpf_offboard.dynamics.noise import NO_NOISE
from tpf_offboard.dynamics.plant import CablePlant
from tpf_offboard.mission.schema import load_mission

SUBSTEPS = 5
BACK_WITHIN_M = 0.02
#: below this the plant's tension is not handed over (a slack cable; D carries T^3)
MIN_TENSION_N = 0.05


def _push(spec: str) -> tuple[float, float, np.ndarray] | None:
    if not spec:
        return None
    t0, dur, f = spec.split(":")
    return float(t0), float(dur), np.array([float(v) for v in f.split(",")])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("mission")
    ap.add_argument("--push", default="", help="T0:DUR:FX,FY,FZ on the payload [s, s, N]")
    ap.add_argument("--duration", type=float, default=40.0)
    ap.add_argument("--cable", type=float, default=1.0, help="true / mission cable length")
    ap.add_argument("--mass", type=float, default=1.0, help="true / mission payload mass")
    ap.add_argument("--noise", action="store_true", help="the mission's sensor noise")
    ap.add_argument("--oracle", action="store_true", help="true tension and force into the law")
    ap.add_argument("--no-tension", action="store_true", help="oracle without the tension")
    ap.add_argument("--no-force", action="store_true", help="oracle without the force")
    ap.add_argument("--length", action="store_true", help="the true cable length into the law")
    ap.add_argument("--envelope", action="store_true", help="the law's attitude envelope")
    ap.add_argument("--scale", type=float, default=1.0, help="xi, zeta poles x this")
    ap.add_argument("--integral", type=int, default=-1, help="0/1: override the mission's")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    m = load_mission(a.mission)
    nom = m.vehicle
    true = dataclasses.replace(nom, cable_length_m=nom.cable_length_m * a.cable,
                               payload_mass_kg=nom.payload_mass_kg * a.mass)
    dt = 1.0 / m.control_rate_hz
    poles = dataclasses.replace(m.poles, xi=tuple(a.scale * p for p in m.poles.xi),
                                zeta=tuple(a.scale * p for p in m.poles.zeta))
    ctrl = TransverseController(
        path=m.path, params=nom, reference=m.reference, poles=poles, guards=m.guards,
        shaping=m.shaping, integral=m.integral if a.integral < 0 else bool(a.integral),
        integral_poles=m.integral_poles, dt_s=dt, envelope=Envelope(enabled=a.envelope))
    plant = CablePlant(true, model="rigid", dt_s=dt / SUBSTEPS, state=m.initial_state(true))
    rng = np.random.default_rng(a.seed)
    sig = (m.noise if a.noise else NO_NOISE).sigma_vector()
    push = _push(a.push)
    met = FlightMetrics(m.path, m.reference)
    n = round(a.duration / dt)
    u = np.zeros(S.N_INPUT)
    ts, cross, tilt = [], [], []
    refusal = None
    zero = np.zeros(3)
    for k in range(n):
        t = k * dt
        x = plant.state
        f = push[2] if push is not None and push[0] <= t < push[0] + push[1] else zero
        if a.oracle:
            tension = plant.tension_n if plant.tension_n > MIN_TENSION_N else None
            ctrl.set_disturbance(tension_n=None if a.no_tension else tension,
                                 force_load_n=None if a.no_force else f)
        if a.length:
            ctrl.set_disturbance(cable_length_m=true.cable_length_m)
        try:
            cmd = ctrl.step(x + sig * rng.standard_normal(S.N_PLANT))
        except ControllerRefusal as exc:
            refusal = f"t = {t:.2f} s: {exc}"
            break
        u[S.TORQUE], u[S.U_THRUST] = cmd.torque_nm, cmd.thrust_n
        met.add(t, x, cmd.thrust_n, cmd.torque_nm, cmd.saturated)
        ts.append(t)
        cross.append(met.cross[-1])
        tilt.append(math.degrees(max(abs(x[S.ROLL]), abs(x[S.PITCH]))))
        plant.step_held(u, SUBSTEPS, force_load_n=f)
        if not np.all(np.isfinite(plant.state)):
            refusal = f"t = {t:.2f} s: plant state diverged"
            break
    t_a, c_a, tl_a = np.array(ts), np.array(cross), np.array(tilt)
    out: dict[str, object] = {"refusal": refusal, "envelope_steps": ctrl.counters.envelope}
    if push is not None and len(t_a):
        t0, dur = push[0], push[1]
        w = t_a >= t0
        out["peak_cm"] = round(100 * float(c_a[w].max()), 2) if w.any() else None
        bad = np.flatnonzero((t_a >= t0 + dur) & (c_a > BACK_WITHIN_M))
        out["back_s"] = round(float(t_a[bad[-1]]) - (t0 + dur) + dt, 2) if len(bad) else 0.0
    if len(t_a):
        out["max_tilt_deg"] = round(float(tl_a[t_a > 5.0].max()), 1) if (t_a > 5.0).any() \
            else None
        out["last_10s_cm"] = round(100 * float(c_a[t_a > t_a[-1] - 10.0].mean()), 3)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
