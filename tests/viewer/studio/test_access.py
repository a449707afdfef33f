"""Who may talk to the studio server: the token on every request and its strict cookie, the WebSocket's Origin check,
the Host check, the content policy, and the loopback rule for binds."""

from __future__ import annotations

import asyncio
import json
import subprocess
import sys
from typing import Any

import pytest

from tests.viewer.studio.helpers import Studio

aiohttp = pytest.importorskip("aiohttp")


def run(coro: Any) -> Any:
    return asyncio.run(coro)


def test_every_request_needs_the_token_which_then_lives_in_a_strict_cookie(studio: Studio) -> None:
    async def check() -> None:
        async with aiohttp.ClientSession() as http:
            for path in ("/", "/static/studio.js", "/bookmarks.csv", "/ws", "/?token=wrong"):
                async with http.get(studio.base + path) as r:
                    assert r.status == 403, path
                    assert "token" in await r.text()
            async with http.get(f"{studio.base}/static/studio.js",
                                headers={"Authorization": f"token {studio.token}"}) as r:
                assert r.status == 200
        jar = aiohttp.CookieJar(unsafe=True)  # the studio is at an IP address: let the jar keep its cookie
        async with aiohttp.ClientSession(cookie_jar=jar) as http:
            async with http.get(studio.url) as r:
                assert r.status == 200 and "onmodel studio" in await r.text()
                cookie = r.headers["Set-Cookie"]
                assert "HttpOnly" in cookie and "SameSite=Strict" in cookie and studio.token in cookie
                assert r.headers["Referrer-Policy"] == "no-referrer"
                assert "default-src 'self'" in r.headers["Content-Security-Policy"]
            async with http.get(studio.base + "/static/studio.js") as r:  # the cookie alone is enough now
                assert r.status == 200 and "import" in await r.text()
            async with http.ws_connect(studio.base + "/ws", headers={"Origin": studio.base}) as ws:
                assert json.loads((await ws.receive(timeout=10)).data)["type"] == "hello"
    run(check())


def test_websocket_without_the_token_or_from_a_foreign_origin_is_refused(studio: Studio) -> None:
    async def check() -> None:
        async with aiohttp.ClientSession() as http:
            with pytest.raises(aiohttp.WSServerHandshakeError) as err:
                await http.ws_connect(studio.base + "/ws", headers={"Origin": studio.base})
            assert err.value.status == 403
            for origin in ("http://evil.example", "http://127.0.0.1:1", "null"):
                with pytest.raises(aiohttp.WSServerHandshakeError) as err:
                    await http.ws_connect(f"{studio.base}/ws?token={studio.token}", headers={"Origin": origin})
                assert err.value.status == 403, origin
            async with http.get(f"{studio.base}/?token={studio.token}", headers={"Host": "evil.example"}) as r:
                assert r.status == 403  # DNS rebinding: a name that is not ours
    run(check())


def test_a_non_loopback_bind_needs_the_explicit_flag() -> None:
    result = subprocess.run([sys.executable, "-m", "onmodel.cli", "studio", "--host", "0.0.0.0", "--no-start"],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 2 and "--allow-remote" in result.stderr and "Traceback" not in result.stderr


def test_the_content_policy_admits_the_pages_import_map_by_its_hash_and_nothing_else_inline() -> None:
    import base64
    import hashlib

    from onmodel.viewer.studio.access import content_policy

    body = '{"imports": {"three": "/static/vendor/three/build/three.module.js"}}'
    policy = content_policy(f'<head><script type="importmap">{body}</script><script>alert(1)</script></head>')
    digest = base64.b64encode(hashlib.sha256(body.encode()).digest()).decode()
    assert f"script-src 'self' 'sha256-{digest}';" in policy and policy.count("sha256-") == 1
    assert content_policy("<p>no scripts</p>").startswith("default-src 'self'; script-src 'self';")
