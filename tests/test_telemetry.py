"""Zenoh telemetry with real sessions: a publisher in a spawned process, subscribers here.

Loopback only: ``unixsock-stream`` endpoints in the test's tmp dir, scouting off; every session
is opened with ``async with`` and so closed.
"""

from __future__ import annotations

import asyncio
import math
import multiprocessing as mp
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from multiprocessing.synchronize import Event as MpEvent
from pathlib import Path

import jsonschema
import pytest
import zenoh

from tpf_offboard.telemetry import keys, synthetic
from tpf_offboard.telemetry.schemas import (
    EventMsg,
    MissionMsg,
    StatusMsg,
    TelemetryMsg,
    TruthMsg,
)
from tpf_offboard.telemetry.zenoh_io import (
    Received,
    TelemetryPublisher,
    TelemetrySubscriber,
    ZenohConfig,
    schema_of,
)

RATE_HZ = 20.0
LIVE_KEYS = (keys.STATE, keys.TRANSVERSE, keys.SETPOINT, keys.STATUS, keys.EVENT, keys.TRUTH,
             keys.MISSION)


def expected(k: int, vehicle: str) -> dict[str, TelemetryMsg]:
    """What the test publisher sends on tick ``k``: every key, values a function of ``k``."""
    t = k / RATE_HZ
    out = dict(synthetic.sample(t, vehicle))
    out[keys.STATUS] = synthetic.status(t, vehicle, drops=0, ticks=k)
    out[keys.EVENT] = EventMsg(t, "info", f"tick {k}")
    out[keys.MISSION] = synthetic.mission()
    return out


async def _publish_all(endpoint: str, vehicle: str, stop: MpEvent) -> None:
    async with TelemetryPublisher(vehicle, ZenohConfig.hub([endpoint])) as pub:
        k = 0
        while not stop.is_set():
            for suffix, msg in expected(k, vehicle).items():
                pub.publish(suffix, msg)
            k += 1
            await asyncio.sleep(1.0 / RATE_HZ)


def publisher_main(endpoint: str, vehicle: str, stop: MpEvent) -> None:
    """Spawned process: publishes every key at RATE_HZ until ``stop`` is set."""
    asyncio.run(_publish_all(endpoint, vehicle, stop))


@pytest.fixture
def endpoint() -> Iterator[str]:
    # unix socket paths are limited to ~107 bytes: pytest's tmp_path can be longer
    short = Path("/tmp") / f"tpf-test-{os.getpid()}-{time.monotonic_ns() % 10**9}.sock"
    yield f"unixsock-stream/{short}"
    for p in (short, short.with_name(short.name + ".lock")):  # Zenoh's lock file too
        p.unlink(missing_ok=True)


@pytest.fixture
def publisher(endpoint: str) -> Iterator[tuple[mp.process.BaseProcess, MpEvent]]:
    ctx = mp.get_context("spawn")
    stop = ctx.Event()
    proc = ctx.Process(target=publisher_main, args=(endpoint, "t1", stop), daemon=True)
    proc.start()
    yield proc, stop
    stop.set()
    proc.join(10)
    if proc.is_alive():
        proc.kill()
        proc.join()


async def _until(sub: TelemetrySubscriber, pred: object, timeout_s: float) -> list[Received]:
    """Receives until ``pred(received)`` is true; returns everything received."""
    got: list[Received] = []
    deadline = time.monotonic() + timeout_s
    while True:
        left = deadline - time.monotonic()
        if left <= 0:
            raise AssertionError(f"timed out; got {sorted({(r.key, r.kind) for r in got})}")
        try:
            r = await asyncio.wait_for(sub.recv(), left)
        except TimeoutError:
            continue
        got.append(r)
        if pred(r):  # type: ignore[operator]
            return got


def test_every_key_arrives_with_schema_and_late_joiner_and_liveliness(
    endpoint: str, publisher: tuple[mp.process.BaseProcess, MpEvent], tmp_path: Path
) -> None:
    proc, stop = publisher

    async def main() -> None:
        async with TelemetrySubscriber(ZenohConfig.viewer([endpoint])) as sub:
            # the token appears with the publisher's session
            await _until(sub, lambda r: r.kind == "alive" and r.key == "tpf/t1/alive", 20.0)
            seen: dict[str, Received] = {}

            def all_seen(r: Received) -> bool:
                if r.kind == "put" and r.suffix is not None:
                    seen.setdefault(r.suffix, r)
                return all(k in seen for k in LIVE_KEYS)

            await _until(sub, all_seen, 10.0)
            for suffix in LIVE_KEYS:
                r = seen[suffix]
                cls = keys.CHANNELS[suffix]
                assert r.key == f"tpf/t1/{suffix}"
                assert r.schema == cls.SCHEMA
                data = r.json()
                jsonschema.validate(data, cls.json_schema())
                msg = cls.from_dict(data)
                # values: the publisher's tick is recoverable from t_s (or from the event text)
                if isinstance(msg, MissionMsg):
                    assert msg == synthetic.mission()
                    continue
                k = round(msg.t_s * RATE_HZ)  # type: ignore[attr-defined]
                assert msg == expected(k, "t1")[suffix]

            # a late joiner (own session, configured from a JSON5 file) asks the queryable
            cfg_file = tmp_path / "viewer.json5"
            cfg_file.write_text(
                "{ mode: 'peer', // JSON5 comment\n"
                f"  connect: {{ endpoints: ['{endpoint}'] }}, listen: {{ endpoints: [] }},\n"
                "  scouting: { multicast: { enabled: false }, gossip: { enabled: false } } }\n"
            )
            async with TelemetrySubscriber(ZenohConfig.from_file(cfg_file), key_exprs=(),
                                           liveliness=None) as late:
                replies: list[Received] = []
                for _ in range(20):  # the late session's connection may take a moment
                    replies = await late.query("tpf/*/latest/**", timeout_s=2.0)
                    if replies:
                        break
                    await asyncio.sleep(0.2)
            by_suffix = {r.suffix: r for r in replies}
            assert set(LIVE_KEYS) <= set(by_suffix), by_suffix.keys()
            st = StatusMsg.from_json(by_suffix[keys.STATUS].payload)
            assert by_suffix[keys.STATUS].schema == "tpf.Status"
            assert by_suffix[keys.STATUS].key == "tpf/t1/latest/telemetry/status"
            assert st.vehicle == "t1" and st.phase in ("takeoff", "follow")
            mission = MissionMsg.from_json(by_suffix[keys.MISSION].payload)
            assert by_suffix[keys.MISSION].schema == "tpf.Mission"
            assert len(mission.path_points_m) == 301
            assert mission.max_thrust_n == 16.0

            # the token disappears when the publisher stops ...
            stop.set()
            t0 = time.monotonic()
            await _until(sub, lambda r: r.kind == "gone" and r.key == "tpf/t1/alive", 10.0)
            gone_after_stop_s = time.monotonic() - t0
            print(f"liveliness: token gone {gone_after_stop_s * 1e3:.0f} ms after the stop")
            assert gone_after_stop_s < 5.0
        await asyncio.to_thread(proc.join, 10)
        assert proc.exitcode == 0

    asyncio.run(main())


def test_liveliness_token_disappears_when_publisher_is_killed(endpoint: str) -> None:
    ctx = mp.get_context("spawn")
    stop = ctx.Event()
    proc = ctx.Process(target=publisher_main, args=(endpoint, "k1", stop), daemon=True)

    async def main() -> float:
        async with TelemetrySubscriber(ZenohConfig.viewer([endpoint]),
                                       key_exprs=("tpf/k1/telemetry/state",)) as sub:
            proc.start()
            await _until(sub, lambda r: r.kind == "alive" and r.key == "tpf/k1/alive", 20.0)
            await _until(sub, lambda r: r.kind == "put", 10.0)
            assert proc.pid is not None
            os.kill(proc.pid, signal.SIGKILL)
            t0 = time.monotonic()
            await _until(sub, lambda r: r.kind == "gone" and r.key == "tpf/k1/alive", 15.0)
            return time.monotonic() - t0

    try:
        gone_s = asyncio.run(main())
    finally:
        proc.join(10)
    assert proc.exitcode == -signal.SIGKILL
    print(f"liveliness: token gone {gone_s * 1e3:.0f} ms after kill -9")
    # the socket closes with the process: no waiting for the 10 s lease
    assert gone_s < 5.0


class _BlockedPublisher(TelemetryPublisher):
    """A publisher whose network put blocks until released (a stalled link)."""

    def __init__(self, *args: object, **kwargs: object) -> None:
        super().__init__(*args, **kwargs)  # type: ignore[arg-type]
        self.release = threading.Event()
        self.put_t_s: list[float] = []

    def _put(self, pub: zenoh.Publisher, payload: bytes, msg: TelemetryMsg) -> None:
        self.release.wait()
        self.put_t_s.append(msg.t_s)  # type: ignore[attr-defined]
        super()._put(pub, payload, msg)


def test_publish_never_blocks_and_drops_oldest(endpoint: str) -> None:
    n, q = 2000, 64

    async def main() -> tuple[float, _BlockedPublisher]:
        pub = _BlockedPublisher("d1", ZenohConfig.hub([endpoint]), queue_size=q)
        async with pub:
            worst = 0.0
            for k in range(n):
                msg = EventMsg(float(k), "info", "x")
                t0 = time.perf_counter()
                pub.publish(keys.EVENT, msg)
                worst = max(worst, time.perf_counter() - t0)
                if k == 0:
                    # let the worker take the first sample and block in put with it
                    for _ in range(100):
                        if pub.stats().queue_depth == 0:
                            break
                        await asyncio.sleep(0.01)
            st = pub.stats()
            assert st.queue_depth == q
            assert st.dropped == n - 1 - q  # one is stuck in put, q wait, the rest dropped
            pub.release.set()
        return worst, pub

    worst_s, pub = asyncio.run(main())
    print(f"drop-oldest: slowest publish() {worst_s * 1e6:.0f} us with the put blocked")
    # publish() never waits for the stalled put: the put is released only after the loop, so a
    # blocking publish() would never have returned. The bound only catches a publish() that
    # waits on something else (a lock, a timeout); 0.5 s is headroom for a loaded machine's
    # scheduler (a 5 ms bound failed at 6.35 ms with two test suites on two cores)
    assert worst_s < 0.5, f"publish() took {worst_s * 1e3:.2f} ms"
    st = pub.stats()
    assert st.published == q + 1 and st.put_errors == 0 and st.queue_depth == 0
    # the stuck one, then the newest q: the oldest were dropped
    assert pub.put_t_s == [0.0, *[float(k) for k in range(n - q, n)]]


def test_plant_attached_as_client_reaches_viewer_through_hub(endpoint: str) -> None:
    """The documented single-machine topology: hub peer, plant client, viewer peer."""

    async def main() -> list[Received]:
        async with (
            TelemetryPublisher("h1", ZenohConfig.hub([endpoint])) as hub,
            TelemetryPublisher("h1", ZenohConfig.attached([endpoint]), role="plant") as plant,
            TelemetrySubscriber(ZenohConfig.viewer([endpoint])) as sub,
        ):
            truth = TruthMsg(1.5, (1, 2, 3), (0, 0, 0), (1, 2, 4), (0, 0, 0), (0, 0, 0),
                             (0, 0, 0), 2.0, 0.0, True)
            got: list[Received] = []
            deadline = time.monotonic() + 10
            while time.monotonic() < deadline:
                plant.publish(keys.TRUTH, truth)
                hub.publish(keys.STATUS, synthetic.status(1.5, "h1", 0, 1))
                await asyncio.sleep(0.1)
                while True:
                    try:
                        got.append(sub._queue.get_nowait())  # type: ignore[union-attr]
                    except asyncio.QueueEmpty:
                        break
                if {r.suffix for r in got if r.kind == "put"} >= {keys.TRUTH, keys.STATUS}:
                    break
            return got

    got = asyncio.run(main())
    puts = {r.suffix: r for r in got if r.kind == "put"}
    assert puts[keys.TRUTH].schema == "tpf.Truth"
    assert TruthMsg.from_json(puts[keys.TRUTH].payload).load_pos_m == (1.0, 2.0, 3.0)
    alive = {r.key for r in got if r.kind == "alive"}
    assert {"tpf/h1/alive", "tpf/h1/alive/plant"} <= alive


def test_tpf_echo_prints_samples(endpoint: str,
                                 publisher: tuple[mp.process.BaseProcess, MpEvent]) -> None:
    out = subprocess.run(
        [sys.executable, "-m", "tpf_offboard.tools.echo", "tpf/t1/telemetry/status",
         "--connect", endpoint, "--count", "3", "--latest", "--json"],
        capture_output=True, text=True, timeout=60, check=True,
    )
    lines = out.stdout.strip().splitlines()
    live = [ln for ln in lines if ln.startswith("tpf/t1/telemetry/status [tpf.Status] {")]
    assert len(live) == 3, out.stdout
    ts = [StatusMsg.from_json(ln.split("] ", 1)[1]).t_s for ln in live]
    assert ts == sorted(ts) and all(math.isfinite(t) for t in ts)
    assert "tpf/t1/alive" not in out.stdout  # liveliness only with --alive


def test_schema_of() -> None:
    assert schema_of(zenoh.Encoding.APPLICATION_JSON.with_schema("tpf.State")) == "tpf.State"
    assert schema_of("application/json") is None
    assert schema_of(None) is None


def test_router_and_clients_from_json5_files(endpoint: str, tmp_path: Path) -> None:
    """The documented multi-machine setup, on loopback: a router, companion and viewer as its
    clients, both configured by a JSON5 file (here the same one)."""
    router_cfg = zenoh.Config.from_json5(
        f"{{ mode: 'router', listen: {{ endpoints: ['{endpoint}'] }},"
        " scouting: { multicast: { enabled: false }, gossip: { enabled: false } } }")
    client_file = tmp_path / "client.json5"
    client_file.write_text(
        "{\n  mode: 'client',\n"
        f"  connect: {{ endpoints: ['{endpoint}'] }},\n"
        "  scouting: { multicast: { enabled: false } },\n}\n")

    async def main() -> Received:
        async with (
            TelemetryPublisher("r1", ZenohConfig.from_file(client_file)) as pub,
            TelemetrySubscriber(ZenohConfig.from_file(client_file),
                                key_exprs=("tpf/r1/telemetry/status",)) as sub,
        ):
            r: Received | None = None
            deadline = time.monotonic() + 10
            while r is None and time.monotonic() < deadline:
                pub.publish(keys.STATUS, synthetic.status(2.0, "r1", 0, 7))
                try:
                    got = await asyncio.wait_for(sub.recv(), 0.2)
                except TimeoutError:
                    continue
                if got.kind == "put":
                    r = got
            assert r is not None
            return r

    with zenoh.open(router_cfg):
        r = asyncio.run(main())
    assert r.schema == "tpf.Status"
    assert StatusMsg.from_json(r.payload).counters == {"ticks": 7}
