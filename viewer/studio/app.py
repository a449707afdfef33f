"""The studio's routes: the page, its static files, ``/bookmarks.csv`` and the WebSocket at ``/ws`` (aiohttp), every
one behind :mod:`.access`'s guard."""

from __future__ import annotations

import asyncio
import contextlib
import logging

from aiohttp import WSMsgType, web

from onmodel.errors import RequestError, RequestTimeout
from onmodel.viewer.studio.access import Access, make_middleware
from onmodel.viewer.studio.protocol import MAX_WEBSOCKET_BYTES, MessageError, error_message
from onmodel.viewer.studio.server import STATIC_DIR, Page, Studio

log = logging.getLogger(__name__)


def build_app(studio: Studio, access: Access, face: asyncio.Future[bytes]) -> web.Application:
    """The routes; ``face`` resolves to the rig as GLB (built once, while the first page loads)."""
    app = web.Application(middlewares=[make_middleware(access, STATIC_DIR / "index.html")], client_max_size=64 * 1024)

    async def index(request: web.Request) -> web.StreamResponse:
        return web.FileResponse(STATIC_DIR / "index.html")

    async def face_glb(request: web.Request) -> web.StreamResponse:
        try:
            data = await asyncio.shield(face)
        except Exception as err:  # the page says it in words; the rest of the studio works without a face
            log.error("the face could not be built: %s", err)
            return web.Response(status=500, text=f"the face could not be built: {err}")
        return web.Response(body=data, content_type="model/gltf-binary",
                            headers={"Cache-Control": "private, max-age=86400"})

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
        ws = web.WebSocketResponse(heartbeat=10.0, max_msg_size=MAX_WEBSOCKET_BYTES)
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
            studio.leave(page)
            page.wake.set()
            pump.cancel()
            with contextlib.suppress(asyncio.CancelledError, ConnectionError):
                await pump
        return ws

    app.router.add_get("/", index)
    app.router.add_get("/face.glb", face_glb)
    app.router.add_get("/bookmarks.csv", bookmarks_csv)
    app.router.add_get("/ws", websocket)
    app.router.add_static("/static", STATIC_DIR, follow_symlinks=False)
    return app
