"""Loopback ports for the processes a suite or a test starts and points at each other.

A port taken as "free" by binding port 0 comes from the kernel's ephemeral range, from which the
kernel also hands ports to every socket bound to port 0 meanwhile (a plant's ``udpout:`` link, a
TCP client, a browser): between the pick and the process binding it, another socket can take it
("Address already in use", seen once in a CI-like run). These ports come from below that range,
where only explicit binds go, from a block of its own for each pytest-xdist worker, and from a
different start in it for each process (pid); a port is handed out only if it binds now, for UDP
and for TCP."""

from __future__ import annotations

import os
import socket
import threading
from pathlib import Path

HOST = "127.0.0.1"
#: the Linux default of the ephemeral range's low end, where /proc does not tell
EPHEMERAL_LOW_DEFAULT = 32768
#: ports per block (one block per pytest-xdist worker, one for everything else)
BLOCK_PORTS = 1000
#: the lowest port a block may use (below: the well-known and registered services' ports)
LOWEST_PORT = 10000
#: spreads the processes' starting points over their block (a prime, co-prime with the size)
_PID_STRIDE = 7919

_lock = threading.Lock()
_cursor: int | None = None


def _ephemeral_low() -> int:
    try:
        return int(Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return EPHEMERAL_LOW_DEFAULT


def _block() -> tuple[int, int]:
    """The process's block [lo, hi): pytest-xdist worker ``gwN`` gets block N + 1, any other
    process block 0, counted down from the ephemeral range."""
    worker = os.environ.get("PYTEST_XDIST_WORKER", "")
    k = int(worker[2:]) + 1 if worker.startswith("gw") and worker[2:].isdigit() else 0
    hi = _ephemeral_low() - k * BLOCK_PORTS
    lo = hi - BLOCK_PORTS
    if lo < LOWEST_PORT:  # a very low ephemeral range: fall back to the lowest block
        lo, hi = LOWEST_PORT, LOWEST_PORT + BLOCK_PORTS
    return lo, hi


def _bindable(port: int) -> bool:
    for kind in (socket.SOCK_DGRAM, socket.SOCK_STREAM):
        with socket.socket(socket.AF_INET, kind) as s:
            try:
                s.bind((HOST, port))
            except OSError:
                return False
    return True


def free_port() -> int:
    """A loopback port that nothing has bound (UDP and TCP), outside the ephemeral range.

    Returns
    -------
    int
        The port; successive calls in a process return different ones.

    Raises
    ------
    OSError
        Every port of the block is in use.
    """
    global _cursor
    lo, hi = _block()
    n = hi - lo
    with _lock:
        if _cursor is None or not lo <= _cursor < hi:
            _cursor = lo + (os.getpid() * _PID_STRIDE) % n
        for _ in range(n):
            port = _cursor
            _cursor = lo + (port + 1 - lo) % n
            if _bindable(port):
                return port
    raise OSError(f"no free loopback port in {lo}-{hi - 1}")
