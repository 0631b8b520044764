"""``tpf-dashboard``: a live web dashboard of every vehicle publishing on Zenoh.

An aiohttp server subscribes to ``tpf/**`` (and the liveliness tokens), folds the samples into
per-vehicle views (:mod:`tpf_offboard.dashboard.aggregate`) and pushes updates at ``rate_hz``
over a WebSocket (``/ws``) to a page (``/``) whose charts are drawn by Plotly and whose 3D view
is a small hand-written WebGL renderer (``static/view3d.js``). ``plotly.min.js`` is served from
the installed ``plotly`` Python package: the page needs no internet.
On start and whenever a vehicle's token appears, the dashboard asks the vehicles' queryables
(``tpf/<vehicle>/latest/**``) for the mission and status, so it can start after the flight.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import importlib.resources
import signal
import sys
from collections.abc import Sequence
from pathlib import Path
from types import TracebackType
from typing import Final

import orjson
from aiohttp import WSMsgType, web

from tpf_offboard.dashboard.aggregate import Aggregator
from tpf_offboard.telemetry import keys
from tpf_offboard.telemetry.zenoh_io import (
    ALL_ALIVE,
    ALL_VEHICLES,
    TelemetrySubscriber,
    ZenohConfig,
    add_zenoh_arguments,
    zenoh_config_from_args,
)

DEFAULT_PORT: Final = 8765
_STATIC: Final = ("index.html", "dashboard.js", "view3d.js", "dashboard.css")
_CONTENT_TYPES: Final = {".html": "text/html", ".js": "application/javascript",
                         ".css": "text/css"}
# a browser that takes longer than this to take one update is dropped (it reconnects)
_SEND_TIMEOUT_S: Final = 2.0


def plotly_js_path() -> Path:
    """``plotly.min.js`` inside the installed ``plotly`` package.

    Returns
    -------
    pathlib.Path
        The file (served to the browsers, no CDN).

    Raises
    ------
    FileNotFoundError
        The plotly package lacks it.
    """
    p = Path(str(importlib.resources.files("plotly") / "package_data" / "plotly.min.js"))
    if not p.is_file():
        raise FileNotFoundError(f"{p} not found: is the 'plotly' package installed?")
    return p


def _read_static() -> dict[str, bytes]:
    base = importlib.resources.files("tpf_offboard.dashboard") / "static"
    return {name: (base / name).read_bytes() for name in _STATIC}


class DashboardServer:
    """``async with DashboardServer(cfg, port=0) as srv: print(srv.url)``.

    ``port=0`` picks a free port (``srv.port`` tells which). ``rate_hz`` is the update rate to
    the browsers [Hz]; ``history_s`` how much downsampled history [s] a new browser gets.

    Parameters
    ----------
    config : ZenohConfig, optional
        The Zenoh session's configuration (default: :meth:`ZenohConfig.viewer`).
    host : str
        The address to serve on (loopback by default).
    port : int
        The TCP port; 0 picks a free one.
    rate_hz : float
        Updates to the browsers [Hz].
    history_s : float
        History [s] a newly opened page gets.
    """

    def __init__(
        self,
        config: ZenohConfig | None = None,
        host: str = "127.0.0.1",
        port: int = DEFAULT_PORT,
        *,
        rate_hz: float = 20.0,
        history_s: float = 60.0,
    ) -> None:
        self.config = config if config is not None else ZenohConfig.viewer()
        self.host = host
        self.port = port
        self.rate_hz = rate_hz
        self.aggregator = Aggregator(history_len=max(1, int(history_s * rate_hz)))
        self._clients: set[web.WebSocketResponse] = set()
        self._static: dict[str, bytes] = {}
        self._plotly: Path | None = None
        self._stack: contextlib.AsyncExitStack | None = None
        self._tasks: set[asyncio.Task[None]] = set()
        self._sub: TelemetrySubscriber | None = None
        self.updates_sent = 0

    @property
    def url(self) -> str:
        """The page's URL (``http://host:port/``)."""
        return f"http://{self.host}:{self.port}/"

    async def __aenter__(self) -> DashboardServer:
        self._plotly = plotly_js_path()
        self._static = await asyncio.to_thread(_read_static)
        stack = contextlib.AsyncExitStack()
        await stack.__aenter__()
        try:
            self._sub = await stack.enter_async_context(
                TelemetrySubscriber(self.config, [ALL_VEHICLES], liveliness=ALL_ALIVE))
            app = web.Application()
            app.router.add_get("/", self._index)
            app.router.add_get("/ws", self._ws)
            app.router.add_get("/favicon.ico", self._no_content)
            app.router.add_get("/static/plotly.min.js", self._plotly_js)
            app.router.add_get("/static/{name}", self._static_file)
            runner = web.AppRunner(app)
            await runner.setup()
            stack.push_async_callback(runner.cleanup)
            stack.push_async_callback(self._close_clients)
            site = web.TCPSite(runner, self.host, self.port)
            await site.start()
            self.port = int(runner.addresses[0][1])
            self._spawn(self._consume())
            self._spawn(self._broadcast())
            self._spawn(self._query_latest(f"{keys.ROOT}/*/{keys.LATEST}/**"))
            stack.push_async_callback(self._cancel_tasks)
        except BaseException:
            await stack.aclose()
            raise
        self._stack = stack
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if self._stack is not None:
            stack, self._stack = self._stack, None
            await stack.aclose()

    # -- tasks ---------------------------------------------------------------------------------

    def _spawn(self, coro: object) -> None:
        task: asyncio.Task[None] = asyncio.get_running_loop().create_task(coro)  # type: ignore[arg-type]
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    async def _cancel_tasks(self) -> None:
        tasks = list(self._tasks)
        for t in tasks:
            t.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)

    async def _consume(self) -> None:
        assert self._sub is not None
        async for r in self._sub:
            self.aggregator.ingest(r)
            if r.kind == "alive" and r.suffix == keys.ALIVE and r.vehicle is not None:
                # a (re)started vehicle: its mission was published before we matched
                self._spawn(self._query_latest(keys.latest_key(r.vehicle, "**"), delay_s=0.3))

    async def _query_latest(self, selector: str, delay_s: float = 0.0) -> None:
        assert self._sub is not None
        await asyncio.sleep(delay_s)
        for r in await self._sub.query(selector, timeout_s=2.0):
            self.aggregator.ingest(r)

    async def _broadcast(self) -> None:
        period = 1.0 / self.rate_hz
        loop = asyncio.get_running_loop()
        next_t = loop.time()
        while True:
            next_t += period
            await asyncio.sleep(max(0.0, next_t - loop.time()))
            upd = self.aggregator.tick()
            if upd is None or not self._clients:
                continue
            data = orjson.dumps(upd).decode()
            await asyncio.gather(*(self._send(ws, data) for ws in list(self._clients)))
            self.updates_sent += 1

    async def _send(self, ws: web.WebSocketResponse, data: str) -> None:
        try:
            await asyncio.wait_for(ws.send_str(data), _SEND_TIMEOUT_S)
        except (ConnectionError, TimeoutError, RuntimeError):
            self._clients.discard(ws)
            await ws.close()

    async def _close_clients(self) -> None:
        for ws in list(self._clients):
            await ws.close()
        self._clients.clear()

    # -- HTTP ----------------------------------------------------------------------------------

    async def _index(self, request: web.Request) -> web.Response:
        return web.Response(body=self._static["index.html"], content_type="text/html")

    async def _no_content(self, request: web.Request) -> web.Response:
        return web.Response(status=204)

    async def _static_file(self, request: web.Request) -> web.Response:
        name = request.match_info["name"]
        if name not in self._static:
            raise web.HTTPNotFound()
        ctype = _CONTENT_TYPES[Path(name).suffix]
        return web.Response(body=self._static[name], content_type=ctype)

    async def _plotly_js(self, request: web.Request) -> web.FileResponse:
        assert self._plotly is not None
        return web.FileResponse(self._plotly, headers={"Cache-Control": "max-age=86400"})

    async def _ws(self, request: web.Request) -> web.WebSocketResponse:
        ws = web.WebSocketResponse(heartbeat=20.0)
        await ws.prepare(request)
        await ws.send_str(orjson.dumps(self.aggregator.snapshot()).decode())
        self._clients.add(ws)
        try:
            async for msg in ws:  # the page sends nothing we need; this waits for the close
                if msg.type == WSMsgType.ERROR:
                    break
        finally:
            self._clients.discard(ws)
        return ws


async def serve(args: argparse.Namespace) -> int:
    """Serve the dashboard until SIGINT or SIGTERM.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed options of :func:`build_parser` (with the Zenoh options).

    Returns
    -------
    int
        The exit status, 0.
    """
    config = zenoh_config_from_args(args, "viewer")
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    async with DashboardServer(config, args.host, args.port, rate_hz=args.rate,
                               history_s=args.history) as srv:
        print(f"tpf-dashboard: {srv.url}  ({config.describe()})", flush=True)
        await stop.wait()
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The command line of ``tpf-dashboard``.

    Returns
    -------
    argparse.ArgumentParser
        The parser.
    """
    p = argparse.ArgumentParser(prog="tpf-dashboard",
                                description="live web dashboard of the vehicles on Zenoh")
    p.add_argument("--host", default="127.0.0.1", help="address to serve on (default loopback)")
    p.add_argument("--port", type=int, default=DEFAULT_PORT, help="0 picks a free port")
    p.add_argument("--rate", type=float, default=20.0, help="updates to the browser [Hz]")
    p.add_argument("--history", type=float, default=60.0,
                   help="history [s] a newly opened page gets")
    add_zenoh_arguments(p)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """``tpf-dashboard``: serve the live dashboard; returns the exit status."""
    return asyncio.run(serve(build_parser().parse_args(argv)))


if __name__ == "__main__":
    sys.exit(main())
