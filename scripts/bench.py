"""One benchmark run of everything the control loop and the simulations cost on this machine,
side by side (so that the ratios hold on a noisy machine): prints a Markdown table, writes JSON.

* control law (x, references in -> saturated setpoint out, D^-1 included): casadi's Python call
  of the one-Function law (the fallback where no C compiler exists) and its compiled C through
  ctypes; also the whole ``TransverseController.step`` (guards, bookkeeping) for each backend;
* the estimator's add (predict + update) and estimate (scripts/bench_estimator.py);
* the SITL plant's physics step (rate loop, actuation, drag, RK4, hybrid cable logic): rigid with
  the fused step, rigid step by step, paper plant;
* the offline ``simulate`` real-time factor (sine, 40 s, paper plant);
* the lockstep SITL (tpf-sim and tpf-offboard as two processes over loopback UDP, sine mission):
  real-time factor and the companion's end-to-end latency (TIMESYNC marker datagram in ->
  setpoint sendto, stamped with perf_counter_ns in the companion);
* the 200 Hz loop's period with Zenoh publishing off, on, and with five subscriber processes
  (scripts/bench_telemetry.py's loop);
* Monte Carlo: 100 runs of the 40 s sine mission with 2 workers;
* this machine's references, measured in the same run: a UDP ping-pong between two Python
  processes (the floor of a lockstep period) and a pure-Python loop; the lockstep period and the
  companion's step are also given as multiples of them (figures that hold across machines).

    .venv/bin/python scripts/bench.py [--json out/bench.json] [--quick] [--skip NAME ...]
"""

from __future__ import annotations

import argparse
import asyncio
import importlib.util
import json
import os
import platform
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SINE = ROOT / "missions" / "sine.yaml"
#: the quick lockstep flight: the circle's take-off, lift and landing are shorter than the
#: sine's, and the per-period costs are the same
CIRCLE = ROOT / "missions" / "circle.yaml"
#: quick mode: Monte Carlo runs, Zenoh seconds per arm, lockstep seconds of following
QUICK_MC_RUNS = 8
QUICK_ZENOH_S = 1.5
QUICK_FOLLOW_S = 3.0
Row = dict[str, Any]


def _script(name: str) -> ModuleType:
    spec = importlib.util.spec_from_file_location(name, ROOT / "scripts" / f"{name}.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


def _times_us(fn: Callable[[], object], n: int, warmup: int = 200) -> np.ndarray:
    for _ in range(warmup):
        fn()
    out = np.empty(n)
    clock = time.perf_counter_ns
    for i in range(n):
        t0 = clock()
        fn()
        out[i] = clock() - t0
    return out / 1e3


def _stats(us: np.ndarray) -> Row:
    return {"median_us": float(np.median(us)), "p99_us": float(np.percentile(us, 99)),
            "n": len(us)}


# --- control law ----------------------------------------------------------------------------


def bench_law(n: int) -> Row:
    from tpf_offboard.control import law as L
    from tpf_offboard.control.transverse import TransverseController
    from tpf_offboard.core import state as S
    from tpf_offboard.core.compiled import CompiledFunction
    from tpf_offboard.mission.schema import load_mission

    m = load_mission(SINE)

    def ctrl(backend: str) -> TransverseController:
        return TransverseController(path=m.path, params=m.vehicle, reference=m.reference,
                                    poles=m.poles, guards=m.guards, shaping=m.shaping,
                                    integral=m.integral, integral_poles=m.integral_poles,
                                    dt_s=1.0 / m.control_rate_hz, backend=backend)

    # states along a short closed loop (realistic, well conditioned)
    from tpf_offboard.analysis.simulate import SimOptions, simulate

    states = simulate(m, SimOptions(seed=1, duration_s=3.0)).states
    xs = states[np.linspace(0, len(states) - 1, 64).astype(int)]
    base = ctrl("casadi")
    base.step(xs[0])  # plans the references
    fn = L.build_control_law(base.transverse, base.path, base.params, base.reference,
                             base.gains, base.guards, base.dt_s)
    cf = CompiledFunction(fn)
    p = np.zeros(L.N_IN)
    p[L.P_X] = np.r_[xs[0], base.z]
    p[L.P_T] = 1.0
    assert base._transitions is not None
    p[L.P_TRANSITIONS] = np.concatenate([L.transition_params(tr) for tr in base._transitions])
    k = [0]

    def next_p() -> np.ndarray:
        k[0] = (k[0] + 1) % len(xs)
        p[: S.N_PLANT] = xs[k[0]]
        return p

    def vm() -> object:
        return np.asarray(fn(next_p())).ravel()

    def compiled() -> object:
        return cf(next_p())[0].copy()

    idx = [0]

    def next_idx() -> int:
        idx[0] = (idx[0] + 1) % len(xs)
        return idx[0]

    rows: Row = {}
    rows["law_casadi_call"] = _stats(_times_us(vm, n))
    rows["law_compiled"] = _stats(_times_us(compiled, n))
    for backend in ("compiled", "casadi"):
        c = ctrl(backend)
        c.step(xs[0])

        def step(c: TransverseController = c) -> object:
            return c.step(xs[next_idx()])

        rows[f"controller_step_{backend}"] = _stats(_times_us(step, n))
    cf_t = CompiledFunction(base.transverse)
    x20 = np.r_[xs[0], base.z]
    d = base.disturbance
    rows["transverse_only_casadi_call"] = _stats(_times_us(lambda: base.transverse(x20, d), n))
    rows["transverse_only_compiled"] = _stats(_times_us(lambda: cf_t(x20, d), n))
    comp = rows["law_compiled"]["median_us"]
    rows["ratio_casadi_over_compiled"] = rows["law_casadi_call"]["median_us"] / comp
    return rows


# --- estimator ------------------------------------------------------------------------------


def bench_estimator(seconds: float) -> Row:
    be = _script("bench_estimator")
    add_t, est_t = be.bench(0.0, seconds)
    return {"add": _stats(add_t * 1e6), "estimate": _stats(est_t * 1e6)}


# --- offline simulate -------------------------------------------------------------------------


def bench_simulate() -> Row:
    from tpf_offboard.analysis.simulate import SimOptions, simulate
    from tpf_offboard.mission.schema import load_mission

    m = load_mission(SINE)
    out: Row = {}
    for label, seed in (("cold", 12345 + os.getpid()), ("warm", 1), ("warm2", 1)):
        t0 = time.perf_counter()
        r = simulate(m, SimOptions(seed=seed))
        wall = time.perf_counter() - t0
        out[label] = {"wall_s": wall, "simulated_s": r.summary["simulated_s"],
                      "rtf": float(r.summary["simulated_s"]) / wall}  # type: ignore[arg-type]
    out["rtf"] = max(out["warm"]["rtf"], out["warm2"]["rtf"])
    return out


# --- the plant's physics step ----------------------------------------------------------------


def bench_plant(steps: int) -> Row:
    """The SITL plant's cost of one physics step (``SimVehicle.advance(1)``: rate loop,
    actuation, drag and gusts, RK4 and the hybrid cable logic, telemetry and truth bookkeeping),
    hovering under a rate setpoint with wind and gusts: the rigid plant (its fused taut step),
    the rigid plant step by step (the vehicle's fused step off: each piece a call of its own,
    as for a direct input) and the paper plant. Medians per step [us] over ``steps`` steps."""
    from tpf_sim.px4 import FlightMode
    from tpf_sim.setpoints import Setpoint
    from tpf_sim.vehicle import SimVehicle, VehicleConfig

    from tpf_offboard.core.params import default_vehicle
    from tpf_offboard.dynamics.disturbance import WindConfig
    from tpf_offboard.dynamics.models import hover_state

    p = default_vehicle()
    wind = WindConfig(steady_m_s=(1.0, -0.5, 0.0), gust_std_m_s=0.3)
    out: Row = {}
    for label, model, fused in (("rigid_fused", "rigid", True),
                                ("rigid_step_by_step", "rigid", False),
                                ("paper", "paper", True)):
        v = SimVehicle(VehicleConfig(plant=model, start="hover", wind=wind, seed=3), p,
                       hover_state(p, (0.0, 0.0, 2.0)))
        if not fused:
            v._fused = None
        v.autopilot.mode = FlightMode.OFFBOARD
        sp = Setpoint("rates", p.hover_thrust_n, rate_sp_flu_rad_s=np.zeros(3))

        def one(v: Any = v, sp: Setpoint = sp) -> object:
            v.autopilot.on_setpoint(sp, v.t_us)
            v.advance(1)
            return v.pop_due()

        out[label] = _stats(_times_us(one, steps, warmup=500))
    return out


# --- lockstep SITL --------------------------------------------------------------------------


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def _cpu_s(ru: Any) -> float:
    return float(ru.ru_utime + ru.ru_stime)


def _top_functions(prof: Path, n: int = 12) -> list[dict[str, Any]]:
    """The ``n`` functions with the most own time in a cProfile file (waiting in the event
    loop's select left out: that is the other process's turn)."""
    import pstats

    st = pstats.Stats(str(prof))
    rows = []
    for (file, line, fn), (_cc, nc, tt, ct, _callers) in st.stats.items():  # type: ignore[attr-defined]
        if fn in ("<method 'poll' of 'select.epoll' objects>",
                  "<method 'select' of 'select.epoll' objects>"):
            continue
        rows.append({"function": f"{Path(file).name}:{line}({fn})", "calls": nc,
                     "own_s": round(tt, 3), "cumulative_s": round(ct, 3)})
    rows.sort(key=lambda r: -r["own_s"])
    return rows[:n]


def bench_lockstep(follow_s: float, mission: Path = SINE, profile: bool = False) -> Row:
    """One lockstep flight, plant and companion as two processes: wall time, each process's CPU
    time (so the cost per control period splits between them), the companion's latencies;
    ``profile``: both under cProfile (slower), with their top functions."""
    import resource

    py = sys.executable
    port = _free_udp_port()
    with tempfile.TemporaryDirectory() as tmp:
        sim_json, comp_json = Path(tmp) / "sim.json", Path(tmp) / "comp.json"
        sim_prof, comp_prof = Path(tmp) / "sim.prof", Path(tmp) / "comp.prof"
        sim_pre = ["-m", "cProfile", "-o", str(sim_prof)] if profile else []
        comp_pre = ["-m", "cProfile", "-o", str(comp_prof)] if profile else []
        ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        sim = subprocess.Popen(
            [py, *sim_pre, "-m", "tpf_sim.cli", "--mission", str(mission), "--lockstep",
             "--mavlink",
             f"udpout:127.0.0.1:{port}", "--quiet", "--exit-after-disarm", "1",
             "--summary-json", str(sim_json)],
            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        sim_cpu = float("nan")
        try:
            comp = subprocess.run(
                [py, *comp_pre, "-m", "tpf_offboard.cli", "--connect",
                 f"udpin:127.0.0.1:{port}", "--mission", str(mission), "--lockstep", "--quiet",
                 "--no-log", "--no-zenoh", "--duration", str(follow_s), "--summary-json",
                 str(comp_json)],
                cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, timeout=900)
            comp_cpu = _cpu_s(resource.getrusage(resource.RUSAGE_CHILDREN)) - _cpu_s(ru0)
            deadline = time.monotonic() + 120
            while time.monotonic() < deadline:
                pid, status, ru = os.wait4(sim.pid, os.WNOHANG)
                if pid:
                    sim.returncode = os.waitstatus_to_exitcode(status)
                    sim_cpu = _cpu_s(ru)
                    break
                time.sleep(0.01)
        finally:
            if sim.poll() is None:
                sim.terminate()
                sim.wait(10)
        wall = time.perf_counter() - t0
        s = json.loads(sim_json.read_text())
        c = json.loads(comp_json.read_text())
        tops = ({"plant": _top_functions(sim_prof), "companion": _top_functions(comp_prof)}
                if profile else None)
    loop = c["loop"]
    plant_s = float(s["plant_time_s"])
    dt_ms = 5.0
    periods = plant_s / (dt_ms * 1e-3)
    row: Row = {
        "mission": mission.stem,
        "follow_s": follow_s,
        "profiled": profile,
        "companion_exit": comp.returncode,
        "phase": c.get("phase"),
        "plant_time_s": plant_s,
        "wall_s": wall,
        "rtf": plant_s / wall,
        "rtf_steady": dt_ms / loop["period_p50_ms"] if loop.get("period_p50_ms") else None,
        # CPU per 5 ms control period (start-up included: imports, casadi, compiling)
        "plant_cpu_s": sim_cpu,
        "companion_cpu_s": comp_cpu,
        "wall_us_per_period": wall / periods * 1e6,
        "plant_cpu_us_per_period": sim_cpu / periods * 1e6,
        "companion_cpu_us_per_period": comp_cpu / periods * 1e6,
        "e2e_p50_ms": loop.get("e2e_p50_ms"),
        "e2e_p99_ms": loop.get("e2e_p99_ms"),
        "e2e_max_ms": loop.get("e2e_max_ms"),
        "e2e_follow_p99_ms": loop.get("e2e_follow_p99_ms"),
        "compute_p50_ms": loop.get("compute_p50_ms"),
        "compute_p99_ms": loop.get("compute_p99_ms"),
        "cross_track_rms_m": c.get("cross_track_rms_m"),
    }
    if tops is not None:
        row["top_functions"] = tops
    return row


# --- the machine's own references ----------------------------------------------------------

_PONG = """
import socket, sys
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
s.bind(("127.0.0.1", 0))
print(s.getsockname()[1], flush=True)
while True:
    data, addr = s.recvfrom(2048)
    if data == b"stop":
        break
    s.sendto(data, addr)
"""


def bench_reference(rounds: int) -> Row:
    """What this machine gives any two Python processes, measured in the same run as the rest:
    a UDP ping-pong between two processes on loopback (the floor of a lockstep period: one
    datagram each way and two wake-ups) and a reference pure-Python loop (how fast this CPU runs
    interpreted code). The lockstep period and the companion's step are reported as multiples of
    them, which hold across machines where the microseconds do not."""
    pong = subprocess.Popen([sys.executable, "-c", _PONG], stdout=subprocess.PIPE, text=True)
    try:
        assert pong.stdout is not None
        port = int(pong.stdout.readline())
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.settimeout(10.0)
        payload = bytes(200)  # about one telemetry datagram of a period
        rtts = np.empty(rounds)
        for i in range(rounds + 200):
            t0 = time.perf_counter_ns()
            s.sendto(payload, ("127.0.0.1", port))
            s.recvfrom(2048)
            if i >= 200:
                rtts[i - 200] = (time.perf_counter_ns() - t0) / 1e3
        s.sendto(b"stop", ("127.0.0.1", port))
        s.close()
    finally:
        pong.wait(timeout=10)

    def loop() -> object:  # 10k iterations of float arithmetic and a list append
        acc, out = 0.0, []
        for k in range(10_000):
            acc = acc * 0.5 + k
            out.append(acc)
        return out

    return {"udp_pingpong_us": _stats(rtts), "python_loop_10k_us": _stats(_times_us(loop, 200,
                                                                                     warmup=20))}


# --- Zenoh jitter ---------------------------------------------------------------------------


class _NoPublisher:
    def publish(self, suffix: str, msg: object) -> None:
        return None


async def _zenoh(seconds: float, subscribers: int) -> Row:
    bt = _script("bench_telemetry")
    periods, _ = await bt._loop(_NoPublisher(), 1.0)
    periods, _ = await bt._loop(_NoPublisher(), seconds)
    ms = periods * 1e3
    off = {"p50_ms": float(np.percentile(ms, 50)), "p99_ms": float(np.percentile(ms, 99)),
           "max_ms": float(ms.max())}
    on = await bt._phase(f"tcp/127.0.0.1:{bt._free_port()}", 0, seconds)
    subs = await bt._phase(f"tcp/127.0.0.1:{bt._free_port()}", subscribers, seconds)
    return {"off": off, "on_0_subscribers": on, f"on_{subscribers}_subscribers": subs,
            "p99_change_5subs_vs_off": subs["p99_ms"] / off["p99_ms"] - 1.0,
            "p99_change_5subs_vs_0subs": subs["p99_ms"] / on["p99_ms"] - 1.0}


# --- Monte Carlo ----------------------------------------------------------------------------


def bench_montecarlo(n: int, workers: int) -> Row:
    from tpf_offboard.analysis.montecarlo import MonteCarloOptions, run_montecarlo

    res = run_montecarlo(SINE.read_text(), MonteCarloOptions(n=n, workers=workers,
                                                             progress=False), "sine")
    return {"runs": n, "workers": workers, "wall_s": res.wall_s, "failed": len(res.failures),
            "rtf_aggregate": res.simulated_s / res.wall_s,
            "cross_track_rms_m_median": res.stats["cross_track_rms_m"].median,
            "cross_track_rms_m_p95": res.stats["cross_track_rms_m"].p95}


# --- report ---------------------------------------------------------------------------------


def _f(v: Any, nd: int = 2) -> str:
    return "-" if v is None else f"{v:.{nd}f}"


def table(r: Row) -> str:
    lines = ["| measure | figure | target |", "|---|---|---|"]
    law = r.get("law")
    if law:
        for k, label in (("law_casadi_call", "control law, casadi Python call"),
                         ("law_compiled", "control law, compiled C (ctypes)"),
                         ("controller_step_compiled", "TransverseController.step, compiled"),
                         ("controller_step_casadi", "TransverseController.step, casadi VM")):
            s = law[k]
            tgt = "<= 5 us" if k == "law_compiled" else ""
            lines.append(f"| {label} | median {_f(s['median_us'])} us, p99 "
                         f"{_f(s['p99_us'])} us | {tgt} |")
        lines.append(f"| ratio casadi call / compiled | {_f(law['ratio_casadi_over_compiled'], 1)}"
                     "x | >= 4x |")
    est = r.get("estimator")
    if est:
        lines.append(f"| estimator add (predict + update) | median {_f(est['add']['median_us'], 1)}"
                     f" us, p99 {_f(est['add']['p99_us'], 1)} us | |")
        lines.append(f"| estimator estimate() | median {_f(est['estimate']['median_us'], 1)} us, "
                     f"p99 {_f(est['estimate']['p99_us'], 1)} us | |")
    ls = r.get("lockstep")
    if ls:
        lines.append(f"| companion e2e latency, lockstep (all phases) | "
                     f"p50 {_f(ls['e2e_p50_ms'], 3)}"
                     f" ms, p99 {_f(ls['e2e_p99_ms'], 3)} ms, max {_f(ls['e2e_max_ms'], 1)} ms "
                     "| p99 <= 1 ms |")
        lines.append(f"| companion e2e latency p99, path following | "
                     f"{_f(ls['e2e_follow_p99_ms'], 3)} ms | p99 <= 1 ms |")
        lines.append(f"| lockstep SITL real-time factor ({ls['mission']}, whole flight) | "
                     f"{_f(ls['rtf'], 1)}x ({_f(ls['plant_time_s'], 1)} s in "
                     f"{_f(ls['wall_s'], 1)} s); steady {_f(ls['rtf_steady'], 1)}x | >= 20x |")
        lines.append(f"| lockstep cost per 5 ms period: wall / plant CPU / companion CPU | "
                     f"{_f(ls['wall_us_per_period'], 0)} / {_f(ls['plant_cpu_us_per_period'], 0)}"
                     f" / {_f(ls['companion_cpu_us_per_period'], 0)} us | 250 us wall |")
    ref = r.get("reference")
    if ref:
        ping = ref["udp_pingpong_us"]["median_us"]
        pyl = ref["python_loop_10k_us"]["median_us"]
        lines.append(f"| this machine: UDP ping-pong between two processes / Python loop (10k) | "
                     f"median {_f(ping, 0)} us / {_f(pyl, 0)} us | (references) |")
        if ls:
            lines.append(f"| lockstep period in ping-pongs / companion CPU per period in Python "
                         f"loops | {_f(ls['wall_us_per_period'] / ping, 1)}x / "
                         f"{_f(ls['companion_cpu_us_per_period'] / pyl, 2)}x | |")
        if law:
            lines.append(f"| TransverseController.step (compiled) in Python loops | "
                         f"{_f(law['controller_step_compiled']['median_us'] / pyl, 3)}x | |")
    pl = r.get("plant")
    if pl:
        pyl_us = ref["python_loop_10k_us"]["median_us"] if ref else None
        for k, label in (("rigid_fused", "rigid, fused taut step"),
                         ("rigid_step_by_step", "rigid, step by step"),
                         ("paper", "paper plant")):
            rel = f" = {_f(pl[k]['median_us'] / pyl_us, 4)} Python loops" if pyl_us else ""
            lines.append(f"| plant physics step ({label}) | median {_f(pl[k]['median_us'], 1)} "
                         f"us{rel}, p99 {_f(pl[k]['p99_us'], 1)} us | |")
    sm = r.get("simulate")
    if sm:
        lines.append(f"| offline simulate real-time factor (sine 40 s) | {_f(sm['rtf'], 0)}x warm, "
                     f"{_f(sm['cold']['rtf'], 0)}x cold (compiling) | >= 100x |")
    z = r.get("zenoh")
    if z:
        subs = next(v for k, v in z.items() if k.startswith("on_") and k != "on_0_subscribers")
        lines.append(f"| 200 Hz loop period p99: Zenoh off / on / 5 subscribers | "
                     f"{_f(z['off']['p99_ms'], 3)} / {_f(z['on_0_subscribers']['p99_ms'], 3)} / "
                     f"{_f(subs['p99_ms'], 3)} ms ({z['p99_change_5subs_vs_off'] * 100:+.1f} % vs "
                     "off) | < 10 % |")
    mc = r.get("montecarlo")
    if mc:
        lines.append(f"| Monte Carlo {mc['runs']} x 40 s sine, {mc['workers']} workers | "
                     f"{_f(mc['wall_s'], 1)} s ({mc['failed']} failed) | < 60 s |")
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", default=str(ROOT / "out" / "bench.json"))
    ap.add_argument("--quick", action="store_true", help="fewer samples, shorter runs")
    ap.add_argument("--skip", nargs="*", default=[],
                    choices=["reference", "law", "estimator", "plant", "simulate", "lockstep",
                             "zenoh", "montecarlo"])
    ap.add_argument("--follow-s", type=float, default=10.0,
                    help="lockstep: seconds of path following (the flight adds take-off, lift, "
                    "damping and landing)")
    ap.add_argument("--profile", action="store_true",
                    help="also fly the lockstep SITL once with both processes under cProfile and "
                    "record their top functions (lockstep_profile in the JSON)")
    args = ap.parse_args()
    q = args.quick
    r: Row = {"machine": {"python": platform.python_version(), "cpus": os.cpu_count(),
                          "platform": platform.platform(),
                          "loadavg_at_start": os.getloadavg()}}
    steps: list[tuple[str, Callable[[], Row]]] = [
        ("reference", lambda: bench_reference(2000 if q else 10000)),
        ("law", lambda: bench_law(5000 if q else 20000)),
        ("estimator", lambda: bench_estimator(3.0 if q else 10.0)),
        ("plant", lambda: bench_plant(3000 if q else 20000)),
        ("simulate", bench_simulate),
        ("lockstep", lambda: bench_lockstep(QUICK_FOLLOW_S, CIRCLE) if q
         else bench_lockstep(args.follow_s)),
        ("lockstep_profile", lambda: bench_lockstep(QUICK_FOLLOW_S, CIRCLE, profile=True) if q
         else bench_lockstep(args.follow_s, profile=True)),
        ("zenoh", lambda: asyncio.run(_zenoh(QUICK_ZENOH_S if q else 10.0, 5))),
        ("montecarlo", lambda: bench_montecarlo(QUICK_MC_RUNS if q else 100, 2)),
    ]
    for name, fn in steps:
        if name in args.skip or (name == "lockstep_profile"
                                 and (not args.profile or "lockstep" in args.skip)):
            continue
        t0 = time.perf_counter()
        print(f"[bench] {name} ...", file=sys.stderr, flush=True)
        r[name] = fn()
        print(f"[bench] {name} done in {time.perf_counter() - t0:.1f} s", file=sys.stderr,
              flush=True)
    ref, ls = r.get("reference"), r.get("lockstep")
    if ref and ls:
        ping = ref["udp_pingpong_us"]["median_us"]
        ls["period_over_pingpong"] = ls["wall_us_per_period"] / ping
        ls["companion_cpu_over_python_loop"] = (ls["companion_cpu_us_per_period"]
                                                / ref["python_loop_10k_us"]["median_us"])
    r["machine"]["loadavg_at_end"] = os.getloadavg()
    out = Path(args.json)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(r, indent=2, default=float) + "\n")
    print(table(r))
    for proc, rows in (r.get("lockstep_profile") or {}).get("top_functions", {}).items():
        print(f"\nlockstep, {proc} under cProfile: top functions by own time")
        for row in rows:
            print(f"  {row['own_s']:7.3f} s own, {row['cumulative_s']:7.3f} s cum, "
                  f"{row['calls']:8d} calls  {row['function']}")
    print(f"\nJSON: {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
