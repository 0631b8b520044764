"""The pole sweep behind the default poles: nominal error against push response and tilt.

Offline closed loop (no network): the rigid plant (RK4, 1 kHz) with the default perturbations
(1 % masses and cable length, 10 % inertia, seed 0) and sensor noise, the transverse controller
at the mission's rate, integral action on. The transverse poles are the family
``-(2, 2.5, 3, 3.5, 4, 4.5)`` scaled by ``c``; for each ``c``:

* nominal: the settled cross-track error (mean over the last 10 s) of a 40 s flight;
* push: a force ``--push-n`` along +x on the payload for 2 s from t = 26 s: the peak
  cross-track error from the push on, the time back within 2 cm for good after it ends, the
  maximum roll/pitch, or the controller's refusal (tilt beyond ``guards.max_tilt_deg``).

Writes the figure (``--out``, PNG) and prints a Markdown table::

    python scripts/pole_sweep.py --mission missions/circle.yaml --out docs/pole-sweep.png
"""

from __future__ import annotations

import argparse
import dataclasses
import math
from pathlib import Path

import numpy as np

from tpf_offboard.control.config import Poles
from tpf_offboard.control.metrics import FlightMetrics
from tpf_offboard.control.transverse import ControllerRefusal, TransverseController
from tpf_offboard.core import state as S
from tpf_offboard.dynamics.plant import CablePlant
from tpf_offboard.mission.schema import Mission, load_mission

SCALES = (0.75, 1.0, 1.25, 1.5, 1.75, 2.0)
#: the family the scales multiply (the earlier default; 1.22 x it is about the bundled missions'
#: -3 .. -5.5, the default now)
BASE = (-2.0, -2.5, -3.0, -3.5, -4.0, -4.5)
PUSH_T0_S = 26.0
PUSH_S = 2.0
DURATION_S = 40.0
SUBSTEPS = 5
BACK_WITHIN_M = 0.02
SETTLED_WINDOW_S = 10.0


@dataclasses.dataclass
class Run:
    scale: float
    settled_cm: float
    peak_cm: float
    back_s: float | None  # None: never back (or refused)
    tilt_deg: float
    refusal: str | None


def fly(m: Mission, poles: Poles, push_n: float, seed: int) -> tuple[np.ndarray, np.ndarray,
                                                                      np.ndarray, str | None]:
    """(t [s], cross-track [m], tilt [deg], refusal) of one offline flight."""
    rng = np.random.default_rng(seed)
    true = m.vehicle.perturbed(rng)
    dt = 1.0 / m.control_rate_hz
    ctrl = TransverseController(path=m.path, params=m.vehicle, reference=m.reference,
                                poles=poles, guards=m.guards, shaping=m.shaping,
                                integral=True, integral_poles=m.integral_poles, dt_s=dt)
    plant = CablePlant(true, model="rigid", dt_s=dt / SUBSTEPS, state=m.initial_state(true))
    metrics = FlightMetrics(m.path, m.reference)
    sig = m.noise.sigma_vector()
    n = round(DURATION_S / dt)
    ts, cross, tilt = np.zeros(n), np.zeros(n), np.zeros(n)
    u = np.zeros(S.N_INPUT)
    push = np.array([push_n, 0.0, 0.0])
    zero = np.zeros(3)
    refusal = None
    k = 0
    for k in range(n):
        t = k * dt
        x = plant.state
        try:
            cmd = ctrl.step(x + sig * rng.standard_normal(S.N_PLANT))
        except ControllerRefusal as exc:
            refusal = f"t = {t:.2f} s: {exc}"
            break
        metrics.add(t, x, cmd.thrust_n, cmd.torque_nm, cmd.saturated)
        ts[k], cross[k] = t, metrics.cross[-1]
        tilt[k] = math.degrees(max(abs(x[S.ROLL]), abs(x[S.PITCH])))
        u[S.TORQUE], u[S.U_THRUST] = cmd.torque_nm, cmd.thrust_n
        f = push if PUSH_T0_S <= t < PUSH_T0_S + PUSH_S else zero
        plant.step_held(u, SUBSTEPS, force_load_n=f)
    else:
        k = n
    return ts[:k], cross[:k], tilt[:k], refusal


def sweep(m: Mission, push_n: float, seed: int) -> list[Run]:
    runs = []
    for c in SCALES:
        poles = dataclasses.replace(Poles(), xi=tuple(c * p for p in BASE),
                                    zeta=tuple(c * p for p in BASE))
        t, cross, _, _ = fly(m, poles, 0.0, seed)
        settled = float(np.mean(cross[t > t[-1] - SETTLED_WINDOW_S]))
        t, cross, tilt, refusal = fly(m, poles, push_n, seed)
        on = t >= PUSH_T0_S
        after = t >= PUSH_T0_S + PUSH_S
        bad = np.flatnonzero(after & (cross > BACK_WITHIN_M))
        back = None
        if refusal is None and after.any():
            back = 0.0 if len(bad) == 0 else float(t[bad[-1]] - (PUSH_T0_S + PUSH_S))
            if len(bad) and bad[-1] == len(t) - 1:
                back = None
        runs.append(Run(c, 100 * settled, 100 * float(cross[on].max()) if on.any() else math.nan,
                        back, float(tilt[t > 5.0].max()), refusal))
    return runs


def table(runs: list[Run], push_n: float) -> str:
    head = ("| poles (x -2..-4.5) | slowest, fastest pole (1/s) | settled, no push (cm) | "
            f"peak, {push_n} N push (cm) | back within 2 cm after (s) | max tilt (deg) |")
    lines = [head, "|---|---|---|---|---|---|"]
    base = BASE
    for r in runs:
        back = "refused" if r.refusal else ("never" if r.back_s is None else f"{r.back_s:.2f}")
        lines.append(f"| {r.scale:.2f} | {r.scale * base[0]:.1f}, {r.scale * base[-1]:.1f} | "
                     f"{r.settled_cm:.2f} | {r.peak_cm:.1f} | {back} | {r.tilt_deg:.1f} |")
    return "\n".join(lines)


def figure(runs: list[Run], push_n: float, out: Path, mission: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    c = [r.scale for r in runs]
    fig, ax = plt.subplots(1, 3, figsize=(12, 3.6))
    ax[0].plot(c, [r.settled_cm for r in runs], "o-")
    ax[0].set_ylabel("settled cross-track, no push [cm]")
    ax[1].plot(c, [r.peak_cm for r in runs], "o-", color="C1")
    for r in runs:
        if r.refusal:
            ax[1].annotate("refused", (r.scale, r.peak_cm), fontsize=8)
    ax[1].set_ylabel(f"peak after {push_n} N x {PUSH_S:.0f} s push [cm]")
    ax[2].plot(c, [r.tilt_deg for r in runs], "o-", color="C2")
    ax[2].set_ylabel("max roll/pitch [deg]")
    for a in ax:
        a.set_xlabel("transverse poles, x (-2 .. -4.5 1/s)")
        a.grid(True, alpha=0.3)
    fig.suptitle(f"{mission}: rigid plant, default perturbations and noise, integral on")
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mission", type=Path, default=Path("missions/circle.yaml"))
    ap.add_argument("--push-n", type=float, default=0.1)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=Path("docs/pole-sweep.png"))
    a = ap.parse_args()
    m = load_mission(a.mission)
    runs = sweep(m, a.push_n, a.seed)
    print(table(runs, a.push_n))
    figure(runs, a.push_n, a.out, m.name)
    print(f"figure: {a.out}")


if __name__ == "__main__":
    main()
