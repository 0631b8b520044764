"""Loopback ports for test and suite processes come from below the kernel's ephemeral range, so
that no socket bound to port 0 can take one between its pick and its use."""

from __future__ import annotations

import itertools
import socket

import pytest

from tpf_offboard.analysis import ports

pytestmark = pytest.mark.unit


def test_ports_are_distinct_free_and_outside_the_ephemeral_range() -> None:
    low = ports._ephemeral_low()
    picked = [ports.free_port() for _ in range(50)]
    assert len(set(picked)) == 50
    lo, hi = ports._block()
    assert all(lo <= p < hi for p in picked)
    assert hi <= low or lo == ports.LOWEST_PORT
    for p in picked[:5]:  # each binds, UDP and TCP
        for kind in (socket.SOCK_DGRAM, socket.SOCK_STREAM):
            with socket.socket(socket.AF_INET, kind) as s:
                s.bind((ports.HOST, p))


def test_each_xdist_worker_has_its_own_block(monkeypatch: pytest.MonkeyPatch) -> None:
    blocks = []
    for worker in ("", "gw0", "gw1", "gw2"):
        monkeypatch.setenv("PYTEST_XDIST_WORKER", worker)
        blocks.append(ports._block())
    for (lo_a, hi_a), (lo_b, hi_b) in itertools.combinations(blocks, 2):
        assert hi_b <= lo_a or hi_a <= lo_b  # disjoint
    assert all(hi - lo == ports.BLOCK_PORTS for lo, hi in blocks)


def test_a_port_in_use_is_skipped() -> None:
    p = ports.free_port()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((ports.HOST, p))
        # a whole block later the cursor comes round to p again: it must not be handed out
        seen = {ports.free_port() for _ in range(ports.BLOCK_PORTS - 1)}
    assert p not in seen
