"""The panel's web server (aiohttp): the page, its assets, one websocket per browser.

Each browser gets the metadata and the last ``FIRST_WINDOW_S`` of rows when it connects, then
every ``PUSH_S`` (25 updates per second) the rows since its cursor, every ``STRIDE``-th
(100 per second), and the state, history, counters and timing statistics. It sends back
operator actions (``Hub.action``). Serves on 127.0.0.1 only.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
from collections.abc import Callable
from importlib import resources
from pathlib import Path
from typing import Any

from aiohttp import WSMsgType, web

from bench.panel import HOST
from bench.panel.hub import Hub, rows_json

PUSH_S = 0.04
STRIDE = 10  # rows per point sent: 1 kHz rows -> 100 points per second
FIRST_WINDOW_S = 60.0
FIRST_POINTS = 6000
STATIC = Path(str(resources.files("bench.panel").joinpath("static")))


def make_app(hub: Hub) -> web.Application:
    app = web.Application()

    async def index(_: web.Request) -> web.FileResponse:
        return web.FileResponse(STATIC / "index.html")

    async def status(_: web.Request) -> web.Response:
        return web.json_response(_clean(hub.status()))

    async def ws_handler(request: web.Request) -> web.WebSocketResponse:
        ws = web.WebSocketResponse(heartbeat=10.0)
        await ws.prepare(request)
        first = hub.feed.window(FIRST_WINDOW_S, FIRST_POINTS)
        cursor = hub.feed.count
        await ws.send_str(json.dumps(_clean({"meta": hub.meta(), "rows": rows_json(first),
                                             "status": hub.status()})))
        pusher = asyncio.ensure_future(_push(ws, hub, cursor))
        try:
            async for msg in ws:
                if msg.type == WSMsgType.TEXT:
                    hub.action(msg.data)
        finally:
            pusher.cancel()
        return ws

    app.router.add_get("/", index)
    app.router.add_get("/api/status", status)
    app.router.add_get("/ws", ws_handler)
    app.router.add_static("/static/", STATIC)
    return app


async def _push(ws: web.WebSocketResponse, hub: Hub, cursor: int) -> None:
    version = hub.meta_version  # what the first message's meta said
    while not ws.closed:
        rows, cursor = hub.feed.since(cursor, STRIDE)
        body = {"rows": rows_json(rows), "status": hub.status()}
        if hub.meta_version != version:  # e.g. the estimates' names, once the source knows them
            version = hub.meta_version
            body["meta"] = hub.meta()
        try:
            await ws.send_str(json.dumps(_clean(body)))
        except (ConnectionError, RuntimeError):
            return
        await asyncio.sleep(PUSH_S)


def _clean(x: Any) -> Any:
    """nan and inf as null (JSON has neither)."""
    if isinstance(x, float):
        return x if x == x and abs(x) != float("inf") else None
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_clean(v) for v in x]
    return x


def serve(hub: Hub, port: int, ready: Callable[[int], None] | None = None,
          stop: Callable[[], bool] | None = None) -> None:
    """Serve until KeyboardInterrupt (or ``stop()`` turns true); ``ready(port)`` once up."""
    async def main() -> None:
        runner = web.AppRunner(make_app(hub), access_log=None)
        await runner.setup()
        site = web.TCPSite(runner, HOST, port)
        await site.start()
        bound = site._server.sockets[0].getsockname()[1]  # type: ignore[union-attr]
        if ready is not None:
            ready(int(bound))
        try:
            while not (stop is not None and stop()):
                await asyncio.sleep(0.1)
        finally:
            await runner.cleanup()

    with contextlib.suppress(KeyboardInterrupt):
        asyncio.run(main())
