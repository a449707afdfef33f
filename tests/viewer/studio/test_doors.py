"""The studio's doors against abuse, on a real ``onmodel studio``: messages the JSON parser chokes on, messages past
the size limits, pages flooding slow requests and leaving, malformed HTTP, headers that never finish. Each gets an
answer (an ``error`` with the connection kept, ``busy``, a clean 1009 close, a 400, a timeout), never a traceback or
a flood of lines in the log, and no other page waits on it."""

from __future__ import annotations

import json
import socket
import time

import pytest

from tests.daemon.daemon_helpers import wait_for
from tests.viewer.studio.helpers import Studio
from tests.viewer.studio.test_server import page, run
from tests.zmtp_raw import rss_bytes

aiohttp = pytest.importorskip("aiohttp")

from onmodel.viewer.studio.http_server import HEADER_TIMEOUT_S  # noqa: E402
from onmodel.viewer.studio.protocol import MAX_MESSAGE_BYTES, MAX_WEBSOCKET_BYTES  # noqa: E402
from onmodel.viewer.studio.work import MAX_IN_FLIGHT  # noqa: E402

pytestmark = pytest.mark.slow

#: Generous for a loaded machine: the other page waits for at most the embedding in flight when the flood ended (a
#: second or two); the flood's queue used to take minutes.
ANSWER_WITHIN_S = 45.0
#: Resident memory the studio may keep after a flood has gone (allocator slack), where it used to keep 50 MB.
MEMORY_BACK_BYTES = 15 << 20


def _tracebacks(studio: Studio) -> list[str]:
    return [line for line in studio.output if "Traceback" in line]


def test_messages_the_parser_chokes_on_get_an_error_and_the_connection_stays(studio: Studio) -> None:
    async def check() -> None:
        async with page(studio) as p:
            for text in ('{"type": "ping", "id": ' + "9" * 5000 + "}", "[" * 50_000):
                await p.ws.send_str(text)
                err = await p.until(lambda m: m["type"] == "error")
                assert err["code"] == "bad_json" and "not JSON" in err["message"]
            assert (await p.request("ping", t=2.0))["t"] == 2.0  # the same connection still answers
    run(check())
    assert not _tracebacks(studio)


def test_a_message_over_the_limit_is_refused_and_past_the_websocket_limit_the_connection_closes(
        studio: Studio) -> None:
    async def check() -> None:
        async with page(studio) as p:
            await p.ws.send_str('{"type": "ping", "pad": "' + "x" * MAX_MESSAGE_BYTES + '"}')
            assert (await p.until(lambda m: m["type"] == "error"))["code"] == "too_large"
            assert (await p.request("ping", t=3.0))["t"] == 3.0
            await p.ws.send_str("x" * (MAX_WEBSOCKET_BYTES + 1))
            closed = await p.ws.receive(timeout=30)
            assert closed.type in (aiohttp.WSMsgType.CLOSE, aiohttp.WSMsgType.CLOSED, aiohttp.WSMsgType.CLOSING)
            assert p.ws.close_code == aiohttp.WSCloseCode.MESSAGE_TOO_BIG
    run(check())
    assert not _tracebacks(studio)


def _rss(studio: Studio) -> int:
    assert studio.proc is not None
    return rss_bytes(studio.proc.pid)


async def _flood_and_leave(studio: Studio, messages: list[str]) -> None:
    """A page that sends ``messages`` as fast as it can, reads nothing, and closes."""
    async with aiohttp.ClientSession() as http, \
            http.ws_connect(f"{studio.base}/ws?token={studio.token}", headers={"Origin": studio.base}) as ws:
        for text in messages:
            await ws.send_str(text)


def test_a_page_flooding_slow_requests_and_leaving_holds_up_no_other_page(studio: Studio) -> None:
    """300 ``refine`` requests used to queue 300 embeddings (minutes of the one refinement service) that outlived
    the page; now a page has a few in flight, a newer refine replaces an older one, and the rest go with the page."""
    async def check() -> None:
        flood = [json.dumps({"type": "refine", "id": i + 1}) for i in range(300)]
        await _flood_and_leave(studio, flood)
        async with page(studio) as other:
            msg_id = await other.send("bookmark.list")
            answer = await other.until(lambda m: m.get("id") == msg_id, timeout_s=ANSWER_WITHIN_S)
            assert answer["type"] == "reply" and isinstance(answer["bookmarks"], list)
    run(check())
    assert not _tracebacks(studio)


def test_a_flood_of_requests_is_refused_past_the_bound_and_its_memory_comes_back(studio: Studio) -> None:
    """20,000 ``bookmark.list`` from one page: past its bound answered ``busy`` at once, not queued; once the page has
    gone the studio's resident memory is back near where it was (it used to keep 50 MB)."""
    async def flood(n: int) -> None:
        await _flood_and_leave(studio, [json.dumps({"type": "bookmark.list", "id": i + 1}) for i in range(n)])

    async def busy_answer() -> dict:
        async with page(studio) as p:
            for _ in range(MAX_IN_FLIGHT + 4):
                await p.send("bookmark.list")
            return await p.until(lambda m: m["type"] == "error" and m["code"] == "busy")

    async def warm_up() -> None:  # what a first page costs (the face it loads, the first answers) is not the flood's
        async with aiohttp.ClientSession() as http, \
                http.get(f"{studio.base}/face.glb?token={studio.token}") as face:
            assert face.status == 200 and len(await face.read()) > 1000
        await flood(1000)

    run(warm_up())
    before, logged = _rss(studio), len(studio.output)
    run(flood(20_000))
    assert "busy" in json.dumps(run(busy_answer()))
    try:
        wait_for(lambda: _rss(studio) - before < MEMORY_BACK_BYTES, timeout_s=60)
    except AssertionError:
        raise AssertionError(f"resident memory {before >> 20} MiB before the flood, {_rss(studio) >> 20} MiB a "
                             "minute after") from None
    unread = [line for line in studio.output[logged:] if "not reading its answers" in line]
    # Whether the page's outbox fills at all depends on how fast this machine writes its answers out (an idle one
    # keeps up and warns of nothing); when it does fill, the warning comes at most once a second.
    assert len(unread) <= 60, f"{len(unread)} warnings for one page that does not read"
    assert not _tracebacks(studio)


MALFORMED_HTTP = [
    b"BLAH\r\n\r\n",
    b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\nX: \x00\x01\r\n\r\n",
    b"GET /" + b"a" * 10_000 + b" HTTP/1.1\r\n\r\n",
    b"GET / HTTP/9.9\r\n\r\n",
    b"GET / HTTP/1.1\r\nContent-Length: -5\r\n\r\n",
    b"POST /ws HTTP/1.1\r\nTransfer-Encoding: chunked\r\n\r\nzz\r\n",
    b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\n" + b"X-A: b\r\n" * 200 + b"\r\n",
]


def _connect(studio: Studio) -> socket.socket:
    host, port = studio.base.removeprefix("http://").rsplit(":", 1)
    return socket.create_connection((host, int(port)), timeout=30)


def test_malformed_http_requests_get_400_and_no_traceback(studio: Studio) -> None:
    """Requests aiohttp cannot parse used to log a traceback each (800 KiB for 1,000 of them, no token needed)."""
    logged = len(studio.output)
    for _ in range(20):
        for request in MALFORMED_HTTP:
            with _connect(studio) as s:
                s.sendall(request)
                assert s.recv(64).startswith(b"HTTP/1.0 400")
    time.sleep(1.0)  # the log lines of the last ones are written
    new = studio.output[logged:]
    assert not [line for line in new if "Traceback" in line], "".join(new[:40])
    assert len(new) <= 40, "".join(new[:40])  # a line per kind of error per second, not one per request


def test_request_headers_that_never_finish_time_out(studio: Studio) -> None:
    """Clients trickling their headers a byte at a time were kept for good; they are closed after the header timeout
    while a normal request is still answered."""
    slow = [_connect(studio) for _ in range(30)]
    try:
        for s in slow:
            s.sendall(b"GET / HTTP/1.1\r\n")
        deadline = time.monotonic() + HEADER_TIMEOUT_S + 60
        open_ = list(slow)
        while open_ and time.monotonic() < deadline:
            for s in list(open_):
                try:
                    s.sendall(b"X")
                except OSError:
                    open_.remove(s)
                    continue
                s.settimeout(0.01)
                try:
                    if s.recv(1024) == b"":
                        open_.remove(s)
                except TimeoutError:
                    pass
                except OSError:
                    open_.remove(s)
            time.sleep(0.5)
        assert not open_, f"{len(open_)} of {len(slow)} slow clients still connected"
        with _connect(studio) as s:
            s.sendall(f"GET /static/nothing HTTP/1.1\r\nHost: {studio.base.removeprefix('http://')}\r\n\r\n".encode())
            assert s.recv(64).startswith(b"HTTP/1.1 ")
    finally:
        for s in slow:
            s.close()
