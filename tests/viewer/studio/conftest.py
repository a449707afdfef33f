"""Fixtures of the studio tests: one `onmodel studio` (with the daemon and refinement service it starts) and one
browser a module, and a fresh page a test (in a window of the module's ``VIEWPORT``, if it names one)."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest

from tests.viewer.browser_helpers import chromium
from tests.viewer.studio.helpers import Studio
from tests.viewer.studio.page_helpers import open_page


@pytest.fixture(scope="module")
def studio(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Studio]:
    with Studio(tmp_path_factory.mktemp("studio")) as s:
        yield s


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    """One headless chromium a module, for the studio's page tests."""
    with chromium() as b:  # skips, saying why, without chromium or Playwright
        yield b


@pytest.fixture()
def page(request: pytest.FixtureRequest, browser: Any, studio: Studio) -> Iterator[Any]:
    """A page opened on a released, projecting studio; the test fails if the page raised a JavaScript error."""
    p = open_page(browser, studio, getattr(request.module, "VIEWPORT", (1500, 950)))
    yield p
    assert not p.errors, p.errors
    p.context.close()
