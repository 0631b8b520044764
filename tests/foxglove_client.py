"""A Foxglove WebSocket client for the tests (protocol ``foxglove.websocket.v1``, which
foxglove-sdk names ``foxglove.sdk.v1``, spoken with the ``websockets`` package) and a protobuf
decoder working from the schemas the server or the log gives (a ``FileDescriptorSet``), so
nothing is decoded with the writer's own classes."""

from __future__ import annotations

import asyncio
import base64
import struct
from dataclasses import dataclass
from typing import Any

import orjson
import websockets
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from google.protobuf.message import Message

#: the protocol's names: foxglove-sdk >= 0.x servers answer only the second (the same protocol
#: renamed); the client offers both, as the Foxglove app does
SUBPROTOCOLS = ("foxglove.websocket.v1", "foxglove.sdk.v1")
OP_MESSAGE_DATA = 0x01
OP_TIME = 0x02


def protobuf_class(schema_name: str, descriptor_set: bytes) -> type[Message]:
    """The message class of ``schema_name`` built from a serialized ``FileDescriptorSet``."""
    fds = descriptor_pb2.FileDescriptorSet.FromString(descriptor_set)
    pool = descriptor_pool.DescriptorPool()
    pending = list(fds.file)
    while pending:  # add each file after its dependencies
        added = [f for f in pending if all(_has_file(pool, d) for d in f.dependency)]
        assert added, f"{schema_name}: unresolved dependencies in the schema"
        for f in added:
            pool.Add(f)
            pending.remove(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema_name))


def _has_file(pool: descriptor_pool.DescriptorPool, name: str) -> bool:
    try:
        pool.FindFileByName(name)
    except KeyError:
        return False
    return True


@dataclass
class Received:
    topic: str
    log_time_ns: int
    message: Any  # a decoded protobuf message, or a dict for JSON channels


class FoxgloveClient:
    """``async with FoxgloveClient(url) as c: await c.subscribe(["3d/scene"]); m = await
    c.next_message()``."""

    def __init__(self, url: str) -> None:
        self.url = url
        self.server_info: dict[str, Any] = {}
        self.channels: dict[str, dict[str, Any]] = {}  # topic -> advertised channel
        self.times_ns: list[int] = []
        self.subprotocol: str | None = None
        self._ws: Any = None
        self._subs: dict[int, tuple[str, Any]] = {}

    async def __aenter__(self) -> FoxgloveClient:
        self._ws = await websockets.connect(
            self.url, subprotocols=list(SUBPROTOCOLS), max_size=None)  # type: ignore[arg-type]
        self.subprotocol = self._ws.subprotocol
        assert self.subprotocol in SUBPROTOCOLS
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self._ws.close()

    async def _read(self) -> Any:
        frame = await self._ws.recv()
        if isinstance(frame, str):
            msg = orjson.loads(frame)
            if msg["op"] == "serverInfo":
                self.server_info = msg
            elif msg["op"] == "advertise":
                for ch in msg["channels"]:
                    self.channels[ch["topic"]] = ch
            return msg
        op = frame[0]
        if op == OP_TIME:
            self.times_ns.append(struct.unpack_from("<Q", frame, 1)[0])
            return None
        if op == OP_MESSAGE_DATA:
            sub_id, log_ns = struct.unpack_from("<IQ", frame, 1)
            topic, decode = self._subs[sub_id]
            return Received(topic, log_ns, decode(bytes(frame[13:])))
        return None

    async def wait_for_channels(self, topics: list[str], timeout_s: float) -> None:
        async def wait() -> None:
            while not all(t in self.channels for t in topics):
                await self._read()
        await asyncio.wait_for(wait(), timeout_s)

    async def subscribe(self, topics: list[str]) -> None:
        subs = []
        for topic in topics:
            ch = self.channels[topic]
            sub_id = len(self._subs) + 1
            if ch["encoding"] == "protobuf":
                cls = protobuf_class(ch["schemaName"], base64.b64decode(ch["schema"]))
                self._subs[sub_id] = (topic, cls.FromString)
            else:
                self._subs[sub_id] = (topic, orjson.loads)
            subs.append({"id": sub_id, "channelId": ch["id"]})
        await self._ws.send(orjson.dumps({"op": "subscribe", "subscriptions": subs}).decode())

    async def next_message(self, timeout_s: float) -> Received:
        async def wait() -> Received:
            while True:
                r = await self._read()
                if isinstance(r, Received):
                    return r
        return await asyncio.wait_for(wait(), timeout_s)
