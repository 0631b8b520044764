"""``tpf-echo KEYEXPR``: prints telemetry samples as they arrive, like a topic echo.

One line per sample: ``<key> [<schema>] <json>``; liveliness changes print as
``<key> [alive]`` / ``<key> [gone]``. With ``--latest`` the queryables' latest samples
(``tpf/<v>/latest/...``) print first, for late joiners.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import sys
from collections.abc import Sequence
from typing import TextIO

from tpf_offboard.telemetry.zenoh_io import (
    ALL_ALIVE,
    Received,
    TelemetrySubscriber,
    add_zenoh_arguments,
    zenoh_config_from_args,
)


def format_sample(r: Received) -> str:
    """``key [schema] payload`` (payload as received: compact JSON)."""
    if r.kind in ("alive", "gone"):
        return f"{r.key} [{r.kind}]"
    tag = r.schema or "-"
    if r.kind == "delete":
        return f"{r.key} [{tag}] (deleted)"
    return f"{r.key} [{tag}] {r.payload.decode('utf-8', errors='replace')}"


def _latest_selector(key_expr: str) -> str | None:
    """The queryables' selector for KEYEXPR: ``tpf/<v>/<rest>`` -> ``tpf/<v>/latest/<rest>``
    (``None`` outside ``tpf/``)."""
    parts = key_expr.split("/")
    if len(parts) < 2 or parts[0] != "tpf":
        return None
    if parts[1] == "**":
        return "tpf/*/latest/**"
    rest = "/".join(parts[2:]) or "**"
    return f"tpf/{parts[1]}/latest/{rest}"


async def echo(args: argparse.Namespace, out: TextIO) -> int:
    config = zenoh_config_from_args(args, "viewer")
    print(f"# {config.describe()}; subscribed to {args.keyexpr}", file=sys.stderr, flush=True)
    liveliness = ALL_ALIVE if args.alive else None
    async with TelemetrySubscriber(config, [args.keyexpr], liveliness=liveliness) as sub:
        n = 0
        if args.latest and (sel := _latest_selector(args.keyexpr)) is not None:
            for r in await sub.query(sel, timeout_s=args.query_timeout):
                print(format_sample(r), file=out, flush=True)
        while args.count is None or n < args.count:
            r = await sub.recv()
            print(format_sample(r), file=out, flush=True)
            if r.kind in ("put", "delete"):
                n += 1
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="tpf-echo", description=__doc__.splitlines()[0])
    p.add_argument("keyexpr", metavar="KEYEXPR", nargs="?", default="tpf/**",
                   help="key expression, e.g. 'tpf/*/telemetry/status' (default tpf/**)")
    p.add_argument("--count", "-n", type=int, default=None,
                   help="exit after N data samples")
    p.add_argument("--latest", action="store_true",
                   help="first print the queryables' latest samples (status, mission, ...)")
    p.add_argument("--alive", action="store_true", help="also print liveliness changes")
    p.add_argument("--query-timeout", type=float, default=2.0, help="seconds, for --latest")
    add_zenoh_arguments(p)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    with contextlib.suppress(KeyboardInterrupt, BrokenPipeError):
        return asyncio.run(echo(args, sys.stdout))
    return 0


if __name__ == "__main__":
    sys.exit(main())
