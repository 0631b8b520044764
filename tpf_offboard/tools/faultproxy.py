"""A UDP fault proxy for MAVLink links: random loss, added latency with jitter, reordering,
duplication and blackouts, between a vehicle (or the SITL plant) and the companion.

::

    vehicle --udpout--> [ --listen HOST:PORT  proxy  ephemeral port ] --> --forward HOST:PORT
                        (replies go back to the vehicle's address heard last)

    python -m tpf_offboard.tools.faultproxy --listen 127.0.0.1:14550 --forward 127.0.0.1:14540 \\
        --loss 0.2 --latency-ms 50 --jitter-ms 10 --blackout 20:3:up --stats-json stats.json

Directions: ``up`` is vehicle -> companion (telemetry, lockstep markers, ACKs), ``down`` is
companion -> vehicle (setpoints, commands). ``--faults-on`` chooses the direction(s) of the random
faults; each ``--blackout`` names its own.

Time: blackouts start at a time ``T`` [s] on the ``--clock``: ``plant`` (default) is the vehicle
clock read from the TIMESYNC messages passing upstream (lockstep markers, ``tc1 = 0`` and the
time in ``ts1``; in real time the vehicle's answers to the companion's requests, the time in
``tc1``; read even from packets the proxy then drops), so that a blackout lands at the same point
of a flight however fast it runs or starts; ``wall`` is seconds since the first datagram. In real
time the plant clock advances in the answers' steps (50 ms at the companion's 20 Hz). A blackout's
length is on the same clock. Random faults start at ``--faults-from`` [s, same clock].

Every datagram is counted (``stats``); on SIGTERM/SIGINT the figures go to ``--stats-json`` and
one line to stderr. Faults act on whole datagrams (a plant may batch a period's frames into one);
the proxy never alters bytes.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import signal
import struct
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

Direction = Literal["up", "down"]
_DIRS: dict[str, tuple[Direction, ...]] = {"up": ("up",), "down": ("down",),
                                           "both": ("up", "down")}
_TIMESYNC_ID = 111
_MAGIC_V2 = 0xFD


class ProxyError(ValueError):
    """A bad proxy option; the message names it."""


@dataclass(frozen=True)
class Blackout:
    """Nothing passes in ``directions`` for ``duration_s`` from ``start_s`` (proxy clock)."""

    start_s: float
    duration_s: float
    directions: tuple[Direction, ...] = ("up", "down")

    @classmethod
    def parse(cls, text: str) -> Blackout:
        """``T:DUR[:up|down|both]`` [s].

        Parameters
        ----------
        text : str
            The ``--blackout`` option: start and duration [s] on the proxy's clock, and the
            directions (default both).

        Returns
        -------
        Blackout
            The blackout.

        Raises
        ------
        ProxyError
            A malformed option, with one line naming it.
        """
        parts = text.split(":")
        if len(parts) not in (2, 3):
            raise ProxyError(f"--blackout {text!r}: expected T:DUR[:up|down|both]")
        try:
            t, d = float(parts[0]), float(parts[1])
        except ValueError:
            raise ProxyError(f"--blackout {text!r}: T and DUR must be numbers of seconds") from None
        if not (math.isfinite(t) and math.isfinite(d) and t >= 0 and d > 0):
            raise ProxyError(f"--blackout {text!r}: need T >= 0 and DUR > 0 seconds")
        dirs = _DIRS.get(parts[2] if len(parts) == 3 else "both")
        if dirs is None:
            raise ProxyError(f"--blackout {text!r}: direction must be up, down or both")
        return cls(t, d, dirs)

    def active(self, now_s: float, direction: Direction) -> bool:
        """Whether the blackout drops a datagram of ``direction`` at ``now_s``.

        Parameters
        ----------
        now_s : float
            The proxy's clock [s]: plant time (the vehicle's TIMESYNC) or, with
            ``--clock wall``, wall time since the first datagram.
        direction : {"up", "down"}
            ``up``: vehicle -> companion; ``down``: companion -> vehicle.

        Returns
        -------
        bool
            True inside the window for that direction.
        """
        return direction in self.directions and self.start_s <= now_s < self.start_s + \
            self.duration_s


@dataclass(frozen=True)
class FaultConfig:
    """Random faults (probabilities per datagram, times [s])."""

    loss: float = 0.0
    latency_s: float = 0.0
    jitter_s: float = 0.0
    reorder: float = 0.0
    #: how long a reordered datagram is held back [s] (it then goes after later ones)
    reorder_delay_s: float = 0.02
    duplicate: float = 0.0
    directions: tuple[Direction, ...] = ("up", "down")
    faults_from_s: float = 0.0
    blackouts: tuple[Blackout, ...] = ()
    clock: Literal["plant", "wall"] = "plant"
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("loss", "reorder", "duplicate"):
            v = getattr(self, name)
            if not (0.0 <= v <= 1.0):
                raise ProxyError(f"--{name} {v}: a probability in [0, 1]")
        for name in ("latency_s", "jitter_s", "reorder_delay_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0.0 <= v <= 10.0):
                raise ProxyError(f"{name} {v}: seconds in [0, 10]")
        if self.jitter_s > self.latency_s:
            raise ProxyError(f"jitter {self.jitter_s * 1e3:g} ms exceeds latency "
                             f"{self.latency_s * 1e3:g} ms (delays cannot be negative)")


@dataclass
class DirectionStats:
    """Datagram counts of one direction: received, forwarded, and each fault applied."""

    received: int = 0
    forwarded: int = 0
    lost: int = 0
    blacked_out: int = 0
    duplicated: int = 0
    reordered: int = 0
    delayed: int = 0
    send_errors: int = 0


@dataclass
class ProxyStats:
    """The proxy's counters per direction (up: vehicle -> companion), plant time, blackouts."""

    up: DirectionStats = field(default_factory=DirectionStats)
    down: DirectionStats = field(default_factory=DirectionStats)
    #: newest plant time seen in a TIMESYNC from the vehicle [s]
    plant_time_s: float | None = None
    #: proxy clock at the first and last datagram dropped by each blackout [s]
    blackout_windows: list[list[float]] = field(default_factory=list)

    def as_dict(self) -> dict[str, object]:
        """The counters as plain values (the summary JSON)."""
        return {"up": dict(self.up.__dict__), "down": dict(self.down.__dict__),
                "plant_time_s": self.plant_time_s, "blackout_windows": self.blackout_windows}


def plant_time_of(datagram: bytes) -> float | None:
    """Plant time [s] of the last TIMESYNC among the MAVLink 2 frames of a datagram from the
    vehicle (a plant may batch a period's messages into one), else None: a lockstep marker
    (``tc1 = 0``, the time in ``ts1``) or the vehicle's answer to a client's request (its time
    in ``tc1``; in real time the companion asks 20 times a second). Reads headers and payloads
    only (no CRC check: the proxy never alters bytes).

    Parameters
    ----------
    datagram : bytes
        One UDP datagram from the vehicle.

    Returns
    -------
    float or None
        Plant time [s], or None without a TIMESYNC.
    """
    found: float | None = None
    i = 0
    while i + 12 <= len(datagram):
        if datagram[i] == 0xFE:  # MAVLink 1: no TIMESYNC marker of ours, skip the frame
            i += 8 + datagram[i + 1]
            continue
        if datagram[i] != _MAGIC_V2:
            break
        n = datagram[i + 1]
        signed = datagram[i + 2] & 0x01
        msgid = datagram[i + 7] | datagram[i + 8] << 8 | datagram[i + 9] << 16
        if msgid == _TIMESYNC_ID:
            # MAVLink 2 trims trailing zeros of a payload
            payload = bytes(datagram[i + 10:i + 10 + n]).ljust(16, b"\0")
            tc1, ts1 = struct.unpack_from("<qq", payload)
            found = (ts1 if tc1 == 0 else tc1) * 1e-9
        i += 12 + n + (13 if signed else 0)
    return found


class FaultProxy:
    """The proxy; :meth:`start` binds, :meth:`close` stops. Runs in the caller's event loop.

    Parameters
    ----------
    listen : tuple of (str, int)
        Where the vehicle sends (its ``udpout`` target), host and port.
    forward : tuple of (str, int)
        The companion's ``udpin`` address.
    faults : FaultConfig
        The faults to apply (probabilities per datagram, times [s], directions, seed).
    """

    def __init__(self, listen: tuple[str, int], forward: tuple[str, int],
                 faults: FaultConfig) -> None:
        self.listen = listen
        self.forward = forward
        self.faults = faults
        self.stats = ProxyStats()
        self._rng = np.random.default_rng(faults.seed)
        self._vehicle_addr: tuple[str, int] | None = None
        self._down_tr: asyncio.DatagramTransport | None = None  # faces the vehicle
        self._up_tr: asyncio.DatagramTransport | None = None  # faces the companion
        #: delayed datagrams, each a timer of the event loop (its own heap): no task or wake-up
        #: per datagram, which at several hundred datagrams a second made the proxy itself the
        #: bottleneck on a loaded machine (hundreds of ms added beyond --latency-ms)
        self._closed = False
        self._t0_wall: float | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._black_seen: dict[int, list[float]] = {}

    async def start(self) -> None:
        """Bind both sockets (vehicle side and companion side) in the running loop."""
        loop = asyncio.get_running_loop()
        self._loop = loop
        vt, _ = await loop.create_datagram_endpoint(lambda: _Side(self, "up"),
                                                    local_addr=self.listen)
        ct, _ = await loop.create_datagram_endpoint(lambda: _Side(self, "down"),
                                                    remote_addr=self.forward)
        self._down_tr, self._up_tr = vt, ct

    async def close(self) -> None:
        """Close both sockets; datagrams still held back are dropped."""
        self._closed = True  # datagrams still delayed are dropped
        for tr in (self._down_tr, self._up_tr):
            if tr is not None:
                tr.close()

    # --- the clock ------------------------------------------------------------------

    def now_s(self) -> float:
        """The proxy clock [s] (plant time from the markers, or wall time since the start)."""
        assert self._loop is not None
        if self.faults.clock == "plant":
            return self.stats.plant_time_s if self.stats.plant_time_s is not None else 0.0
        if self._t0_wall is None:
            return 0.0
        return self._loop.time() - self._t0_wall

    # --- datagrams ------------------------------------------------------------------

    def received(self, data: bytes, addr: tuple[str, int], direction: Direction) -> None:
        """Apply the faults to one datagram and forward it (now, later, twice or never).

        Parameters
        ----------
        data : bytes
            The datagram, forwarded unchanged.
        addr : tuple of (str, int)
            Its sender (the vehicle's address is kept for the way back).
        direction : {"up", "down"}
            ``up``: from the vehicle to the companion; ``down``: the way back.
        """
        assert self._loop is not None
        if self._t0_wall is None:
            self._t0_wall = self._loop.time()
        st = self.stats.up if direction == "up" else self.stats.down
        st.received += 1
        if direction == "up":
            self._vehicle_addr = (addr[0], addr[1])
            t = plant_time_of(data)
            if t is not None:
                self.stats.plant_time_s = t
        now = self.now_s()
        for i, b in enumerate(self.faults.blackouts):
            if b.active(now, direction):
                st.blacked_out += 1
                seen = self._black_seen.setdefault(i, [now, now])
                seen[1] = now
                if seen not in self.stats.blackout_windows:
                    self.stats.blackout_windows.append(seen)
                return
        f = self.faults
        faulty = direction in f.directions and now >= f.faults_from_s
        delay = 0.0
        copies = 1
        if faulty:
            if f.loss > 0 and self._rng.random() < f.loss:
                st.lost += 1
                return
            if f.latency_s > 0:
                delay = f.latency_s + (self._rng.uniform(-f.jitter_s, f.jitter_s)
                                       if f.jitter_s > 0 else 0.0)
                st.delayed += 1
            if f.reorder > 0 and self._rng.random() < f.reorder:
                delay += f.reorder_delay_s
                st.reordered += 1
            if f.duplicate > 0 and self._rng.random() < f.duplicate:
                copies = 2
                st.duplicated += 1
        for _ in range(copies):
            if delay <= 0.0:
                self._deliver(direction, data)
            else:
                self._loop.call_at(self._loop.time() + delay, self._release, direction, data)

    def _deliver(self, direction: Direction, data: bytes) -> None:
        st = self.stats.up if direction == "up" else self.stats.down
        try:
            if direction == "up":
                assert self._up_tr is not None
                self._up_tr.sendto(data)
            else:
                if self._vehicle_addr is None or self._down_tr is None:
                    st.send_errors += 1
                    return
                self._down_tr.sendto(data, self._vehicle_addr)
        except OSError:
            st.send_errors += 1
            return
        st.forwarded += 1

    def _release(self, direction: Direction, data: bytes) -> None:
        """A delayed datagram's time has come (an event-loop timer)."""
        if not self._closed:
            self._deliver(direction, data)


class _Side(asyncio.DatagramProtocol):
    def __init__(self, proxy: FaultProxy, direction: Direction) -> None:
        self.proxy = proxy
        self.direction: Direction = direction

    def datagram_received(self, data: bytes, addr: tuple[str | int, int]) -> None:
        self.proxy.received(data, (str(addr[0]), int(addr[1])), self.direction)

    def error_received(self, exc: Exception) -> None:
        st = self.proxy.stats.up if self.direction == "down" else self.proxy.stats.down
        st.send_errors += 1


def _hostport(text: str, what: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    try:
        p = int(port)
    except ValueError:
        p = -1
    if not sep or not host or not 0 < p < 65536:
        raise ProxyError(f"{what} {text!r}: expected HOST:PORT")
    return host, p


def build_parser() -> argparse.ArgumentParser:
    """The command line of ``tpf-faultproxy``.

    Returns
    -------
    argparse.ArgumentParser
        The parser.
    """
    ap = argparse.ArgumentParser(prog="tpf-faultproxy", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--listen", required=True, metavar="HOST:PORT",
                    help="where the vehicle sends (its udpout target)")
    ap.add_argument("--forward", required=True, metavar="HOST:PORT",
                    help="the companion's udpin address")
    ap.add_argument("--loss", type=float, default=0.0, help="drop probability per datagram")
    ap.add_argument("--latency-ms", type=float, default=0.0, help="added delay [ms]")
    ap.add_argument("--jitter-ms", type=float, default=0.0,
                    help="uniform +- jitter on the delay [ms] (may reorder, as UDP does)")
    ap.add_argument("--reorder", type=float, default=0.0,
                    help="probability that a datagram is held back --reorder-ms and so "
                    "overtaken by later ones")
    ap.add_argument("--reorder-ms", type=float, default=20.0)
    ap.add_argument("--duplicate", type=float, default=0.0,
                    help="probability that a datagram is sent twice")
    ap.add_argument("--faults-on", choices=tuple(_DIRS), default="both",
                    help="direction(s) of the random faults (up = vehicle -> companion)")
    ap.add_argument("--faults-from", type=float, default=0.0, metavar="T",
                    help="random faults start at T [s, proxy clock]")
    ap.add_argument("--blackout", action="append", default=[], metavar="T:DUR[:DIR]",
                    help="nothing passes from T for DUR seconds (repeatable)")
    ap.add_argument("--clock", choices=("plant", "wall"), default="plant",
                    help="plant: the lockstep markers' plant time (default); wall: seconds since "
                    "the first datagram")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--stats-json", type=Path, help="write the counters here at exit")
    return ap


def config_from_args(args: argparse.Namespace) -> FaultConfig:
    """The :class:`FaultConfig` of the command line (milliseconds -> seconds).

    Parameters
    ----------
    args : argparse.Namespace
        The parsed options of :func:`build_parser`.

    Returns
    -------
    FaultConfig
        The faults.

    Raises
    ------
    ProxyError
        A bad value (a probability outside [0, 1], a malformed blackout), named.
    """
    return FaultConfig(
        loss=args.loss, latency_s=args.latency_ms / 1e3, jitter_s=args.jitter_ms / 1e3,
        reorder=args.reorder, reorder_delay_s=args.reorder_ms / 1e3, duplicate=args.duplicate,
        directions=_DIRS[args.faults_on], faults_from_s=args.faults_from,
        blackouts=tuple(Blackout.parse(b) for b in args.blackout), clock=args.clock,
        seed=args.seed)


async def _serve(listen: tuple[str, int], forward: tuple[str, int], cfg: FaultConfig,
                 stats_json: Path | None) -> None:
    proxy = FaultProxy(listen, forward, cfg)
    await proxy.start()
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    print(f"faultproxy: forwarding {listen[0]}:{listen[1]} <-> {forward[0]}:{forward[1]}",
          file=sys.stderr, flush=True)
    try:
        await stop.wait()
    finally:
        await proxy.close()
        figures = proxy.stats.as_dict()
        if stats_json is not None:
            await asyncio.to_thread(stats_json.write_text, json.dumps(figures, indent=2) + "\n",
                                    encoding="utf-8")
        print(f"faultproxy: {json.dumps(figures)}", file=sys.stderr, flush=True)


def main(argv: Sequence[str] | None = None) -> int:
    """``tpf-faultproxy``: run the proxy until interrupted; returns the exit status."""
    args = build_parser().parse_args(argv)
    try:
        listen = _hostport(args.listen, "--listen")
        forward = _hostport(args.forward, "--forward")
        cfg = config_from_args(args)
    except ProxyError as exc:
        print(f"tpf-faultproxy: error: {exc}", file=sys.stderr)
        return 2
    try:
        asyncio.run(_serve(listen, forward, cfg, args.stats_json))
    except OSError as exc:
        print(f"tpf-faultproxy: error: {exc.strerror or exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
