"""Fixtures of the daemon tests: two small real model bundles (different weights, so a reload is visible)."""

from __future__ import annotations

import shutil
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.daemon.daemon_helpers import SHORT_DIRS, make_bundle


@pytest.fixture(scope="session", autouse=True)
def _remove_socket_dirs() -> Iterator[None]:
    yield
    for path in SHORT_DIRS:
        shutil.rmtree(path, ignore_errors=True)


@pytest.fixture(scope="session")
def bundle(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_bundle(tmp_path_factory.mktemp("bundle_a"), seed=1)


@pytest.fixture(scope="session")
def other_bundle(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_bundle(tmp_path_factory.mktemp("bundle_b"), seed=2)
