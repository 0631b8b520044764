"""``tpf-offboard --connect URL --mission FILE``: open the link, fly, write the summary."""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import sys
from pathlib import Path
from typing import Any

from tpf_offboard.companion.phases import EXIT_LINK, EXIT_USAGE
from tpf_offboard.companion.runner import Companion, CompanionOptions
from tpf_offboard.companion.vehicle import COMPANION_COMPONENT, VehicleLink
from tpf_offboard.mavlink.transport import LinkError, open_link, parse_url
from tpf_offboard.mission import MissionError, load_mission


def add_fly_arguments(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--connect", required=True, metavar="URL",
                    help="MAVLink connection: udpin:HOST:PORT (or udp:, listen; replies go to "
                    "the vehicle heard), udpout:HOST:PORT, tcp:HOST:PORT, tcpin:HOST:PORT")
    ap.add_argument("--mission", required=True, metavar="FILE", help="mission YAML")
    ap.add_argument("--mode", choices=("rates", "torque"), default="rates",
                    help="setpoints: rates = SET_ATTITUDE_TARGET body rates + thrust (PX4), "
                    "torque = SET_ACTUATOR_CONTROL_TARGET torques + thrust (this project's "
                    "plant; PX4 >= 1.14 does not accept it)")
    ap.add_argument("--system", type=int, default=1, help="vehicle system id (default 1)")
    ap.add_argument("--payload-system", type=int, default=2,
                    help="system id of the payload's motion-capture sender (default 2)")
    ap.add_argument("--source-system", type=int, default=245,
                    help="this companion's own MAVLink system id (default 245)")
    ap.add_argument("--lockstep", action="store_true",
                    help="step on the SITL plant's lockstep markers (TIMESYNC) instead of a "
                    "wall-clock timer")
    ap.add_argument("--summary-json", metavar="FILE", help="write the flight summary as JSON")
    ap.add_argument("--log", metavar="FILE", help="flight log (MCAP)")
    ap.add_argument("--quiet", action="store_true", help="no live status line")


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
    try:
        parse_url(args.connect)
    except LinkError as exc:
        print(f"tpf-offboard: error: {exc}", file=sys.stderr)
        return EXIT_USAGE, None
    opts = CompanionOptions(mode=args.mode, lockstep=args.lockstep, target_system=args.system,
                            payload_system=args.payload_system, status_line=not args.quiet)
    try:
        async with open_link(args.connect, source_system=args.source_system,
                             source_component=COMPANION_COMPONENT) as link:
            vehicle = VehicleLink(link, args.system, 1, args.payload_system)
            companion = Companion(mission, vehicle, opts)
            status = await companion.run()
    except OSError as exc:
        print(f"tpf-offboard: error: cannot open {args.connect}: {exc.strerror or exc}",
              file=sys.stderr)
        return EXIT_LINK, None
    return status, _jsonable(companion.summary())


def _print_summary(s: dict[str, Any]) -> None:
    print(f"flight summary (from the estimate): mission {s['mission']}, {s['mode']} mode, "
          f"ended in phase {s['phase']}" + (f", failsafe: {s['failsafe']}" if s["failsafe"]
                                            else ""))
    if s.get("converged_after_s") is not None:
        print(f"  converged after {s['converged_after_s']:.2f} s of path following; cross-track "
              f"RMS {s['cross_track_rms_m'] * 100:.2f} cm, max {s['cross_track_max_m'] * 100:.2f}"
              f" cm; speed error RMS {s['speed_error_rms_mps']}")
    print(json.dumps(s, indent=2))


def fly_main(args: argparse.Namespace) -> int:
    status, summary = asyncio.run(_fly(args))
    if summary is not None:
        _print_summary(summary)
        if args.summary_json:
            Path(args.summary_json).write_text(json.dumps(summary, indent=2) + "\n")
    return status
