"""Who may talk to the studio server: the token on every request for data (never a cookie), the WebSocket's Origin
check and its token in the first message or a header, the Host check, the content policy, and the loopback rule for
binds."""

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


def test_data_needs_the_token_the_pages_own_files_do_not_and_no_cookie_is_ever_set(studio: Studio) -> None:
    async def check() -> None:
        async with aiohttp.ClientSession() as http:
            for path in ("/bookmarks.csv", "/face.glb", "/?token=wrong", "/static/studio.js?token=wrong"):
                async with http.get(studio.base + path) as r:
                    assert r.status == 403, path
                    assert "token" in await r.text()
            for path in ("/", "/static/studio.js"):  # the page and its code: nothing secret, the Host check only
                async with http.get(studio.base + path) as r:
                    assert r.status == 200, path
                    assert "Set-Cookie" not in r.headers
            async with http.get(f"{studio.base}/bookmarks.csv", headers={"Authorization": f"token {studio.token}"}
                                ) as r:
                assert r.status != 403
            async with http.get(studio.url) as r:
                assert r.status == 200 and "onmodel studio" in await r.text()
                assert "Set-Cookie" not in r.headers  # cookies ignore ports: every local server would get it
                assert r.headers["Referrer-Policy"] == "no-referrer"
                assert "default-src 'self'" in r.headers["Content-Security-Policy"]
    run(check())


def test_a_websocket_proves_the_token_in_its_first_message_or_without_origin_in_a_header(studio: Studio) -> None:
    auth = {"Authorization": f"token {studio.token}"}

    async def first(ws: Any) -> dict[str, Any]:
        return json.loads((await ws.receive(timeout=20)).data)

    async def check() -> None:
        async with aiohttp.ClientSession() as http:
            for url, headers in ((studio.base + "/ws", {}), (f"{studio.base}/ws?token={studio.token}", {})):
                with pytest.raises(aiohttp.WSServerHandshakeError) as err:  # no Origin: no browser, needs the header
                    await http.ws_connect(url, headers=headers)
                assert err.value.status == 403, url
            async with http.ws_connect(studio.base + "/ws", headers=auth) as ws:
                assert (await first(ws))["type"] == "hello"
            own = {"Origin": studio.base}
            async with http.ws_connect(studio.base + "/ws", headers=own) as ws:
                await ws.send_str(json.dumps({"type": "auth", "token": studio.token}))
                assert (await first(ws))["type"] == "hello"
            for message in ({"type": "auth", "token": "wrong"}, {"type": "ping"}):
                async with http.ws_connect(studio.base + "/ws", headers=own) as ws:
                    await ws.send_str(json.dumps(message))
                    refused = await first(ws)
                    assert refused["type"] == "error" and refused["code"] == "unauthorized", refused
                    assert "token" in refused["message"]
                    closed = await ws.receive(timeout=20)
                    assert closed.type == aiohttp.WSMsgType.CLOSE and closed.data == 4403
            for origin in ("http://evil.example", "http://127.0.0.1:1", "null"):
                with pytest.raises(aiohttp.WSServerHandshakeError) as err:
                    await http.ws_connect(f"{studio.base}/ws?token={studio.token}", headers={"Origin": origin, **auth})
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
