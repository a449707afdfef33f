"""The studio's shared answering step (``Studio.answer``), in-process: every error a handler raises reaches the page
with the request's id, so the page's pending request resolves, whether the handler knew the id or not."""

from __future__ import annotations

import asyncio
import json
from typing import Any, cast

import pytest

pytest.importorskip("aiohttp")

from onmodel.viewer.studio.links import DaemonLink, RefineLink  # noqa: E402
from onmodel.viewer.studio.protocol import MessageError, Request, parse  # noqa: E402
from onmodel.viewer.studio.server import Page, Studio, Threshold  # noqa: E402


def _answers(handler: Any, text: str) -> list[dict[str, Any]]:
    """What the page is sent when ``handler`` answers the message ``text``."""
    async def go() -> list[dict[str, Any]]:
        # the links are never reached: the handlers below answer (or refuse) without the daemon or the service
        studio = Studio(cast(DaemonLink, None), cast(RefineLink, None), Threshold({}, "none"), None)
        page = Page(cast(Any, None))
        await studio.answer(page, parse(text), handler or studio.handlers[parse(text).type])
        return [json.loads(page.outbox.get_nowait()) for _ in range(page.outbox.qsize())]
    return asyncio.run(go())


async def _refuses_without_id(page: Page, r: Request) -> None:
    raise MessageError("no_bookmarks", "no bookmarks to export yet")


async def _refuses_with_its_own_id(page: Page, r: Request) -> None:
    raise MessageError("bad_field", "row 9 is out of range", "row", 41)


def test_a_refusal_raised_without_an_id_carries_the_requests_id() -> None:
    [error] = _answers(_refuses_without_id, '{"type": "ping", "id": 7}')
    assert error == {"type": "error", "code": "no_bookmarks", "message": "no bookmarks to export yet", "id": 7,
                     "op": "ping"}


def test_a_real_handlers_refusal_carries_the_requests_id() -> None:
    [error] = _answers(None, '{"type": "take.frames", "id": 12, "start": 0}')  # no take is open on this page
    assert error["type"] == "error" and error["code"] == "no_take" and error["id"] == 12


def test_an_id_the_error_already_names_is_kept_and_none_is_invented() -> None:
    assert _answers(_refuses_with_its_own_id, '{"type": "ping", "id": 7}')[0]["id"] == 41
    [error] = _answers(_refuses_without_id, '{"type": "ping"}')
    assert "id" not in error and error["code"] == "no_bookmarks"
