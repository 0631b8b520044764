"""The asyncio MAVLink transport over real loopback sockets."""

from __future__ import annotations

import asyncio
import functools
import os
import socket
from collections.abc import Callable, Coroutine
from typing import Any

import pytest

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil

from tpf_offboard.mavlink.transport import (
    STREAM_TX_BACKLOG_BYTES,
    LinkError,
    mavlink2,
    open_link,
    parse_url,
)

HOST = "127.0.0.1"


def run_async(fn: Callable[[], Coroutine[Any, Any, None]]) -> Callable[[], None]:
    """Run an async test body in a fresh event loop (no pytest-asyncio needed)."""

    @functools.wraps(fn)
    def wrapper() -> None:
        asyncio.run(asyncio.wait_for(fn(), 30.0))

    return wrapper


def _heartbeat(mav: object) -> object:
    return mav.heartbeat_encode(6, 8, 0, 0, 0)  # type: ignore[attr-defined]


def test_parse_url() -> None:
    assert str(parse_url("udpin:0.0.0.0:14540")) == "udpin:0.0.0.0:14540"
    assert parse_url("udp:127.0.0.1:14550").kind == "udpin"
    assert parse_url("udpout:127.0.0.1:14540").kind == "udpout"
    assert parse_url("tcp:localhost:5760").port == 5760
    assert parse_url("serial:/dev/ttyUSB0").host == "/dev/ttyUSB0"
    assert parse_url("/dev/ttyACM0", 115200).baud == 115200
    for bad, what in [("udpin:h", "KIND:HOST:PORT"), ("foo:h:1", "unknown kind"),
                      ("udpout:h:x", "not a number"), ("udpout:h:0", "out of range"),
                      ("udpin::1", "empty host")]:
        with pytest.raises(LinkError, match=what):
            parse_url(bad)


@run_async
async def test_udp_both_ways_and_reply_to_peer() -> None:
    async with open_link(f"udpin:{HOST}:0", source_system=1, source_component=1) as server:
        # nothing heard yet: a send cannot go anywhere and is counted
        server.send(_heartbeat(server.mav))
        assert server.counters.tx_no_peer == 1
        url = f"udpout:{HOST}:{server.local_port}"
        async with open_link(url, source_system=255, source_component=190) as client:
            for _ in range(3):
                client.send(_heartbeat(client.mav))
            seqs = []
            for _ in range(3):
                m = await server.recv(timeout_s=2.0)
                assert m.get_type() == "HEARTBEAT"
                assert (m.get_srcSystem(), m.get_srcComponent()) == (255, 190)
                seqs.append(m.get_seq())
            assert seqs == [0, 1, 2]  # mav.send() advances seq
            # the listener answers the peer it heard, also as a second system (own seq); the
            # unsent first heartbeat used seq 0 of system 1, as a lost packet would
            server.send(_heartbeat(server.mav))
            server.send(_heartbeat(server.mav), source_system=2, source_component=1)
            a = await client.recv(timeout_s=2.0)
            b = await client.recv(timeout_s=2.0)
            assert {(a.get_srcSystem(), a.get_seq()), (b.get_srcSystem(), b.get_seq())} == {
                (1, 1), (2, 0)}
            assert a.get_msgbuf()[:1] == b"\xfd"  # MAVLink 2 framing
            assert client.counters.rx_messages == 2
            assert server.counters.rx_messages == 3


@run_async
async def test_malformed_and_unknown_counted() -> None:
    async with open_link(f"udpin:{HOST}:0", source_system=1, source_component=1) as server:
        raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            enc = mavlink2.MAVLink(None, srcSystem=9, srcComponent=9)
            good = _heartbeat(enc).pack(enc)  # type: ignore[attr-defined]
            bad_crc = bytearray(good)
            bad_crc[-1] ^= 0xFF
            unknown = bytearray(good)
            unknown[7] = 0xEE  # message id 0xEE.... not in the dialect
            raw.sendto(b"garbage", (HOST, server.local_port))
            raw.sendto(bytes(bad_crc), (HOST, server.local_port))
            raw.sendto(good[:8], (HOST, server.local_port))  # truncated
            raw.sendto(bytes(unknown), (HOST, server.local_port))
            raw.sendto(good, (HOST, server.local_port))
            m = await server.recv(timeout_s=2.0)
        finally:
            raw.close()
        assert m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 9
        assert server.counters.bad_frames == 3
        assert server.counters.unknown_messages == 1
        assert server.counters.rx_messages == 1


@run_async
async def test_tcp() -> None:
    async with open_link(f"tcpin:{HOST}:0", source_system=1, source_component=1) as server:
        client_cm = open_link(f"tcp:{HOST}:{server.local_port}")
        async with client_cm as client:
            client.send(_heartbeat(client.mav))
            m = await server.recv(timeout_s=2.0)
            assert m.get_srcSystem() == 255
            server.send(_heartbeat(server.mav))
            m2 = await client.recv(timeout_s=2.0)
            assert m2.get_srcSystem() == 1


@run_async
async def test_pymavlink_mavutil_peer() -> None:
    """A stock pymavlink ``mavlink_connection`` talks to the link."""
    async with open_link(f"udpin:{HOST}:0", source_system=1, source_component=1) as server:
        conn = mavutil.mavlink_connection(f"udpout:{HOST}:{server.local_port}",
                                          source_system=255)
        try:
            conn.mav.heartbeat_send(6, 8, 0, 0, 0)
            m = await server.recv(timeout_s=2.0)
            assert m.get_type() == "HEARTBEAT"
            server.send(server.mav.heartbeat_encode(2, 12, 129, 0x00060000, 4))
            hb = await asyncio.to_thread(conn.recv_match, type="HEARTBEAT", blocking=True,
                                         timeout=2.0)
            assert hb is not None and hb.custom_mode == 0x00060000
            assert hb.get_srcSystem() == 1
        finally:
            conn.close()


@run_async
async def test_udpin_replies_to_the_vehicle_it_heard_not_the_last_sender() -> None:
    """With ``peer_system`` set, a datagram from another system (a mocap bridge, a GCS) does
    not steal the reply address: the companion keeps answering the vehicle."""
    async with open_link("udpin:127.0.0.1:0", source_system=245, source_component=191) as comp:
        comp.peer_system = 1
        port = comp.local_port
        async with open_link(f"udpout:127.0.0.1:{port}", source_system=1,
                             source_component=1) as vehicle, \
                open_link(f"udpout:127.0.0.1:{port}", source_system=7,
                          source_component=1) as other:
            vehicle.send(vehicle.mav.heartbeat_encode(2, 12, 0, 0, 0))
            await comp.recv(timeout_s=2.0)
            assert comp.peer == ("127.0.0.1", vehicle.local_port)
            other.send(other.mav.heartbeat_encode(6, 8, 0, 0, 0))
            msg = await comp.recv(timeout_s=2.0)
            assert msg.get_srcSystem() == 7
            assert comp.peer == ("127.0.0.1", vehicle.local_port)
            comp.send(comp.mav.ping_encode(0, 1, 0, 0))
            got = await vehicle.recv(timeout_s=2.0)
            assert got.get_type() == "PING"
            await asyncio.sleep(0.1)
            assert other.recv_nowait() is None


@run_async
async def test_serial_device_over_a_pseudo_terminal() -> None:
    """A serial connection string (device path + baud) on a real pty: frames both ways."""
    import tty

    master, slave = os.openpty()
    tty.setraw(slave)
    path = os.ttyname(slave)
    try:
        assert parse_url(path, 921600).kind == "serial"
        async with open_link(path, source_system=245, source_component=191,
                             baud=921600) as link:
            peer = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
            os.write(master, peer.heartbeat_encode(2, 12, 0, 0, 0).pack(peer))
            msg = await link.recv(timeout_s=2.0)
            assert msg.get_type() == "HEARTBEAT" and msg.get_srcSystem() == 1
            link.send(link.mav.ping_encode(0, 7, 1, 1))
            parser = mavlink2.MAVLink(None)
            got: list[object] = []
            loop = asyncio.get_running_loop()
            deadline = loop.time() + 2.0
            while not got and loop.time() < deadline:
                data = await loop.run_in_executor(None, os.read, master, 1024)
                got = parser.parse_buffer(data) or []
            assert got and got[0].get_type() == "PING" and got[0].seq == 7  # type: ignore[attr-defined]
    finally:
        os.close(master)
        os.close(slave)
    with pytest.raises(LinkError, match="baud"):
        parse_url("/dev/ttyUSB0", 0)


@run_async
async def test_serial_line_that_stalls_then_drains_loses_and_reorders_nothing() -> None:
    """The far end of a pty stops reading while the link sends 40 kB (more than the pty's
    buffer, so writes go partial and wait), then reads: every frame arrives, in order, and
    the event loop saw no error (pyserial-asyncio-fast 0.16 raised an AssertionError on every
    loop iteration after a partial write); beyond the write backlog, frames are dropped and
    counted, never queued without bound."""
    import tty

    master, slave = os.openpty()
    tty.setraw(slave)
    tty.setraw(master)
    loop = asyncio.get_running_loop()
    errors: list[dict[str, object]] = []
    loop.set_exception_handler(lambda _loop, ctx: errors.append(ctx))
    try:
        async with open_link(os.ttyname(slave), source_system=1, source_component=1,
                             baud=921600) as link:
            n = 1000  # PING frames of 22 bytes
            for i in range(n):
                link.send(link.mav.ping_encode(i, i, 0, 0))
                if i % 100 == 0:
                    await asyncio.sleep(0)  # the loop runs with the backlog pending
            assert link.counters.tx_backlog_drops == 0
            # the pty took only part: the rest waits in the transport (the partial-write path)
            assert link._tcp_writers[0].transport.get_write_buffer_size() > 0
            parser = mavlink2.MAVLink(None)
            seqs: list[int] = []
            deadline = loop.time() + 30.0
            while len(seqs) < n and loop.time() < deadline:
                data = await loop.run_in_executor(None, os.read, master, 65536)
                seqs += [m.seq for m in parser.parse_buffer(data) or []]  # type: ignore[attr-defined]
            assert seqs == list(range(n)), (len(seqs), seqs[-3:])
            # a far end that never reads: the backlog stops at its bound
            for i in range(20000):
                link.send(link.mav.ping_encode(i, i, 0, 0))
            assert link.counters.tx_backlog_drops > 0
            backlog = link._tcp_writers[0].transport.get_write_buffer_size()
            assert backlog <= STREAM_TX_BACKLOG_BYTES + 64, backlog
            await asyncio.sleep(0.05)
        assert not errors, errors
    finally:
        loop.set_exception_handler(None)
        os.close(master)
        os.close(slave)
