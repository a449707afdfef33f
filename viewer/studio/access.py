"""Who may talk to the studio server: the run's token (in the URL, a header, or the cookie it then sets, as Jupyter
does), the host names that are its own (``Host`` against DNS rebinding, ``Origin`` against cross-site WebSocket
hijacking), and the headers every answer carries (the content policy among them)."""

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

    @property
    def cookie(self) -> str:
        return f"onmodel-studio-{self.port}"  # cookies ignore ports: one name per server, so two never clash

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


def _given_token(request: web.Request, access: Access) -> tuple[str | None, bool]:
    """The token the request carries and whether it came in the URL (then the cookie is set)."""
    if "token" in request.query:
        return request.query["token"], True
    auth = request.headers.get("Authorization", "")
    if auth.lower().startswith("token "):
        return auth[6:].strip(), False
    return request.cookies.get(access.cookie), False


def content_policy(page: str) -> str:
    """The Content-Security-Policy: this origin only, plus the page's inline import map by its hash (the one inline
    script; an injected one would not match)."""
    maps = re.findall(r'<script type="importmap">(.*?)</script>', page, re.S)
    hashes = "".join(f" 'sha256-{base64.b64encode(hashlib.sha256(m.encode()).digest()).decode()}'" for m in maps)
    return f"default-src 'self'; script-src 'self'{hashes}; img-src 'self' data: blob:; frame-ancestors 'none'"


def make_middleware(access: Access, page: Path) -> Any:
    """The guard every request passes: 403 without the token; the cookie set when the token came in the URL."""
    policy = content_policy(page.read_text())

    @web.middleware
    async def guard(request: web.Request, handler: Callable[[web.Request], Awaitable[web.StreamResponse]]
                    ) -> web.StreamResponse:
        if access.check_host and request.host not in access.hosts:
            return web.Response(status=403, text=f"403: unknown host {request.host!r}")
        token, in_url = _given_token(request, access)
        if token is None or not hmac.compare_digest(token.encode(), access.token.encode()):
            return web.Response(status=403, text="403: the studio needs its token: open the URL `onmodel studio` "
                                                 "printed (http://127.0.0.1:PORT/?token=...)")
        response = await handler(request)
        if in_url and not response.prepared:
            response.set_cookie(access.cookie, access.token, httponly=True, samesite="Strict", path="/")
        if not response.prepared:
            response.headers.setdefault("Referrer-Policy", "no-referrer")  # the token must not leak in a Referer
            response.headers.setdefault("X-Content-Type-Options", "nosniff")
            response.headers.setdefault("Content-Security-Policy", policy)
            response.headers.setdefault("Cache-Control", "no-store")
        return response
    return guard


