"""The studio's doors against abuse, on a real ``onmodel studio``: messages the JSON parser chokes on, messages past
the size limits. Each answer is an ``error`` with the connection kept (or a clean 1009 close past the WebSocket
limit), never a traceback in the log."""

from __future__ import annotations

import pytest

from tests.viewer.studio.helpers import Studio
from tests.viewer.studio.test_server import page, run

aiohttp = pytest.importorskip("aiohttp")

from onmodel.viewer.studio.protocol import MAX_MESSAGE_BYTES, MAX_WEBSOCKET_BYTES  # noqa: E402

pytestmark = pytest.mark.slow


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
