"""Zenoh sessions for telemetry: configuration, a never-blocking publisher, subscribers.

Topology of the embedded defaults (no router needed on one machine, scouting off):

* the companion's :class:`TelemetryPublisher` is a *peer listening* on ``tcp/127.0.0.1:7447``
  (:meth:`ZenohConfig.hub`, the default);
* viewers (``tpf-dashboard``, ``tpf-echo``) are *peers connecting* to it
  (:meth:`ZenohConfig.viewer`); a peer keeps retrying while the hub is down;
* a second publisher for the same machine, such as the SITL plant, joins as a *client* of the hub
  (:meth:`ZenohConfig.attached`): a peer forwards its clients' samples to its other peers, while
  it does not forward between two peers when gossip scouting is off.

Anything else (a router, another machine, TLS, access control) is a JSON5 file given with
``--zenoh-config`` and loaded with ``zenoh.Config.from_file``.
"""

from __future__ import annotations

import argparse
import asyncio
import collections
import contextlib
import dataclasses
import json
import logging
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any, Final, Literal

import orjson
import zenoh

from tpf_offboard.telemetry import keys
from tpf_offboard.telemetry.schemas import TelemetryMsg

log = logging.getLogger(__name__)

#: the companion's loopback endpoint in the embedded default configuration
DEFAULT_ENDPOINT: Final = "tcp/127.0.0.1:7447"
#: what a viewer subscribes to by default: every vehicle, every key
ALL_VEHICLES: Final = f"{keys.ROOT}/**"
#: liveliness tokens of every vehicle and every publisher role
ALL_ALIVE: Final = f"{keys.ROOT}/*/{keys.ALIVE}/**"

Mode = Literal["peer", "client", "router"]


@dataclass(frozen=True)
class ZenohConfig:
    """How to open a Zenoh session.

    Without ``file``: a session of ``mode`` listening on ``listen`` and connecting to ``connect``,
    with multicast and gossip scouting off (so parallel tests and demos never find each other by
    accident). With ``file``: that JSON5 file as it is, except that non-empty ``connect`` and
    ``listen`` replace its endpoints (the ``--connect`` and ``--listen`` options).
    """

    mode: Mode = "peer"
    listen: tuple[str, ...] = (DEFAULT_ENDPOINT,)
    connect: tuple[str, ...] = ()
    file: Path | None = None

    @classmethod
    def hub(cls, listen: Sequence[str] = (DEFAULT_ENDPOINT,)) -> ZenohConfig:
        """The companion's default: a peer listening on a loopback endpoint.

        Parameters
        ----------
        listen : sequence of str
            Zenoh endpoints to listen on (``tcp/127.0.0.1:7447``).

        Returns
        -------
        ZenohConfig
            The configuration.
        """
        return cls(mode="peer", listen=tuple(listen), connect=())

    @classmethod
    def viewer(cls, connect: Sequence[str] = (DEFAULT_ENDPOINT,)) -> ZenohConfig:
        """Dashboards and ``tpf-echo``: a peer that listens nowhere and connects to ``connect``.

        Parameters
        ----------
        connect : sequence of str
            Zenoh endpoints to connect to.

        Returns
        -------
        ZenohConfig
            The configuration.
        """
        return cls(mode="peer", listen=(), connect=tuple(connect))

    @classmethod
    def attached(cls, connect: Sequence[str] = (DEFAULT_ENDPOINT,)) -> ZenohConfig:
        """A further publisher on the companion's machine (the SITL plant): a client of the hub.

        Parameters
        ----------
        connect : sequence of str
            The hub's endpoints.

        Returns
        -------
        ZenohConfig
            The configuration.
        """
        return cls(mode="client", listen=(), connect=tuple(connect))

    @classmethod
    def from_file(cls, path: str | Path) -> ZenohConfig:
        """A JSON5 file in Zenoh's configuration format (read when the session opens).

        Parameters
        ----------
        path : str or pathlib.Path
            The JSON5 file.

        Returns
        -------
        ZenohConfig
            The configuration (the file is read by :meth:`to_zenoh`).
        """
        return cls(listen=(), connect=(), file=Path(path))

    def with_endpoints(
        self, connect: Sequence[str] = (), listen: Sequence[str] = ()
    ) -> ZenohConfig:
        """A copy whose connect and listen endpoints are replaced where given (non-empty).

        Parameters
        ----------
        connect, listen : sequence of str
            Zenoh endpoints; an empty one keeps the current endpoints.

        Returns
        -------
        ZenohConfig
            The new configuration.
        """
        return dataclasses.replace(
            self,
            connect=tuple(connect) or self.connect,
            listen=tuple(listen) or self.listen,
        )

    def to_zenoh(self) -> zenoh.Config:
        """The ``zenoh.Config`` (reads ``file`` if set).

        Returns
        -------
        zenoh.Config
            The configuration for ``zenoh.open``.
        """
        if self.file is not None:
            cfg = zenoh.Config.from_file(str(self.file))
            if self.connect:
                cfg.insert_json5("connect/endpoints", json.dumps(list(self.connect)))
            if self.listen:
                cfg.insert_json5("listen/endpoints", json.dumps(list(self.listen)))
            return cfg
        cfg = zenoh.Config()
        cfg.insert_json5("mode", json.dumps(self.mode))
        cfg.insert_json5("listen/endpoints", json.dumps(list(self.listen)))
        cfg.insert_json5("connect/endpoints", json.dumps(list(self.connect)))
        cfg.insert_json5("scouting/multicast/enabled", "false")
        cfg.insert_json5("scouting/gossip/enabled", "false")
        if self.mode == "client":
            # a client's open blocks until connected: bound it so the publisher's thread can retry
            # and still notice a stop request
            cfg.insert_json5("connect/timeout_ms", "1000")
        return cfg

    def describe(self) -> str:
        """One line for the logs: the mode and endpoints, or the file."""
        if self.file is not None:
            return f"zenoh config {self.file}"
        return f"zenoh {self.mode}, listen {list(self.listen)}, connect {list(self.connect)}"


def add_zenoh_arguments(parser: argparse.ArgumentParser) -> None:
    """Adds ``--zenoh-config FILE``, ``--connect ENDPOINT`` and ``--listen ENDPOINT``.

    Parameters
    ----------
    parser : argparse.ArgumentParser
        The program's parser; changed in place.
    """
    g = parser.add_argument_group("zenoh")
    g.add_argument("--zenoh-config", metavar="FILE", type=Path, default=None,
                   help="Zenoh JSON5 configuration (router, client, TLS, access control)")
    g.add_argument("--connect", metavar="ENDPOINT", action="append", default=[],
                   help="endpoint to connect to, e.g. tcp/192.0.2.7:7447 (repeatable)")
    g.add_argument("--listen", metavar="ENDPOINT", action="append", default=[],
                   help="endpoint to listen on, e.g. tcp/127.0.0.1:7448 (repeatable)")


def zenoh_config_from_args(
    args: argparse.Namespace, role: Literal["hub", "viewer", "attached"]
) -> ZenohConfig:
    """The configuration selected by :func:`add_zenoh_arguments`' options for a program whose
    embedded default is ``role``.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed options.
    role : {"hub", "viewer", "attached"}
        The program's default configuration (:meth:`ZenohConfig.hub`, ``viewer``,
        ``attached``), whose endpoints the options replace.

    Returns
    -------
    ZenohConfig
        The configuration.
    """
    if args.zenoh_config is not None:
        base = ZenohConfig.from_file(args.zenoh_config)
    elif role == "hub":
        base = ZenohConfig.hub()
    elif role == "viewer":
        base = ZenohConfig.viewer()
    else:
        base = ZenohConfig.attached()
    return base.with_endpoints(connect=args.connect, listen=args.listen)


def json_encoding(schema: str) -> zenoh.Encoding:
    """``application/json;<schema>``.

    Parameters
    ----------
    schema : str
        The message's schema name.

    Returns
    -------
    zenoh.Encoding
        The encoding.
    """
    return zenoh.Encoding.APPLICATION_JSON.with_schema(schema)


def schema_of(encoding: zenoh.Encoding | str | None) -> str | None:
    """The schema part of an encoding string ``type/subtype;schema`` (``None`` if absent).

    Parameters
    ----------
    encoding : zenoh.Encoding or str or None
        A sample's encoding.

    Returns
    -------
    str or None
        The schema name.
    """
    if encoding is None:
        return None
    _, sep, schema = str(encoding).partition(";")
    return schema if sep and schema else None


# ---------------------------------------------------------------------------------------------
# publisher


@dataclass(frozen=True)
class PublisherStats:
    """Counters of a :class:`TelemetryPublisher`."""

    queued: int
    published: int
    dropped: int
    put_errors: int
    queue_depth: int


class TelemetryPublisher:
    """Publishes telemetry of one vehicle without ever delaying the caller.

    ``publish()`` appends to a bounded queue (the oldest sample is dropped when it is full, and
    counted in ``drops``) and returns; a worker thread owns the session, encodes (orjson) and puts.
    The session also holds a liveliness token ``tpf/<vehicle>/alive`` (``.../alive/<role>`` when
    ``role`` is given, e.g. the plant's ``alive/plant``) and a queryable on
    ``tpf/<vehicle>/latest/**`` answering the latest sample of every key published so far (the
    status and the mission for late joiners), including samples the queue dropped.

    Use as ``async with TelemetryPublisher("v1", cfg) as pub: pub.publish(keys.STATE, msg)``.

    Parameters
    ----------
    vehicle : str
        The vehicle's name (a single key chunk).
    config : ZenohConfig, optional
        The session's configuration (default: :meth:`ZenohConfig.hub`).
    queue_size : int
        Samples queued for the worker thread; the oldest is dropped beyond it.
    role : str, optional
        The publisher's role in its liveliness token (``plant``).
    open_timeout_s : float
        Wall-clock wait [s] for the session at ``async with``; beyond it a warning, and the
        samples go out once the session is connected.
    """

    def __init__(
        self,
        vehicle: str,
        config: ZenohConfig | None = None,
        queue_size: int = 256,
        *,
        role: str | None = None,
        open_timeout_s: float = 10.0,
    ) -> None:
        self.vehicle = keys.check_vehicle(vehicle)
        self.config = config if config is not None else ZenohConfig.hub()
        if queue_size < 1:
            raise ValueError("queue_size must be >= 1")
        self.queue_size = queue_size
        self.role = role
        self.open_timeout_s = open_timeout_s
        self._queue: collections.deque[tuple[str, TelemetryMsg]] = collections.deque()
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._opened = threading.Event()
        self._open_error: BaseException | None = None
        self._latest: dict[str, TelemetryMsg] = {}
        self._thread: threading.Thread | None = None
        self._queued = 0
        self._published = 0
        self._dropped = 0
        self._put_errors = 0

    # -- caller side (event loop); never blocks ------------------------------------------------

    def publish(self, key_suffix: str, msg: TelemetryMsg) -> None:
        """Queues ``msg`` for ``tpf/<vehicle>/<key_suffix>``; drops the oldest sample if full.

        Parameters
        ----------
        key_suffix : str
            The key suffix (:mod:`tpf_offboard.telemetry.keys`).
        msg : TelemetryMsg
            The message.
        """
        with self._lock:
            if len(self._queue) >= self.queue_size:
                self._queue.popleft()
                self._dropped += 1
            self._queue.append((key_suffix, msg))
            self._latest[key_suffix] = msg
            self._queued += 1
        if not self._wake.is_set():
            self._wake.set()

    @property
    def drops(self) -> int:
        """Samples dropped so far because the queue was full."""
        return self._dropped

    @property
    def connected(self) -> bool:
        """The session is open (a client may still be connecting)."""
        return self._opened.is_set() and self._open_error is None

    def stats(self) -> PublisherStats:
        """The publisher's counters now.

        Returns
        -------
        PublisherStats
            Queued, published, dropped, put errors, and the queue's current length.
        """
        with self._lock:
            return PublisherStats(self._queued, self._published, self._dropped,
                                  self._put_errors, len(self._queue))

    @property
    def alive_key(self) -> str:
        """The key of this publisher's liveliness token."""
        suffix = keys.ALIVE if self.role is None else f"{keys.ALIVE}/{self.role}"
        return keys.key(self.vehicle, suffix)

    # -- lifetime ------------------------------------------------------------------------------

    async def __aenter__(self) -> TelemetryPublisher:
        self._stop.clear()
        self._thread = threading.Thread(
            target=self._run, name=f"tpf-telemetry-{self.vehicle}", daemon=True
        )
        self._thread.start()
        opened = await asyncio.to_thread(self._opened.wait, self.open_timeout_s)
        if self._open_error is not None:
            await asyncio.to_thread(self._thread.join)
            raise self._open_error
        if not opened:
            log.warning("telemetry: %s not connected yet; publishing when it is",
                        self.config.describe())
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            await asyncio.to_thread(self._thread.join)
            self._thread = None

    # -- worker thread -------------------------------------------------------------------------

    def _open(self) -> zenoh.Session | None:
        """Opens the session; a client retries until it connects or a stop is requested."""
        cfg = self.config.to_zenoh()
        while not self._stop.is_set():
            try:
                return zenoh.open(cfg)
            except zenoh.ZError as e:
                if self.config.mode != "client" or self.config.file is not None:
                    self._open_error = e
                    self._opened.set()
                    return None
                log.debug("telemetry: connecting: %s", e)
                self._stop.wait(0.2)
        return None

    def _run(self) -> None:
        session = self._open()
        if session is None:
            self._opened.set()
            return
        try:
            try:
                token = session.liveliness().declare_token(self.alive_key)
                queryable = session.declare_queryable(
                    keys.latest_key(self.vehicle, "**"), self._on_query
                )
            except zenoh.ZError as e:
                self._open_error = e
                return
            finally:
                self._opened.set()
            publishers: dict[str, zenoh.Publisher] = {}
            while True:
                self._wake.wait()
                self._wake.clear()
                self._drain(session, publishers)
                if self._stop.is_set():
                    self._drain(session, publishers)
                    break
            queryable.undeclare()
            token.undeclare()
        finally:
            session.close()

    def _drain(self, session: zenoh.Session, publishers: dict[str, zenoh.Publisher]) -> None:
        while True:
            with self._lock:
                if not self._queue:
                    return
                suffix, msg = self._queue.popleft()
            try:
                pub = publishers.get(suffix)
                if pub is None:
                    pub = session.declare_publisher(
                        keys.key(self.vehicle, suffix), encoding=json_encoding(msg.SCHEMA)
                    )
                    publishers[suffix] = pub
                self._put(pub, msg.to_json(), msg)
                self._published += 1
            except (zenoh.ZError, orjson.JSONEncodeError, ValueError) as e:
                self._put_errors += 1
                log.warning("telemetry: put %s failed: %s", suffix, e)

    def _put(self, pub: zenoh.Publisher, payload: bytes, msg: TelemetryMsg) -> None:
        """One put (a seam for tests that simulate a slow network)."""
        pub.put(payload)

    def _on_query(self, query: zenoh.Query) -> None:
        # runs on a Zenoh thread: answer from the cache, never wait on the worker
        with self._lock:
            latest = list(self._latest.items())
        for suffix, msg in latest:
            k = keys.latest_key(self.vehicle, suffix)
            if query.key_expr.intersects(k):
                try:
                    query.reply(k, msg.to_json(), encoding=json_encoding(msg.SCHEMA))
                except (zenoh.ZError, orjson.JSONEncodeError) as e:
                    log.warning("telemetry: reply %s failed: %s", k, e)


# ---------------------------------------------------------------------------------------------
# subscriber


@dataclass(frozen=True)
class Received:
    """One sample as a subscriber got it.

    ``kind`` is ``"put"`` or ``"delete"`` for data, ``"alive"`` or ``"gone"`` for a liveliness
    token appearing or disappearing, ``"reply"`` for a queryable's answer. ``rx_time_s`` is
    ``time.time()`` at reception.
    """

    key: str
    schema: str | None
    payload: bytes
    kind: str
    rx_time_s: float

    def json(self) -> Any:
        """The payload decoded as JSON.

        Returns
        -------
        Any
            The decoded value.
        """
        return orjson.loads(self.payload)

    @property
    def vehicle(self) -> str | None:
        """The vehicle in the key, or None for a key outside ``tpf/``."""
        split = keys.split_key(self.key)
        return None if split is None else split[0]

    @property
    def suffix(self) -> str | None:
        """The key after ``tpf/<vehicle>/`` (``latest/`` removed from replies)."""
        split = keys.split_key(self.key)
        return None if split is None else split[1]


def _received(sample: zenoh.Sample, kind: str | None = None) -> Received:
    if kind is None:
        kind = "put" if sample.kind == zenoh.SampleKind.PUT else "delete"
    return Received(
        key=str(sample.key_expr),
        schema=schema_of(sample.encoding),
        payload=sample.payload.to_bytes(),
        kind=kind,
        rx_time_s=time.time(),
    )


class TelemetrySubscriber:
    """Subscribes to key expressions (and liveliness) and hands samples to asyncio.

    Zenoh's callbacks copy the sample and pass it with ``loop.call_soon_threadsafe`` into a
    bounded queue; when the consumer falls behind the oldest sample is dropped (``drops``).
    Iterate with ``async for s in sub`` or ``await sub.recv()``.

    Parameters
    ----------
    config : ZenohConfig, optional
        The session's configuration (default: :meth:`ZenohConfig.viewer`).
    key_exprs : sequence of str
        Key expressions to subscribe to (default: every vehicle's telemetry).
    liveliness : str, optional
        A key expression whose liveliness tokens to follow (``alive``/``gone`` samples);
        None: none.
    queue_size : int
        Samples held for the consumer; the oldest is dropped beyond it.
    """

    def __init__(
        self,
        config: ZenohConfig | None = None,
        key_exprs: Sequence[str] = (ALL_VEHICLES,),
        *,
        liveliness: str | None = ALL_ALIVE,
        queue_size: int = 8192,
    ) -> None:
        self.config = config if config is not None else ZenohConfig.viewer()
        self.key_exprs = tuple(key_exprs)
        self.liveliness = liveliness
        self.queue_size = queue_size
        self.drops = 0
        self._queue: asyncio.Queue[Received] | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._session: zenoh.Session | None = None
        self._subs: list[zenoh.Subscriber[None]] = []
        self._closed = False

    async def __aenter__(self) -> TelemetrySubscriber:
        self._loop = asyncio.get_running_loop()
        self._queue = asyncio.Queue(maxsize=self.queue_size)
        self._closed = False
        self._session = await asyncio.to_thread(zenoh.open, self.config.to_zenoh())
        try:
            for ke in self.key_exprs:
                self._subs.append(self._session.declare_subscriber(ke, self._on_sample))
            if self.liveliness is not None:
                self._subs.append(
                    self._session.liveliness().declare_subscriber(
                        self.liveliness, self._on_liveliness, history=True
                    )
                )
        except zenoh.ZError:
            await self._close()
            raise
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        await self._close()

    async def _close(self) -> None:
        self._closed = True
        session, self._session = self._session, None
        subs, self._subs = self._subs, []
        if session is not None:
            def close() -> None:
                for s in subs:
                    s.undeclare()
                session.close()

            await asyncio.to_thread(close)

    # callbacks: Zenoh threads
    def _on_sample(self, sample: zenoh.Sample) -> None:
        self._hand_over(_received(sample))

    def _on_liveliness(self, sample: zenoh.Sample) -> None:
        kind = "alive" if sample.kind == zenoh.SampleKind.PUT else "gone"
        self._hand_over(_received(sample, kind))

    def _hand_over(self, item: Received) -> None:
        loop = self._loop
        if self._closed or loop is None:
            return
        # RuntimeError: the loop closed under us while the subscriber shuts down
        with contextlib.suppress(RuntimeError):
            loop.call_soon_threadsafe(self._enqueue, item)

    # event loop
    def _enqueue(self, item: Received) -> None:
        q = self._queue
        if q is None:
            return
        if q.full():
            q.get_nowait()
            self.drops += 1
        q.put_nowait(item)

    async def recv(self) -> Received:
        """The next sample (waits for it).

        Returns
        -------
        Received
            The sample.

        Raises
        ------
        RuntimeError
            Used outside ``async with``.
        """
        if self._queue is None:
            raise RuntimeError("TelemetrySubscriber used outside 'async with'")
        return await self._queue.get()

    def __aiter__(self) -> TelemetrySubscriber:
        return self

    async def __anext__(self) -> Received:
        return await self.recv()

    async def query(self, selector: str, timeout_s: float = 2.0) -> list[Received]:
        """Asks the queryables (e.g. ``tpf/*/latest/**``); returns the replies that came.

        Parameters
        ----------
        selector : str
            The query's selector.
        timeout_s : float
            Wall-clock wait [s] for the replies.

        Returns
        -------
        list of Received
            The replies (kind ``reply``).
        """
        session = self._session
        if session is None:
            raise RuntimeError("TelemetrySubscriber used outside 'async with'")

        def get() -> list[Received]:
            out = []
            for reply in session.get(selector, timeout=timeout_s):
                if reply.ok is not None:
                    out.append(_received(reply.ok, "reply"))
            return out

        return await asyncio.to_thread(get)
