"""The studio's routes: the page, its static files, ``/bookmarks.csv`` and the WebSocket at ``/ws`` (aiohttp), every
one behind :mod:`.access`'s guard."""

from __future__ import annotations

import asyncio
import contextlib
import logging

from aiohttp import WSMsgType, web

from onmodel.errors import RequestError, RequestTimeout
from onmodel.viewer.studio.access import Access, make_middleware
from onmodel.viewer.studio.protocol import MessageError, error_message
from onmodel.viewer.studio.server import STATIC_DIR, Page, Studio

log = logging.getLogger(__name__)


def build_app(studio: Studio, access: Access) -> web.Application:
    app = web.Application(middlewares=[make_middleware(access, STATIC_DIR / "index.html")], client_max_size=64 * 1024)

    async def index(request: web.Request) -> web.StreamResponse:
        return web.FileResponse(STATIC_DIR / "index.html")

    async def bookmarks_csv(request: web.Request) -> web.StreamResponse:
        try:
            data = await studio.bookmarks_csv()
        except (RequestTimeout, RequestError, MessageError) as err:
            return web.Response(status=503 if isinstance(err, RequestTimeout) else 404, text=str(err))
        return web.Response(body=data, content_type="text/csv",
                            headers={"Content-Disposition": 'attachment; filename="bookmarks.csv"'})

    async def websocket(request: web.Request) -> web.StreamResponse:
        origin = request.headers.get("Origin")
        if origin is not None and origin not in access.origins():
            log.warning("refused a WebSocket from origin %r", origin)
            return web.Response(status=403, text=f"403: WebSocket from a foreign origin {origin!r}")
        ws = web.WebSocketResponse(heartbeat=10.0, max_msg_size=256 * 1024)
        await ws.prepare(request)
        page = Page(ws)
        studio.pages.add(page)
        pump = asyncio.create_task(page.pump())
        page.send(studio.hello())
        if studio.status["refine"]["up"]:
            with contextlib.suppress(RequestTimeout, RequestError):
                page.send({"type": "bookmarks", "bookmarks": await studio.bookmarks()})
        try:
            async for msg in ws:
                if msg.type == WSMsgType.TEXT:
                    await studio.handle(page, msg.data)
                elif msg.type == WSMsgType.BINARY:
                    page.send(error_message("bad_json", "binary messages are not part of the protocol; send JSON "
                                                        "text"))
        finally:
            studio.pages.discard(page)
            page.wake.set()
            pump.cancel()
            with contextlib.suppress(asyncio.CancelledError, ConnectionError):
                await pump
        return ws

    app.router.add_get("/", index)
    app.router.add_get("/bookmarks.csv", bookmarks_csv)
    app.router.add_get("/ws", websocket)
    app.router.add_static("/static", STATIC_DIR, follow_symlinks=False)
    return app
