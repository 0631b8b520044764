"""Flight logs: MCAP files with one JSON-schema channel per telemetry key, and Foxglove's 3D.

Each telemetry channel's topic is the key suffix (``telemetry/state``, ``truth/state``,
``mission``, ..., see :mod:`tpf_offboard.telemetry.keys`), its schema the message's JSON Schema
(encoding ``jsonschema``) and its messages the same JSON as on Zenoh. Beside them, the 3D topics
of :mod:`tpf_offboard.telemetry.foxglove` (``3d/scene``, ``3d/path``, ``3d/tf``, the poses; the
truth under ``3d/truth/``) carry Foxglove's well-known schemas (protobuf, as foxglove-sdk encodes
them), so Foxglove's 3D panel draws the flight.

Every message is stamped on the vehicle clock: ``log_time`` and ``publish_time`` are the
message's ``t_s`` [ns]; a message without one (the mission) gets the newest vehicle time the log
has seen (0 before any). The wall clock is in channel ``log/clock`` (:class:`LogClockMsg`, one
message per flush: the vehicle time and the Unix time of the flush) and in the ``tpf``
metadata (``created_unix_s``).

Chunks are compressed with zstd (``compression``; a lockstep circle flight's log went from 19.1
to 7.1 MB, docs/foxglove.md "Size"); the readers read compressed and uncompressed logs alike
(each MCAP chunk record says how it is compressed).

Crash safety: chunks are closed and the file flushed at least every ``flush_interval_s``
(0.5 s by default) by a background thread, so a ``kill -9`` loses at most the samples of the
last interval; :func:`read_log` reads such a truncated file (no summary, no footer, maybe a
partial last record) up to its last complete chunk.

A full disk (or any failing write) stops the log, never the flight: the writer keeps what it
had flushed, cuts the file back to the end of the last complete flush (a failed flush can leave
its chunk whole on disk with only its index missing, which a reader would still read), drops
what comes after (counted in ``dropped``), records where it stopped
(:attr:`FlightLogWriter.stopped`: the error, the messages and the last ``t_s`` safely in the
file) and reports it once through ``on_error``.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import math
import os
import struct
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import IO, Annotated, Any, ClassVar, Final, Literal, cast

import orjson
from mcap.exceptions import McapError
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from tpf_offboard.telemetry.foxglove import FoxgloveMessage, SceneBuilder, time_ns
from tpf_offboard.telemetry.schemas import TelemetryMsg, json_schema_text

#: MCAP profile (none: plain JSON channels)
PROFILE: Final = ""
LIBRARY: Final = "tpf-offboard"
# chunks close at each flush; this size (never reached between two flushes at telemetry rates)
# only bounds a chunk if the flusher falls far behind
_CHUNK_BYTES: Final = 8 * 1024 * 1024
#: topic of the wall-clock records
CLOCK_TOPIC: Final = "log/clock"
#: chunk compression of a log (the MCAP names)
Compression = Literal["zstd", "lz4", "none"]
_COMPRESSION: Final[dict[str, CompressionType]] = {
    "zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}


class _LogFile:
    """The log's file: ``write`` writes all its bytes or raises (the MCAP writer ignores a
    short count), nothing is buffered here (the writer hands over whole records at each flush),
    and ``cut_back`` returns the file to a size it had (after a failed write)."""

    def __init__(self, path: Path) -> None:
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        self._pos = 0

    def write(self, data: bytes) -> int:
        view = memoryview(data)
        while view:
            n = os.write(self._fd, view)
            self._pos += n
            view = view[n:]
        return len(data)

    def tell(self) -> int:
        return self._pos

    def flush(self) -> None:
        """Nothing to do: every ``write`` is already in the OS."""

    def cut_back(self, size: int) -> None:
        os.ftruncate(self._fd, size)
        os.lseek(self._fd, size, os.SEEK_SET)
        self._pos = size

    def close(self) -> None:
        os.close(self._fd)


@dataclass(frozen=True)
class LogClockMsg(TelemetryMsg):
    """The wall clock at a flush of the flight log (maps the vehicle clock to Unix time)."""

    SCHEMA: ClassVar[str] = "tpf.LogClock"

    t_s: Annotated[float, "newest vehicle time [s] in the log at the flush"]
    wall_unix_ns: Annotated[int, "wall clock [ns since the Unix epoch] at the flush"]


@dataclass(frozen=True)
class LogStopped:
    """Where a log stopped because a write failed: everything up to ``messages_kept`` messages
    (the last of them at ``last_t_s`` [s, mission clock]) is in the
    file, readable by :func:`read_log`; nothing after it is."""

    path: str
    error: str
    messages_kept: int
    last_t_s: float | None

    def describe(self) -> str:
        """The one line that tells the user where the log stopped and why."""
        at = f"t = {self.last_t_s:.3f} s" if self.last_t_s is not None else "no timed message"
        return (f"flight log {self.path}: write failed ({self.error}); logging stopped after "
                f"{self.messages_kept} messages ({at}); the flight goes on without a log")


class FlightLogWriter:
    """Writes an MCAP flight log as the flight goes.

    Use ``with FlightLogWriter(path) as log: log.write("telemetry/state", msg)`` (or
    ``async with``, which opens and finishes the file in a worker thread). ``write`` only
    appends the (immutable) message to a queue, so a control loop never waits for the disk;
    the flusher thread encodes, writes a chunk and flushes the file every ``flush_interval_s``.

    Parameters
    ----------
    path : str or pathlib.Path
        The MCAP file (created, its folder too; overwritten).
    vehicle : str
        Vehicle name, in the metadata and every channel's metadata.
    flush_interval_s : float
        Longest time [s, wall clock] a message waits in memory: what a crash can lose.
    metadata : dict of str to str, optional
        More entries of the ``tpf`` metadata record.
    compression : {"zstd", "lz4", "none"}
        Chunk compression (``none``: the plain layout of the first logs).
    """

    def __init__(
        self,
        path: str | Path,
        *,
        vehicle: str = "",
        flush_interval_s: float = 0.5,
        metadata: dict[str, str] | None = None,
        compression: Compression = "zstd",
    ) -> None:
        self.path = Path(path)
        self.compression = compression
        self.vehicle = vehicle
        self.flush_interval_s = flush_interval_s
        self.metadata = dict(metadata or {})
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._file: _LogFile | None = None
        self._writer: Writer | None = None
        self._channels: dict[str, int] = {}
        self._schemas: dict[str, int] = {}
        self._pending: collections.deque[tuple[str, TelemetryMsg, int | None]] = (
            collections.deque())
        self._scene = SceneBuilder()
        #: newest vehicle time [ns] written (what a message without t_s is stamped with)
        self._clock_ns = 0
        self._thread: threading.Thread | None = None
        #: messages given to write() / written to the file so far
        self.messages = 0
        self._written = 0
        #: set when a write failed (disk full...): the log ends there, the flight goes on
        self.stopped: LogStopped | None = None
        #: messages not logged because the log had stopped
        self.dropped = 0
        #: called once, from the flusher thread, with :attr:`stopped` when a write fails
        self.on_error: Callable[[LogStopped], None] | None = None
        # what the last successful flush made durable (the file is good up to there)
        self._kept = 0
        self._kept_t_s: float | None = None
        self._batch_t_s: float | None = None
        #: the file's size after the last complete flush
        self._good_bytes = 0

    # -- lifetime ------------------------------------------------------------------------------

    def __enter__(self) -> FlightLogWriter:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = _LogFile(self.path)  # closed in __exit__
        self._writer = Writer(cast(IO[Any], self._file), chunk_size=_CHUNK_BYTES,
                              compression=_COMPRESSION[self.compression])
        self._writer.start(profile=PROFILE, library=LIBRARY)
        meta = {"vehicle": self.vehicle, "created_unix_s": f"{time.time():.3f}", **self.metadata}
        self._writer.add_metadata("tpf", meta)
        self._writer.flush()
        self._good_bytes = self._file.tell()
        self._stop.clear()
        self._thread = threading.Thread(target=self._flusher, name="tpf-flightlog", daemon=True)
        self._thread.start()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        self.flush()
        with self._lock:
            try:
                if self._writer is not None and self.stopped is None:
                    self._writer.finish()
            except OSError as exc:
                self._stop_logging(exc)
            finally:
                self._writer = None
                if self._file is not None:
                    try:
                        self._file.close()
                    except OSError as exc:  # a close can report a failed write-back (NFS)
                        self._stop_logging(exc)
                    self._file = None

    async def __aenter__(self) -> FlightLogWriter:
        return await asyncio.to_thread(self.__enter__)

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        await asyncio.to_thread(self.__exit__, exc_type, exc, tb)

    # -- writing -------------------------------------------------------------------------------

    def write(self, topic: str, msg: TelemetryMsg, log_time_ns: int | None = None) -> None:
        """Queues ``msg`` for channel ``topic`` (a key suffix such as ``telemetry/state``);
        ``log_time_ns`` defaults to the message's vehicle time (see the module docstring).

        Parameters
        ----------
        topic : str
            The channel: a key suffix (:mod:`tpf_offboard.telemetry.keys`).
        msg : TelemetryMsg
            The message.
        log_time_ns : int, optional
            The record's log time [ns]; default: the message's vehicle time ``t_s``.

        Raises
        ------
        RuntimeError
            Used outside its ``with`` block.
        """
        if self._writer is None:
            raise RuntimeError("FlightLogWriter used outside 'with'")
        if self.stopped is not None:
            self.dropped += 1
            return
        self._pending.append((topic, msg, log_time_ns))
        self.messages += 1

    def _add(self, w: Writer, topic: str, msg: TelemetryMsg, log_ns: int | None) -> None:
        t_s = getattr(msg, "t_s", None)
        # MCAP times are unsigned: a missing, negative or non-finite t_s gets the log's clock
        if isinstance(t_s, int | float) and math.isfinite(t_s) and t_s >= 0:
            pub_ns = time_ns(t_s)
            self._clock_ns = max(self._clock_ns, pub_ns)
        else:
            pub_ns = self._clock_ns
        channel_id = self._channels.get(topic)
        if channel_id is None:
            channel_id = self._register(w, topic, msg)
        w.add_message(channel_id, log_time=pub_ns if log_ns is None else log_ns,
                      data=msg.to_json(), publish_time=pub_ns, sequence=self._written)
        self._written += 1
        if topic != CLOCK_TOPIC and isinstance(t_s, int | float) and math.isfinite(t_s):
            self._batch_t_s = float(t_s)
        for fm in self._scene.feed(topic, msg):
            self._add_foxglove(w, fm)

    def _add_foxglove(self, w: Writer, fm: FoxgloveMessage) -> None:
        channel_id = self._channels.get(fm.topic)
        if channel_id is None:
            schema = type(fm.message).get_schema()
            schema_id = self._schemas.get(schema.name)
            if schema_id is None:
                schema_id = w.register_schema(schema.name, schema.encoding, schema.data)
                self._schemas[schema.name] = schema_id
            channel_id = w.register_channel(fm.topic, schema.encoding, schema_id,
                                            metadata={"vehicle": self.vehicle})
            self._channels[fm.topic] = channel_id
        w.add_message(channel_id, log_time=fm.t_ns, data=fm.message.encode(),
                      publish_time=fm.t_ns, sequence=self._written)
        self._written += 1

    def _register(self, w: Writer, topic: str, msg: TelemetryMsg) -> int:
        schema_id = self._schemas.get(msg.SCHEMA)
        if schema_id is None:
            schema_id = w.register_schema(msg.SCHEMA, "jsonschema", json_schema_text(type(msg)))
            self._schemas[msg.SCHEMA] = schema_id
        channel_id = w.register_channel(topic, "json", schema_id,
                                        metadata={"vehicle": self.vehicle})
        self._channels[topic] = channel_id
        return channel_id

    def flush(self) -> None:
        """Writes the queued messages as a chunk and flushes the file to the OS (it then
        survives a process kill). Called by the flusher thread; callable from any thread."""
        with self._lock:
            w = self._writer
            if w is None or not self._pending or self.stopped is not None:
                return
            n = 0
            try:
                while self._pending:
                    topic, msg, log_ns = self._pending.popleft()
                    n += 1
                    self._add(w, topic, msg, log_ns)
                self._add(w, CLOCK_TOPIC, LogClockMsg(self._clock_ns / 1e9, time.time_ns()),
                          None)
                w.flush()
            except OSError as exc:
                self._stop_logging(exc, n)
                return
            self._kept += n
            self._kept_t_s = self._batch_t_s if self._batch_t_s is not None else self._kept_t_s
            if self._file is not None:
                self._good_bytes = self._file.tell()

    def _stop_logging(self, exc: OSError, lost: int = 0) -> None:
        """After a failed write (lock held): keep what is in the file, drop the rest (``lost``
        messages of the failed chunk and those still queued), say so once."""
        if self.stopped is not None:
            return
        if self._file is not None:
            # what the failed flush did write (a whole chunk, say, without its index) goes too,
            # so the file holds exactly the messages_kept it is reported to; shrinking a file
            # needs no space
            with contextlib.suppress(OSError):
                self._file.cut_back(self._good_bytes)
        self.dropped += len(self._pending) + lost
        self._pending.clear()
        self.stopped = LogStopped(str(self.path), exc.strerror or str(exc), self._kept,
                                  self._kept_t_s)
        if self.on_error is not None:
            self.on_error(self.stopped)

    def _flusher(self) -> None:
        while not self._stop.wait(self.flush_interval_s):
            self.flush()


# ---------------------------------------------------------------------------------------------
# reading


@dataclass(frozen=True)
class LogRecord:
    """One message of a log: its topic, schema name, times [ns] and decoded JSON."""

    topic: str
    schema: str
    log_time_ns: int
    publish_time_ns: int
    data: dict[str, Any]


# what a truncated or half-written file raises part-way through its records
_TRUNCATION_ERRORS: Final = (McapError, ValueError, struct.error, EOFError)


def _messages(path: str | Path) -> Iterator[tuple[Message, Channel, Schema | None]]:
    """Every message of the log in file order with its channel and schema (the one record
    loop of the readers), compressed chunks or not, stopping quietly where a truncated file
    ends."""
    with open(path, "rb") as f:
        schemas: dict[int, Schema] = {}
        channels: dict[int, Channel] = {}
        records = StreamReader(f, validate_crcs=True).records
        while True:
            try:
                rec = next(records)
            except StopIteration:
                return
            except _TRUNCATION_ERRORS:
                return
            if isinstance(rec, Schema):
                schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                channels[rec.id] = rec
            elif isinstance(rec, Message):
                ch = channels.get(rec.channel_id)
                if ch is not None:
                    yield rec, ch, schemas.get(ch.schema_id)


def iter_log(path: str | Path) -> Iterator[LogRecord]:
    """The log's JSON messages in file order, stopping quietly where a truncated file ends.

    Parameters
    ----------
    path : str or pathlib.Path
        An MCAP flight log (chunks compressed or not; complete or cut short by a crash).

    Yields
    ------
    LogRecord
        Topic, schema name, log and publish time [ns, vehicle clock] and the decoded JSON of
        each message of a JSON channel (the 3D channels: :func:`iter_raw`).
    """
    for rec, ch, sc in _messages(path):
        if ch.message_encoding == "json":
            yield LogRecord(ch.topic, sc.name if sc else "", rec.log_time, rec.publish_time,
                            orjson.loads(rec.data))


@dataclass(frozen=True)
class RawRecord:
    """One message of any channel, undecoded: topic, schema (name, encoding, data), message
    encoding, log time [ns] and the message bytes."""

    topic: str
    schema_name: str
    schema_encoding: str
    schema_data: bytes
    message_encoding: str
    log_time_ns: int
    data: bytes


def iter_raw(path: str | Path) -> Iterator[RawRecord]:
    """Every message of the log (the 3D channels too) in file order, undecoded.

    Parameters
    ----------
    path : str or pathlib.Path
        An MCAP flight log (as :func:`iter_log`).

    Yields
    ------
    RawRecord
        Each message with its channel's topic, schema and encoding, log time [ns] and bytes.
    """
    for rec, ch, sc in _messages(path):
        yield RawRecord(ch.topic, sc.name if sc else "", sc.encoding if sc else "",
                        sc.data if sc else b"", ch.message_encoding, rec.log_time, rec.data)


def read_log(path: str | Path) -> dict[str, list[dict[str, Any]]]:
    """``{topic: [message dict, ...]}`` in write order (also from a truncated file).

    Parameters
    ----------
    path : str or pathlib.Path
        An MCAP flight log.

    Returns
    -------
    dict of str to list of dict
        The decoded messages of each topic (key suffix), as plain JSON values.
    """
    out: dict[str, list[dict[str, Any]]] = {}
    for rec in iter_log(path):
        out.setdefault(rec.topic, []).append(rec.data)
    return out


def read_log_metadata(path: str | Path) -> dict[str, str]:
    """The ``tpf`` metadata record (vehicle, creation time, whatever the writer added).

    Parameters
    ----------
    path : str or pathlib.Path
        An MCAP flight log.

    Returns
    -------
    dict of str to str
        The metadata; empty when the file has none (or is cut before it).
    """
    with open(path, "rb") as f, contextlib.suppress(*_TRUNCATION_ERRORS):
        for rec in StreamReader(f).records:
            if isinstance(rec, Metadata) and rec.name == "tpf":
                return dict(rec.metadata)
    return {}
