"""asyncio MAVLink 2 links from pymavlink-style connection strings.

Connection strings (as pymavlink's ``mavlink_connection`` spells them):

* ``udpin:HOST:PORT`` or ``udp:HOST:PORT``: listen on HOST:PORT; replies go to the peer heard
  last (nothing is sent before a peer has been heard; such sends are counted);
* ``udpout:HOST:PORT``: send to HOST:PORT from an ephemeral port, receive the replies there;
* ``tcp:HOST:PORT``: connect to a TCP server; ``tcpin:HOST:PORT``: accept TCP clients (sends go to
  every connected client);
* a serial device: ``/dev/ttyACM0`` or ``serial:/dev/ttyACM0`` (at the ``baud`` argument), or with
  the baud rate appended, ``/dev/ttyACM0:921600`` or ``serial:/dev/ttyACM0:921600``.

Source pinning (:class:`SourcePins`, ``link.pin_sources({1, 2})``): each pinned system id is
bound to the transport address it was first heard from (a UDP address, a TCP client, the serial
device); its messages from any other address are dropped before any callback sees them and
counted in ``counters.conflicting_source``. On a signed link a message with a good signature
moves the pin (the vehicle was re-routed); unsigned HEARTBEATs, which signing lets through, do
not.

Usage::

    async with open_link("udpin:127.0.0.1:14540", source_system=255, source_component=190) as link:
        link.send(link.mav.heartbeat_encode(...))
        async for msg in link:          # or: msg = await link.recv(timeout_s=1.0)
            ...

``link.mav`` is a pymavlink ``MAVLink`` (v2 dialect ``common``) used for encoding: every message
goes out through ``MAVLink.send`` so that ``seq`` advances. ``link.send(msg, source_system=2)``
sends as another system with its own sequence counter. Received messages are parsed with
``parse_buffer``; malformed frames (bad CRC, bad prefix, truncated datagrams) are counted in
``link.counters.bad_frames``, messages of ids unknown to the dialect in ``unknown_messages``;
neither reaches the receiver.

Speed: the encoders are :class:`codec.FastEncoder` (unsigned frames packed with precompiled
structs, byte for byte pymavlink's), and a datagram of good unsigned frames is decoded by
:func:`codec.parse_datagram` into the message objects pymavlink would make; any other datagram
(and everything on a signed link or a stream) goes through pymavlink, so every counter is as
pymavlink's parser makes it. ``link.fast_codec = False`` parses all datagrams with pymavlink.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import hashlib
import os
import socket
import time
from collections.abc import AsyncIterator, Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final, Literal

# the v2 dialect module directly: MAVLink 2 framing without depending on MAVLINK20 in os.environ
from pymavlink.dialects.v20 import common as mavlink2

from tpf_offboard.mavlink import codec

MAVLink = mavlink2.MAVLink
MAVLinkMessage = mavlink2.MAVLink_message

LinkKind = Literal["udpin", "udpout", "tcp", "tcpin", "serial"]
_KINDS: dict[str, LinkKind] = {
    "udpin": "udpin",
    "udp": "udpin",
    "udpout": "udpout",
    "tcp": "tcp",
    "tcpin": "tcpin",
}


#: largest UDP datagram a batch builds [bytes]: fits an Ethernet MTU with IP and UDP headers
MAX_DATAGRAM_BYTES: Final = 1472
#: a stream's (TCP, serial) write backlog [bytes] beyond which frames are dropped: 64 KiB is
#: 0.7 s of a 921600 baud line, and a setpoint or sample that late is of no use
STREAM_TX_BACKLOG_BYTES: Final = 64 * 1024
#: UDP receive buffer asked for [bytes] (the kernel caps it at net.core.rmem_max): the default
#: (~200 kB, a few hundred small datagrams) overflows when a flood on the port meets a loop
#: stalled for a fraction of a second on a loaded machine, and the kernel then drops the
#: vehicle's datagrams as readily as the flood's
UDP_RX_BUFFER_BYTES: Final = 4 * 1024 * 1024


class LinkError(ValueError):
    """A connection string that cannot be used; the message names what is wrong."""


@dataclass(frozen=True)
class Endpoint:
    """A parsed connection string (for ``serial``, ``host`` is the device path)."""

    kind: LinkKind
    host: str
    port: int
    baud: int = 57600

    def __str__(self) -> str:
        if self.kind == "serial":
            return f"{self.host} at {self.baud} baud"
        return f"{self.kind}:{self.host}:{self.port}"


def parse_url(url: str, baud: int = 57600) -> Endpoint:
    """``udpin:HOST:PORT`` (``udp:`` alias), ``udpout:``, ``tcp:``, ``tcpin:`` -> Endpoint; a
    device path (``/dev/ttyUSB0``, ``/dev/serial/by-id/...``) or ``serial:PATH`` is a serial
    port at ``baud``, or at the rate a trailing ``:BAUD`` gives (``/dev/ttyACM0:921600``,
    ``serial:/dev/ttyACM0:921600``; a last ``:`` segment that is not all digits belongs to the
    path, as in ``/dev/serial/by-path/...-usb-0:1.4:1.0``).

    Parameters
    ----------
    url : str
        The connection string.
    baud : int
        The serial baud rate when the string gives none.

    Returns
    -------
    Endpoint
        The parsed endpoint.

    Raises
    ------
    LinkError
        A malformed string, with one line naming it.
    """
    text = url.strip()
    if text.startswith("/") or text.lower().startswith("serial:"):
        path = text.split(":", 1)[1] if text.lower().startswith("serial:") else text
        head, sep, tail = path.rpartition(":")
        if sep and head and tail.isdigit():
            path, baud = head, int(tail)
        if not path:
            raise LinkError(f"connection string {url!r}: empty serial device path")
        if baud <= 0:
            raise LinkError(f"serial device {path}: baud rate {baud} must be positive")
        return Endpoint("serial", path, 0, baud)
    parts = text.split(":")
    if len(parts) != 3:
        raise LinkError(
            f"connection string {url!r}: expected KIND:HOST:PORT with KIND one of "
            f"{', '.join(sorted(_KINDS))}, or a serial device path"
        )
    kind_s, host, port_s = parts
    kind = _KINDS.get(kind_s.lower())
    if kind is None:
        raise LinkError(f"connection string {url!r}: unknown kind {kind_s!r}, expected one of "
                        f"{', '.join(sorted(_KINDS))}")
    if not host:
        raise LinkError(f"connection string {url!r}: empty host")
    try:
        port = int(port_s)
    except ValueError:
        raise LinkError(f"connection string {url!r}: port {port_s!r} is not a number") from None
    if not 0 <= port <= 65535 or (port == 0 and kind in ("udpout", "tcp")):
        raise LinkError(f"connection string {url!r}: port {port} out of range")
    return Endpoint(kind, host, port)


@dataclass
class LinkCounters:
    """Traffic figures of one link."""

    rx_bytes: int = 0
    rx_datagrams: int = 0
    rx_messages: int = 0
    bad_frames: int = 0
    unknown_messages: int = 0
    rx_queue_drops: int = 0
    tx_messages: int = 0
    tx_bytes: int = 0
    tx_no_peer: int = 0
    tx_errors: int = 0
    #: MAVLink 2 signing (only with a key): good signatures; unsigned messages accepted
    #: (HEARTBEAT, RADIO_STATUS); rejected (unsigned, wrong key, replayed or stale timestamps;
    #: these are not counted in bad_frames)
    signed_ok: int = 0
    unsigned_accepted: int = 0
    signing_rejected: int = 0
    #: messages of a pinned system from another address than its pin (dropped)
    conflicting_source: int = 0
    #: frames not sent on a stream (TCP, serial) because its write backlog was full
    tx_backlog_drops: int = 0

    def as_dict(self) -> dict[str, int]:
        """The counters as a dict (the flight summary)."""
        return dict(self.__dict__)


Address = tuple[Any, ...]

#: messages accepted unsigned on a signed link (as PX4 does)
UNSIGNED_OK: frozenset[int] = frozenset({mavlink2.MAVLINK_MSG_ID_HEARTBEAT,
                                         mavlink2.MAVLINK_MSG_ID_RADIO_STATUS})
#: MAVLink 2 signing timestamps count 10 us since 2015-01-01 00:00 UTC
_SIGNING_EPOCH_S = 1420070400.0


PinVerdict = Literal["free", "pinned", "same", "moved", "conflict"]


@dataclass(frozen=True)
class SourceEvent:
    """What the pins did with a message: ``pinned`` (first heard), ``moved`` (a signed message
    from a new address), ``conflict`` (dropped; reported for the first conflict of each
    system only, every one is counted)."""

    kind: Literal["pinned", "moved", "conflict"]
    system: int
    address: Address
    #: the pin before this message (None for ``pinned``)
    pinned_address: Address | None
    msg_type: str


@dataclass
class SourcePins:
    """Trust on first use: each system id of ``systems`` belongs to the transport address it
    was first heard from. A pure state machine (no I/O, no clock).

    Why: on an unsigned link anyone who can reach the port can claim to be the vehicle; a
    forger on the same host or network speaks from its own address, the vehicle from one
    address for the whole flight (PX4's MAVLink instance binds a fixed port; a serial device
    or TCP connection is one address). A vehicle that really comes back from another address
    (restarted behind NAT, an ephemeral-port SITL) is then refused too: restart the companion,
    sign the link, or use ``--allow-any-source``."""

    systems: frozenset[int]
    pins: dict[int, Address] = field(default_factory=dict)

    def check(self, system: int, address: Address, signed: bool = False) -> PinVerdict:
        """The verdict for a message of ``system`` from ``address``; ``signed``: it carries a
        verified MAVLink 2 signature (it may then move the pin). Updates the pins.

        Parameters
        ----------
        system : int
            The message's source system id.
        address : Address
            Where it came from (host and port, or the serial device).
        signed : bool
            Whether it carries a verified signature.

        Returns
        -------
        {"free", "pinned", "same", "moved", "conflict"}
            ``free``: not a pinned system; ``pinned``: first heard, pinned now; ``same``: from
            its pin; ``moved``: signed, from a new address (the pin moves); ``conflict``: unsigned
            from another address (to be dropped).
        """
        if system not in self.systems:
            return "free"
        pinned = self.pins.get(system)
        if pinned is None:
            self.pins[system] = address
            return "pinned"
        if pinned == address:
            return "same"
        if signed:
            self.pins[system] = address
            return "moved"
        return "conflict"


def format_address(addr: Address | None) -> str:
    """``127.0.0.1:14540`` for an IP address, the device path for a serial port.

    Parameters
    ----------
    addr : Address or None
        A transport address.

    Returns
    -------
    str
        The text (``nowhere`` for None).
    """
    if addr is None:
        return "nowhere"
    if len(addr) >= 2 and addr[0] == "serial":
        return str(addr[1])
    if len(addr) >= 2:
        return f"{addr[0]}:{addr[1]}"
    return str(addr)


class SigningKeyError(ValueError):
    """A signing key file that cannot be used; the message says why."""


def load_signing_key(path: str | os.PathLike[str]) -> bytes:
    """A 32-byte MAVLink 2 signing key from a file: 32 raw bytes, or 64 hex digits (surrounding
    whitespace ignored).

    Parameters
    ----------
    path : str or os.PathLike
        The key file.

    Returns
    -------
    bytes
        The 32-byte key.

    Raises
    ------
    SigningKeyError
        An unreadable file or a wrong length or format, with one line naming it.
    """
    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        raise SigningKeyError(f"signing key {path}: {exc.strerror or exc}") from None
    if len(data) == 32:
        return data
    text = data.strip()
    if len(text) == 64:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            pass
    raise SigningKeyError(f"signing key {path}: expected 32 raw bytes or 64 hex digits, got "
                          f"{len(data)} bytes")


def signing_timestamp_now() -> int:
    """The current MAVLink 2 signing timestamp (10 us units since 2015-01-01).

    Returns
    -------
    int
        The timestamp, from the wall clock.
    """
    return int((time.time() - _SIGNING_EPOCH_S) * 1e5)


def _allow_unsigned(_mav: Any, msg_id: int) -> bool:
    return msg_id in UNSIGNED_OK


class _VerifyingParser(mavlink2.MAVLink):
    """pymavlink's parser, but the signature is checked before the timestamp is recorded.

    pymavlink's ``check_signature`` stores a frame's timestamp as its stream's newest before it
    compares the signature: a forger with the wrong key who speaks as our peer's (link, system,
    component) with a timestamp ahead of it makes every later genuine frame look replayed,
    which kills a signed link (found by tests/test_signing.py)."""

    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:
        key = self.signing.secret_key
        if key is None or hashlib.sha256(key + bytes(msgbuf[:-6])).digest()[:6] != \
                bytes(msgbuf[-6:]):
            return False
        return bool(super().check_signature(msgbuf, srcSystem, srcComponent))


class _Writer:
    """File-like shim for pymavlink: ``write()`` hands the frame to the link's sender."""

    def __init__(self, link: MavLink) -> None:
        self._link = link

    def write(self, buf: bytes | bytearray) -> None:
        self._link._write(bytes(buf))


class MavLink:
    """One MAVLink 2 link (no I/O until :meth:`start`; use :func:`open_link`).

    Parameters
    ----------
    endpoint : Endpoint
        Where the link goes (:func:`parse_url`).
    source_system, source_component : int
        Our MAVLink system and component ids.
    rx_queue_size : int
        Messages held for :meth:`recv`; beyond it the oldest is dropped (counted).
    signing_key : bytes, optional
        A 32-byte MAVLink 2 signing key: sign what is sent, require signatures on what comes.
    signing_link_id : int
        The link id in our signatures.

    Raises
    ------
    SigningKeyError
        A signing key that is not 32 bytes.
    """

    def __init__(
        self,
        endpoint: Endpoint,
        source_system: int = 255,
        source_component: int = 190,
        rx_queue_size: int = 4096,
        signing_key: bytes | None = None,
        signing_link_id: int = 0,
    ) -> None:
        if signing_key is not None and len(signing_key) != 32:
            raise SigningKeyError(f"signing key: {len(signing_key)} bytes, expected 32")
        self.endpoint = endpoint
        self.counters = LinkCounters()
        self.signing_key = signing_key
        self._signing_link_id = signing_link_id
        self._writer = _Writer(self)
        self.mav: Any = codec.FastEncoder(self._writer, srcSystem=source_system,
                                          srcComponent=source_component)
        self._sign(self.mav, outgoing=True)
        self._encoders: dict[tuple[int, int], Any] = {
            (source_system, source_component): self.mav
        }
        self._parser: Any = self._new_parser()
        #: datagrams of good unsigned frames are decoded by :func:`codec.parse_datagram`
        #: (the same messages as pymavlink's, faster); anything else, and every datagram of a
        #: signed link, by pymavlink
        self.fast_codec = codec.ENABLED and signing_key is None
        self._queue: asyncio.Queue[Any] = asyncio.Queue(maxsize=rx_queue_size)
        self._callbacks: list[Callable[[Any], None]] = []
        self._udp: asyncio.DatagramTransport | None = None
        self._tcp_writers: list[asyncio.StreamWriter] = []
        self._tcp_parsers: dict[int, Any] = {}
        self._server: asyncio.Server | None = None
        self._tasks: set[asyncio.Task[None]] = set()
        self.peer: Address | None = None
        #: when listening (udpin): only datagrams carrying messages of this system id set the
        #: reply address (None: the last sender, as pymavlink does)
        self.peer_system: int | None = None
        self._datagram_addr: Address | None = None
        self._batch: list[bytes] | None = None
        #: False for a reader that only uses callbacks: nothing piles up (or is counted as
        #: dropped) in the receive queue
        self.queue_messages = True
        self.local_address: Address | None = None
        self._closed = False
        #: source pinning (None: any address may speak for any system); see :meth:`pin_sources`
        self.pins: SourcePins | None = None
        #: called with each :class:`SourceEvent` of the pins (in the event loop)
        self.on_source_event: Callable[[SourceEvent], None] | None = None
        #: dropped messages of pinned systems by ``"SYSTEM:MESSAGE"``
        self.conflicts: collections.Counter[str] = collections.Counter()
        self._conflict_reported: set[int] = set()
        #: the transport address of the bytes being parsed (a datagram's sender, a stream's)
        self._rx_addr: Address | None = None

    def pin_sources(self, systems: set[int] | frozenset[int]) -> SourcePins:
        """Pin each system id of ``systems`` to the address it is first heard from (see
        :class:`SourcePins`); returns the pins (``pins.pins``: system -> address).

        Parameters
        ----------
        systems : set of int
            The system ids to pin (the vehicle's and the payload's).

        Returns
        -------
        SourcePins
            The pins.
        """
        self.pins = SourcePins(frozenset(systems))
        return self.pins

    def _admit(self, m: Any, system: int, signed: bool) -> bool:
        """False: a pinned system's message from another address (counted, dropped)."""
        pins = self.pins
        if pins is None or self._rx_addr is None:
            return True
        addr = self._rx_addr
        before = pins.pins.get(system)
        verdict = pins.check(system, addr, signed)
        if verdict == "free" or verdict == "same":
            return True
        if verdict == "conflict":
            self.counters.conflicting_source += 1
            self.conflicts[f"{system}:{m.get_type()}"] += 1
            if system in self._conflict_reported:
                return False
            self._conflict_reported.add(system)
        if self.on_source_event is not None:
            self.on_source_event(SourceEvent(verdict, system, addr, before, m.get_type()))
        return verdict != "conflict"

    # --- lifecycle ---------------------------------------------------------------------

    async def start(self) -> None:
        """Open the endpoint (bind, connect or open the serial port) in the running loop."""
        loop = asyncio.get_running_loop()
        ep = self.endpoint
        if ep.kind == "udpin":
            transport, _ = await loop.create_datagram_endpoint(
                lambda: _UdpProtocol(self), local_addr=(ep.host, ep.port)
            )
            self._udp = transport
        elif ep.kind == "udpout":
            transport, _ = await loop.create_datagram_endpoint(
                lambda: _UdpProtocol(self), remote_addr=(ep.host, ep.port)
            )
            self._udp = transport
            self.peer = (ep.host, ep.port)
        elif ep.kind == "tcp":
            reader, writer = await asyncio.open_connection(ep.host, ep.port)
            self._add_stream(reader, writer)
        elif ep.kind == "serial":
            reader, writer = await _open_serial(ep.host, ep.baud)
            self._add_stream(reader, writer, ("serial", ep.host))
        else:
            self._server = await asyncio.start_server(self._add_stream, ep.host, ep.port)
        if self._udp is not None:
            sock = self._udp.get_extra_info("socket")
            if sock is not None:
                with contextlib.suppress(OSError):
                    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, UDP_RX_BUFFER_BYTES)
            self.local_address = self._udp.get_extra_info("sockname")
        elif self._server is not None:
            self.local_address = self._server.sockets[0].getsockname()
        else:
            self.local_address = self._tcp_writers[0].get_extra_info("sockname")

    async def close(self) -> None:
        """Close the endpoint and its tasks; later sends are dropped."""
        self._closed = True
        if self._udp is not None:
            self._udp.close()
        for w in list(self._tcp_writers):
            w.close()
        if self._server is not None:
            self._server.close()
            await self._server.wait_closed()
        for t in list(self._tasks):
            t.cancel()
        for t in list(self._tasks):
            with contextlib.suppress(asyncio.CancelledError, ConnectionError):
                await t

    @property
    def local_port(self) -> int:
        """Port this link is bound to (useful with port 0)."""
        if self.local_address is None:
            raise RuntimeError("link not started")
        return int(self.local_address[1])

    # --- sending -----------------------------------------------------------------------

    def encoder(self, source_system: int, source_component: int) -> Any:
        """The pymavlink ``MAVLink`` encoder for another (system, component) on this link.

        Parameters
        ----------
        source_system, source_component : int
            The sender's ids (cached per pair; each has its own sequence number).

        Returns
        -------
        pymavlink MAVLink
            The encoder, writing to this link.
        """
        key = (source_system, source_component)
        enc = self._encoders.get(key)
        if enc is None:
            enc = codec.FastEncoder(self._writer, srcSystem=source_system,
                                    srcComponent=source_component)
            self._sign(enc, outgoing=True)
            self._encoders[key] = enc
        return enc

    def send(
        self,
        msg: Any,
        *,
        source_system: int | None = None,
        source_component: int | None = None,
    ) -> None:
        """Encode and send one message (``seq`` of that source advances).

        Parameters
        ----------
        msg : pymavlink message
            The message.
        source_system, source_component : int, optional
            Send it as another system or component (default: ours).
        """
        if source_system is None and source_component is None:
            enc = self.mav
        else:
            enc = self.encoder(
                self.mav.srcSystem if source_system is None else source_system,
                self.mav.srcComponent if source_component is None else source_component,
            )
        enc.send(msg)

    def send_bytes(self, frame: bytes) -> None:
        """Send raw bytes as one datagram / stream write (forwarding, fault injection).

        Parameters
        ----------
        frame : bytes
            One or more complete MAVLink frames.
        """
        self._write(frame)

    @contextlib.contextmanager
    def batch(self) -> Iterator[None]:
        """Over UDP, the frames sent inside go out together: as few datagrams of at most
        :data:`MAX_DATAGRAM_BYTES` as they fit in (several frames per datagram, as PX4 packs
        them), which saves a system call and a wake-up of the peer per message.

        Yields
        ------
        None
            Inside the block, UDP frames are held and sent together on exit.
        """
        if self._batch is not None or self._udp is None:
            yield
            return
        self._batch = []
        try:
            yield
        finally:
            frames, self._batch = self._batch, None
            chunk: list[bytes] = []
            size = 0
            for f in frames:
                if chunk and size + len(f) > MAX_DATAGRAM_BYTES:
                    self._send_datagram(b"".join(chunk), len(chunk))
                    chunk, size = [], 0
                chunk.append(f)
                size += len(f)
            if chunk:
                self._send_datagram(b"".join(chunk), len(chunk))

    def _write(self, frame: bytes) -> None:
        if self._closed:
            return
        if self._batch is not None:
            self._batch.append(frame)
            return
        if self._udp is not None:
            self._send_datagram(frame, 1)
            return
        if self._tcp_writers:
            for w in self._tcp_writers:
                if w.transport.get_write_buffer_size() > STREAM_TX_BACKLOG_BYTES:
                    # the peer (or the line) takes less than we send: a frame that would wait
                    # behind that much is stale when it arrives, so it is dropped, not queued
                    self.counters.tx_backlog_drops += 1
                    continue
                w.write(frame)
        else:
            self.counters.tx_no_peer += 1
            return
        self.counters.tx_messages += 1
        self.counters.tx_bytes += len(frame)

    def _send_datagram(self, data: bytes, n_messages: int) -> None:
        assert self._udp is not None
        if self.peer is None:
            self.counters.tx_no_peer += n_messages
            return
        try:
            if self.endpoint.kind == "udpout":
                self._udp.sendto(data)
            else:
                self._udp.sendto(data, self.peer)
        except OSError:
            self.counters.tx_errors += n_messages
            return
        self.counters.tx_messages += n_messages
        self.counters.tx_bytes += len(data)

    # --- receiving ---------------------------------------------------------------------

    def add_callback(self, callback: Callable[[Any], None]) -> None:
        """Call ``callback(msg)`` for every good message, in the event loop, as it arrives.

        Parameters
        ----------
        callback : callable
            Takes one pymavlink message; must not block.
        """
        self._callbacks.append(callback)

    async def recv(self, timeout_s: float | None = None) -> Any:
        """The next good message; raises ``TimeoutError`` after ``timeout_s``.

        Parameters
        ----------
        timeout_s : float, optional
            Wall-clock wait [s]; None: no limit.

        Returns
        -------
        pymavlink message
            The message.
        """
        if timeout_s is None:
            return await self._queue.get()
        return await asyncio.wait_for(self._queue.get(), timeout_s)

    def recv_nowait(self) -> Any | None:
        """The next queued message, or None."""
        try:
            return self._queue.get_nowait()
        except asyncio.QueueEmpty:
            return None

    def pending(self) -> int:
        """The number of received messages waiting in the queue."""
        return self._queue.qsize()

    def __aiter__(self) -> AsyncIterator[Any]:
        return self._iterate()

    async def _iterate(self) -> AsyncIterator[Any]:
        while not self._closed:
            yield await self._queue.get()

    def _sign(self, mav: Any, outgoing: bool) -> None:
        """MAVLink 2 signing on one pymavlink object: encoders sign what they send; parsers
        verify (and reject unsigned messages other than :data:`UNSIGNED_OK`)."""
        if self.signing_key is None:
            return
        mav.signing.secret_key = self.signing_key
        mav.signing.link_id = self._signing_link_id
        mav.signing.timestamp = signing_timestamp_now()
        mav.signing.sign_outgoing = outgoing
        if not outgoing:
            mav.signing.allow_unsigned_callback = _allow_unsigned

    def _new_parser(self) -> Any:
        parser: Any = _VerifyingParser(None) if self.signing_key is not None else MAVLink(None)
        parser.robust_parsing = True
        self._sign(parser, outgoing=False)
        return parser

    def _feed(self, data: bytes, parser: Any, datagram: bool) -> None:
        self.counters.rx_bytes += len(data)
        if datagram and self.fast_codec and self.signing_key is None:
            fast = codec.parse_datagram(data)
            if fast is not None:
                self._deliver_fast(fast, parser, len(data))
                return
        sg = parser.signing
        rejected0 = sg.reject_count
        try:
            msgs = parser.parse_buffer(data) or []
        except mavlink2.MAVError:
            # robust parsing reports most faults as BAD_DATA; this catches the rest
            self.counters.bad_frames += 1
            msgs = []
        signing_rejects = sg.reject_count - rejected0
        if self.signing_key is not None:
            self.counters.signed_ok = sg.goodsig_count
            self.counters.unsigned_accepted = sg.unsigned_count
            self.counters.signing_rejected = sg.reject_count
        if datagram and parser.buf_len() > 0:
            # a datagram never continues in the next one: a leftover is a truncated frame
            self.counters.bad_frames += 1
            parser.buf = bytearray()
            parser.buf_index = 0
            parser.expected_length = mavlink2.HEADER_LEN_V1 + 2
        for m in msgs:
            mid = m.get_msgId()
            if mid == mavlink2.MAVLINK_MSG_ID_BAD_DATA:
                if signing_rejects > 0 and "signature" in str(getattr(m, "reason", "")):
                    signing_rejects -= 1  # counted in signing_rejected
                else:
                    self.counters.bad_frames += 1
                continue
            if mid == mavlink2.MAVLINK_MSG_ID_UNKNOWN:
                self.counters.unknown_messages += 1
                continue
            signed = self.signing_key is not None and bool(m.get_signed())
            if not self._admit(m, m.get_srcSystem(), signed):
                continue
            self.counters.rx_messages += 1
            if (self._datagram_addr is not None
                    and self.peer_system in (None, m.get_srcSystem())
                    and (self.signing_key is None or signed)):
                # listening: reply to the address the vehicle spoke from, not to whichever
                # sender (a mocap bridge, a ground station) sent the last datagram
                self.peer = self._datagram_addr
            for cb in self._callbacks:
                cb(m)
            if not self.queue_messages:
                continue
            if self._queue.full():
                self._queue.get_nowait()
                self.counters.rx_queue_drops += 1
            self._queue.put_nowait(m)

    def _deliver_fast(self, msgs: list[Any], parser: Any, n_bytes: int) -> None:
        """:meth:`_feed` for the messages :func:`codec.parse_datagram` decoded (all good, none
        signed: the link has no key)."""
        parser.total_bytes_received += n_bytes  # as pymavlink's parse_char counts
        parser.total_packets_received += len(msgs)
        counters = self.counters
        callbacks = self._callbacks
        queue = self._queue
        pinned = self.pins is not None
        for m in msgs:
            if pinned and not self._admit(m, m._header.srcSystem, False):
                continue
            counters.rx_messages += 1
            if (self._datagram_addr is not None
                    and self.peer_system in (None, m._header.srcSystem)):
                self.peer = self._datagram_addr
            for cb in callbacks:
                cb(m)
            if not self.queue_messages:
                continue
            if queue.full():
                queue.get_nowait()
                counters.rx_queue_drops += 1
            queue.put_nowait(m)

    def _datagram(self, data: bytes, addr: Address) -> None:
        self.counters.rx_datagrams += 1
        if self.endpoint.kind == "udpin":
            if self.peer_system is None and self.signing_key is None and self.pins is None:
                self.peer = addr
            else:
                # only a datagram carrying the vehicle's (admitted, and on a signed link signed)
                # messages may move the reply address: a forger's garbage must not divert our
                # traffic to itself
                self._datagram_addr = addr
        self._rx_addr = addr
        self._feed(data, self._parser, datagram=True)
        self._datagram_addr = None
        self._rx_addr = None

    def _add_stream(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter,
                    address: Address | None = None) -> None:
        self._tcp_writers.append(writer)
        parser = self._new_parser()
        if address is None:
            address = tuple(writer.get_extra_info("peername") or ("stream", id(writer)))
        task = asyncio.get_running_loop().create_task(
            self._read_stream(reader, writer, parser, address))
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    async def _read_stream(
        self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter, parser: Any,
        address: Address,
    ) -> None:
        try:
            while not self._closed:
                data = await reader.read(65536)
                if not data:
                    break
                self.peer = address
                self._rx_addr = address
                try:
                    self._feed(data, parser, datagram=False)
                finally:
                    self._rx_addr = None
        except OSError:
            pass  # the peer went (a reset TCP connection; EIO once a pty's far end closes)
        finally:
            if writer in self._tcp_writers:
                self._tcp_writers.remove(writer)
            writer.close()


async def _open_serial(
    device: str, baud: int,
) -> tuple[asyncio.StreamReader, asyncio.StreamWriter]:
    """A serial device as an asyncio stream pair.

    pyserial sets the line up (raw mode, the baud rate, custom rates included); the bytes then
    go through the standard library's pipe transports on the device's file descriptor (they
    take character devices), which buffer partial writes correctly. pyserial-asyncio-fast 0.16,
    used before, kept its writer registered after a partial write and then raised an
    AssertionError on every loop iteration (its issue: pull request #36), which stopped a
    loaded plant's telemetry.

    Parameters
    ----------
    device : str
        The device path (``/dev/ttyACM0``, a pseudo-terminal).
    baud : int
        The baud rate [bit/s].

    Returns
    -------
    tuple of asyncio.StreamReader, asyncio.StreamWriter
        The two ends; closing the writer closes the device.

    Raises
    ------
    OSError
        The device cannot be opened or configured (the message names it).
    """
    import serial

    try:
        port = serial.Serial(device, baudrate=baud, timeout=0)
    except (serial.SerialException, ValueError) as exc:
        raise OSError(f"serial device {device}: {exc}") from None
    loop = asyncio.get_running_loop()
    reader = asyncio.StreamReader(limit=2**20)
    # each transport owns (and closes) its own descriptor; the line settings belong to the
    # device, so they hold for both
    rx_file = os.fdopen(os.dup(port.fileno()), "rb", buffering=0)
    tx_file = os.fdopen(os.dup(port.fileno()), "wb", buffering=0)
    port.close()
    try:
        rx_transport, _ = await loop.connect_read_pipe(
            lambda: asyncio.StreamReaderProtocol(reader), rx_file)
        tx_transport, tx_protocol = await loop.connect_write_pipe(
            lambda: asyncio.StreamReaderProtocol(asyncio.StreamReader()), tx_file)
    except (OSError, ValueError) as exc:
        rx_file.close()
        tx_file.close()
        raise OSError(f"serial device {device}: {exc}") from None
    return reader, _SerialWriter(tx_transport, tx_protocol, None, loop, rx_transport)


class _SerialWriter(asyncio.StreamWriter):
    """The serial device's writer: closing it closes the read side too."""

    def __init__(self, transport: asyncio.WriteTransport, protocol: asyncio.BaseProtocol,
                 reader: asyncio.StreamReader | None, loop: asyncio.AbstractEventLoop,
                 rx_transport: asyncio.ReadTransport) -> None:
        super().__init__(transport, protocol, reader, loop)
        self._rx_transport = rx_transport

    def close(self) -> None:
        """Close both directions (the two descriptors of the device)."""
        self._rx_transport.close()
        super().close()


class _UdpProtocol(asyncio.DatagramProtocol):
    def __init__(self, link: MavLink) -> None:
        self._link = link

    def datagram_received(self, data: bytes, addr: Address) -> None:
        self._link._datagram(data, addr)

    def error_received(self, exc: Exception) -> None:
        # ICMP port unreachable while the peer is not up yet: not fatal for UDP
        self._link.counters.tx_errors += 1


@contextlib.asynccontextmanager
async def open_link(
    url: str,
    source_system: int = 255,
    source_component: int = 190,
    rx_queue_size: int = 4096,
    baud: int = 57600,
    signing_key: bytes | None = None,
) -> AsyncIterator[MavLink]:
    """Open a :class:`MavLink` for a connection string (``baud`` for serial devices); closed on
    exit. With ``signing_key`` (32 bytes) every message sent is MAVLink 2 signed and every
    message received must carry a good signature with a fresh timestamp, except HEARTBEAT and
    RADIO_STATUS (:data:`UNSIGNED_OK`); rejections are counted in ``counters.signing_rejected``.

    Parameters
    ----------
    url : str
        The connection string (:func:`parse_url`).
    source_system, source_component : int
        Our MAVLink system and component ids.
    rx_queue_size : int
        Messages held for :meth:`MavLink.recv`.
    baud : int
        The serial baud rate when the string gives none.
    signing_key : bytes, optional
        A 32-byte MAVLink 2 signing key.

    Yields
    ------
    MavLink
        The started link.
    """
    link = MavLink(parse_url(url, baud), source_system, source_component, rx_queue_size,
                   signing_key=signing_key)
    await link.start()
    try:
        yield link
    finally:
        await link.close()
