"""``tpf-echo KEYEXPR``: prints telemetry samples as they arrive, like a topic echo.

By default a compact view per sample, ``<key> [<schema>] name=value ...``: the plain fields on
the first line, each nested object on its own (``counters: steps=120 ...``, deeper levels
dotted), floats to 4 significant digits (the clock ``t_s`` to the millisecond), long lists
abbreviated, and lines wrapped at the terminal's width (continuation lines indented).
``--json`` prints the payload as received instead (``<key> [<schema>] <json>``).
``--fields a,b.c`` keeps only those fields (list items by index: ``load_pos_m.2``),
``--precision N`` sets the significant digits (in ``--json`` too), ``--rate HZ`` prints at most
HZ samples a second per key (on the sample's own clock ``t_s`` where it has one).
Liveliness changes print as ``<key> [alive]`` / ``<key> [gone]`` (``--alive``). With
``--latest`` the queryables' latest samples (``tpf/<v>/latest/...``) print first, for late
joiners.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import math
import shutil
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Final, TextIO

import orjson

from tpf_offboard.telemetry.zenoh_io import (
    ALL_ALIVE,
    Received,
    TelemetrySubscriber,
    add_zenoh_arguments,
    zenoh_config_from_args,
)

#: significant digits of floats in the compact view
DEFAULT_PRECISION: Final = 4
#: a list longer than this shows its first LIST_HEAD items and how many more there are
LIST_MAX_ITEMS: Final = 8
LIST_HEAD: Final = 3
#: floats of magnitude below this print without an exponent
NO_EXPONENT_BELOW: Final = 1e15
#: fields that are the sample's clock [s]: shown to the millisecond whatever the precision
CLOCK_FIELDS: Final = frozenset({"t_s"})
CLOCK_DECIMALS: Final = 3
#: width when stdout is not a terminal and COLUMNS is unset
FALLBACK_WIDTH: Final = 100
#: indentation of continuation lines
CONTINUATION: Final = "    "
#: indentation of a nested object's continuation lines
GROUP_CONTINUATION: Final = "      "
#: the narrowest width wrapped to (a continuation must hold more than its indentation)
MIN_WIDTH: Final = 20

FieldPath = tuple[str | int, ...]


class EchoUsageError(ValueError):
    """A bad option value (one line, exit status 2)."""


def parse_fields(text: str) -> tuple[FieldPath, ...]:
    """``"a,b.c,pos.0"`` -> ``(("a",), ("b", "c"), ("pos", 0))``; integer parts index lists.

    Raises
    ------
    EchoUsageError
        An empty field or an empty part of one (``"a,,b"``, ``"b..c"``), naming it.

    Parameters
    ----------
    text : str
        The ``--fields`` option: comma-separated dotted names.

    Returns
    -------
    tuple of FieldPath
        Each field's path of keys (str) and list indexes (int).
    """
    out: list[FieldPath] = []
    for item in text.split(","):
        item = item.strip()
        parts = item.split(".")
        if not item or any(not p for p in parts):
            raise EchoUsageError(f"--fields {text!r}: empty field name in {item!r}")
        out.append(tuple(int(p) if p.isdigit() else p for p in parts))
    return tuple(out)


_MISSING: Final = object()


def _lookup(data: Any, path: FieldPath) -> Any:
    for part in path:
        if isinstance(part, int) and isinstance(data, list) and part < len(data):
            data = data[part]
        elif isinstance(data, dict) and str(part) in data:
            data = data[str(part)]
        else:
            return _MISSING
    return data


def select(data: Any, fields: Sequence[FieldPath]) -> dict[str, Any]:
    """The requested fields of a decoded payload, by their dotted names (absent ones left
    out).

    Parameters
    ----------
    data : Any
        A decoded JSON payload.
    fields : sequence of FieldPath
        The fields (:func:`parse_fields`).

    Returns
    -------
    dict of str to Any
        Dotted name -> value, in the order asked.
    """
    out: dict[str, Any] = {}
    for path in fields:
        value = _lookup(data, path)
        if value is not _MISSING:
            out[".".join(str(p) for p in path)] = value
    return out


def round_floats(obj: Any, digits: int) -> Any:
    """``obj`` with every float rounded to ``digits`` significant digits (non-finite kept).

    Parameters
    ----------
    obj : Any
        A decoded JSON value (floats, lists, dicts, others kept as they are).
    digits : int
        Significant digits.

    Returns
    -------
    Any
        A copy with the floats rounded.
    """
    if isinstance(obj, float):
        return float(f"{obj:.{digits}g}") if math.isfinite(obj) else obj
    if isinstance(obj, list):
        return [round_floats(v, digits) for v in obj]
    if isinstance(obj, dict):
        return {k: round_floats(v, digits) for k, v in obj.items()}
    return obj


def format_float(x: float, digits: int) -> str:
    """``digits`` significant digits, without an exponent for magnitudes up to 1e15 (those of
    ``10**digits`` and more print as rounded integers: 12346, not 1.235e+04).

    Parameters
    ----------
    x : float
        The value.
    digits : int
        Significant digits.

    Returns
    -------
    str
        The text.
    """
    if math.isfinite(x) and 10.0**digits <= abs(x) < NO_EXPONENT_BELOW:
        return str(round(x))
    return f"{x:.{digits}g}"


def format_value(value: Any, digits: int) -> str:
    """One value, compact: floats to ``digits`` significant digits, JSON's true/false/null,
    bare strings unless they hold spaces or separators, long lists abbreviated.

    Parameters
    ----------
    value : Any
        A decoded JSON value.
    digits : int
        Significant digits of floats.

    Returns
    -------
    str
        The text.
    """
    if isinstance(value, bool):
        return "true" if value else "false"
    if value is None:
        return "null"
    if isinstance(value, float):
        return format_float(value, digits)
    if isinstance(value, int):
        return str(value)
    if isinstance(value, str):
        plain = value and not any(c in value for c in " =,[]{}\"'\n\t")
        return value if plain else orjson.dumps(value).decode()
    if isinstance(value, list):
        if len(value) > LIST_MAX_ITEMS:
            head = ",".join(format_value(v, digits) for v in value[:LIST_HEAD])
            return f"[{head},...{len(value) - LIST_HEAD} more]"
        return "[" + ",".join(format_value(v, digits) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ",".join(f"{k}={format_value(v, digits)}" for k, v in value.items()) + "}"
    return str(value)


def flatten(data: Any, prefix: str = "") -> list[tuple[str, Any]]:
    """Nested objects as ``(dotted name, leaf value)`` pairs, in order.

    Parameters
    ----------
    data : Any
        A decoded JSON value.
    prefix : str
        The dotted name of ``data`` itself ("" at the top).

    Returns
    -------
    list of (str, Any)
        The leaves; list items are named by their index.
    """
    if isinstance(data, dict) and (data or not prefix):
        out: list[tuple[str, Any]] = []
        for k, v in data.items():
            out.extend(flatten(v, f"{prefix}.{k}" if prefix else str(k)))
        return out
    return [(prefix, data)]


def wrap(head: str, pieces: Sequence[str], width: int | None,
         indent: str = CONTINUATION) -> list[str]:
    """``head`` and the pieces joined by spaces, broken into lines of at most ``width``
    characters (None: one line): breaks fall between pieces; a piece longer than a line is
    split; continuation lines are indented by ``indent``.

    Parameters
    ----------
    head : str
        The first piece (the key and schema).
    pieces : sequence of str
        The ``name=value`` pieces.
    width : int or None
        The line width [characters]; None: no limit.
    indent : str
        The continuation lines' indent.

    Returns
    -------
    list of str
        The lines.
    """
    if width is None:
        return [" ".join([head, *pieces])]
    width = max(width, MIN_WIDTH, len(indent) + MIN_WIDTH // 2)
    lines: list[str] = []
    line = head[:width]
    rest = head[width:]
    if rest:
        pieces = [rest, *pieces]
    for piece in pieces:
        if len(line) + 1 + len(piece) <= width:
            line = f"{line} {piece}"
            continue
        lines.append(line)
        room = width - len(indent)
        while len(piece) > room:
            lines.append(indent + piece[:room])
            piece = piece[room:]
        line = indent + piece
    lines.append(line)
    return lines


@dataclass
class RateLimiter:
    """At most ``rate_hz`` samples a second per key: a sample passes when at least 1/rate_hz
    [s] has gone by since the last one that passed, on the sample's clock (its ``t_s``) where
    it has one, else on the arrival clock. A clock that jumps back (a restarted plant) starts
    over."""

    rate_hz: float
    _last: dict[str, float] = field(default_factory=dict)

    def accept(self, key: str, t_s: float) -> bool:
        """Whether the sample of ``key`` at ``t_s`` passes (and, if so, note it).

        Parameters
        ----------
        key : str
            The sample's key expression.
        t_s : float
            The sample's time [s] (its ``t_s``, else the arrival time).

        Returns
        -------
        bool
            True if it passes.
        """
        last = self._last.get(key)
        if last is not None and last <= t_s < last + 1.0 / self.rate_hz:
            return False
        self._last[key] = t_s
        return True


def _piece(name: str, value: Any, digits: int) -> str:
    if name in CLOCK_FIELDS and isinstance(value, float) and math.isfinite(value):
        return f"{name}={value:.{CLOCK_DECIMALS}f}"
    return f"{name}={format_value(value, digits)}" if name else format_value(value, digits)


@dataclass(frozen=True)
class EchoFormat:
    """How samples are printed (see the module docstring)."""

    fields: tuple[FieldPath, ...] = ()
    precision: int | None = None
    as_json: bool = False
    width: int | None = FALLBACK_WIDTH

    def lines(self, r: Received) -> list[str]:
        """The lines of one received sample (none: a data sample without any of the
        requested fields).

        Parameters
        ----------
        r : Received
            The sample, liveliness change or query reply.

        Returns
        -------
        list of str
            The lines to print.
        """
        if r.kind in ("alive", "gone"):
            return [f"{r.key} [{r.kind}]"]
        tag = r.schema or "-"
        head = f"{r.key} [{tag}]"
        if r.kind == "delete":
            return [f"{head} (deleted)"]
        if self.as_json and not self.fields and self.precision is None:
            return [f"{head} {r.payload.decode('utf-8', errors='replace')}"]
        try:
            data = r.json()
        except orjson.JSONDecodeError:
            # not JSON (another publisher on the key): the bytes as they are
            text = r.payload.decode("utf-8", errors="replace")
            return wrap(head, [f"(not JSON) {text!r}"], None if self.as_json else self.width)
        if self.fields:
            data = select(data, self.fields)
            if not data:
                return []
        if self.as_json:
            if self.precision is not None:
                data = round_floats(data, self.precision)
            return [f"{head} {orjson.dumps(data).decode()}"]
        digits = DEFAULT_PRECISION if self.precision is None else self.precision
        if not isinstance(data, dict):
            return wrap(head, [format_value(data, digits)], self.width)
        # the top level's plain fields on the head line, then one group per nested object
        # (``counters: steps=2652 ...``, deeper levels dotted), each wrapped on its own
        lines = wrap(head, [_piece(k, v, digits) for k, v in data.items()
                            if not (isinstance(v, dict) and v)], self.width)
        for name, group in data.items():
            if isinstance(group, dict) and group:
                lines += wrap(f"{CONTINUATION}{name}:",
                              [_piece(k, v, digits) for k, v in flatten(group)],
                              self.width, GROUP_CONTINUATION)
        return lines


def _sample_time_s(r: Received) -> float:
    """The sample's own clock [s] (``t_s``) where it has one, else the arrival time."""
    with contextlib.suppress(orjson.JSONDecodeError):
        t = r.json().get("t_s") if r.payload[:1] == b"{" else None
        if isinstance(t, int | float) and not isinstance(t, bool) and math.isfinite(t):
            return float(t)
    return time.monotonic()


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


def terminal_width(requested: int | None) -> int | None:
    """``--width``: N columns, 0 = no limit; unset: the terminal's (COLUMNS, else the tty,
    else FALLBACK_WIDTH).

    Parameters
    ----------
    requested : int or None
        The ``--width`` option.

    Returns
    -------
    int or None
        The width [columns]; None: no limit.
    """
    if requested is not None:
        return requested or None
    return shutil.get_terminal_size((FALLBACK_WIDTH, 24)).columns


def format_from_args(args: argparse.Namespace) -> EchoFormat:
    """The :class:`EchoFormat` of the command line (raises :class:`EchoUsageError`).

    Parameters
    ----------
    args : argparse.Namespace
        The parsed options of :func:`build_parser`.

    Returns
    -------
    EchoFormat
        The format.
    """
    fields = parse_fields(args.fields) if args.fields is not None else ()
    if args.precision is not None and not 1 <= args.precision <= 17:
        raise EchoUsageError(f"--precision {args.precision}: expected 1..17 significant digits")
    if args.rate is not None and not (math.isfinite(args.rate) and args.rate > 0):
        raise EchoUsageError(f"--rate {args.rate:g}: expected a positive number of Hz")
    if args.width is not None and args.width < 0:
        raise EchoUsageError(f"--width {args.width}: expected 0 (no limit) or more columns")
    return EchoFormat(fields, args.precision, args.json, terminal_width(args.width))


async def echo(args: argparse.Namespace, out: TextIO) -> int:
    """Print the samples of ``args.keyexpr`` (after the latest values if asked) until the count.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed options of :func:`build_parser`.
    out : TextIO
        Where the lines go (stdout).

    Returns
    -------
    int
        The exit status, 0.
    """
    fmt = format_from_args(args)
    limiter = RateLimiter(args.rate) if args.rate is not None else None
    config = zenoh_config_from_args(args, "viewer")
    print(f"# {config.describe()}; subscribed to {args.keyexpr}", file=sys.stderr, flush=True)
    liveliness = ALL_ALIVE if args.alive else None

    def show(r: Received) -> bool:
        """Print one sample; True if it was a data sample that printed."""
        if (limiter is not None and r.kind == "put"
                and not limiter.accept(r.key, _sample_time_s(r))):
            return False
        lines = fmt.lines(r)
        if lines:
            print("\n".join(lines), file=out, flush=True)
        return bool(lines) and r.kind in ("put", "delete")

    async with TelemetrySubscriber(config, [args.keyexpr], liveliness=liveliness) as sub:
        n = 0
        if args.latest and (sel := _latest_selector(args.keyexpr)) is not None:
            for r in await sub.query(sel, timeout_s=args.query_timeout):
                show(r)
        while args.count is None or n < args.count:
            n += show(await sub.recv())
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The command line of ``tpf-echo``.

    Returns
    -------
    argparse.ArgumentParser
        The parser.
    """
    p = argparse.ArgumentParser(prog="tpf-echo", description=__doc__.splitlines()[0])
    p.add_argument("keyexpr", metavar="KEYEXPR", nargs="?", default="tpf/**",
                   help="key expression, e.g. 'tpf/*/telemetry/status' (default tpf/**)")
    p.add_argument("--count", "-n", type=int, default=None,
                   help="exit after N data samples printed")
    p.add_argument("--fields", "-f", metavar="A,B.C",
                   help="only these fields (dotted for nested ones, integers index lists)")
    p.add_argument("--precision", "-p", type=int, default=None, metavar="N",
                   help=f"significant digits of floats (default {DEFAULT_PRECISION}; "
                   "--json: as received unless given)")
    p.add_argument("--rate", "-r", type=float, default=None, metavar="HZ",
                   help="at most HZ samples a second per key (on the samples' t_s)")
    p.add_argument("--json", action="store_true",
                   help="the payload as JSON on one line, however long")
    p.add_argument("--width", type=int, default=None, metavar="COLUMNS",
                   help="wrap at COLUMNS (default: the terminal's; 0: no limit)")
    p.add_argument("--latest", action="store_true",
                   help="first print the queryables' latest samples (status, mission, ...)")
    p.add_argument("--alive", action="store_true", help="also print liveliness changes")
    p.add_argument("--query-timeout", type=float, default=2.0, help="seconds, for --latest")
    add_zenoh_arguments(p)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """``tpf-echo``: print Zenoh telemetry; returns the exit status (2: a bad option)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        format_from_args(args)
    except EchoUsageError as exc:
        parser.error(str(exc))  # one line, exit status 2
    with contextlib.suppress(KeyboardInterrupt, BrokenPipeError):
        return asyncio.run(echo(args, sys.stdout))
    return 0


if __name__ == "__main__":
    sys.exit(main())
