"""Side by side: the transverse controller and the geometric baseline (Sreenath, Lee, Kumar 2013)
on the same missions, plants and seeds.

Three parts, each optional:

* ``offline``: :func:`~tpf_offboard.analysis.simulate.simulate` on the rigid plant with the
  paper's perturbations (1 % masses and cable length, 10 % inertia) and sensor noise, seeds
  ``0..N-1``, every bundled mission, both controllers; and the control step's cost (median and
  p99 of ``step`` over the states of one run, compiled and on casadi's virtual machine);
* ``sitl``: lockstep SITL flights from the ground (``tpf-sim --plant rigid`` + the companion in
  rate mode), the figures from the plant's ground truth; plus the 0.5 N, 2 s push on the payload
  of the circle mission (``tpf-sim --push``) with the truth record, for the figure;
* ``suite``: the robustness scenario suite (``tpf-offboard scenarios --controller NAME``, one
  flight at a time, the lockstep ones then the real-time ones), both controllers, the same
  harness and plant seeds; ``--suite-json NAME=FILE`` takes one controller's rows from an earlier
  ``scenarios --json`` instead of flying them;
* ``forces``: the push, wind and gust scenarios of the suite again with the mission's
  ``compensation.forces`` on (the estimator's external forces into the law), for the
  controllers of ``--forces-controllers`` (default geometric): against the suite's rows, which
  fly the mission's default (since af0153b the payload's force only; before, no force).

Writes one JSON (``--json``), prints a Markdown table (``--table``: also to a file), and the
figure of the cross-track error under the push (``--figure``).

    .venv/bin/python scripts/compare_controllers.py --json out/compare.json \
        --table out/compare.md --figure docs/compare-push.png
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import json
import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from tpf_offboard.analysis.scenarios import (
    Scenario,
    SuiteOptions,
    default_scenarios,
    mission_file,
    run_suite,
    to_json,
)
from tpf_offboard.analysis.simulate import SimOptions, simulate
from tpf_offboard.control.factory import CONTROLLERS, ControllerKind, make_controller
from tpf_offboard.control.transverse import ControllerRefusal
from tpf_offboard.core import state as S
from tpf_offboard.mission.schema import Mission, load_mission
from tpf_offboard.paths.geometry import PathDistance

ROOT = Path(__file__).resolve().parent.parent
MISSIONS = ("circle", "sine", "helix")
#: the push of the issue: 0.5 N along +x on the payload for 2 s, this long into path following
PUSH_N = 0.5
PUSH_S = 2.0
PUSH_AFTER_FOLLOW_S = 15.0
#: the plant's parameter perturbation and noise seed (as the project's SITL tests)
SITL_SEED = 1
#: wall-clock budget of one SITL flight [s] (lockstep: deterministic, only slower when loaded)
FLIGHT_TIMEOUT_S = 900.0
HOST = "127.0.0.1"


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((HOST, 0))
        port: int = s.getsockname()[1]
        return port


def _exe(name: str) -> str:
    here = Path(sys.executable).parent / name
    return str(here) if here.exists() else shutil.which(name) or name


# --- offline ---------------------------------------------------------------------------------


def offline_run(m: Mission, kind: ControllerKind, seed: int, duration_s: float) -> dict[str, Any]:
    res = simulate(m, SimOptions(plant="rigid", seed=seed, controller=kind,
                                 duration_s=duration_s))
    s = dict(res.summary)
    tilt = np.degrees(np.max(np.abs(res.states[:, S.ROLL:S.PITCH + 1]))) if len(res.states) else 0
    s["max_tilt_deg"] = float(tilt)
    s["failsafe"] = (s["refusal"] if s["refusal"] else
                     f"tilt {tilt:.0f} deg" if tilt > m.flight.max_tilt_deg else None)
    return s


def step_cost(m: Mission, kind: ControllerKind, states: np.ndarray) -> dict[str, float]:
    """Median and p99 [us] of ``step`` over ``states`` (a flight's), compiled and casadi VM."""
    out: dict[str, float] = {}
    for backend in ("compiled", "casadi"):
        c = make_controller(m, kind, backend=backend)
        times = []
        for x in states:
            t0 = time.perf_counter()
            try:
                c.step(x)
            except ControllerRefusal:
                break
            times.append(time.perf_counter() - t0)
        a = np.asarray(times[10:]) * 1e6
        out[f"step_{backend}_p50_us"] = float(np.median(a))
        out[f"step_{backend}_p99_us"] = float(np.percentile(a, 99))
    return out


def offline(seeds: int, duration_s: float) -> dict[str, Any]:
    result: dict[str, Any] = {}
    for name in MISSIONS:
        m = load_mission(ROOT / "missions" / f"{name}.yaml")
        for kind in CONTROLLERS:
            runs = [offline_run(m, kind, s, duration_s) for s in range(seeds)]
            res = simulate(m, SimOptions(plant="rigid", seed=0, controller=kind,
                                         duration_s=min(duration_s, 10.0)))
            result[f"{name}/{kind}"] = {"runs": runs, "cost": step_cost(m, kind, res.states)}
            print(f"offline {name}/{kind}: done", file=sys.stderr)
    return result


# --- SITL ------------------------------------------------------------------------------------


@contextlib.contextmanager
def _procs(argvs: Sequence[Sequence[str]], logs: Sequence[Path],
           ) -> Iterator[list[subprocess.Popen[bytes]]]:
    ps: list[subprocess.Popen[bytes]] = []
    try:
        for argv, log in zip(argvs, logs, strict=True):
            fh = log.open("wb")
            ps.append(subprocess.Popen(list(argv), stdout=fh, stderr=subprocess.STDOUT))
            fh.close()
        yield ps
    finally:
        for p in ps:  # every exit path stops what it started (by pid)
            if p.poll() is None:
                p.terminate()
                try:
                    p.wait(10)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()


#: the companion's exit status when its wall-clock link watchdog fired (no vehicle HEARTBEAT
#: for 3 s of wall time): on a loaded machine a lockstep flight can starve that long. Such a
#: flight says nothing about the controller: it is flown again (once), and the JSON says so.
EXIT_LINK_LOST = 5


def sitl_flight(mission: Path, kind: ControllerKind, out: Path, push_at_s: float | None = None,
                ) -> dict[str, Any]:
    """:func:`_sitl_flight_once`, flown once more where the link watchdog ended it."""
    r = _sitl_flight_once(mission, kind, out, push_at_s)
    if r.get("companion_exit") == EXIT_LINK_LOST:
        retry = _sitl_flight_once(mission, kind, out.with_name(out.name + "-retry"), push_at_s)
        retry["retried_after"] = "link lost (wall-clock watchdog; machine load)"
        return retry
    return r


def _sitl_flight_once(mission: Path, kind: ControllerKind, out: Path,
                      push_at_s: float | None = None) -> dict[str, Any]:
    """One lockstep flight from the ground, rate mode, rigid plant; the truth summary (and the
    truth record where ``push_at_s``: the push starts at that plant time)."""
    out.mkdir(parents=True, exist_ok=True)
    port = _free_port()
    truth, est, rec = out / "truth.json", out / "est.json", out / "truth.csv"
    comp = [_exe("tpf-offboard"), "--connect", f"udpin:{HOST}:{port}", "--mission", str(mission),
            "--mode", "rates", "--lockstep", "--controller", kind, "--no-zenoh", "--no-log",
            "--quiet", "--summary-json", str(est)]
    sim = [_exe("tpf-sim"), "--mission", str(mission), "--plant", "rigid", "--lockstep",
           "--lockstep-timeout-s", "5", "--exit-after-disarm", "1",
           "--mavlink", f"udpout:{HOST}:{port}", "--summary-json", str(truth),
           "--seed", str(SITL_SEED)]
    sim += ["--truth-record", str(rec)]
    if push_at_s is not None:
        sim += ["--push", f"load:{push_at_s}:{PUSH_S}:{PUSH_N},0,0"]
    with _procs([comp, sim], [out / "companion.log", out / "sim.log"]) as (pc, ps):
        with contextlib.suppress(subprocess.TimeoutExpired):
            pc.wait(FLIGHT_TIMEOUT_S)
        with contextlib.suppress(subprocess.TimeoutExpired):
            ps.wait(20)
    t = json.loads(truth.read_text()) if truth.exists() else {}
    e = json.loads(est.read_text()) if est.exists() else {}
    t["companion_exit"] = pc.returncode
    t["companion_failsafe"] = e.get("failsafe")
    t["companion_step_p50_ms"] = (e.get("loop") or {}).get("step_p50_ms")
    t["max_tilt_deg"] = _max_tilt_following(out / "companion.log", rec)
    return t


def _max_tilt_following(log: Path, record: Path) -> float | None:
    """Largest |roll| or |pitch| [deg] of the truth record while the companion followed."""
    start = _follow_start_s(log)
    if start is None or not record.exists():
        return None
    end = _follow_end_s(log)
    worst = 0.0
    with record.open() as fh:
        for row in csv.DictReader(fh):
            if start <= float(row["t_s"]) <= end:
                worst = max(worst, abs(float(row["roll_rad"])), abs(float(row["pitch_rad"])))
    return math.degrees(worst)


def _follow_start_s(log: Path) -> float | None:
    for line in log.read_text(errors="replace").splitlines():
        if "-> follow:" in line:
            return float(line.split("]")[0].strip("[ s"))
    return None


def sitl(work: Path, only: set[str] | None = None) -> dict[str, Any]:
    result: dict[str, Any] = {}
    for name in MISSIONS:
        for kind in CONTROLLERS:
            if only is not None and f"{name}/{kind}" not in only:
                continue
            path = ROOT / "missions" / f"{name}.yaml"
            result[f"{name}/{kind}"] = sitl_flight(path, kind, work / f"{name}-{kind}")
            print(f"sitl {name}/{kind}: done", file=sys.stderr)
    # the push: at the same plant time for both (the hand-over time of the nominal flight plus
    # PUSH_AFTER_FOLLOW_S; the take-off is the same position controller for both)
    path = ROOT / "missions" / "circle.yaml"
    nominal = work / "circle-transverse"
    pushes = only is None or any(k.startswith("push/") for k in only)
    if pushes and not (nominal / "companion.log").exists():
        # the push's moment comes from this flight's hand-over: without it a push re-flown
        # alone (--only push/...) landed at 10 s + PUSH_AFTER_FOLLOW_S, elsewhere than the
        # pushes kept from --merge
        result["circle/transverse"] = sitl_flight(path, "transverse", nominal)
    start = (_follow_start_s(nominal / "companion.log")
             if (nominal / "companion.log").exists() else None) or 10.0
    t_push = round(start + PUSH_AFTER_FOLLOW_S, 3)
    for kind in CONTROLLERS:
        d = work / f"push-{kind}"
        if only is None or f"push/{kind}" in only:
            r = sitl_flight(path, kind, d, push_at_s=t_push)
            if r.get("retried_after"):
                d = d.with_name(d.name + "-retry")
            r["push_at_s"] = t_push
            (d / "result.json").write_text(json.dumps(r, default=float))
            print(f"sitl push/{kind}: done", file=sys.stderr)
        elif (d / "result.json").exists():  # flown before: the figures again from its files
            r = json.loads((d / "result.json").read_text())
        else:
            continue
        result[f"push/{kind}"] = _push_figures(r, load_mission(path), d)
    return result


def _push_figures(r: dict[str, Any], m: Mission, d: Path) -> dict[str, Any]:
    """Peak cross-track error from the push start to the end of path following (a failsafe
    ends it), and the time from the push start until it is back within 2 cm for good."""
    t_push = float(r["push_at_s"])
    ser = _cross_series(m, d / "truth.csv")
    end = _follow_end_s(d / "companion.log")
    r["follow_end_s"] = end
    r["cross_track_series"] = ser
    window = [(t, c) for t, c in zip(ser["t_s"], ser["cross_m"], strict=True)
              if t_push <= t <= end]
    r["push_peak_m"] = max(c for _, c in window) if window else None
    out = [t for t, c in window if c > 0.02]
    failed = bool(r.get("companion_failsafe"))
    r["push_recovered_after_s"] = None if failed or not window else (
        (out[-1] - t_push) if out else 0.0)
    return r


def _follow_end_s(log: Path) -> float:
    end = math.inf
    if log.exists():
        for line in log.read_text(errors="replace").splitlines():
            if "phase: follow ->" in line:
                end = float(line.split("]")[0].strip("[ s"))
    return end


def _cross_series(m: Mission, record: Path) -> dict[str, list[float]]:
    if not record.exists():
        return {"t_s": [], "cross_m": []}
    dist = PathDistance(m.path)
    t, c = [], []
    with record.open() as fh:
        for i, row in enumerate(csv.DictReader(fh)):
            if i % 4:  # 50 Hz is plenty for the figure
                continue
            t.append(float(row["t_s"]))
            c.append(float(dist(np.array([float(row["load_x_m"]), float(row["load_y_m"]),
                                          float(row["load_z_m"])]))))
    return {"t_s": t, "cross_m": c}


def suite(work: Path, reuse: dict[str, Path]) -> dict[str, Any]:
    """The robustness suite for both controllers (``reuse``: controller -> an earlier
    ``tpf-offboard scenarios --json`` to take instead of flying), one flight at a time."""
    exe = _exe("tpf-offboard")
    out: dict[str, Any] = {"available": True}
    for kind in CONTROLLERS:
        j = reuse.get(kind)
        if j is None:
            j = work / f"suite-{kind}.json"
            subprocess.run([exe, "scenarios", "--controller", kind, "--jobs", "1", "--json",
                            str(j), "--keep", str(work / f"suite-{kind}")], check=False)
        out[kind] = json.loads(j.read_text()) if j.exists() else None
        out[f"{kind}_load_avg_after"] = os.getloadavg()
        print(f"suite {kind}: done", file=sys.stderr)
    return out


#: the suite's scenarios that put an external force on the plant
FORCE_SCENARIOS = ("push-", "wind-", "gust-")


def forces(work: Path, kinds: Sequence[str], skip: Sequence[str] = ()) -> dict[str, Any]:
    """The push, wind and gust scenarios with ``compensation.forces: true`` in the mission
    copy (else as the suite flies them), lockstep, one at a time; ``skip`` names some out."""
    out: dict[str, Any] = {}
    for kind in kinds:
        scs: list[Scenario] = []
        for sc in default_scenarios():
            if sc.realtime or not sc.name.startswith(FORCE_SCENARIOS) or sc.name in skip:
                continue
            src = mission_file(sc.mission)
            dst = work / "missions-forces" / src.name
            if not dst.exists():
                data = yaml.safe_load(src.read_text(encoding="utf-8"))
                data.setdefault("compensation", {})["forces"] = True
                dst.parent.mkdir(parents=True, exist_ok=True)
                dst.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
            scs.append(Scenario(**{**sc.__dict__, "mission": str(dst)}))
        opts = SuiteOptions(controller=kind, jobs=1, keep_dir=work / f"forces-{kind}")
        out[kind] = to_json(run_suite(scs, opts), opts)
        print(f"forces {kind}: done", file=sys.stderr)
    return out


# --- report ----------------------------------------------------------------------------------


def _med(runs: list[dict[str, Any]], key: str) -> float | None:
    v = [float(r[key]) for r in runs if isinstance(r.get(key), int | float)
         and math.isfinite(float(r[key]))]
    return float(np.median(v)) if v else None


def _f(v: Any, scale: float = 1.0, nd: int = 2) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return f"{float(v) * scale:.{nd}f}"


def table(data: dict[str, Any]) -> str:
    lines: list[str] = []
    off = data.get("offline")
    if off:
        n = len(next(iter(off.values()))["runs"])
        lines += [f"Offline (`simulate`, rigid plant, perturbed parameters and noise, seeds "
                  f"0..{n - 1}; medians over the seeds, failsafes counted):", "",
                  "| mission | controller | cross-track RMS [cm] | peak [cm] | speed error RMS "
                  "[m/s] | converged after [s] | max tilt [deg] | failsafes | step compiled p50 / "
                  "p99 [us] | step casadi VM p50 / p99 [us] |",
                  "|---|---|---|---|---|---|---|---|---|---|"]
        for key, v in off.items():
            runs, c = v["runs"], v["cost"]
            mission, kind = key.split("/")
            fails = sum(1 for r in runs if r.get("failsafe") or not r.get("converged"))
            lines.append(
                f"| {mission} | {kind} | {_f(_med(runs, 'cross_track_rms_m'), 100)} | "
                f"{_f(_med(runs, 'cross_track_max_m'), 100)} | "
                f"{_f(_med(runs, 'speed_error_rms_mps'), 1, 3)} | "
                f"{_f(_med(runs, 'converged_after_s'))} | {_f(_med(runs, 'max_tilt_deg'), 1, 1)} | "
                f"{fails}/{len(runs)} | {_f(c['step_compiled_p50_us'], 1, 0)} / "
                f"{_f(c['step_compiled_p99_us'], 1, 0)} | {_f(c['step_casadi_p50_us'], 1, 0)} / "
                f"{_f(c['step_casadi_p99_us'], 1, 0)} |")
        lines.append("")
    st = data.get("sitl")
    if st:
        lines += ["Lockstep SITL from the ground (rate mode, rigid plant perturbed and noisy "
                  f"with --seed {SITL_SEED}, ground truth over the path-following window; the "
                  "push: 0.5 N along +x on the payload for 2 s, "
                  "circle):",
                  "", "| flight | controller | cross-track RMS [cm] | peak [cm] | speed error RMS "
                  "[m/s] | converged after [s] | max tilt [deg] | failsafe | push peak [cm] | "
                  "back within 2 cm after [s] |", "|---|---|---|---|---|---|---|---|---|---|"]
        for key, t in st.items():
            mission, kind = key.split("/")
            fs = t.get("companion_failsafe") or t.get("failsafe") or "none"
            lines.append(
                f"| {mission} | {kind} | {_f(t.get('cross_track_rms_m'), 100)} | "
                f"{_f(t.get('cross_track_max_m'), 100)} | {_f(t.get('speed_error_rms_mps'), 1, 3)} "
                f"| {_f(t.get('converged_after_s'))} | {_f(t.get('max_tilt_deg'), 1, 1)} | {fs} | "
                f"{_f(t.get('push_peak_m'), 100)} | {_f(t.get('push_recovered_after_s'))} |")
        lines.append("")
    su = data.get("suite")
    if su is not None and not su.get("available"):
        lines += [f"Robustness suite: not run ({su.get('why')}).", ""]
    elif su is not None:
        lines += suite_table({k: su.get(k) for k in CONTROLLERS})
    fo = data.get("forces")
    if fo and su is not None:
        for kind, rows in fo.items():
            lines += [f"The force scenarios, {kind}: `compensation.forces` off (the suite's rows) "
                      "and on (the estimator's external forces in the law):", ""]
            lines += suite_table({"off": su.get(kind), "on": rows}, only_in="on")
    return "\n".join(lines)


def _row_cells(r: dict[str, Any] | None) -> list[str]:
    """exit/failsafe, peak, back within 2 cm, max tilt, RMS, settled of one suite row."""
    if r is None:
        return ["-"] * 6
    fs = r.get("error") or r.get("failsafe")
    if r.get("exit_status") == 0 and not fs:
        status = "ok"
    else:
        status = _short_failsafe(fs, r.get("exit_status"))
    rec = r.get("recovered_after_s")
    rec_s = _f(rec) if rec is not None else (
        "never" if (r.get("truth") or {}).get("disturbance_s") is not None else "-")
    return [status, _f(r.get("peak_cm")), rec_s, _f(r.get("max_tilt_deg"), 1, 1),
            _f(r.get("rms_cm")), _f(r.get("settled_cm"))]


def _short_failsafe(fs: Any, status: Any) -> str:
    text = str(fs or f"exit {status}")
    if "roll/pitch" in text or "tilt" in text:
        return "tilt failsafe"
    if "from the path" in text:
        return "cross-track failsafe"
    if "still running" in text:
        return "timeout (wall)"
    return text.replace("|", "/")[:40]


def suite_table(sides: dict[str, Any], only_in: str | None = None) -> list[str]:
    """One row per scenario, each cell ``a / b`` for the two sides (``only_in``: the scenarios
    of that side only)."""
    by: dict[str, dict[str, dict[str, Any]]] = {}
    order: list[str] = []
    for side, data in sides.items():
        for r in (data or {}).get("scenarios", []):
            if r["name"] not in order:
                order.append(r["name"])
            by.setdefault(r["name"], {})[side] = r
    if only_in is not None:
        order = [n for n in order if only_in in by[n]]
    a, b = list(sides)
    cols = ("outcome", "peak [cm]", "back within 2 cm after [s]", "max tilt [deg]", "RMS [cm]",
            "settled [cm]")
    lines = [f"Each cell: {a} / {b}.", "",
             "| scenario | " + " | ".join(cols) + " |", "|---" * (1 + len(cols)) + "|"]
    for n in order:
        ca_, cb = _row_cells(by[n].get(a)), _row_cells(by[n].get(b))
        lines.append(f"| {n} | " + " | ".join(f"{x} / {y}" for x, y in zip(ca_, cb, strict=True))
                     + " |")
    return [*lines, ""]


def figure(data: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    st = data.get("sitl") or {}
    fig, ax = plt.subplots(figsize=(8, 4))
    t_push = None
    for kind in CONTROLLERS:
        r = st.get(f"push/{kind}")
        if not r or not r["cross_track_series"]["t_s"]:
            continue
        t_push = r["push_at_s"]
        t_abs = np.asarray(r["cross_track_series"]["t_s"])
        c = np.asarray(r["cross_track_series"]["cross_m"]) * 100
        keep = t_abs <= float(r.get("follow_end_s") or math.inf)  # until a failsafe ends it
        t, c = t_abs[keep] - t_push, c[keep]
        (line,) = ax.plot(t, c, label=kind)
        if r.get("companion_failsafe") and len(t):
            ax.plot(t[-1], c[-1], "x", ms=10, color=line.get_color(),
                    label=f"{kind}: failsafe ({r['companion_failsafe']})")
    if t_push is not None:
        ax.axvspan(0, PUSH_S, color="0.85", label=f"{PUSH_N} N push on the payload")
    ax.set_xlim(-2, 4)
    ax.set_ylim(bottom=0)
    ax.set_xlabel("time from the push start [s]")
    ax.set_ylabel("cross-track error [cm]")
    ax.set_title("circle mission, lockstep SITL, rigid plant, rate mode (ground truth)")
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)


#: what the JSON keeps of each suite row's companion summary (the rest: loop timings, counters)
ESTIMATE_KEYS = ("failsafe", "controller", "converged", "cross_track_rms_m")


def _slim(data: dict[str, Any]) -> dict[str, Any]:
    """``data`` with the suite rows' companion summaries cut to :data:`ESTIMATE_KEYS` (the
    figures come from the plant's truth, which is kept whole)."""
    out = json.loads(json.dumps(data, default=float))
    for part in ("suite", "forces"):
        for v in (out.get(part) or {}).values():
            for r in (v.get("scenarios", []) if isinstance(v, dict) else []):
                est = r.get("estimate") or {}
                r["estimate"] = {k: est[k] for k in ESTIMATE_KEYS if k in est}
    return out


def _on_sigterm(signum: int, frame: object) -> None:
    raise SystemExit(128 + signum)  # through the finally blocks: the flights' processes end


def main(argv: Sequence[str] | None = None) -> int:
    signal.signal(signal.SIGTERM, _on_sigterm)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    ap.add_argument("--parts", default="offline,sitl,suite,forces",
                    help="comma-separated: offline, sitl, suite, forces (default all)")
    ap.add_argument("--suite-json", action="append", default=[], metavar="NAME=FILE",
                    help="take the suite rows of controller NAME from this `tpf-offboard "
                    "scenarios --json` file instead of flying them (repeatable)")
    ap.add_argument("--forces-controllers", default="geometric",
                    help="comma-separated controllers of the forces part (default geometric)")
    ap.add_argument("--forces-skip", default="",
                    help="comma-separated scenarios the forces part leaves out (e.g. one that "
                    "never reaches path following, where the compensation never acts)")
    ap.add_argument("--seeds", type=int, default=5, help="offline seeds 0..N-1 (default 5)")
    ap.add_argument("--duration", type=float, default=40.0, help="offline seconds (default 40)")
    ap.add_argument("--only", help="comma-separated SITL flights to (re)fly, e.g. sine/transverse"
                    " (default all); with --merge, the others are kept from that JSON")
    ap.add_argument("--merge", type=Path, help="a previous JSON to update with this run")
    ap.add_argument("--work", type=Path, help="folder for the flights' files (default: temp)")
    ap.add_argument("--json", type=Path, help="write all figures here")
    ap.add_argument("--table", type=Path, help="also write the Markdown table here")
    ap.add_argument("--figure", type=Path, help="PNG of the cross-track error under the push")
    args = ap.parse_args(argv)
    parts = set(args.parts.split(","))
    tmp = None
    work = args.work
    if work is None:
        tmp = tempfile.TemporaryDirectory(prefix="compare-")
        work = Path(tmp.name)
    data: dict[str, Any] = {"machine": {"cpus": os.cpu_count(), "load_avg": os.getloadavg()}}
    if args.merge is not None:
        data = {**json.loads(args.merge.read_text()), "machine": data["machine"]}
    only = set(args.only.split(",")) if args.only else None
    try:
        if "offline" in parts:
            data["offline"] = offline(args.seeds, args.duration)
        if "sitl" in parts:
            data["sitl"] = {**data.get("sitl", {}), **sitl(work, only)}
        if "suite" in parts:
            reuse = {}
            for item in args.suite_json:
                name, _, file = item.partition("=")
                if name not in CONTROLLERS or not file:
                    ap.error(f"--suite-json {item!r}: expected NAME=FILE with NAME one of "
                             f"{', '.join(CONTROLLERS)}")
                reuse[name] = Path(file)
            data["suite"] = suite(work, reuse)
        if "forces" in parts:
            data["forces"] = forces(work, args.forces_controllers.split(","),
                                    [n for n in args.forces_skip.split(",") if n])
    finally:
        if tmp is not None and args.work is None and args.json is None:
            tmp.cleanup()
    data["machine"]["load_avg_end"] = os.getloadavg()
    text = table(data)
    print(text)
    if args.table:
        args.table.parent.mkdir(parents=True, exist_ok=True)
        args.table.write_text(text + "\n")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(_slim(data), indent=1, default=float) + "\n")
    if args.figure and "sitl" in parts:
        figure(data, args.figure)
    if tmp is not None:
        tmp.cleanup()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
