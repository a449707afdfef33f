"""Fixtures of the studio tests: one `onmodel studio` (with the daemon and refinement service it starts) and one
browser a module."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest

from tests.viewer.browser_helpers import chromium
from tests.viewer.studio.helpers import Studio


@pytest.fixture(scope="module")
def studio(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Studio]:
    with Studio(tmp_path_factory.mktemp("studio")) as s:
        yield s


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    """One headless chromium a module, for the studio's page tests."""
    with chromium() as b:  # skips, saying why, without chromium or Playwright
        yield b
