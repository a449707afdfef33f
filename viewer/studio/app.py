"""The studio's routes: the page, its static files, ``/bookmarks.csv`` and the WebSocket at ``/ws`` (aiohttp), every
one behind :mod:`.access`'s guard."""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging

from aiohttp import WSMsgType, web

from onmodel.errors import RequestError, RequestTimeout
from onmodel.viewer.studio.access import Access, make_middleware, valid, websocket_verdict
from onmodel.viewer.studio.protocol import MAX_WEBSOCKET_BYTES, MessageError, error_message
from onmodel.viewer.studio.server import STATIC_DIR, Page, Studio

log = logging.getLogger(__name__)

#: How long a page has, once its WebSocket is open, to send the ``auth`` message with the token.
AUTH_TIMEOUT_S = 10.0
#: An ``auth`` message is a few dozen bytes: anything much longer is not one, and is not parsed.
AUTH_MAX_BYTES = 1024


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
        refused, proven = websocket_verdict(request, access)
        if refused is not None:
            log.warning("refused a WebSocket (origin %r): %s", request.headers.get("Origin"), refused)
            return web.Response(status=403, text=refused)
        ws = web.WebSocketResponse(heartbeat=10.0, max_msg_size=MAX_WEBSOCKET_BYTES)
        await ws.prepare(request)
        if not proven and not await authenticated(ws):
            return ws
        page = Page(ws)
        studio.pages.add(page)
        pump = asyncio.create_task(page.pump())
        page.send(studio.hello(page))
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

    async def authenticated(ws: web.WebSocketResponse) -> bool:
        """Whether the page's first message is ``{"type": "auth", "token": …}`` with the token; if not, it is told
        why and the socket closed."""
        try:
            msg = await ws.receive(timeout=AUTH_TIMEOUT_S)
        except TimeoutError:
            msg = None
        first = None
        if msg is not None and msg.type == WSMsgType.TEXT and len(msg.data) <= AUTH_MAX_BYTES:
            with contextlib.suppress(ValueError, RecursionError):
                first = json.loads(msg.data)
        if isinstance(first, dict) and first.get("type") == "auth" and isinstance(first.get("token"), str) \
                and valid(first["token"], access):
            return True
        why = ("the first message must be {\"type\": \"auth\", \"token\": …} with the token of the URL "
               "`onmodel studio` printed")
        if isinstance(first, dict) and first.get("type") == "auth":
            why = "wrong token: open the URL this run of `onmodel studio` printed (the token changes every run)"
        with contextlib.suppress(ConnectionError):
            await ws.send_json(error_message("unauthorized", why))
            await ws.close(code=4403, message=b"unauthorized")
        return False

    app.router.add_get("/", index)
    app.router.add_get("/face.glb", face_glb)
    app.router.add_get("/bookmarks.csv", bookmarks_csv)
    app.router.add_get("/ws", websocket)
    app.router.add_static("/static", STATIC_DIR, follow_symlinks=False)
    return app
