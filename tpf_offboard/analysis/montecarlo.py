"""Monte Carlo of the offline closed loop: N runs of
:func:`~tpf_offboard.analysis.simulate.simulate` with
independent seeds (each seed draws its own parameter perturbation, at the paper's Sec. V levels,
and its own sensor noise), on local worker processes (spawn) or on a Dask distributed cluster.

The result is the distribution of the summary figures (median, p95, worst over the runs) and the
failed runs with their seeds, so that each can be re-run with
``tpf-offboard simulate MISSION --seed SEED``.

The workers get the mission as YAML text (a cluster's workers need not share the file system) and
parse it once per process. The compiled control law and plant libraries are cached on disk
(:mod:`tpf_offboard.core.compiled`), so a worker compiles only what no other run compiled before.
"""

from __future__ import annotations

import hashlib
import math
import multiprocessing as mp
import os
import time
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import Future, ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from tpf_offboard.control.factory import ControllerKind
from tpf_offboard.dynamics.disturbance import Push
from tpf_offboard.dynamics.plant import PlantModel
from tpf_offboard.mission.schema import Mission, parse_mission

#: summary figures whose distribution is reported (all: larger is worse)
FIGURES: tuple[str, ...] = (
    "converged_after_s",
    "cross_track_rms_m",
    "cross_track_max_m",
    "cross_track_settled_m",
    "cross_track_final_m",
    "speed_error_rms_mps",
    "heading_error_rms_rad",
    "max_thrust_n",
    "max_torque_nm",
    "saturated_steps",
)


@dataclass(frozen=True)
class MonteCarloOptions:
    """What to run: ``n`` runs with seeds ``seed0 .. seed0 + n - 1``."""

    n: int = 100
    seed0: int = 0
    plant: PlantModel = "paper"
    duration_s: float | None = None  # default: the mission's
    workers: int | None = None  # local processes (default: the CPU count)
    dask_address: str | None = None  # run on this Dask scheduler instead
    progress: bool = True  # tqdm progress bar on stderr
    controller: ControllerKind | None = None  # default: the mission's
    #: the disturbances of every run (:class:`~tpf_offboard.simulate.SimOptions`' fields)
    pushes: tuple[Push, ...] = ()
    wind_enu_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_std_m_s: float = 0.0
    delay_ms: float = 0.0
    compensate: bool = False

    def disturbances(self) -> dict[str, Any]:
        """The disturbance fields as :class:`~tpf_offboard.analysis.simulate.SimOptions` keywords.

        Returns
        -------
        dict
            Pushes, wind [m/s, world ENU], gust std [m/s], delay [ms], compensation.
        """
        return {"pushes": self.pushes, "wind_enu_m_s": self.wind_enu_m_s,
                "gust_std_m_s": self.gust_std_m_s, "delay_ms": self.delay_ms,
                "compensate": self.compensate}


@dataclass(frozen=True)
class RunOutcome:
    """One run: its seed, its summary (as :func:`simulate` gives it) and its wall time [s]."""

    seed: int
    summary: dict[str, Any]
    wall_s: float
    failed: bool
    reason: str | None = None


@dataclass(frozen=True)
class FigureStats:
    """Distribution of one summary figure over the runs that have it (``n`` of them)."""

    n: int
    median: float | None
    p95: float | None
    worst: float | None
    worst_seed: int | None


@dataclass(frozen=True)
class MonteCarloResult:
    """A Monte Carlo sweep: its runs, the distribution of each summary figure, the wall time [s]."""

    mission: str
    options: MonteCarloOptions
    runs: tuple[RunOutcome, ...]
    stats: dict[str, FigureStats]
    wall_s: float
    failures: tuple[tuple[int, str], ...] = field(default=())

    @property
    def simulated_s(self) -> float:
        """Flight time simulated over all runs [s]."""
        return float(sum(float(r.summary.get("simulated_s") or 0.0) for r in self.runs))

    def to_dict(self) -> dict[str, Any]:
        """The sweep as plain values (the ``--json`` output).

        Returns
        -------
        dict
            Mission, options, counts, failures (seed and reason), wall and simulated time [s],
            figure statistics, and each run's seed, outcome and summary.
        """
        return {
            "mission": self.mission,
            "options": asdict(self.options),
            "n_runs": len(self.runs),
            "n_failed": len(self.failures),
            "failures": [{"seed": s, "reason": r} for s, r in self.failures],
            "wall_s": self.wall_s,
            "simulated_s": self.simulated_s,
            "stats": {k: asdict(v) for k, v in self.stats.items()},
            "runs": [{"seed": r.seed, "failed": r.failed, "reason": r.reason,
                      "wall_s": r.wall_s, "summary": _clean(r.summary)} for r in self.runs],
        }


def _clean(d: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, np.floating | np.integer | np.bool_):
            v = v.item()
        if isinstance(v, float) and not math.isfinite(v):
            v = None
        out[k] = v
    return out


# --- the worker side (top-level functions: picklable for spawn and for Dask) ---------------

_MISSIONS: dict[str, Mission] = {}


def _mission(text: str) -> Mission:
    key = hashlib.sha256(text.encode()).hexdigest()
    m = _MISSIONS.get(key)
    if m is None:
        m = parse_mission(text, "<montecarlo mission>")
        _MISSIONS[key] = m
    return m


def run_one(mission_text: str, seed: int, plant: PlantModel = "paper",
            duration_s: float | None = None,
            controller: ControllerKind | None = None,
            disturbances: dict[str, Any] | None = None) -> RunOutcome:
    """One closed loop with ``seed`` (perturbation and noise), the mission's law or
    ``controller``, under ``disturbances`` (SimOptions fields); never raises: an exception in
    the run is a failed outcome whose reason names it.

    Parameters
    ----------
    mission_text : str
        The mission YAML.
    seed : int
        The run's seed.
    plant : {"paper", "rigid"}
        The plant model.
    duration_s : float, optional
        Flight time [s]; None: the mission's.
    controller : {"transverse", "geometric"}, optional
        The law; None: the mission's.
    disturbances : dict, optional
        :class:`SimOptions` fields (pushes, wind, gusts, delay).

    Returns
    -------
    RunOutcome
        The run's summary and wall time [s], or its failure.
    """
    from tpf_offboard.analysis.simulate import SimOptions, simulate

    t0 = time.perf_counter()
    try:
        res = simulate(_mission(mission_text), SimOptions(plant=plant, duration_s=duration_s,
                                                          seed=seed, controller=controller,
                                                          **(disturbances or {})))
    except Exception as exc:  # a crashed run is a finding, not the end of the sweep
        return RunOutcome(seed, {}, time.perf_counter() - t0, True, f"exception: {exc!r}")
    s = _clean(res.summary)
    failed = not s.get("converged", False)
    reason = None
    if failed:
        reason = s.get("refusal") or "did not converge to within 2 cm of the path"
    return RunOutcome(seed, s, time.perf_counter() - t0, failed, reason)


# --- the driver side -----------------------------------------------------------------------


def figure_stats(runs: Iterable[RunOutcome], name: str) -> FigureStats:
    """The distribution of one summary figure over the runs with a finite value of it.

    Parameters
    ----------
    runs : iterable of RunOutcome
        The runs.
    name : str
        The summary key (e.g. ``cross_track_rms_m``).

    Returns
    -------
    FigureStats
        Count, median, 95th percentile, worst (largest) and the first seed at the worst.
    """
    vals = [(float(r.summary[name]), r.seed) for r in runs
            if isinstance(r.summary.get(name), int | float) and r.summary.get(name) is not None
            and math.isfinite(float(r.summary[name]))]
    if not vals:
        return FigureStats(0, None, None, None, None)
    a = np.array([v for v, _ in vals])
    worst = max(v for v, _ in vals)
    seed = next(s for v, s in vals if v == worst)  # the first seed at the worst value
    return FigureStats(len(vals), float(np.median(a)), float(np.percentile(a, 95)), worst, seed)


def _progress(it: Iterator[RunOutcome], total: int, enabled: bool) -> Iterator[RunOutcome]:
    if not enabled:
        yield from it
        return
    from tqdm import tqdm

    failed = 0
    with tqdm(total=total, unit="run", desc="montecarlo", dynamic_ncols=True) as bar:
        for r in it:
            failed += r.failed
            bar.set_postfix(failed=failed)
            bar.update(1)
            yield r


def _local(text: str, opts: MonteCarloOptions) -> Iterator[RunOutcome]:
    workers = opts.workers or os.cpu_count() or 1
    seeds = range(opts.seed0, opts.seed0 + opts.n)
    if workers <= 1:
        for s in seeds:
            yield run_one(text, s, opts.plant, opts.duration_s, opts.controller,
                          opts.disturbances())
        return
    ctx = mp.get_context("spawn")
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as ex:
        futs: list[Future[RunOutcome]] = [ex.submit(run_one, text, s, opts.plant,
                                                    opts.duration_s, opts.controller,
                                                    opts.disturbances())
                                          for s in seeds]
        for f in as_completed(futs):
            yield f.result()


def _dask(text: str, opts: MonteCarloOptions) -> Iterator[RunOutcome]:
    from distributed import Client
    from distributed import as_completed as dask_completed

    assert opts.dask_address is not None
    with Client(opts.dask_address) as client:
        seeds = list(range(opts.seed0, opts.seed0 + opts.n))
        futs = client.map(run_one, [text] * len(seeds), seeds, [opts.plant] * len(seeds),
                          [opts.duration_s] * len(seeds), [opts.controller] * len(seeds),
                          [opts.disturbances()] * len(seeds), pure=False)
        for f in dask_completed(futs):
            yield f.result()


def run_montecarlo(mission_text: str, opts: MonteCarloOptions, name: str = "mission",
                   on_run: Callable[[RunOutcome], None] | None = None) -> MonteCarloResult:
    """Run the sweep (locally, or on ``opts.dask_address``) and gather the distribution.

    Parameters
    ----------
    mission_text : str
        The mission file's YAML text (each run parses it; it is checked here first).
    opts : MonteCarloOptions
        Number of runs and first seed, plant, controller, disturbances, workers.
    name : str
        The mission's name in the result and table.
    on_run : callable, optional
        Called with each run's outcome as it arrives (progress, streaming to disk).

    Returns
    -------
    MonteCarloResult
        Every run sorted by seed, the median / p95 / worst of each figure (metres, seconds,
        degrees as the figure's name says), and the failed seeds with their reasons.

    Raises
    ------
    ValueError
        ``opts.n`` < 1.
    MissionError
        The mission does not validate (its message names file, line and key).
    """
    if opts.n < 1:
        raise ValueError(f"n = {opts.n}: need at least one run")
    parse_mission(mission_text, name)  # fail early, here, on a bad mission
    t0 = time.perf_counter()
    source = _dask(mission_text, opts) if opts.dask_address else _local(mission_text, opts)
    runs: list[RunOutcome] = []
    for r in _progress(source, opts.n, opts.progress):
        runs.append(r)
        if on_run is not None:
            on_run(r)
    wall = time.perf_counter() - t0
    runs.sort(key=lambda r: r.seed)
    stats = {k: figure_stats(runs, k) for k in FIGURES}
    failures = tuple((r.seed, r.reason or "failed") for r in runs if r.failed)
    return MonteCarloResult(name, opts, tuple(runs), stats, wall, failures)


def format_table(res: MonteCarloResult) -> str:
    """The distribution as a Markdown table, then the failures (each with its re-run seed).

    Parameters
    ----------
    res : MonteCarloResult
        The sweep.

    Returns
    -------
    str
        The Markdown text.
    """
    lines = [f"Monte Carlo: {res.mission}, {len(res.runs)} runs (seeds {res.options.seed0}.."
             f"{res.options.seed0 + res.options.n - 1}), plant {res.options.plant}; "
             f"{res.wall_s:.1f} s wall, {res.simulated_s / max(res.wall_s, 1e-9):.0f}x real time",
             "", "| figure | runs | median | p95 | worst | worst seed |",
             "|---|---|---|---|---|---|"]

    def f(v: float | None) -> str:
        return "-" if v is None else f"{v:.4g}"

    for k, s in res.stats.items():
        lines.append(f"| {k} | {s.n} | {f(s.median)} | {f(s.p95)} | {f(s.worst)} | "
                     f"{'-' if s.worst_seed is None else s.worst_seed} |")
    lines.append("")
    if res.failures:
        lines.append(f"{len(res.failures)} failed run(s) (re-run one with "
                     "`tpf-offboard simulate MISSION --seed SEED`):")
        lines.extend(f"  seed {s}: {r}" for s, r in res.failures)
    else:
        lines.append("no failed runs")
    return "\n".join(lines)
