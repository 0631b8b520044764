"""The robustness scenario suite: named SITL flights under pushes, wind, parameter errors and link
latency, each reported by the same figures from the plant's truth summary.

Every scenario is one flight of the real programs over loopback UDP: the plant ``tpf-sim``
(rigid cable, rate mode, from the ground, default sensor noise), the companion
``tpf-offboard``, and where the link is the point, ``tpf-faultproxy`` or MAVProxy between them.
Lockstep flights are deterministic whatever the load of the machine; the real-time ones (latency,
router, plain real time) are not, and run one at a time after the lockstep ones.

The figures come from structured summaries only: the plant's truth summary (``--summary-json``:
cross-track figures over the path-following window, ``max_tilt_deg``, ``cross_track_peak_m`` and
``recovered_after_s`` of a push, ``failsafe``, setpoint counters), the companion's flight summary
(exit status, failsafe reason) and the fault proxy's counters.

::

    tpf-offboard scenarios                         # all of them, one table
    tpf-offboard scenarios --only push-load-x-0.5N wind-2 --json out.json --jobs 2
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from concurrent.futures import Future, ThreadPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, Final, Literal

import yaml

from tpf_offboard.analysis.ports import free_port
from tpf_offboard.control.recovery import Mode
from tpf_offboard.mission.schema import load_mission

HOST = "127.0.0.1"
#: where the bundled missions live (the repository's missions/ folder)
MISSIONS_DIR = Path(__file__).resolve().parents[2] / "missions"
#: where the plant starts by default: on the ground, disarmed (the companion takes off, lifts
#: the payload and damps it); ``hover`` (the issue's targets' start): armed in POSITION with the
#: payload hanging, which the companion takes over into OFFBOARD as a pilot's hand-over
START: Final = "ground"
StartName = Literal["ground", "hover"]
#: the plant time [s] at which the pushes start (path following starts near 8 s from the
#: ground and has converged well before)
PUSH_START_S = 26.0
PUSH_DURATION_S = 2.0
#: seconds of path following of a push scenario: to about 14 s after the push ends
PUSH_FOLLOW_S = 36.0
#: seconds of path following of the other scenarios
FOLLOW_S = 30.0
#: the companion's 2 cm band: "back within 2 cm for good"
BAND_M = 0.02
#: wall-clock budget of one flight beyond its plant duration [s] (a loaded machine runs a
#: lockstep flight slower; the budget only ends a hung flight)
WALL_MARGIN_S = 240.0
#: the plant's lockstep timeout [s]: generous, so that load is never setpoint loss
LOCKSTEP_TIMEOUT_S = 2.0
#: before the first setpoint the plant repeats its standing telemetry this often [s, wall],
#: well below the companion's 3 s link timeout (a companion that spent long compiling its
#: kernels on a loaded machine must still hear it); the companion's first setpoint answers a
#: repeat after its stream requests, so a longer keepalive is idle time in every flight, and
#: a shorter one could be crossed by a late answer (the companion would answer the next
#: repeat too, and the plant run a period ahead for the whole flight); the test flights use it
KEEPALIVE_S = 1.0
#: plant seconds the plant runs on after disarming at the end of a flight
EXIT_AFTER_DISARM_S = 1.0

Router = Literal["mavproxy"]
ControllerName = str


@dataclass(frozen=True)
class Scenario:
    """One named flight.

    ``true_scale`` multiplies the mission's nominal vehicle parameters for the plant (the true
    vehicle, e.g. ``{"cable_length_m": 1.1}``) while the companion flies the nominal ones;
    ``proxy`` is a list of ``tpf-faultproxy`` options (None: no proxy); ``router`` puts a
    MAVProxy between plant and companion; ``realtime`` runs without lockstep.
    """

    name: str
    description: str
    mission: str = "circle"
    sim_args: tuple[str, ...] = ()
    true_scale: Mapping[str, float] = field(default_factory=dict)
    proxy: tuple[str, ...] | None = None
    router: Router | None = None
    realtime: bool = False
    follow_s: float = FOLLOW_S
    #: (start, end) [s, plant time] of a push
    disturbance_s: tuple[float, float] | None = None

    @property
    def tier(self) -> str:
        """``realtime`` or ``lockstep``: how the scenario's plant runs."""
        return "realtime" if self.realtime else "lockstep"


def _push(name: str, body: str, axis: int, force_n: float, mission: str = "circle") -> Scenario:
    f = [0.0, 0.0, 0.0]
    f[axis] = force_n
    spec = f"{body}:{PUSH_START_S:g}:{PUSH_DURATION_S:g}:{f[0]:g},{f[1]:g},{f[2]:g}"
    return Scenario(
        name=name,
        description=f"{force_n:g} N on the {'payload' if body == 'load' else 'vehicle'} along "
                    f"+{'xyz'[axis]} for {PUSH_DURATION_S:g} s at plant t {PUSH_START_S:g} s",
        mission=mission, sim_args=("--push", spec), follow_s=PUSH_FOLLOW_S,
        disturbance_s=(PUSH_START_S, PUSH_START_S + PUSH_DURATION_S))


def _latency(ms: float, jitter_ms: float) -> Scenario:
    return Scenario(
        name=f"latency-{ms:g}ms",
        description=f"{ms:g} ms +- {jitter_ms:g} ms each way through tpf-faultproxy, real time",
        proxy=("--latency-ms", f"{ms:g}", "--jitter-ms", f"{jitter_ms:g}"), realtime=True)


def default_scenarios() -> tuple[Scenario, ...]:
    """The suite: circle mission unless the name says sine.

    Returns
    -------
    tuple of Scenario
        The named scenarios, lockstep and real-time.
    """
    out: list[Scenario] = [
        Scenario("nominal-circle", "no disturbance (default noise, nominal parameters)"),
        Scenario("nominal-sine", "no disturbance, sine mission", mission="sine"),
    ]
    for axis in range(3):
        for f in (0.1, 0.2, 0.5):
            out.append(_push(f"push-load-{'xyz'[axis]}-{f:g}N", "load", axis, f))
    out.append(_push("push-load-x-0.5N-sine", "load", 0, 0.5, mission="sine"))
    out.append(_push("push-quad-x-1N", "quad", 0, 1.0))
    for w in (1.0, 2.0, 3.0):
        out.append(Scenario(f"wind-{w:g}", f"steady wind {w:g} m/s along +x",
                            sim_args=("--wind-enu", f"{w:g},0,0")))
    for g in (0.5, 1.0):
        out.append(Scenario(f"gust-{g:g}", f"gusts {g:g} m/s std per axis (tau 2 s), no steady "
                            "wind", sim_args=("--gust-std", f"{g:g}")))
    out.append(Scenario("wind-2-gust-0.5", "steady wind 2 m/s along +x with 0.5 m/s gusts",
                        sim_args=("--wind-enu", "2,0,0", "--gust-std", "0.5")))
    for key, what in (("cable_length_m", "cable"), ("payload_mass_kg", "mass")):
        for pct in (-30, -10, 10, 30):
            out.append(Scenario(f"{what}{pct:+d}%", f"true {what.replace('mass', 'payload mass')}"
                                f" {pct:+d} % from the mission's",
                                true_scale={key: 1.0 + pct / 100.0}))
    for ms, jit in ((10, 2), (20, 3), (30, 5), (50, 8)):
        out.append(_latency(ms, jit))
    out.append(Scenario("realtime", "plain real time, no proxy (stale-setpoint check)",
                        realtime=True))
    out.append(Scenario("mavproxy-router", "MAVProxy as a router between plant and companion, "
                        "real time", router="mavproxy", realtime=True))
    # the push in real time: the recovery law's chain flies it there (the planner
    # only with recovery.planner_realtime, and without it no force trigger)
    rt = _push("push-load-x-0.5N-realtime", "load", 0, 0.5)
    out.append(dataclasses.replace(rt, description=rt.description + ", real time",
                                   realtime=True))
    return tuple(out)


# --- results ---------------------------------------------------------------------------------


@dataclass
class ScenarioResult:
    """The figures of one flight (None where the flight gave none)."""

    name: str
    description: str
    tier: str
    exit_status: int | None
    failsafe: str | None
    peak_cm: float | None
    recovered_after_s: float | None
    converged_after_s: float | None
    max_tilt_deg: float | None
    rms_cm: float | None
    settled_cm: float | None
    stale_setpoints: int | None
    setpoints_accepted: int | None
    wall_s: float
    #: how long [s] the recovery law held the flight, from its last take-over to its hand-back
    #: to the paper's law (None: no recovery, or no hand-back), and whether it handed back
    #: (None: no recovery; False: the flight ended held at one point near the path, its payload
    #: no longer moving along it)
    recovery_s: float | None = None
    resumed: bool | None = None
    error: str | None = None
    truth: dict[str, Any] = field(default_factory=dict)
    estimate: dict[str, Any] = field(default_factory=dict)
    proxy: dict[str, Any] | None = None

    def ok(self) -> bool:
        """Whether the flight ended normally (no error, exit status 0).

        Returns
        -------
        bool
            True if it did.
        """
        return self.error is None and self.exit_status == 0


def _cm(v: Any) -> float | None:
    return float(v) * 100.0 if isinstance(v, int | float) and math.isfinite(v) else None


def _num(v: Any) -> float | None:
    return float(v) if isinstance(v, int | float) and math.isfinite(v) else None


def result_from_summaries(sc: Scenario, exit_status: int | None, truth: Mapping[str, Any],
                          estimate: Mapping[str, Any], proxy: Mapping[str, Any] | None,
                          wall_s: float, error: str | None = None) -> ScenarioResult:
    """The figures of a flight from its structured summaries (the plant's truth summary, the
    companion's flight summary, the proxy's counters).

    Parameters
    ----------
    sc : Scenario
        The scenario.
    exit_status : int or None
        The companion's exit status (None: it did not end).
    truth : mapping
        The plant's truth summary.
    estimate : mapping
        The companion's flight summary.
    proxy : mapping or None
        The fault proxy's counters, if it ran.
    wall_s : float
        The flight's wall time [s].
    error : str, optional
        What went wrong outside the flight (a process that did not start, ...).

    Returns
    -------
    ScenarioResult
        The row of the table: converged, RMS and settled error [cm], tilt [deg], failsafe, ...
    """
    failsafe = estimate.get("failsafe") or truth.get("failsafe")
    if failsafe is None and exit_status not in (0, None):
        failsafe = f"exit status {exit_status}"
    rejected = truth.get("setpoints_rejected")
    stale = int(rejected.get("stale", 0)) if isinstance(rejected, Mapping) else None
    accepted = truth.get("setpoints_accepted")
    held = recovery_time_s(estimate)
    resumed = None if held is None else math.isfinite(held)
    if held is not None and not resumed:
        held = None
    return ScenarioResult(
        name=sc.name, description=sc.description, tier=sc.tier, exit_status=exit_status,
        failsafe=None if failsafe is None else str(failsafe),
        peak_cm=_cm(truth.get("cross_track_peak_m")),
        recovered_after_s=_num(truth.get("recovered_after_s")),
        converged_after_s=_num(truth.get("converged_after_s")),
        max_tilt_deg=_num(truth.get("max_tilt_deg")),
        rms_cm=_cm(truth.get("cross_track_rms_m")),
        settled_cm=_cm(truth.get("cross_track_settled_m")),
        stale_setpoints=stale,
        setpoints_accepted=int(accepted) if isinstance(accepted, int) else None,
        wall_s=wall_s, recovery_s=held, resumed=resumed, error=error, truth=dict(truth),
        estimate=dict(estimate), proxy=None if proxy is None else dict(proxy))


def recovery_time_s(estimate: Mapping[str, Any]) -> float | None:
    """How long the last recovery held the flight, from the companion's ``recovery`` events.

    Parameters
    ----------
    estimate : mapping
        The companion's flight summary (its ``events``).

    Returns
    -------
    float or None
        Seconds from the last switch to the recovery law to the switch back; ``inf`` if it never
        switched back; None if there was no recovery.
    """
    events = estimate.get("events")
    if not isinstance(events, list):
        return None
    start: float | None = None
    back: float | None = None
    for e in events:
        if not isinstance(e, Mapping) or e.get("kind") != "recovery":
            continue
        # the companion's text of a switch: "<mode entered>: <why>"
        text = str(e.get("text", ""))
        if text.startswith(f"{Mode.RECOVER.value}:"):
            start, back = float(e["t_s"]), None
        elif text.startswith(f"{Mode.FOLLOW.value}:") and start is not None:
            back = float(e["t_s"])
    if start is None:
        return None
    return math.inf if back is None else back - start


# --- one flight ------------------------------------------------------------------------------


def _exe(name: str) -> list[str]:
    """The installed entry point beside this interpreter, else on PATH."""
    p = Path(sys.executable).parent / name
    if p.exists():
        return [str(p)]
    found = shutil.which(name)
    if found is None:
        raise FileNotFoundError(f"{name}: not installed (pip install -e '.[dev]')")
    return [found]


def mission_file(name: str) -> Path:
    """A bundled mission by name (``circle`` -> missions/circle.yaml), or a path.

    Parameters
    ----------
    name : str
        A bundled mission's name or a YAML path.

    Returns
    -------
    pathlib.Path
        The file.
    """
    p = Path(name)
    if p.suffix in (".yaml", ".yml"):
        return p
    return MISSIONS_DIR / f"{name}.yaml"


@dataclass(frozen=True)
class SuiteOptions:
    """How the suite flies: law, setpoint mode, parallel lockstep jobs, kept folder, plant seed,
    the plant's start (``ground`` or ``hover``)."""

    controller: ControllerName | None = None
    mode: str = "rates"
    jobs: int = 1
    keep_dir: Path | None = None
    seed: int | None = None
    start: StartName = START


#: every child process still running (killed when the suite is interrupted)
_LIVE: set[_Proc] = set()
_LIVE_LOCK = threading.Lock()


class _Proc:
    """A child process whose output goes to a file."""

    def __init__(self, name: str, argv: Sequence[str], cwd: Path) -> None:
        self.name = name
        self.log_path = cwd / f"{name}.log"
        self._log = self.log_path.open("w", encoding="utf-8")
        self.popen = subprocess.Popen(list(argv), cwd=cwd, stdout=self._log,
                                      stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                      start_new_session=True)
        with _LIVE_LOCK:
            _LIVE.add(self)

    def kill(self) -> None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(self.popen.pid, signal.SIGKILL)

    def stop(self, grace_s: float) -> int | None:
        """SIGTERM (the plant writes its summary on it), SIGKILL after ``grace_s``."""
        if self.popen.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                self.popen.send_signal(signal.SIGTERM)
            try:
                self.popen.wait(grace_s)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(self.popen.pid, signal.SIGKILL)
                self.popen.wait(10.0)
        self._log.close()
        with _LIVE_LOCK:
            _LIVE.discard(self)
        return self.popen.returncode

    def tail(self, n: int = 15) -> str:
        try:
            lines = self.log_path.read_text(encoding="utf-8", errors="replace").splitlines()
        except OSError:
            return ""
        return "\n".join(lines[-n:])


def _read_json(path: Path) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError):
        return {}
    return data if isinstance(data, dict) else {}


def _wait_port_line(proc: _Proc, text: str, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if text in proc.log_path.read_text(encoding="utf-8", errors="replace"):
            return
        if proc.popen.poll() is not None:
            break
        time.sleep(0.1)
    raise RuntimeError(f"{proc.name} did not start: {proc.tail()}")


def _mavproxy_argv(master_port: int, out_port: int, workdir: Path) -> list[str]:
    """MAVProxy as a plain router on loopback: listens for the plant, forwards to the
    companion and back; no console, no stream-rate requests of its own (``--streamrate -1``)."""
    return [*_exe("mavproxy.py"), f"--master=udpin:{HOST}:{master_port}",
            f"--out=udpout:{HOST}:{out_port}", "--daemon", "--non-interactive",
            "--streamrate=-1", f"--state-basedir={workdir}", "--nowait"]


def fly_scenario(sc: Scenario, opts: SuiteOptions, workdir: Path) -> ScenarioResult:
    """Fly one scenario in ``workdir`` (its mission copy, logs and summaries go there).

    Parameters
    ----------
    sc : Scenario
        The scenario.
    opts : SuiteOptions
        Law, setpoint mode, seed.
    workdir : pathlib.Path
        The scenario's folder (created).

    Returns
    -------
    ScenarioResult
        The flight's figures.
    """
    t0 = time.monotonic()
    workdir.mkdir(parents=True, exist_ok=True)
    src = mission_file(sc.mission)
    mission = load_mission(src)
    data = yaml.safe_load(src.read_text(encoding="utf-8"))
    if opts.controller is not None:
        data["controller"] = opts.controller
    mission_path = workdir / "mission.yaml"
    mission_path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    truth_json, est_json, proxy_json = (workdir / n for n in
                                        ("truth.json", "estimate.json", "proxy.json"))
    companion_port = free_port()
    sim_port = companion_port if sc.proxy is None and sc.router is None else free_port()
    sim_argv = [*_exe("tpf-sim"), "--mission", str(mission_path), "--plant", "rigid",
                "--start", opts.start, "--mavlink", f"udpout:{HOST}:{sim_port}",
                "--summary-json", str(truth_json), "--exit-after-disarm",
                f"{EXIT_AFTER_DISARM_S:g}", "--quiet", *sc.sim_args]
    if opts.seed is not None:
        sim_argv += ["--seed", str(opts.seed)]
    if not sc.realtime:
        sim_argv += ["--lockstep", "--lockstep-timeout-s", f"{LOCKSTEP_TIMEOUT_S:g}",
                     "--keepalive-s", f"{KEEPALIVE_S:g}"]
    if sc.true_scale:
        nominal = mission.vehicle
        true = {k: float(getattr(nominal, k)) * v for k, v in sc.true_scale.items()}
        vfile = workdir / "true_vehicle.yaml"
        vfile.write_text(yaml.safe_dump(true), encoding="utf-8")
        sim_argv += ["--vehicle", str(vfile)]
    comp_argv = [*_exe("tpf-offboard"), "--connect", f"udpin:{HOST}:{companion_port}",
                 "--mission", str(mission_path), "--mode", opts.mode, "--duration",
                 f"{sc.follow_s:g}", "--summary-json", str(est_json), "--quiet", "--no-zenoh",
                 "--no-log"]
    if not sc.realtime:
        comp_argv.append("--lockstep")
    procs: list[_Proc] = []
    exit_status: int | None = None
    error: str | None = None
    try:
        if sc.proxy is not None:
            proxy = _Proc("faultproxy", [*_exe("tpf-faultproxy"), "--listen",
                                         f"{HOST}:{sim_port}", "--forward",
                                         f"{HOST}:{companion_port}", "--stats-json",
                                         str(proxy_json), *sc.proxy], workdir)
            procs.append(proxy)
            _wait_port_line(proxy, "forwarding", 30.0)
        if sc.router == "mavproxy":
            procs.append(_Proc("mavproxy", _mavproxy_argv(sim_port, companion_port, workdir),
                               workdir))
        companion = _Proc("companion", comp_argv, workdir)
        procs.append(companion)
        sim = _Proc("plant", sim_argv, workdir)
        procs.append(sim)
        budget = WALL_MARGIN_S + 3.0 * (sc.follow_s + PUSH_START_S)
        try:
            exit_status = companion.popen.wait(budget)
        except subprocess.TimeoutExpired:
            error = f"companion still running after {budget:g} s wall"
        # a landed flight ends the plant by itself; after a failsafe (HOLD) it is stopped
        with contextlib.suppress(subprocess.TimeoutExpired):
            sim.popen.wait(20.0 if exit_status == 0 else 1.0)
    except (OSError, RuntimeError) as exc:
        error = str(exc)
    finally:
        for p in reversed(procs):
            p.stop(10.0)
    truth = _read_json(truth_json)
    estimate = _read_json(est_json)
    if error is None and not truth:
        error = "the plant wrote no truth summary"
    if error is None and exit_status == 2:
        error = "bad input: " + (procs[-2].tail(3) if len(procs) >= 2 else "")
    return result_from_summaries(sc, exit_status, truth, estimate,
                                 _read_json(proxy_json) if sc.proxy is not None else None,
                                 time.monotonic() - t0, error)


# --- the suite -------------------------------------------------------------------------------


def select(names: Iterable[str] | None,
           scenarios: Sequence[Scenario] | None = None) -> list[Scenario]:
    """The scenarios named (all without names); a ValueError names an unknown one.

    Parameters
    ----------
    names : iterable of str or None
        Scenario names (``--only``).
    scenarios : sequence of Scenario, optional
        Where to look (default: :func:`default_scenarios`).

    Returns
    -------
    list of Scenario
        The scenarios.
    """
    known = list(scenarios if scenarios is not None else default_scenarios())
    if not names:
        return known
    by_name = {s.name: s for s in known}
    out = []
    for n in names:
        if n not in by_name:
            raise ValueError(f"unknown scenario {n!r} (known: {', '.join(by_name)})")
        out.append(by_name[n])
    return out


def at_push_times(scenarios: Sequence[Scenario], times_s: Sequence[float]) -> list[Scenario]:
    """Each push scenario once per push start in ``times_s`` (plant time [s]), named
    ``NAME@T``; the others as they are. Where a push lands matters: on the sine the payload is
    at the crest at 25 s and in the trough at 28 s, where a push along +x is along the path
    (docs/control-in-the-large.md section 20). A push later than the row's lengthens the path
    following by as much, so that as much of it comes after the push (an earlier one keeps the
    row's).

    Parameters
    ----------
    scenarios : sequence of Scenario
        The chosen scenarios.
    times_s : sequence of float
        Push start times [s, plant time], each finite and not negative.

    Returns
    -------
    list of Scenario
        In the order given, every push scenario expanded in the order of ``times_s``.

    Raises
    ------
    ValueError
        A time that is negative or not finite, or the same time twice.
    """
    for t in times_s:
        if not math.isfinite(t) or t < 0.0:
            raise ValueError(f"a push start must be a plant time of 0 s or more, not {t:g}")
    if len(set(times_s)) != len(times_s):
        raise ValueError("the same push start is given twice")
    out: list[Scenario] = []
    for sc in scenarios:
        if sc.disturbance_s is None or "--push" not in sc.sim_args:
            out.append(sc)
            continue
        args = list(sc.sim_args)
        i = args.index("--push")
        body, _, rest = args[i + 1].split(":", 2)
        start, end = sc.disturbance_s
        for t in times_s:
            moved = list(args)
            moved[i + 1] = f"{body}:{t:g}:{rest}"
            out.append(replace(
                sc, name=f"{sc.name}@{t:g}",
                description=sc.description.replace(f"plant t {start:g} s", f"plant t {t:g} s"),
                sim_args=tuple(moved), disturbance_s=(t, t + end - start),
                follow_s=sc.follow_s + max(0.0, t - start)))
    return out


def run_suite(scenarios: Sequence[Scenario], opts: SuiteOptions,
              on_result: Callable[[ScenarioResult], None] | None = None) -> list[ScenarioResult]:
    """Fly the lockstep scenarios ``opts.jobs`` at a time, then the real-time ones one by one
    (load is their enemy); results in the order given.

    Parameters
    ----------
    scenarios : sequence of Scenario
        The scenarios to fly.
    opts : SuiteOptions
        How.
    on_result : callable, optional
        Called with each result as it comes (progress).

    Returns
    -------
    list of ScenarioResult
        The results.
    """
    root_ctx: contextlib.AbstractContextManager[str]
    if opts.keep_dir is not None:
        opts.keep_dir.mkdir(parents=True, exist_ok=True)
        # absolute: the processes run in their scenario's folder, where a relative path to
        # the mission copy would not resolve
        root_ctx = contextlib.nullcontext(str(opts.keep_dir.resolve()))
    else:
        root_ctx = tempfile.TemporaryDirectory(prefix="tpf-scenarios-")
    results: dict[str, ScenarioResult] = {}
    with root_ctx as root:
        lock = [s for s in scenarios if not s.realtime]
        rt = [s for s in scenarios if s.realtime]

        def done(r: ScenarioResult) -> None:
            results[r.name] = r
            if on_result is not None:
                on_result(r)

        try:
            with ThreadPoolExecutor(max_workers=max(1, opts.jobs)) as ex:
                futs: list[Future[ScenarioResult]] = [
                    ex.submit(fly_scenario, s, opts, Path(root) / s.name) for s in lock]
                try:
                    for f in as_completed(futs):
                        done(f.result())
                except BaseException:
                    for f in futs:
                        f.cancel()
                    raise
            for s in rt:
                done(fly_scenario(s, opts, Path(root) / s.name))
        finally:
            # interrupted (Ctrl-C, SIGTERM): no flight is left running
            with _LIVE_LOCK:
                live = list(_LIVE)
            for p in live:
                p.kill()
    return [results[s.name] for s in scenarios]


def _f(v: float | None, fmt: str = ".2f") -> str:
    return "-" if v is None else format(v, fmt)


TABLE_HEADER = ("| scenario | exit | failsafe | peak (cm) | back within 2 cm after (s) | "
                "converged after (s) | max tilt (deg) | RMS (cm) | settled (cm) | "
                "speed error RMS (m/s) | stale sp | recovery law held (s) |")


def _held(r: ScenarioResult) -> str:
    if r.resumed is None:
        return "-"
    return f"{r.recovery_s:.2f}" if r.resumed and r.recovery_s is not None else "to the end"


def format_table(results: Sequence[ScenarioResult]) -> str:
    """One Markdown table: a row per scenario.

    Parameters
    ----------
    results : sequence of ScenarioResult
        The results.

    Returns
    -------
    str
        The Markdown table.
    """
    lines = [TABLE_HEADER, "|" + "---|" * 12]
    for r in results:
        fs = r.error or r.failsafe or "-"
        fs = fs.replace("|", "/")
        if len(fs) > 60:
            fs = fs[:57] + "..."
        rec = _f(r.recovered_after_s)
        if r.recovered_after_s is None and r.truth.get("disturbance_s") is not None:
            rec = "never"
        stale = "-" if r.stale_setpoints is None else str(r.stale_setpoints)
        # a payload held still on the path shows here, not in the cross-track columns
        speed = _num(r.truth.get("speed_error_rms_mps"))
        lines.append(f"| {r.name} | {'-' if r.exit_status is None else r.exit_status} | {fs} | "
                     f"{_f(r.peak_cm)} | {rec} | {_f(r.converged_after_s)} | "
                     f"{_f(r.max_tilt_deg, '.1f')} | {_f(r.rms_cm)} | {_f(r.settled_cm)} | "
                     f"{_f(speed)} | {stale} | {_held(r)} |")
    return "\n".join(lines)


def to_json(results: Sequence[ScenarioResult], opts: SuiteOptions) -> dict[str, Any]:
    """The suite's results as plain values (``--json``).

    Parameters
    ----------
    results : sequence of ScenarioResult
        The results.
    opts : SuiteOptions
        The options they were flown with.

    Returns
    -------
    dict
        The options and every scenario's result.
    """
    return {
        "options": {"controller": opts.controller, "mode": opts.mode, "jobs": opts.jobs,
                    "seed": opts.seed, "start": opts.start},
        "scenarios": [asdict(r) for r in results],
    }
