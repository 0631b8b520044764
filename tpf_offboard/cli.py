"""``tpf-offboard``: command-line entry point.

Sub-commands: ``simulate`` (offline closed loop), ``inspect`` (transverse coordinates at a state),
``check`` (validate a mission and its path).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path as FsPath
from typing import Any

import numpy as np

from tpf_offboard.core import state as S
from tpf_offboard.mission.schema import Mission, MissionError, load_mission

EXIT_OK = 0
EXIT_FAILED = 1  # ran, but the result is a failure (did not converge, refused)
EXIT_USAGE = 2  # bad input: the message names what is wrong


class UsageError(Exception):
    """Bad command-line input or input file; printed as one line, exit status 2."""


def _build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="tpf-offboard",
        description=(
            "Path following of a cable-suspended payload under a quadrotor by transverse "
            "feedback linearization (Akhtar et al.). Sub-commands run the controller offline, "
            "inspect its coordinates and check missions."
        ),
    )
    sub = ap.add_subparsers(dest="command", metavar="COMMAND")

    sp = sub.add_parser(
        "simulate",
        help="offline closed loop: plant (RK4) + controller, no network",
        description=(
            "Integrate the plant with the transverse controller in the loop. By default the "
            "paper's Sec. V perturbations are on: 1 %% error in masses and cable length, 10 %% in "
            "inertia, white noise on the state the controller sees (positions 1 mm, velocities "
            "5 mm/s, Euler angles 0.2 deg, body rates 0.01 rad/s). Exit status 1 if the payload "
            "did not converge to within 2 cm of the path or the controller refused."
        ),
    )
    sp.add_argument("mission", help="mission YAML file (see missions/)")
    sp.add_argument("--plant", choices=("paper", "rigid"), default="paper",
                    help="plant model: paper (spring cable, eq. 2) or rigid (inextensible cable)")
    sp.add_argument("--duration", type=float, metavar="S", help="simulated seconds "
                    "(default: the mission's duration_s)")
    sp.add_argument("--seed", type=int, default=0, help="seed of perturbations and noise")
    sp.add_argument("--ideal", action="store_true",
                    help="no parameter perturbation and no sensor noise")
    sp.add_argument("--summary-json", metavar="FILE", help="also write the summary as JSON")
    sp.add_argument("--controller", choices=("transverse", "geometric"),
                    help="path-following law (default: the mission's controller, transverse)")
    _add_disturbance_arguments(sp)

    ip = sub.add_parser(
        "inspect",
        help="print the transverse coordinates and decoupling matrix at a state",
        description=(
            'Read {"x": [x1..x20]} (the paper\'s state order: load position and velocity, quad '
            "position and velocity, roll-pitch-yaw, body rates, thrust z1, thrust rate z2; SI "
            "units, world z-up) and print xi, zeta, eta (6 each), mu (2), lf_r (4), the "
            "decoupling matrix D (4x4, rows as in eq. 15) and its condition number as JSON."
        ),
    )
    ip.add_argument("mission", help="mission YAML file")
    ip.add_argument("--state", required=True, metavar="FILE.json", help='{"x": [20 numbers]}')

    pl = sub.add_parser("plot", help="write the paper's figures (PNG) from a flight log",
                        description="Read an MCAP flight log and write PNG figures like the "
                        "paper's: the 3D path with payload and vehicle (Fig. 3, 6), eta and mu "
                        "over time (Fig. 4), path error in the xy plane and in z (Fig. 7), "
                        "thrust and torques against their limits (Fig. 8).")
    pl.add_argument("log", help="MCAP flight log (tpf-offboard --log)")
    pl.add_argument("--out", metavar="DIR", help="output folder (default: beside the log, "
                    "<log name>-plots/)")

    mc = sub.add_parser("montecarlo", help="N offline closed loops with independent seeds: "
                        "the distribution of the summary figures",
                        description="Run simulate N times with seeds SEED0..SEED0+N-1 (each its "
                        "own perturbation and noise, the paper's levels) on local worker "
                        "processes or a Dask cluster; print median, p95 and worst of the summary "
                        "figures and the failed runs with their seeds. Exit status 1 if any "
                        "run failed.")
    mc.add_argument("mission", help="mission YAML file")
    mc.add_argument("-n", type=int, default=100, help="number of runs (default 100)")
    mc.add_argument("--plant", choices=("paper", "rigid"), default="paper")
    mc.add_argument("--duration", type=float, metavar="S", help="simulated seconds per run")
    mc.add_argument("--workers", type=int, help="local worker processes (default: CPU count)")
    mc.add_argument("--seed0", type=int, default=0, help="first seed (default 0)")
    mc.add_argument("--json", metavar="FILE", help="write the distribution and every run")
    mc.add_argument("--dask", metavar="ADDRESS", help="Dask scheduler, e.g. tcp://host:8786")
    mc.add_argument("--no-progress", action="store_true", help="no progress bar")
    mc.add_argument("--controller", choices=("transverse", "geometric"),
                    help="path-following law (default: the mission's controller, transverse)")
    _add_disturbance_arguments(mc)

    sc = sub.add_parser("scenarios", help="the robustness suite: named SITL flights under "
                        "pushes, wind, parameter errors and link latency, as one table",
                        description="Fly named scenarios in SITL (tpf-sim + tpf-offboard over "
                        "loopback UDP; lockstep unless latency is the point, then real time "
                        "through tpf-faultproxy or MAVProxy): circle or sine mission, rigid "
                        "plant, from the ground (or --start hover). Each row: exit status, "
                        "failsafe, peak cross-track, time back within 2 cm after a push ends, "
                        "converged after, max tilt, RMS, settled error, speed error, stale "
                        "setpoints, all from the plant's truth summary. Exit status 1 if any "
                        "flight did not exit 0.")
    sc.add_argument("--only", nargs="+", metavar="NAME", help="fly only these scenarios")
    sc.add_argument("--list", action="store_true", help="list the scenarios and exit")
    sc.add_argument("--json", metavar="FILE", help="write every figure and summary here")
    sc.add_argument("--jobs", type=int, default=1,
                    help="lockstep flights at once (default 1; real-time ones always alone)")
    sc.add_argument("--controller", metavar="NAME",
                    help="the mission's controller (transverse, geometric, ...), written into "
                    "each flight's mission copy")
    sc.add_argument("--mode", choices=("rates", "torque"), default="rates")
    sc.add_argument("--seed", type=int, help="plant --seed (perturbed true parameters); default "
                    "nominal parameters")
    sc.add_argument("--start", choices=("ground", "hover"), default="ground",
                    help="where the plant starts: on the ground, disarmed (default), or "
                    "hovering armed in POSITION with the payload hanging, taken over into "
                    "OFFBOARD (the issue's targets' start)")
    sc.add_argument("--keep", metavar="DIR", help="keep each flight's logs and summaries in "
                    "DIR/<scenario>/ (default: a temporary folder, removed)")
    sc.add_argument("--push-at", nargs="+", type=float, metavar="T",
                    help="fly each chosen push scenario once per push start T [s, plant time; "
                    "the rows push at 26 s], named NAME@T; the other scenarios as they are")

    cp = sub.add_parser("check", help="validate a mission and check its path assumptions",
                        description="Validate the mission schema and check Assumption 2 and "
                        "Lemma IV.4 at sampled points of the path.")
    cp.add_argument("mission", help="mission YAML file")
    return ap


def _add_disturbance_arguments(ap: argparse.ArgumentParser) -> None:
    """The SITL plant's disturbances (its own model), for cheap offline sweeps."""
    g = ap.add_argument_group("disturbances (the SITL plant's model)")
    g.add_argument("--push", action="append", default=[], metavar="BODY:T0:DUR:FX,FY,FZ",
                   help="scripted force on load|quad from plant time T0 [s] for DUR [s], world "
                   "ENU [N], e.g. load:26:2:0.5,0,0 (repeatable)")
    g.add_argument("--wind", default="0,0,0", metavar="VE,VN,VU",
                   help="steady wind, world ENU [m/s] (quadratic drag on both bodies)")
    g.add_argument("--gust-std", type=float, default=0.0, metavar="M_S",
                   help="gust std per axis [m/s] (Gauss-Markov, time constant 2 s)")
    g.add_argument("--delay-ms", type=float, default=0.0, metavar="MS",
                   help="link delay each way [ms]: the controller sees the state this late and "
                   "its command acts this much later (whole control periods)")
    g.add_argument("--compensate", action="store_true",
                   help="with --delay-ms: run the law on the state predicted to the moment its "
                   "command acts (the companion's delay compensation)")


def _disturbance_options(args: argparse.Namespace) -> dict[str, Any]:
    """SimOptions fields of the disturbance arguments; bad values are a UsageError."""
    from tpf_offboard.dynamics.disturbance import Push

    try:
        pushes = tuple(Push.parse(p) for p in args.push)
    except ValueError as exc:
        raise UsageError(f"--push: {exc}") from None
    try:
        wind = tuple(float(v) for v in args.wind.split(","))
    except ValueError:
        wind = ()
    if len(wind) != 3 or not all(math.isfinite(v) for v in wind):
        raise UsageError(f"--wind {args.wind!r}: expected three finite numbers VE,VN,VU [m/s]")
    if not (math.isfinite(args.gust_std) and args.gust_std >= 0):
        raise UsageError(f"--gust-std must be a non-negative number [m/s], not {args.gust_std}")
    if not (math.isfinite(args.delay_ms) and 0 <= args.delay_ms <= 1000):
        raise UsageError(f"--delay-ms must be within [0, 1000] ms, not {args.delay_ms}")
    return {"pushes": pushes, "wind_enu_m_s": (wind[0], wind[1], wind[2]),
            "gust_std_m_s": float(args.gust_std), "delay_ms": float(args.delay_ms),
            "compensate": bool(args.compensate)}


def _load(path: str) -> Mission:
    try:
        return load_mission(path)
    except MissionError as exc:
        raise UsageError(str(exc)) from None


def _jsonable(d: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, float) and not math.isfinite(v):
            out[k] = None
        elif isinstance(v, np.floating | np.integer):
            out[k] = v.item()
        else:
            out[k] = v
    return out


def _write_json(path: str, data: dict[str, Any]) -> None:
    try:
        FsPath(path).write_text(json.dumps(data, indent=2) + "\n")
    except OSError as exc:
        raise UsageError(f"{path}: cannot write: {exc.strerror}") from None


def cmd_simulate(args: argparse.Namespace) -> int:
    """``tpf-offboard simulate``: one offline closed loop; print (and write) its summary.

    Parameters
    ----------
    args : argparse.Namespace
        The subcommand's options.

    Returns
    -------
    int
        0 when the payload converged, 1 when it did not or the law refused.
    """
    from tpf_offboard.analysis.simulate import SimOptions, simulate

    mission = _load(args.mission)
    if args.duration is not None and not (args.duration > 0 and math.isfinite(args.duration)):
        raise UsageError(f"--duration must be a positive number of seconds, not {args.duration}")
    result = simulate(
        mission,
        SimOptions(plant=args.plant, duration_s=args.duration, seed=args.seed, ideal=args.ideal,
                   controller=args.controller, **_disturbance_options(args)),
    )
    summary = _jsonable(result.summary)
    _print_summary(summary)
    if args.summary_json:
        _write_json(args.summary_json, summary)
    return EXIT_OK if summary["converged"] and summary["refusal"] is None else EXIT_FAILED


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return "-" if v is None else str(v)


def _print_summary(s: dict[str, Any]) -> None:
    conv = s["converged_after_s"]
    print(f"mission {s['mission']} on the {s['plant']} plant, {s['simulated_s']:.1f} s simulated"
          f" ({'ideal' if s['ideal'] else 'perturbed, noisy; seed ' + str(s['seed'])})")
    if conv is None:
        final = _fmt(s["cross_track_final_m"])
        print(f"  NOT converged: payload {final} m from the path at the end")
    else:
        print(f"  converged (within 2 cm of the path for good) after {conv:.2f} s")
        print(f"  cross-track error after convergence: RMS {s['cross_track_rms_m'] * 100:.2f} cm, "
              f"max {s['cross_track_max_m'] * 100:.2f} cm, last 10 s mean "
              f"{s['cross_track_settled_m'] * 100:.2f} cm")
    print(f"  speed error RMS {_fmt(s['speed_error_rms_mps'])} m/s, heading error RMS "
          f"{_fmt(s['heading_error_rms_rad'])} rad")
    print(f"  max thrust {_fmt(s['max_thrust_n'])} N, max |torque| {_fmt(s['max_torque_nm'])} N m, "
          f"saturated steps {s['saturated_steps']}")
    if s.get("refusal"):
        print(f"  controller refused: {s['refusal']}")
    print(json.dumps(s, indent=2))


def cmd_inspect(args: argparse.Namespace) -> int:
    """``tpf-offboard inspect``: the transverse coordinates and D at a state read from JSON.

    Parameters
    ----------
    args : argparse.Namespace
        The subcommand's options.

    Returns
    -------
    int
        The exit status, 0.
    """
    from tpf_offboard.control.transverse import TransverseController

    mission = _load(args.mission)
    try:
        raw = json.loads(FsPath(args.state).read_text())
    except FileNotFoundError:
        raise UsageError(f"{args.state}: no such state file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise UsageError(f"{args.state}: cannot read: {exc}") from None
    except json.JSONDecodeError as exc:
        raise UsageError(f"{args.state}:{exc.lineno}: invalid JSON: {exc.msg}") from None
    if not isinstance(raw, dict) or "x" not in raw:
        raise UsageError(f'{args.state}: expected an object {{"x": [20 numbers]}}')
    x = raw["x"]
    if (not isinstance(x, list) or len(x) != S.N_EXTENDED
            or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in x)):
        raise UsageError(f"{args.state}: key x: expected a list of {S.N_EXTENDED} numbers "
                         "(x1..x20 in the paper's order)")
    xv = np.asarray(x, dtype=float)
    if not np.all(np.isfinite(xv)):
        raise UsageError(f"{args.state}: key x: all 20 numbers must be finite")
    ctrl = TransverseController(mission.path, mission.vehicle, mission.reference, mission.poles)
    c = ctrl.coordinates(xv)
    out = {
        "xi": c.xi.tolist(),
        "zeta": c.zeta.tolist(),
        "eta": c.eta.tolist(),
        "mu": c.mu.tolist(),
        "lf_r": c.lf_r.tolist(),
        "decoupling_matrix": c.decoupling.tolist(),
        "condition_number": c.condition,
        "determinant": float(np.linalg.det(c.decoupling)),
    }
    print(json.dumps(out, indent=2))
    return EXIT_OK


def cmd_plot(args: argparse.Namespace) -> int:
    """``tpf-offboard plot``: write the figures of a flight log.

    Parameters
    ----------
    args : argparse.Namespace
        The subcommand's options.

    Returns
    -------
    int
        The exit status, 0.
    """
    from tpf_offboard.analysis.plots import plot_log

    log = FsPath(args.log)
    if not log.is_file():
        raise UsageError(f"{args.log}: no such flight log")
    out = FsPath(args.out) if args.out else log.with_name(log.stem + "-plots")
    try:
        files = plot_log(log, out)
    except (ValueError, KeyError, OSError) as exc:
        raise UsageError(f"{args.log}: cannot plot: {exc}") from None
    for f in files:
        print(f)
    return EXIT_OK


def cmd_montecarlo(args: argparse.Namespace) -> int:
    """``tpf-offboard montecarlo``: N offline closed loops; print the distribution table.

    Parameters
    ----------
    args : argparse.Namespace
        The subcommand's options.

    Returns
    -------
    int
        The exit status (0 unless runs failed).
    """
    from tpf_offboard.analysis.montecarlo import MonteCarloOptions, format_table, run_montecarlo

    _load(args.mission)
    if args.n < 1:
        raise UsageError(f"-n must be at least 1, not {args.n}")
    opts = MonteCarloOptions(n=args.n, seed0=args.seed0, plant=args.plant,
                             duration_s=args.duration, workers=args.workers,
                             dask_address=args.dask, progress=not args.no_progress,
                             controller=args.controller, **_disturbance_options(args))
    res = run_montecarlo(FsPath(args.mission).read_text(encoding="utf-8"), opts,
                         FsPath(args.mission).stem)
    print(format_table(res))
    if args.json:
        _write_json(args.json, res.to_dict())
    return EXIT_OK if not res.failures else EXIT_FAILED


def cmd_scenarios(args: argparse.Namespace) -> int:
    """``tpf-offboard scenarios``: fly the robustness suite in SITL; print its table.

    Parameters
    ----------
    args : argparse.Namespace
        The subcommand's options.

    Returns
    -------
    int
        The exit status (0 unless a scenario failed).
    """
    from tpf_offboard.analysis import scenarios as sc

    try:
        chosen = sc.select(args.only)
    except ValueError as exc:
        raise UsageError(f"--only: {exc}") from None
    if args.push_at:
        try:
            chosen = sc.at_push_times(chosen, args.push_at)
        except ValueError as exc:
            raise UsageError(f"--push-at: {exc}") from None
    if args.list:
        for s in chosen:
            print(f"{s.name:24s} {s.tier:8s} {s.description}")
        return EXIT_OK
    if args.jobs < 1:
        raise UsageError(f"--jobs must be at least 1, not {args.jobs}")
    opts = sc.SuiteOptions(controller=args.controller, mode=args.mode, jobs=args.jobs,
                           keep_dir=FsPath(args.keep) if args.keep else None, seed=args.seed,
                           start=args.start)

    def progress(r: Any) -> None:
        what = r.error or r.failsafe or "ok"
        print(f"scenarios: {r.name}: exit {r.exit_status}, {what} ({r.wall_s:.0f} s wall)",
              file=sys.stderr, flush=True)

    def terminate(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt  # run_suite's cleanup kills every flight still running

    import signal

    signal.signal(signal.SIGTERM, terminate)
    results = sc.run_suite(chosen, opts, on_result=progress)
    print(sc.format_table(results))
    if args.json:
        _write_json(args.json, sc.to_json(results, opts))
    return EXIT_OK if all(r.ok() for r in results) else EXIT_FAILED


def cmd_check(args: argparse.Namespace) -> int:
    """``tpf-offboard check``: validate a mission and check its path's assumptions.

    Parameters
    ----------
    args : argparse.Namespace
        The subcommand's options.

    Returns
    -------
    int
        0 when the path passes, 1 otherwise.
    """
    try:
        mission = load_mission(args.mission, check_path=False)
    except MissionError as exc:
        raise UsageError(str(exc)) from None
    chk = mission.path_check
    v = mission.vehicle
    print(f"{args.mission}: schema ok: mission {mission.name!r}, path {mission.path.name}, "
          f"reference {mission.reference.mode.value}, control {mission.control_rate_hz:g} Hz")
    print(f"  vehicle: m_q {v.quad_mass_kg} kg, m_l {v.payload_mass_kg} kg, cable "
          f"{v.cable_length_m} m, hover thrust {v.hover_thrust_n:.2f} N of {v.max_thrust_n} N")
    print(f"  {chk.message}")
    if not chk.ok:
        print(f"{args.mission}: path refused", file=sys.stderr)
        return EXIT_FAILED
    print(f"{args.mission}: ok")
    return EXIT_OK


SUBCOMMANDS = ("simulate", "inspect", "check", "plot", "montecarlo", "scenarios")


def _fly_parser() -> argparse.ArgumentParser:
    from tpf_offboard.companion.app import add_fly_arguments

    ap = argparse.ArgumentParser(
        prog="tpf-offboard",
        usage="tpf-offboard --connect URL --mission FILE [options]\n"
              "       tpf-offboard {simulate,inspect,check} ... (see tpf-offboard COMMAND -h)",
        description=(
            "Fly a mission: a MAVLink offboard companion that makes the payload under the "
            "vehicle follow the mission's path (transverse feedback linearization, Akhtar et "
            "al.). It waits for telemetry and a converged estimate, streams setpoints, arms, "
            "switches to OFFBOARD, takes off, lifts the payload, damps the swing, follows the "
            "path, puts the payload down and lands. Failsafes command HOLD or LAND and exit "
            "non-zero. Sub-commands: simulate (offline closed loop), inspect, check."
        ),
        epilog="exit status: 0 mission flown, 2 bad input, 3 failsafe taken, 4 interrupted "
               "(Ctrl-C/SIGTERM: LAND or HOLD commanded), 5 link lost or no vehicle",
    )
    add_fly_arguments(ap)
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    """``tpf-offboard``: dispatch to a subcommand (no subcommand: ``fly``); returns the exit
    status."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] not in SUBCOMMANDS and argv[0] not in ("-h", "--help"):
        from tpf_offboard.companion.app import fly_main

        return fly_main(_fly_parser().parse_args(argv))
    if argv and argv[0] in ("-h", "--help"):
        _fly_parser().print_help()
        print()
        _build_parser().print_help()
        return EXIT_OK
    parser = _build_parser()
    args = parser.parse_args(argv)
    handlers = {"simulate": cmd_simulate, "inspect": cmd_inspect, "check": cmd_check,
                "plot": cmd_plot, "montecarlo": cmd_montecarlo, "scenarios": cmd_scenarios}
    if args.command is None:
        parser.print_help()
        return EXIT_USAGE
    try:
        return handlers[args.command](args)
    except UsageError as exc:
        print(f"tpf-offboard: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("tpf-offboard: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
