"""``tpf-offboard --connect URL --mission FILE``: open the link, fly, write the summary."""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import dataclasses
import json
import math
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from tpf_offboard.companion.outputs import FlightOutputs, Sink, mission_message
from tpf_offboard.companion.phases import EXIT_LINK, EXIT_USAGE
from tpf_offboard.companion.runner import LOCKSTEP_LINK_TIMEOUT_S, Companion, CompanionOptions
from tpf_offboard.companion.vehicle import (
    COMPANION_COMPONENT,
    LOCKSTEP_COMMAND_TIMEOUT_S,
    VehicleLink,
)
from tpf_offboard.mavlink.transport import (
    LinkError,
    SigningKeyError,
    format_address,
    load_signing_key,
    open_link,
    parse_url,
)
from tpf_offboard.mission.schema import MissionError, load_mission
from tpf_offboard.telemetry import keys
from tpf_offboard.telemetry.flightlog import FlightLogWriter, LogStopped
from tpf_offboard.telemetry.foxglove import FoxgloveServer, FoxgloveStartError, parse_address
from tpf_offboard.telemetry.schemas import TruthMsg
from tpf_offboard.telemetry.zenoh_io import TelemetryPublisher, TelemetrySubscriber, ZenohConfig


def add_fly_arguments(ap: argparse.ArgumentParser) -> None:
    """Add the options of ``tpf-offboard fly`` (link, mission, setpoint mode, outputs) to ``ap``.

    Parameters
    ----------
    ap : argparse.ArgumentParser
        The ``fly`` subcommand's parser; it is changed in place.
    """
    ap.add_argument("--connect", required=True, metavar="URL",
                    help="MAVLink connection: udpin:HOST:PORT (or udp:, listen; replies go to "
                    "the vehicle heard), udpout:HOST:PORT, tcp:HOST:PORT, tcpin:HOST:PORT, or a "
                    "serial device: /dev/ttyACM0:921600, serial:PORT:BAUD, or a path with --baud")
    ap.add_argument("--baud", type=int, default=57600, help="serial baud rate (default 57600)")
    ap.add_argument("--mission", required=True, metavar="FILE", help="mission YAML")
    ap.add_argument("--mode", choices=("rates", "torque"), default="rates",
                    help="setpoints: rates = SET_ATTITUDE_TARGET body rates + thrust (PX4), "
                    "torque = SET_ACTUATOR_CONTROL_TARGET torques + thrust (this project's "
                    "plant; PX4 >= 1.14 does not accept it)")
    ap.add_argument("--controller", choices=("transverse", "geometric"),
                    help="path-following law (default: the mission's controller, transverse)")
    ap.add_argument("--system", type=int, default=1, help="vehicle system id (default 1)")
    ap.add_argument("--payload-system", type=int, default=2,
                    help="system id of the payload's motion-capture sender (default 2)")
    ap.add_argument("--source-system", type=int, default=245,
                    help="this companion's own MAVLink system id (default 245)")
    ap.add_argument("--signing-key", metavar="FILE",
                    help="MAVLink 2 signing: a 32-byte key (raw, or 64 hex digits); sign every "
                    "message sent, reject received ones without a good signature (except "
                    "HEARTBEAT and RADIO_STATUS, as PX4)")
    ap.add_argument("--allow-any-source", action="store_true",
                    help="accept the vehicle's and the payload's messages from any address "
                    "(default: each system is pinned to the address it is first heard from; "
                    "its messages from others are dropped and counted as conflicting_source). "
                    "For routed setups where several addresses carry the same system: two "
                    "routers or a radio and Wi-Fi in parallel, a vehicle behind a NAT that "
                    "changes ports. On a signed link a signed message moves the pin anyway")
    ap.add_argument("--lockstep", action="store_true",
                    help="step on the SITL plant's lockstep markers (TIMESYNC) instead of a "
                    "wall-clock timer")
    ap.add_argument("--estimate-timeout", type=float, metavar="S",
                    default=CompanionOptions.estimate_timeout_s,
                    help="wall-clock seconds, once the vehicle is heard, to wait for a converged "
                    "estimate before giving up (exit 5; nothing armed); default %(default)g")
    ap.add_argument("--link-timeout", type=float, metavar="S",
                    help="wall-clock seconds without a message from the vehicle before the link "
                    f"counts as lost (exit 5); default {CompanionOptions.link_timeout_s:g}, "
                    f"{LOCKSTEP_LINK_TIMEOUT_S:g} with --lockstep (the plant waits for the "
                    "companion there: a stalled machine is not a lost link)")
    ap.add_argument("--duration", type=float, metavar="S",
                    help="seconds of path following (default: the mission's duration_s)")
    ap.add_argument("--summary-json", metavar="FILE", help="write the flight summary as JSON")
    ap.add_argument("--log", metavar="FILE",
                    help="flight log (MCAP; default logs/<mission>-<UTC time>.mcap); written as "
                    "the flight goes, flushed twice a second")
    ap.add_argument("--no-log", action="store_true", help="no flight log")
    ap.add_argument("--quiet", action="store_true", help="no live status line")
    z = ap.add_argument_group("telemetry fan-out (Zenoh)")
    z.add_argument("--vehicle", default="v1", metavar="NAME",
                   help="vehicle name in the key expressions tpf/<NAME>/... (default v1)")
    z.add_argument("--no-zenoh", action="store_true", help="do not publish telemetry")
    z.add_argument("--zenoh-config", metavar="FILE", type=Path,
                   help="Zenoh JSON5 configuration (routers, clients, TLS, access control); "
                   "default: a peer listening on tcp/127.0.0.1:7447, scouting off")
    z.add_argument("--zenoh-connect", metavar="ENDPOINT", action="append", default=[],
                   help="also connect to this Zenoh endpoint (repeatable)")
    z.add_argument("--zenoh-listen", metavar="ENDPOINT", action="append", default=[],
                   help="listen on this Zenoh endpoint instead of the default (repeatable)")
    ap.add_argument("--foxglove", metavar="[HOST:]PORT",
                    help="serve the telemetry live to Foxglove (WebSocket; 3D scene, poses, "
                    "every channel), e.g. 8765 or 127.0.0.1:8765; port 0 picks a free one")


def _jsonable(v: Any) -> Any:
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_jsonable(x) for x in v]
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if hasattr(v, "item") and callable(v.item):
        return v.item()
    return v


async def _fly(args: argparse.Namespace) -> tuple[int, dict[str, Any] | None]:
    try:
        mission = load_mission(args.mission)
    except MissionError as exc:
        print(f"tpf-offboard: error: {exc}", file=sys.stderr)
        return EXIT_USAGE, None
    for option, seconds in (("--duration", args.duration),
                            ("--estimate-timeout", args.estimate_timeout),
                            ("--link-timeout", args.link_timeout)):
        if seconds is not None and not (math.isfinite(seconds) and seconds > 0):
            print(f"tpf-offboard: error: {option} must be a positive number of seconds, not "
                  f"{seconds}", file=sys.stderr)
            return EXIT_USAGE, None
    if args.duration is not None:
        mission = dataclasses.replace(mission, duration_s=args.duration)
    try:
        parse_url(args.connect, args.baud)
        signing_key = load_signing_key(args.signing_key) if args.signing_key else None
    except (LinkError, SigningKeyError) as exc:
        print(f"tpf-offboard: error: {exc}", file=sys.stderr)
        return EXIT_USAGE, None
    opts = CompanionOptions(mode=args.mode, lockstep=args.lockstep, target_system=args.system,
                            payload_system=args.payload_system, status_line=not args.quiet,
                            controller=args.controller,
                            estimate_timeout_s=args.estimate_timeout,
                            link_timeout_s=args.link_timeout if args.link_timeout is not None
                            else LOCKSTEP_LINK_TIMEOUT_S if args.lockstep
                            else CompanionOptions.link_timeout_s)
    try:
        keys.check_vehicle(args.vehicle)
    except ValueError as exc:
        print(f"tpf-offboard: error: --vehicle: {exc}", file=sys.stderr)
        return EXIT_USAGE, None
    try:
        foxglove_at = parse_address(args.foxglove) if args.foxglove is not None else None
    except ValueError as exc:
        print(f"tpf-offboard: error: --foxglove: {exc}", file=sys.stderr)
        return EXIT_USAGE, None
    raw_yaml = await asyncio.to_thread(Path(args.mission).read_text, encoding="utf-8")
    try:
        async with contextlib.AsyncExitStack() as stack:
            watch: _LogWatch | None = None
            sinks: list[Sink] = []
            drop_sources: list[object] = []
            log_path = None if args.no_log else Path(args.log) if args.log else Path(
                "logs") / f"{mission.name}-{time.strftime('%Y%m%d-%H%M%S', time.gmtime())}.mcap"
            if log_path is not None:
                try:
                    await asyncio.to_thread(log_path.parent.mkdir, parents=True, exist_ok=True)
                    log = await stack.enter_async_context(FlightLogWriter(
                        log_path, vehicle=args.vehicle, metadata={"mission": mission.name,
                                                                  "mode": args.mode}))
                except OSError as exc:
                    print(f"tpf-offboard: error: flight log {log_path}: cannot write: "
                          f"{exc.strerror or exc} (--no-log flies without one)", file=sys.stderr)
                    return EXIT_USAGE, None
                watch = _LogWatch(log, asyncio.get_running_loop())
                sinks.append(log.write)
                print(f"tpf-offboard: flight log {log_path}", file=sys.stderr)
            truth_sinks: list[Sink] = [log.write] if log_path is not None else []
            if foxglove_at is not None:
                fx = await stack.enter_async_context(FoxgloveServer(*foxglove_at,
                                                                    name="tpf-offboard"))
                sinks.append(fx.publish)
                truth_sinks.append(fx.publish)
                drop_sources.append(fx)
                print(f"tpf-offboard: Foxglove WebSocket on {fx.url}", file=sys.stderr)
            if not args.no_zenoh:
                zc = (ZenohConfig.from_file(args.zenoh_config) if args.zenoh_config
                      else ZenohConfig.hub())
                zc = zc.with_endpoints(connect=args.zenoh_connect, listen=args.zenoh_listen)
                pub = await stack.enter_async_context(TelemetryPublisher(args.vehicle, zc))
                sinks.append(pub.publish)
                drop_sources.append(pub)
                print(f"tpf-offboard: telemetry on tpf/{args.vehicle}/** ({zc.describe()})",
                      file=sys.stderr)
                if truth_sinks:
                    # in SITL the plant publishes its truth: keep it in the log beside the rest
                    # (and show it in Foxglove)
                    sub = await stack.enter_async_context(TelemetrySubscriber(
                        ZenohConfig.viewer(connect=tuple(zc.listen) or ("tcp/127.0.0.1:7447",)),
                        key_exprs=(keys.key(args.vehicle, keys.TRUTH),), liveliness=None))
                    stack.push_async_callback(_cancel, asyncio.get_running_loop().create_task(
                        _record_truth(sub, truth_sinks)))
            outputs = FlightOutputs(args.vehicle, sinks, drop_sources)
            outputs.emit(keys.MISSION, mission_message(mission, raw_yaml))
            link = await stack.enter_async_context(open_link(
                args.connect, source_system=args.source_system,
                source_component=COMPANION_COMPONENT, baud=args.baud,
                signing_key=signing_key))
            link.peer_system = args.system
            link.queue_messages = False  # the vehicle link reads through callbacks
            vehicle = VehicleLink(link, args.system, 1, args.payload_system)
            if args.lockstep:
                vehicle.command_timeout_s = LOCKSTEP_COMMAND_TIMEOUT_S
            if not args.allow_any_source:
                vehicle.pin_sources()
            companion = Companion(mission, vehicle, opts, on_event=outputs.on_event,
                                  on_step=outputs.on_step)
            vehicle.on_notice.append(companion.event)
            if watch is not None:
                watch.notice = companion.event
            status = await companion.run()
            companion.leave_lockstep()
            summary = _jsonable(companion.summary())
            summary["log"] = str(log_path) if log_path is not None else None
            summary["sources"] = {
                "pinned": ({str(k): format_address(v) for k, v in link.pins.pins.items()}
                           if link.pins is not None else None),
                "conflicting_source": link.counters.conflicting_source,
                "conflicting_by_message": dict(link.conflicts),
                "other_system": vehicle.stats.other_system,
            }
        if watch is not None:
            # after the log is closed: its last flush may have been the one that failed
            summary["log_stopped"] = watch.summary()
    except OSError as exc:
        print(f"tpf-offboard: error: cannot open {args.connect}: {exc.strerror or exc}",
              file=sys.stderr)
        return EXIT_LINK, None
    except FoxgloveStartError as exc:
        print(f"tpf-offboard: error: --foxglove: {exc}", file=sys.stderr)
        return EXIT_USAGE, None
    return status, summary


class _LogWatch:
    """Says once that the flight log stopped (a full disk): from the log's flusher thread into
    the event loop, as a companion event once there is one (it reaches the Zenoh telemetry; the
    MCAP log has stopped), else on stderr; and after the flight if the last flush failed."""

    def __init__(self, log: FlightLogWriter, loop: asyncio.AbstractEventLoop) -> None:
        self.log = log
        self.loop = loop
        self.notice: Callable[[str, str], None] | None = None
        self.reported = False
        log.on_error = self._from_thread

    def _from_thread(self, stopped: LogStopped) -> None:
        with contextlib.suppress(RuntimeError):  # the loop is closed: summary() says it
            self.loop.call_soon_threadsafe(self._report)

    def _report(self) -> None:
        st = self.log.stopped
        if self.reported or st is None:
            return
        self.reported = True
        if self.notice is not None:
            self.notice("warning", st.describe())
        else:
            print(f"tpf-offboard: warning: {st.describe()}", file=sys.stderr, flush=True)

    def summary(self) -> dict[str, Any] | None:
        self.notice = None  # the flight is over: its event sinks are closed
        self._report()
        st = self.log.stopped
        if st is None:
            return None
        return {"error": st.error, "messages_kept": st.messages_kept, "last_t_s": st.last_t_s,
                "messages_dropped": self.log.dropped}


async def _record_truth(sub: TelemetrySubscriber, sinks: list[Sink]) -> None:
    async for r in sub:
        if r.kind == "put" and r.schema == TruthMsg.SCHEMA:
            msg = TruthMsg.from_json(r.payload)
            for sink in sinks:
                sink(keys.TRUTH, msg)


async def _cancel(task: asyncio.Task[None]) -> None:
    task.cancel()
    with contextlib.suppress(asyncio.CancelledError):
        await task


def _print_summary(s: dict[str, Any], json_file: str | None) -> None:
    print(f"flight summary (from the estimate): mission {s['mission']}, {s['mode']} mode, "
          f"ended in phase {s['phase']}" + (f", failsafe: {s['failsafe']}" if s["failsafe"]
                                            else ""))
    if s.get("converged_after_s") is not None:
        print(f"  converged after {s['converged_after_s']:.2f} s of path following; cross-track "
              f"RMS {s['cross_track_rms_m'] * 100:.2f} cm, max {s['cross_track_max_m'] * 100:.2f}"
              f" cm; speed error RMS {s['speed_error_rms_mps']:.3f} m/s")
    elif s.get("cross_track_final_m") is not None:
        print(f"  not converged: payload {s['cross_track_final_m']:.3f} m from the path at the end")
    loop = s.get("loop", {})
    if loop.get("compute_p50_ms") is not None:
        print(f"  control step p50 {loop['compute_p50_ms']:.2f} ms, p99 "
              f"{loop['compute_p99_ms']:.2f} ms; {s['steps']} steps")
    if json_file:
        print(f"  all figures: {json_file}")
    else:
        print(json.dumps(s, indent=2))


def fly_main(args: argparse.Namespace) -> int:
    """Run ``tpf-offboard fly``: fly the mission, print (and write) the flight summary.

    Parameters
    ----------
    args : argparse.Namespace
        The options of :func:`add_fly_arguments`.

    Returns
    -------
    int
        The companion's exit status (0 when the mission completed; the runner's ``EXIT_*``
        codes otherwise).
    """
    status, summary = asyncio.run(_fly(args))
    if summary is not None:
        _print_summary(summary, args.summary_json)
        if summary.get("log"):
            print(f"flight log: {summary['log']}  (figures: tpf-offboard plot {summary['log']})")
        if args.summary_json:
            Path(args.summary_json).write_text(json.dumps(summary, indent=2) + "\n")
    return status
