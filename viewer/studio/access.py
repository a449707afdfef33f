"""Who may talk to the studio server: the run's token, the host names that are its own (``Host`` against DNS
rebinding, ``Origin`` against cross-site WebSocket hijacking), and the headers every answer carries (the content
policy among them).

The token stays with the page: it comes once in the URL ``onmodel studio`` prints, the page keeps it in the tab's
session storage and sends it as ``Authorization: token …`` (fetches) or in its first WebSocket message. It is never a
cookie: cookies ignore ports, so every other server on 127.0.0.1 the browser visits would be sent it. What the
page's own files hold is no secret, so ``/`` and ``/static/…`` are served without the token (the Host check still
applies); everything with the user's data or the daemon behind it needs it.
"""

from __future__ import annotations

import base64
import hashlib
import hmac
import ipaddress
import re
import secrets
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from aiohttp import web


@dataclass(frozen=True)
class Access:
    """Who may talk to this server: the token, and the host:port names that are ours (for Host and Origin)."""

    token: str
    port: int
    hosts: frozenset[str]
    check_host: bool

    def origins(self) -> frozenset[str]:
        return frozenset(f"http://{h}" for h in self.hosts)


def host_names(host: str, port: int) -> frozenset[str]:
    """``host:port`` spellings a browser may use for this server."""
    names = {f"{host}:{port}" if ":" not in host else f"[{host}]:{port}"}
    if _is_loopback(host):
        names |= {f"127.0.0.1:{port}", f"localhost:{port}", f"[::1]:{port}"}
    return frozenset(names)


def _is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def new_token() -> str:
    return secrets.token_urlsafe(24)


#: The WebSocket, which checks its own way in (:func:`websocket_verdict`).
WEBSOCKET_PATH = "/ws"


def header_token(request: web.Request) -> str | None:
    """The token of an ``Authorization: token …`` header, if any."""
    auth = request.headers.get("Authorization", "")
    return auth[6:].strip() if auth.lower().startswith("token ") else None


def given_token(request: web.Request) -> str | None:
    """The token the request carries: ``?token=`` (the printed URL) or the header."""
    return request.query.get("token", header_token(request))


def valid(token: str | None, access: Access) -> bool:
    return token is not None and hmac.compare_digest(token.encode(), access.token.encode())


NEEDS_TOKEN = ("403: the studio needs its token: open the URL `onmodel studio` printed "
               "(http://127.0.0.1:PORT/?token=...)")


def websocket_verdict(request: web.Request, access: Access) -> tuple[str | None, bool]:
    """Whether a WebSocket handshake may go on: (why not, or None; whether the token is already proven).

    A browser always sends ``Origin``: it must be ours, and the page proves the token in its first message. A
    handshake without ``Origin`` is no browser's, so it must prove the token with the header (a URL token is not
    enough: any page can put one in a link).
    """
    origin = request.headers.get("Origin")
    if origin is None:
        if not valid(header_token(request), access):
            return ("403: a WebSocket without Origin is no browser's; a client proves the token with an "
                    "`Authorization: token …` header"), False
        return None, True
    if origin not in access.origins():
        return f"403: WebSocket from a foreign origin {origin!r}", False
    token = given_token(request)
    if token is not None and not valid(token, access):
        return NEEDS_TOKEN, False
    return None, token is not None


def content_policy(page: str) -> str:
    """The Content-Security-Policy: this origin only, plus the page's inline import map by its hash (the one inline
    script; an injected one would not match)."""
    maps = re.findall(r'<script type="importmap">(.*?)</script>', page, re.S)
    hashes = "".join(f" 'sha256-{base64.b64encode(hashlib.sha256(m.encode()).digest()).decode()}'" for m in maps)
    return f"default-src 'self'; script-src 'self'{hashes}; img-src 'self' data: blob:; frame-ancestors 'none'"


def make_middleware(access: Access, page: Path) -> Any:
    """The guard every request passes: 403 for a host not ours, a wrong token, or no token where one is needed
    (every path but the page's own files; the WebSocket checks its own way in)."""
    policy = content_policy(page.read_text())

    @web.middleware
    async def guard(request: web.Request, handler: Callable[[web.Request], Awaitable[web.StreamResponse]]
                    ) -> web.StreamResponse:
        if access.check_host and request.host not in access.hosts:
            return web.Response(status=403, text=f"403: unknown host {request.host!r}")
        token = given_token(request)
        public = request.path == "/" or request.path.startswith("/static/")  # the page and its code: no secrets
        if request.path != WEBSOCKET_PATH and (token is not None or not public) and not valid(token, access):
            return web.Response(status=403, text=NEEDS_TOKEN)
        response = await handler(request)
        if not response.prepared:
            response.headers.setdefault("Referrer-Policy", "no-referrer")  # the token must not leak in a Referer
            response.headers.setdefault("X-Content-Type-Options", "nosniff")
            response.headers.setdefault("Content-Security-Policy", policy)
            response.headers.setdefault("Cache-Control", "no-store")
        return response
    return guard


