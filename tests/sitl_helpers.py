"""SITL flights for tests: ``tpf-sim`` (the plant) and ``tpf-offboard`` (the companion) as two
real processes on loopback UDP, optionally with the fault proxy
(:mod:`tpf_offboard.tools.faultproxy`)
as a third process between them.

Quick use::

    r = fly(tmp_path, "circle", sim_args=["--seed", "1"], timeout=90)
    assert r.companion_rc == 0 and r.truth["cross_track_rms_m"] < 0.01

Control during the flight (kill, restart, watch the companion's log lines)::

    with Flight(tmp_path, "tests/data/short_circle.yaml") as f:
        f.start()
        f.companion.wait_for(r"-> follow")          # the companion's phase line
        f.companion.kill()                          # kill -9
        r = f.finish(timeout=60)

Every wall-clock ``timeout`` here is a hang detector, not a speed bound: it runs out only when
the flight's processes made no progress for that long (no output line, no growth of the flight
log, no CPU time used), so a loaded machine that runs a lockstep flight ten times slower never
fails it; a cap of :data:`MAX_SLOWDOWN` times the timeout still ends a flight that keeps busy
without ending.

Every process is killed when the ``with`` block (or :func:`fly`) ends, pass or fail. The
companion's stdout and stderr are one text (``companion_log``), the plant's likewise
(``sim_log``). The truth summary (``truth``) and the companion's summary (``estimate``) are ``{}``
when a process did not write one (killed).
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any

import yaml

from tpf_offboard.analysis.ports import free_port

# the lockstep plant's keepalive before the first setpoint [s, wall]: the scenario suite's
# (one value, its reasons there)
from tpf_offboard.analysis.scenarios import KEEPALIVE_S

ROOT = Path(__file__).resolve().parent.parent
MISSIONS = ROOT / "missions"
DATA = Path(__file__).resolve().parent / "data"
HOST = "127.0.0.1"
#: a plant left in HOLD (or never armed) stands or hovers until it is stopped: a test that
#: expects that asserts what happened before the companion exited, and stops the plant
#: (SIGTERM: its summary) after this [s, wall] instead of the default grace
STANDING_PLANT_GRACE_S = 1.0
#: the flights of the running test: conftest prints their processes' last log lines when the
#: test fails (and clears the list before each test)
FLIGHTS: list[Flight] = []
BIN = Path(sys.executable).parent
#: a wait that keeps seeing progress gives up after this many times its timeout
MAX_SLOWDOWN = 10.0


def _cpu_s(pid: int) -> float:
    """User + system CPU time [s] of a live process (0 once it has gone)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return 0.0
    return (int(fields[11]) + int(fields[12])) / CLOCK_TICKS


CLOCK_TICKS = float(os.sysconf("SC_CLK_TCK"))


def _exe(name: str) -> list[str]:
    p = BIN / name
    if p.exists():
        return [str(p)]
    found = shutil.which(name)
    if found is None:
        raise FileNotFoundError(f"{name}: not installed (pip install -e '.[dev]')")
    return [found]


#: a UDP or TCP port on 127.0.0.1 for a process about to bind it (outside the kernel's
#: ephemeral range: :func:`tpf_offboard.analysis.ports.free_port`; TCP for Zenoh endpoints)
free_udp_port = free_tcp_port = free_port


def mission_path(mission: str | Path) -> Path:
    """``"circle"`` -> missions/circle.yaml; ``"short_circle"`` -> tests/data/short_circle.yaml
    if it exists there; otherwise the path itself."""
    p = Path(mission)
    if p.suffix in (".yaml", ".yml"):
        return p if p.is_absolute() else (ROOT / p if not p.exists() else p.resolve())
    for d in (DATA, MISSIONS):
        if (d / f"{mission}.yaml").exists():
            return d / f"{mission}.yaml"
    raise FileNotFoundError(f"mission {mission!r}: not in {DATA} or {MISSIONS}")


def _merge(base: dict[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in over.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v)
        else:
            out[k] = v
    return out


def write_mission(tmp_path: Path, mission: str | Path,
                  overrides: Mapping[str, Any] | None = None, name: str = "mission.yaml") -> Path:
    """A copy of ``mission`` in ``tmp_path`` with ``overrides`` merged in (nested mappings merge
    key by key)."""
    src = mission_path(mission)
    dst = tmp_path / name
    if overrides:
        data = yaml.safe_load(src.read_text(encoding="utf-8"))
        dst.write_text(yaml.safe_dump(_merge(data, overrides), sort_keys=False),
                       encoding="utf-8")
    else:
        dst.write_text(src.read_text(encoding="utf-8"), encoding="utf-8")
    return dst


class _Stall:
    """A deadline that moves on while ``progress()`` changes: it runs out after ``timeout_s``
    without a change, or after :data:`MAX_SLOWDOWN` x ``timeout_s`` in all."""

    def __init__(self, progress: Callable[[], object], timeout_s: float) -> None:
        self.progress = progress
        self.timeout_s = timeout_s
        now = time.monotonic()
        self.cap = now + MAX_SLOWDOWN * timeout_s
        self.deadline = now + timeout_s
        self.last = progress()

    def remaining(self) -> float:
        """Seconds to wait before checking again (<= 0: no progress for ``timeout_s``)."""
        now = time.monotonic()
        if now >= self.deadline:
            mark = self.progress()
            if mark != self.last:
                self.last = mark
                self.deadline = min(now + self.timeout_s, self.cap)
        return self.deadline - now


class Proc:
    """A child process whose merged stdout/stderr is collected line by line in a thread."""

    def __init__(self, name: str, argv: Sequence[str], cwd: Path) -> None:
        self.name = name
        self.argv = list(argv)
        self.started_wall_s = time.monotonic()
        self.popen = subprocess.Popen(
            self.argv, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL, text=True, bufsize=1,
        )
        self._lines: list[tuple[float, str]] = []
        #: what counts as progress while waiting (a Flight sets its own: every process of the
        #: flight and its log); by default this process's output and CPU time
        self.progress: Callable[[], object] = lambda: (len(self._lines), _cpu_s(self.pid))
        self._cond = threading.Condition()
        self._eof = False
        self._reader = threading.Thread(target=self._read, name=f"{name}-output", daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.popen.stdout is not None
        for line in self.popen.stdout:
            with self._cond:
                self._lines.append((time.monotonic(), line))
                self._cond.notify_all()
        with self._cond:
            self._eof = True
            self._cond.notify_all()

    @property
    def pid(self) -> int:
        return self.popen.pid

    @property
    def text(self) -> str:
        with self._cond:
            return "".join(line for _, line in self._lines)

    def tail(self, n: int = 40) -> str:
        with self._cond:
            return "".join(line for _, line in self._lines[-n:])

    def wait_for(self, pattern: str, timeout: float = 60.0) -> re.Match[str]:
        """The first output line matching the regex ``pattern`` (waits for it; fails with the
        output's tail when the process ends without it, or after ``timeout`` s of wall time
        without progress: see the module's docstring)."""
        rx = re.compile(pattern)
        watch = _Stall(self.progress, timeout)
        seen = 0
        with self._cond:
            while True:
                for _, line in self._lines[seen:]:
                    m = rx.search(line)
                    if m:
                        return m
                seen = len(self._lines)
                remaining = watch.remaining()
                if self._eof or remaining <= 0:
                    why = "ended" if self._eof else f"made no progress for {timeout:g} s"
                    tail = "".join(x for _, x in self._lines[-40:])
                    raise AssertionError(f"{self.name} {why} before a line matching "
                                         f"{pattern!r}:\n{tail}")
                self._cond.wait(remaining)

    def poll(self) -> int | None:
        return self.popen.poll()

    def wait(self, timeout: float) -> int:
        rc = self.popen.wait(timeout)
        self._reader.join(5.0)
        return rc

    def kill(self) -> None:
        """``kill -9``."""
        with contextlib.suppress(ProcessLookupError):
            self.popen.send_signal(signal.SIGKILL)

    def terminate(self, grace_s: float = 10.0) -> int:
        """SIGTERM, then SIGKILL after ``grace_s``; the exit status."""
        if self.popen.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                self.popen.send_signal(signal.SIGTERM)
            try:
                return self.wait(grace_s)
            except subprocess.TimeoutExpired:
                self.kill()
        return self.wait(10.0)


@dataclass
class FlightResult:
    """What a SITL flight left behind."""

    companion_rc: int | None
    truth: dict[str, Any]
    estimate: dict[str, Any]
    companion_log: str
    sim_log: str
    log_path: Path | None
    sim_rc: int | None = None
    proxy_log: str = ""
    proxy_stats: dict[str, Any] | None = None
    wall_s: float = 0.0


def _read_json(path: Path) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (FileNotFoundError, json.JSONDecodeError):
        return {}
    return data if isinstance(data, dict) else {}


class Flight:
    """One SITL flight: the plant, the companion and optionally the fault proxy.

    ``proxy`` is a list of fault-proxy arguments (``[]`` for a clean proxy, ``None`` for none):
    the plant then sends to the proxy's port, the proxy forwards to the companion's port.
    """

    def __init__(
        self,
        tmp_path: Path,
        mission: str | Path,
        *,
        mode: str = "rates",
        plant: str = "rigid",
        sim_args: Sequence[str] = (),
        companion_args: Sequence[str] = (),
        proxy: Sequence[str] | None = None,
        mission_overrides: Mapping[str, Any] | None = None,
        log: bool = True,
        zenoh: bool = False,
        lockstep: bool = True,
        sim_listens: bool = False,
        tag: str = "",
    ) -> None:
        self.tmp = tmp_path
        self.tag = tag
        self.mission = write_mission(tmp_path, mission, mission_overrides,
                                     name=f"mission{tag}.yaml")
        self.mode = mode
        self.plant = plant
        self.sim_args = list(sim_args)
        self.companion_args = list(companion_args)
        self.proxy_args = None if proxy is None else list(proxy)
        self.companion_port = free_udp_port()
        self.sim_port = free_udp_port() if proxy is not None else self.companion_port
        self.truth_json = tmp_path / f"truth{tag}.json"
        self.estimate_json = tmp_path / f"est{tag}.json"
        self.proxy_json = tmp_path / f"proxy{tag}.json"
        self.log_path: Path | None = tmp_path / f"flight{tag}.mcap" if log else None
        self.zenoh = zenoh
        self.lockstep = lockstep
        #: the plant listens (udpin) on the port and the companion sends to it (udpout)
        self.sim_listens = sim_listens
        if sim_listens and proxy is not None:
            raise ValueError("sim_listens and a proxy do not go together")
        self.sim: Proc | None = None
        self.companion: Proc | None = None
        self.proxy: Proc | None = None
        self.old_sims: list[Proc] = []
        self._t0 = time.monotonic()
        FLIGHTS.append(self)

    # --- processes ------------------------------------------------------------------

    def sim_argv(self, extra: Sequence[str] = ()) -> list[str]:
        # a generous lockstep timeout: a loaded CI machine must not turn a slow step into
        # setpoint loss (tests of setpoint loss pass a shorter one in sim_args; the last wins);
        # a shorter keepalive: until the first setpoint the standing telemetry is repeated this
        # often, and the companion's first setpoint answers the repeat after its stream
        # requests (with the keepalive at the 5 s timeout every flight stood idle about 4 s)
        return [*_exe("tpf-sim"), "--mission", str(self.mission),
                *(["--lockstep", "--lockstep-timeout-s", "5", "--keepalive-s",
                   f"{KEEPALIVE_S:g}"] if self.lockstep else []),
                "--exit-after-disarm", "1", "--plant", self.plant,
                "--mavlink", f"{'udpin' if self.sim_listens else 'udpout'}:{HOST}:{self.sim_port}",
                "--summary-json", str(self.truth_json), *self.sim_args, *extra]

    def companion_argv(self) -> list[str]:
        kind = "udpout" if self.sim_listens else "udpin"
        argv = [*_exe("tpf-offboard"), "--connect", f"{kind}:{HOST}:{self.companion_port}",
                "--mission", str(self.mission), "--mode", self.mode,
                *(["--lockstep"] if self.lockstep else []),
                "--summary-json", str(self.estimate_json), "--quiet"]
        if not self.zenoh:
            argv.append("--no-zenoh")
        argv += ["--log", str(self.log_path)] if self.log_path is not None else ["--no-log"]
        return argv + self.companion_args

    def log_tails(self, n: int = 40) -> list[tuple[str, str]]:
        """(title, last ``n`` lines) of each process this flight started."""
        procs = [p for p in (self.companion, self.sim, self.proxy, *self.old_sims) if p]
        return [(f"{p.name}{self.tag} (last {n} lines)", p.tail(n)) for p in procs]

    def start_proxy(self) -> Proc:
        assert self.proxy_args is not None
        self.proxy = Proc("faultproxy", [
            sys.executable, "-m", "tpf_offboard.tools.faultproxy",
            "--listen", f"{HOST}:{self.sim_port}", "--forward", f"{HOST}:{self.companion_port}",
            "--stats-json", str(self.proxy_json), *self.proxy_args], self.tmp)
        self.proxy.wait_for(r"faultproxy: forwarding", timeout=20.0)
        return self.proxy

    def start_sim(self, extra: Sequence[str] = ()) -> Proc:
        if self.sim is not None:
            self.old_sims.append(self.sim)
        self.sim = Proc("tpf-sim", self.sim_argv(extra), self.tmp)
        self.sim.progress = self.progress
        return self.sim

    def start_companion(self) -> Proc:
        self.companion = Proc("tpf-offboard", self.companion_argv(), self.tmp)
        self.companion.progress = self.progress
        return self.companion

    def progress(self) -> tuple[int, int, float]:
        """What changes while the flight goes on: the processes' output lines, the flight
        log's size and the processes' CPU time (the timeouts' hang detector)."""
        procs = [p for p in (self.companion, self.sim, self.proxy, *self.old_sims) if p]
        size = -1
        if self.log_path is not None:
            with contextlib.suppress(OSError):
                size = self.log_path.stat().st_size
        return (sum(len(p._lines) for p in procs), size,
                round(sum(_cpu_s(p.pid) for p in procs), 1))

    def start(self) -> Flight:
        """Proxy (if any), then whichever listens, then the other."""
        self._t0 = time.monotonic()
        if self.proxy_args is not None:
            self.start_proxy()
        if self.sim_listens:  # the companion's next HEARTBEAT (1 Hz) introduces it
            self.start_sim()
            self.start_companion()
        else:
            self.start_companion()
            self.start_sim()
        return self

    def restart_sim(self, extra: Sequence[str] = ()) -> Proc:
        """Kill the plant (``kill -9``) and start a fresh one on the same port."""
        assert self.sim is not None
        self.sim.kill()
        self.sim.wait(10.0)
        return self.start_sim(extra)

    # --- the end --------------------------------------------------------------------

    def finish(self, timeout: float = 120.0, sim_grace_s: float = 15.0) -> FlightResult:
        """Wait for the companion to exit (``timeout`` wall seconds from :meth:`start`), give the
        plant ``sim_grace_s`` to exit by itself (it does ``--exit-after-disarm``), then SIGTERM it
        (it writes its truth summary on SIGTERM). Fails with both logs' tails on timeout."""
        assert self.companion is not None and self.sim is not None
        watch = _Stall(self.progress, timeout)
        watch.deadline = max(time.monotonic() + 1.0, self._t0 + timeout)
        companion_rc: int | None = None
        while companion_rc is None:
            remaining = watch.remaining()
            if remaining <= 0:
                raise AssertionError(
                    f"companion still running, no progress for {timeout:g} s (or "
                    f"{MAX_SLOWDOWN:g} x that in all)\n--- companion ---\n"
                    f"{self.companion.tail()}\n--- sim ---\n{self.sim.tail()}")
            with contextlib.suppress(subprocess.TimeoutExpired):
                companion_rc = self.companion.wait(min(remaining, 5.0))
        return self._collect(companion_rc, sim_grace_s)

    def finish_without_companion(self, sim_grace_s: float = 15.0) -> FlightResult:
        """After the companion was killed: the plant's exit or SIGTERM as in :meth:`finish`."""
        assert self.companion is not None
        rc = self.companion.poll()
        if rc is None:
            rc = self.companion.wait(10.0)
        return self._collect(rc, sim_grace_s)

    def _collect(self, companion_rc: int | None, sim_grace_s: float) -> FlightResult:
        assert self.companion is not None and self.sim is not None
        try:
            sim_rc: int | None = self.sim.wait(sim_grace_s)
        except subprocess.TimeoutExpired:
            sim_rc = self.sim.terminate()
        proxy_log = ""
        if self.proxy is not None:
            self.proxy.terminate()
            proxy_log = self.proxy.text
        return FlightResult(
            companion_rc=companion_rc,
            truth=_read_json(self.truth_json),
            estimate=_read_json(self.estimate_json),
            companion_log=self.companion.text,
            sim_log="".join(p.text for p in (*self.old_sims, self.sim)),
            log_path=self.log_path,
            sim_rc=sim_rc,
            proxy_log=proxy_log,
            proxy_stats=_read_json(self.proxy_json) if self.proxy is not None else None,
            wall_s=time.monotonic() - self._t0,
        )

    def close(self) -> None:
        """Stop whatever still runs: SIGTERM (the plant then writes its summary and counters,
        useful after a failure), SIGKILL after 3 s."""
        for p in (self.companion, self.sim, self.proxy, *self.old_sims):
            if p is not None and p.poll() is None:
                with contextlib.suppress(subprocess.TimeoutExpired):
                    p.terminate(grace_s=3.0)

    def __enter__(self) -> Flight:
        return self

    def __exit__(self, et: type[BaseException] | None, ev: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()


def fly(
    tmp_path: Path,
    mission: str | Path,
    *,
    mode: str = "rates",
    plant: str = "rigid",
    sim_args: Sequence[str] = (),
    companion_args: Sequence[str] = (),
    timeout: float = 120.0,
    proxy: Sequence[str] | None = None,
    mission_overrides: Mapping[str, Any] | None = None,
    log: bool = True,
    zenoh: bool = False,
    lockstep: bool = True,
    sim_grace_s: float = 15.0,
) -> FlightResult:
    """Fly ``mission`` (a name in tests/data or missions/, or a path) once, start to end.

    ``timeout`` is the wall-clock budget [s] for the companion to exit; the plant then has
    ``sim_grace_s`` to exit after disarming and is stopped with SIGTERM otherwise (a failsafe
    HOLD keeps it hovering: a test that expects one passes a short grace).
    ``lockstep=False`` runs both in real time (plant at speed 1, the companion on its
    wall-clock timer): what network faults need, since lockstep assumes a reliable link.
    All processes are killed on the way out, pass or fail."""
    with Flight(tmp_path, mission, mode=mode, plant=plant, sim_args=sim_args,
                companion_args=companion_args, proxy=proxy,
                mission_overrides=mission_overrides, log=log, zenoh=zenoh,
                lockstep=lockstep) as f:
        f.start()
        return f.finish(timeout=timeout, sim_grace_s=sim_grace_s)


def phase_time_s(summary: Mapping[str, Any], phase: str) -> float:
    """Vehicle time [s] the companion first entered ``phase`` (from the structured
    ``transitions`` of its summary JSON); fails if it never did."""
    for tr in summary.get("transitions", []):
        if tr["to"] == phase:
            return float(tr["t_s"])
    raise AssertionError(f"the companion never entered {phase!r}: "
                         f"{[tr['to'] for tr in summary.get('transitions', [])]}")


def event_time_s(log: str, pattern: str) -> float:
    """Vehicle time [s] of the companion's first event line (``[   t s] kind: text``) matching
    ``pattern``; fails if there is none."""
    rx = re.compile(r"^\[\s*(-?[0-9.]+) s\] (.*)$")
    want = re.compile(pattern)
    for line in log.splitlines():
        m = rx.match(line)
        if m and want.search(m.group(2)):
            return float(m.group(1))
    raise AssertionError(f"no companion event matching {pattern!r}:\n{log[-3000:]}")
