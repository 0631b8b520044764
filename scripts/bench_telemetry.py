"""Benchmark: does telemetry fan-out delay a 200 Hz control loop?

An asyncio loop ticks at 200 Hz and publishes state, transverse and setpoint on every tick
(like the companion) through :class:`TelemetryPublisher`, listening on a loopback TCP endpoint.
The loop's tick-to-tick period is measured with no subscriber and with five subscriber processes
(each a :class:`TelemetrySubscriber` on ``tpf/**`` decoding every sample), alternating
``--repeats`` times. Prints p50/p99/max of the period, the cost of one ``publish()`` call and
what the subscribers received.

    .venv/bin/python scripts/bench_telemetry.py [--seconds 10] [--repeats 2] [--subscribers 5]
"""

from __future__ import annotations

import argparse
import asyncio
import multiprocessing as mp
import socket
import statistics
import sys
import time
from multiprocessing.queues import Queue as MpQueue
from multiprocessing.synchronize import Event as MpEvent

import numpy as np
import orjson

from tpf_offboard.telemetry import keys, synthetic
from tpf_offboard.telemetry.zenoh_io import TelemetryPublisher, TelemetrySubscriber, ZenohConfig

RATE_HZ = 200.0


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


async def _subscribe(endpoint: str, ready: MpEvent, stop: MpEvent, out: MpQueue[int]) -> None:
    n = 0
    async with TelemetrySubscriber(ZenohConfig.viewer([endpoint]), liveliness=None) as sub:
        while not stop.is_set():
            try:
                r = await asyncio.wait_for(sub.recv(), 0.2)
            except TimeoutError:
                continue
            orjson.loads(r.payload)  # a real viewer decodes what it gets
            n += 1
            if n == 1:
                ready.set()
    out.put(n)


def subscriber_main(endpoint: str, ready: MpEvent, stop: MpEvent, out: MpQueue[int]) -> None:
    asyncio.run(_subscribe(endpoint, ready, stop, out))


async def _loop(pub: TelemetryPublisher, seconds: float) -> tuple[np.ndarray, np.ndarray]:
    """Runs the 200 Hz loop for ``seconds``; returns tick periods [s] and publish() costs [s]."""
    period = 1.0 / RATE_HZ
    loop = asyncio.get_running_loop()
    n = int(seconds * RATE_HZ)
    starts = np.empty(n)
    costs = np.empty(n)
    next_t = loop.time()
    for k in range(n):
        starts[k] = time.perf_counter()
        msgs = synthetic.sample(k * period)
        c0 = time.perf_counter()
        for suffix in (keys.STATE, keys.TRANSVERSE, keys.SETPOINT):
            pub.publish(suffix, msgs[suffix])
        costs[k] = (time.perf_counter() - c0) / 3
        next_t += period
        await asyncio.sleep(max(0.0, next_t - loop.time()))
    return np.diff(starts), costs


async def _phase(endpoint: str, n_subs: int, seconds: float) -> dict[str, float]:
    ctx = mp.get_context("spawn")
    stop = ctx.Event()
    out: MpQueue[int] = ctx.Queue()
    readies = [ctx.Event() for _ in range(n_subs)]
    procs = [ctx.Process(target=subscriber_main, args=(endpoint, r, stop, out), daemon=True)
             for r in readies]
    async with TelemetryPublisher("bench", ZenohConfig.hub([endpoint]), queue_size=1024) as pub:
        for p in procs:
            p.start()
        # warm up until every subscriber gets samples
        deadline = time.monotonic() + 60
        while not all(r.is_set() for r in readies):
            if time.monotonic() > deadline:
                raise RuntimeError("subscribers did not connect")
            await _loop(pub, 0.25)
        await _loop(pub, 1.0)
        periods, costs = await _loop(pub, seconds)
        drops = pub.drops
        stop.set()
        received = [await asyncio.to_thread(out.get, True, 30) for _ in procs]
    for p in procs:
        p.join(10)
    ms = periods * 1e3
    return {
        "mean_ms": float(ms.mean()),
        "p50_ms": float(np.percentile(ms, 50)),
        "p99_ms": float(np.percentile(ms, 99)),
        "max_ms": float(ms.max()),
        "publish_p99_us": float(np.percentile(costs, 99) * 1e6),
        "drops": float(drops),
        "received_min": float(min(received)) if received else 0.0,
    }


async def main_async(args: argparse.Namespace) -> int:
    results: dict[int, list[dict[str, float]]] = {0: [], args.subscribers: []}
    for rep in range(args.repeats):
        for n in (0, args.subscribers):
            endpoint = f"tcp/127.0.0.1:{_free_port()}"
            r = await _phase(endpoint, n, args.seconds)
            results[n].append(r)
            print(f"run {rep + 1}, {n} subscriber(s): period mean {r['mean_ms']:.3f} ms, "
                  f"p50 {r['p50_ms']:.3f} ms, "
                  f"p99 {r['p99_ms']:.3f} ms, max {r['max_ms']:.2f} ms; "
                  f"publish() p99 {r['publish_p99_us']:.1f} us; drops {r['drops']:.0f}; "
                  f"each subscriber got >= {r['received_min']:.0f} samples", flush=True)
    p99 = {n: statistics.median(r["p99_ms"] for r in rs) for n, rs in results.items()}
    p50 = {n: statistics.median(r["p50_ms"] for r in rs) for n, rs in results.items()}
    ratio = p99[args.subscribers] / p99[0]
    print()
    print("| subscribers | period p50 [ms] | period p99 [ms] |")
    print("|---|---|---|")
    for n in (0, args.subscribers):
        print(f"| {n} | {p50[n]:.3f} | {p99[n]:.3f} |")
    print(f"\np99 with {args.subscribers} subscribers / p99 with none: {ratio:.3f} "
          f"({(ratio - 1) * 100:+.1f} %)")
    return 0


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=10.0, help="measured time per run [s]")
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--subscribers", type=int, default=5)
    return asyncio.run(main_async(p.parse_args()))


if __name__ == "__main__":
    sys.exit(main())
