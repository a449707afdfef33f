"""Fixtures of the studio tests: one `onmodel studio` (with the daemon and refinement service it starts) a module."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from tests.viewer.studio.helpers import Studio


@pytest.fixture(scope="module")
def studio(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Studio]:
    with Studio(tmp_path_factory.mktemp("studio")) as s:
        yield s
