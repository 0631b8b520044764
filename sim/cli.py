"""``tpf-sim``: the SITL plant as a MAVLink vehicle (PX4-like autopilot + motion capture).

Examples::

    tpf-sim --mission missions/circle.yaml                      # udpout:127.0.0.1:14540
    tpf-sim --mavlink udpin:127.0.0.1:14540 --start hover --speed 5
    tpf-sim --mission missions/circle.yaml --lockstep --summary-json out.json \\
            --truth-record truth.csv --duration 30
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import math
import re
import signal
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from tpf_offboard.core import state as S
from tpf_offboard.core.params import VEHICLE_FIELDS, VehicleParams, default_vehicle
from tpf_offboard.dynamics.disturbance import Push, WindConfig
from tpf_offboard.dynamics.models import hover_state
from tpf_offboard.dynamics.plant import ground_state
from tpf_offboard.mavlink.transport import (
    LinkError,
    MavLink,
    SigningKeyError,
    load_signing_key,
    mavlink2,
    open_link,
    parse_url,
)

from .runner import DISARM_HEARD_WITHIN_S, ClockConfig, Runner, RunStats
from .streams import LinkQuality
from .telemetry import NO_NOISE, SensorNoise
from .truth import CsvTruthRecord, TruthSink
from .vehicle import SimVehicle, VehicleConfig

PROG = "tpf-sim"


class CliError(Exception):
    """A one-line user error (exit status 2)."""


def _stream_ids() -> dict[str, int]:
    names = ("HEARTBEAT", "SYS_STATUS", "EXTENDED_SYS_STATE", "ATTITUDE", "ATTITUDE_QUATERNION",
             "HIGHRES_IMU", "LOCAL_POSITION_NED", "ODOMETRY", "HOME_POSITION")
    return {n: getattr(mavlink2, f"MAVLINK_MSG_ID_{n}") for n in names}


def build_parser() -> argparse.ArgumentParser:
    """The command line of ``tpf-sim``.

    Returns
    -------
    argparse.ArgumentParser
        The parser.
    """
    ap = argparse.ArgumentParser(prog=PROG, description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    g = ap.add_argument_group("vehicle and mission")
    g.add_argument("--mavlink", default="udpout:127.0.0.1:14540",
                   help="connection string: udpin:/udp:/udpout:/tcp:/tcpin:HOST:PORT, or a "
                   "serial device: serial:PORT:BAUD, /dev/ttyACM0:921600")
    g.add_argument("--mission", type=Path, help="mission YAML (vehicle, path, rates, start)")
    g.add_argument("--vehicle", type=Path,
                   help="vehicle YAML with VehicleParams keys (overrides the mission's vehicle)")
    g.add_argument("--plant", choices=("paper", "rigid"), default="rigid",
                   help="cable model; rigid is the physical truth (default)")
    g.add_argument("--seed", type=int, default=None,
                   help="perturb the true parameters (Sec. V levels) with this seed; also seeds "
                        "noise and gusts (default: nominal parameters, seed 0)")
    g.add_argument("--start", choices=("ground", "hover"), default="ground",
                   help="on the floor with a slack cable (default), or hovering armed in "
                        "POSITION mode with the payload hanging")
    g.add_argument("--sysid", type=int, default=1, help="vehicle system id (default 1)")
    g.add_argument("--payload-sysid", type=int, default=2,
                   help="system id of the payload's mocap sender (default 2)")
    g.add_argument("--signing-key", type=Path, metavar="FILE",
                   help="MAVLink 2 signing: a 32-byte key (raw, or 64 hex digits); sign every "
                   "message sent, reject received ones without a good signature (except "
                   "HEARTBEAT and RADIO_STATUS, as PX4)")
    g.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="PX4 parameter override, e.g. COM_OBL_RC_ACT=4 (repeatable)")
    g = ap.add_argument_group("physics")
    g.add_argument("--physics-rate-hz", type=float, default=1000.0)
    g.add_argument("--control-rate-hz", type=float, default=None,
                   help="control period for lockstep and the truth record (default: mission's, "
                        "else 200)")
    g.add_argument("--motor-tau-s", type=float, default=0.015,
                   help="first-order motor time constant [s], 0 = none (default 0.015)")
    g.add_argument("--no-saturation", action="store_true",
                   help="do not clamp thrust/torque at the vehicle's limits")
    g.add_argument("--wind-enu", default="0,0,0", metavar="VE,VN,VU",
                   help="steady wind, world ENU [m/s]")
    g.add_argument("--gust-std", type=float, default=0.0, help="gust std per axis [m/s]")
    g.add_argument("--gust-tau-s", type=float, default=2.0, help="gust time constant [s]")
    g.add_argument("--push", action="append", default=[], metavar="BODY:T0:DUR:FX,FY,FZ",
                   help="scripted force on load|quad, world ENU [N] (repeatable)")
    g = ap.add_argument_group("sensors and link")
    g.add_argument("--no-noise", action="store_true", help="noise-free telemetry")
    g.add_argument("--mocap-noise-m", type=float, default=0.001)
    g.add_argument("--attitude-noise-deg", type=float, default=0.2)
    g.add_argument("--gyro-noise-rad-s", type=float, default=0.01)
    g.add_argument("--attitude-rate-hz", type=float, default=250.0,
                   help="ATTITUDE, ATTITUDE_QUATERNION and HIGHRES_IMU rate")
    g.add_argument("--mocap-rate-hz", type=float, default=120.0)
    g.add_argument("--stream", action="append", default=[], metavar="MESSAGE=HZ",
                   help="rate of one stream, e.g. LOCAL_POSITION_NED=100 (0 = off)")
    g.add_argument("--latency-ms", type=float, default=0.0, help="autopilot telemetry latency")
    g.add_argument("--dropout", type=float, default=0.0, help="autopilot telemetry drop prob.")
    g.add_argument("--mocap-latency-ms", type=float, default=5.0)
    g.add_argument("--mocap-dropout", type=float, default=0.0)
    g.add_argument("--payload-fault", metavar="lost|frozen:T",
                   help="the payload's mocap stream stops (lost) or repeats its last fix "
                   "verbatim (frozen) from plant time T [s] (fault injection)")
    g = ap.add_argument_group("time and output")
    g.add_argument("--speed", type=float, default=1.0, help="K times real time (default 1)")
    g.add_argument("--lockstep", action="store_true",
                   help="advance one control period per setpoint (deterministic)")
    g.add_argument("--lockstep-timeout-s", type=float, default=0.5)
    g.add_argument("--keepalive-s", type=float, default=None,
                   help="lockstep, before the first setpoint: repeat the standing telemetry "
                        "this often [s, wall] (default: the lockstep timeout)")
    g.add_argument("--duration", type=float, default=None, help="stop after this plant time [s]")
    g.add_argument("--summary-json", type=Path, help="write the truth summary here at exit")
    g.add_argument("--truth-record", type=Path, help="write the truth CSV here")
    g.add_argument("--quiet", action="store_true", help="no counters at exit")
    g.add_argument("--exit-after-disarm", type=float, metavar="S",
                   help="exit S seconds (plant time) after the vehicle disarms at the end of a "
                   "flight (for scripted SITL runs); from S = "
                   f"{DISARM_HEARD_WITHIN_S:g} on, a companion still streaming setpoints then "
                   "has not heard of the disarm (a lossy link lost the HEARTBEATs): the plant "
                   "runs on, as a real vehicle would, until the stream stops")
    g.add_argument("--zenoh", action="store_true",
                   help="publish the truth on tpf/<vehicle>/truth/state over Zenoh, as a client "
                   "of the companion's session (tcp/127.0.0.1:7447) unless --zenoh-config")
    g.add_argument("--zenoh-config", type=Path, metavar="FILE",
                   help="Zenoh JSON5 configuration (implies --zenoh)")
    g.add_argument("--vehicle-name", default="v1", help="vehicle name in the key expressions")
    g.add_argument("--foxglove", metavar="[HOST:]PORT",
                   help="serve the truth live to Foxglove (WebSocket: 3D scene, poses, "
                   "truth/state), e.g. 8766 or 127.0.0.1:8766; port 0 picks a free one")
    return ap


def _floats(text: str, n: int, what: str) -> tuple[float, ...]:
    try:
        vals = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise CliError(f"{what} {text!r}: expected {n} comma-separated numbers") from None
    if len(vals) != n or not all(math.isfinite(v) for v in vals):
        raise CliError(f"{what} {text!r}: expected {n} finite comma-separated numbers")
    return vals


def load_vehicle_file(path: Path, base: VehicleParams) -> VehicleParams:
    """A YAML mapping of VehicleParams keys over ``base``; errors name the file and key.

    Parameters
    ----------
    path : pathlib.Path
        The YAML file.
    base : VehicleParams
        The parameters it overrides.

    Returns
    -------
    VehicleParams
        The merged parameters.

    Raises
    ------
    CliError
        A missing or malformed file, an unknown key or a bad value, in one line.

    Parameters
    ----------
    path : pathlib.Path
        The YAML file.
    base : VehicleParams
        The parameters it overrides.

    Returns
    -------
    VehicleParams
        The merged parameters.

    Raises
    ------
    CliError
        A missing or malformed file, an unknown key or a bad value, in one line.
    """
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise CliError(f"{path}: no such vehicle file") from None
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise CliError(f"{path}: cannot read vehicle file: {str(exc).splitlines()[0]}") from None
    if not isinstance(data, dict):
        raise CliError(f"{path}: a vehicle file must be a YAML mapping of VehicleParams keys")
    changes: dict[str, Any] = {}
    for key, value in data.items():
        if key not in VEHICLE_FIELDS:
            raise CliError(f"{path}: {key}: unknown key (expected one of "
                           f"{', '.join(sorted(VEHICLE_FIELDS))})")
        if key == "inertia_kg_m2":
            if not (isinstance(value, list) and len(value) == 3):
                raise CliError(f"{path}: inertia_kg_m2: expected a list of 3 numbers")
            vals = value
        else:
            vals = [value]
        for v in vals:
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) \
                    or v <= 0:
                raise CliError(f"{path}: {key}: expected positive finite numbers, got {value!r}")
        changes[key] = tuple(float(v) for v in value) if key == "inertia_kg_m2" else float(value)
    params = base.replace(**changes)
    if params.hover_thrust_n >= params.max_thrust_n:
        raise CliError(f"{path}: hover thrust {params.hover_thrust_n:.2f} N exceeds "
                       f"max_thrust_n {params.max_thrust_n:.2f} N")
    return params


def _key_values(items: Sequence[str], what: str) -> dict[str, float]:
    out = {}
    for it in items:
        name, sep, val = it.partition("=")
        try:
            num = float(val)
        except ValueError:
            num = math.nan
        if not sep or not name or not math.isfinite(num):
            raise CliError(f"{what} {it!r}: expected NAME=NUMBER")
        out[name.strip()] = num
    return out


def zenoh_config_error(path: Path) -> str | None:
    """Why the Zenoh configuration file ``path`` cannot be used, in one line (None: it can):
    the file and, for a syntax error, its line and column.

    Parameters
    ----------
    path : pathlib.Path
        The JSON5 file.

    Returns
    -------
    str or None
        The reason, or None.

    Parameters
    ----------
    path : pathlib.Path
        The JSON5 file.

    Returns
    -------
    str or None
        The reason, or None.
    """
    import zenoh

    try:
        zenoh.Config.from_file(str(path))
    except zenoh.ZError as exc:
        lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
        where = next((ln.removeprefix("-->").strip() for ln in lines if ln.startswith("-->")),
                     None)
        # the last line says what is wrong; zenoh appends its own source location
        what = re.sub(r"\s+at\s+\S+\.rs:\d+\.?$", "", lines[-1] if lines else "").lstrip("= ")
        if where is not None:
            line, _, column = where.partition(":")
            return f"{path}: line {line}, column {column}: {what}"
        return f"{path}: {what}"
    return None


class Setup:
    """Everything the CLI assembled from its arguments (no I/O yet beyond reading files).

    Parameters
    ----------
    args : argparse.Namespace
        The parsed options of :func:`build_parser`.

    Raises
    ------
    CliError
        A bad option or file, in one line naming it.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed options of :func:`build_parser`.

    Raises
    ------
    CliError
        A bad option or file, in one line naming it.
    """

    def __init__(self, args: argparse.Namespace) -> None:
        self.args = args
        if args.zenoh_config is not None:
            # a configuration file says where to publish: it implies --zenoh (before, the
            # plant then published nothing without a word)
            args.zenoh = True
            if (why := zenoh_config_error(args.zenoh_config)) is not None:
                raise CliError(f"--zenoh-config {why}")
        self.mission: Any = None
        if args.mission is not None:
            from tpf_offboard.mission.schema import MissionError, load_mission

            try:
                self.mission = load_mission(args.mission)
            except MissionError as exc:
                raise CliError(str(exc)) from None
        self.foxglove_at: tuple[str, int] | None = None
        if args.foxglove is not None:
            from tpf_offboard.telemetry.foxglove import parse_address

            try:
                self.foxglove_at = parse_address(args.foxglove)
            except ValueError as exc:
                raise CliError(f"--foxglove: {exc}") from None
        nominal = self.mission.vehicle if self.mission is not None else default_vehicle()
        if args.vehicle is not None:
            nominal = load_vehicle_file(args.vehicle, nominal)
        seed = 0 if args.seed is None else args.seed
        self.params = (nominal if args.seed is None
                       else nominal.perturbed(np.random.default_rng(args.seed)))
        try:
            parse_url(args.mavlink)
            self.signing_key = (load_signing_key(args.signing_key) if args.signing_key
                                else None)
        except (LinkError, SigningKeyError) as exc:
            raise CliError(str(exc)) from None
        rate = args.control_rate_hz or (self.mission.control_rate_hz if self.mission else 200.0)
        ids = _stream_ids()
        rates: dict[int, float] = {}
        for name in ("ATTITUDE", "ATTITUDE_QUATERNION", "HIGHRES_IMU"):
            rates[ids[name]] = args.attitude_rate_hz
        for name, hz in _key_values(args.stream, "--stream").items():
            if name.upper() not in ids or hz < 0:
                raise CliError(f"--stream {name}={hz:g}: unknown message or negative rate "
                               f"(streams: {', '.join(ids)})")
            rates[ids[name.upper()]] = hz
        noise = NO_NOISE if args.no_noise else SensorNoise(
            mocap_position_m=args.mocap_noise_m,
            attitude_rad=math.radians(args.attitude_noise_deg),
            gyro_rad_s=args.gyro_noise_rad_s,
        )
        try:
            pushes = tuple(Push.parse(p) for p in args.push)
        except ValueError as exc:
            raise CliError(str(exc)) from None
        wind = _floats(args.wind_enu, 3, "--wind-enu")
        for name, val, lo, hi in (("--dropout", args.dropout, 0, 1),
                                  ("--mocap-dropout", args.mocap_dropout, 0, 1),
                                  ("--speed", args.speed, 1e-3, 1e4),
                                  ("--motor-tau-s", args.motor_tau_s, 0, 1),
                                  ("--latency-ms", args.latency_ms, 0, 1e4),
                                  ("--mocap-latency-ms", args.mocap_latency_ms, 0, 1e4)):
            if not lo <= val <= hi:
                raise CliError(f"{name} {val:g}: outside [{lo:g}, {hi:g}]")
        payload_fault: tuple[Any, float] | None = None
        if args.payload_fault is not None:
            kind, _, t_text = args.payload_fault.partition(":")
            try:
                t_fault = float(t_text)
            except ValueError:
                t_fault = math.nan
            if kind not in ("lost", "frozen") or not (math.isfinite(t_fault) and t_fault >= 0):
                raise CliError(f"--payload-fault {args.payload_fault!r}: expected lost:T or "
                               "frozen:T with T >= 0 seconds")
            payload_fault = (kind, t_fault)
        self.cfg = VehicleConfig(
            plant=args.plant,
            physics_rate_hz=args.physics_rate_hz,
            control_rate_hz=rate,
            start=args.start,
            motor_time_constant_s=args.motor_tau_s,
            saturate=not args.no_saturation,
            noise=noise,
            autopilot_link=LinkQuality(args.latency_ms / 1e3, args.dropout),
            mocap_link=LinkQuality(args.mocap_latency_ms / 1e3, args.mocap_dropout),
            rates_hz=rates,
            mocap_rate_hz=args.mocap_rate_hz,
            system_id=args.sysid,
            payload_system_id=args.payload_sysid,
            wind=WindConfig(steady_m_s=(wind[0], wind[1], wind[2]), gust_std_m_s=args.gust_std,
                            gust_time_constant_s=args.gust_tau_s),
            pushes=pushes,
            param_overrides=_key_values(args.param, "--param"),
            seed=seed,
            payload_fault=payload_fault,
        )
        self.clock = ClockConfig(speed=args.speed, lockstep=args.lockstep,
                                 lockstep_timeout_s=args.lockstep_timeout_s,
                                 keepalive_s=args.keepalive_s,
                                 duration_s=args.duration,
                                 exit_after_disarm_s=args.exit_after_disarm)

    def initial_state(self) -> np.ndarray:
        """The plant's initial state: the mission's start (or a hover at 1 m); ``--start ground``
        puts it on the floor.

        Returns
        -------
        numpy.ndarray, shape (18,)
            The state (:mod:`tpf_offboard.core.state` layout: world ENU z-up, body FLU).
        """
        p = self.params
        if self.mission is not None:
            x = np.asarray(self.mission.initial_state(p), dtype=float)
        else:
            x = hover_state(p, (0.0, 0.0, 1.0))
        if self.args.start == "ground":
            x = ground_state(p, (float(x[S.LOAD_POS][0]), float(x[S.LOAD_POS][1])),
                             float(x[S.YAW]))
        return x

    def metrics(self) -> Any:
        """The flight metrics of the truth against the mission's path, or None without a mission.

        Returns
        -------
        FlightMetrics or None
            The metrics (the pushes' window marked as the disturbance).
        """
        if self.mission is None:
            return None
        from tpf_offboard.control.metrics import FlightMetrics

        pushes = self.cfg.pushes
        window = ((min(p.start_s for p in pushes), max(p.start_s + p.duration_s for p in pushes))
                  if pushes else None)
        return FlightMetrics(self.mission.path, self.mission.reference, disturbance_s=window)


def truth_summary(setup: Setup, vehicle: SimVehicle) -> dict[str, object]:
    """The offline ``simulate`` summary keys (from the truth while in OFFBOARD) + plant keys.

    Parameters
    ----------
    setup : Setup
        The run's setup.
    vehicle : SimVehicle
        The vehicle after the run.

    Returns
    -------
    dict
        Path-following metrics of the truth ([m], [m/s]) and the plant's counters and clock.

    Parameters
    ----------
    setup : Setup
        The run's setup.
    vehicle : SimVehicle
        The vehicle after the run.

    Returns
    -------
    dict
        Path-following metrics of the truth ([m], [m/s]) and the plant's counters and clock.
    """
    m = vehicle.metrics
    summary: dict[str, object]
    if m is not None and m.t:
        summary = m.summary()
    elif setup.mission is not None:
        probe = setup.metrics()
        probe.add(0.0, vehicle.plant.state, 0.0, np.zeros(3), False)
        summary = {k: None for k in probe.summary()}
        summary.update(converged=False, saturated_steps=0, duration_s=0.0)
    else:
        summary = {"converged": None}
    summary.update(
        plant=setup.cfg.plant,
        mission=setup.mission.name if setup.mission is not None else None,
        seed=setup.args.seed,
        ideal=setup.args.seed is None and setup.args.no_noise,
        simulated_s=vehicle.t_s,
        refusal=None,
    )
    summary.update(vehicle.plant_summary())
    return summary


def _counters_text(link: MavLink | None, vehicle: SimVehicle, stats: RunStats) -> str:
    lines = [f"{PROG}: plant time {vehicle.t_s:.3f} s in {stats.wall_s:.3f} s wall"]
    lines.append(f"{PROG}: vehicle {json.dumps(vehicle.counters.as_dict(), sort_keys=True)}")
    if vehicle.counters.last_rejection:
        lines.append(f"{PROG}: last rejection: {vehicle.counters.last_rejection}")
    if link is not None:
        lines.append(f"{PROG}: link {json.dumps(link.counters.as_dict())}")
    lines.append(f"{PROG}: clock {json.dumps(stats.as_dict())}")
    lines.append(f"{PROG}: plant {json.dumps(vehicle.plant_summary())}")
    return "\n".join(lines)


async def _serve(setup: Setup) -> int:
    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    sinks: list[TruthSink] = []
    try:
        if setup.args.truth_record is not None:
            try:
                sinks.append(CsvTruthRecord(setup.args.truth_record))
            except OSError as exc:
                raise CliError(f"{setup.args.truth_record}: cannot write truth record: "
                               f"{exc.strerror}") from None
        try:
            vehicle = SimVehicle(setup.cfg, setup.params, setup.initial_state(), tuple(sinks),
                                 setup.metrics())
        except ValueError as exc:
            raise CliError(str(exc)) from None
        stats = RunStats()
        link_ref: MavLink | None = None
        try:
            async with contextlib.AsyncExitStack() as stack:
                if setup.args.zenoh:
                    from tpf_offboard.telemetry.zenoh_io import TelemetryPublisher, ZenohConfig

                    from .truth import TruthPublisherSink

                    zc = (ZenohConfig.from_file(setup.args.zenoh_config)
                          if setup.args.zenoh_config else ZenohConfig.attached())
                    import zenoh

                    try:
                        pub = await stack.enter_async_context(TelemetryPublisher(
                            setup.args.vehicle_name, zc, role="plant", open_timeout_s=2.0))
                    except zenoh.ZError as exc:
                        raise CliError(f"--zenoh ({zc.describe()}): {exc}") from None
                    vehicle.truth_sinks = (*vehicle.truth_sinks, TruthPublisherSink(pub.publish))
                if setup.foxglove_at is not None:
                    await _serve_foxglove(setup, vehicle, stack)
                link = await stack.enter_async_context(open_link(
                    setup.args.mavlink, source_system=setup.cfg.system_id,
                    source_component=setup.cfg.component_id, signing_key=setup.signing_key))
                link_ref = link
                runner = Runner(vehicle, link, setup.clock, stop)
                stats = await runner.run()
        except OSError as exc:
            raise CliError(f"{setup.args.mavlink}: {exc.strerror or exc}") from None
        finally:
            if setup.args.summary_json is not None:
                text = json.dumps(truth_summary(setup, vehicle), indent=2, default=float)
                setup.args.summary_json.write_text(text + "\n", encoding="utf-8")
            if not setup.args.quiet and link_ref is not None:
                print(_counters_text(link_ref, vehicle, stats), file=sys.stderr)
    finally:
        for s in sinks:
            s.close()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.remove_signal_handler(sig)
    return 0


async def _serve_foxglove(setup: Setup, vehicle: SimVehicle,
                          stack: contextlib.AsyncExitStack) -> None:
    """``--foxglove``: the truth (and the mission's path) to Foxglove, never blocking the plant."""
    from tpf_offboard.companion.outputs import mission_message
    from tpf_offboard.telemetry import keys
    from tpf_offboard.telemetry.foxglove import FoxgloveServer, FoxgloveStartError

    from .truth import TruthPublisherSink

    assert setup.foxglove_at is not None
    try:
        fx = await stack.enter_async_context(FoxgloveServer(*setup.foxglove_at, name=PROG))
    except FoxgloveStartError as exc:
        raise CliError(f"--foxglove: {exc}") from None
    if setup.mission is not None:
        raw = await asyncio.to_thread(setup.args.mission.read_text, encoding="utf-8")
        fx.publish(keys.MISSION, mission_message(setup.mission, raw))
    vehicle.truth_sinks = (*vehicle.truth_sinks, TruthPublisherSink(fx.publish))
    print(f"{PROG}: Foxglove WebSocket on {fx.url}", file=sys.stderr)


def main(argv: Sequence[str] | None = None) -> int:
    """``tpf-sim``: run the plant; returns the exit status (2: a bad option or file)."""
    args = build_parser().parse_args(argv)
    try:
        setup = Setup(args)
        return asyncio.run(_serve(setup))
    except CliError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
