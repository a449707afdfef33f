"""Every user path comes from onmodel.paths and follows the XDG variables (with the spec's fallbacks)."""

from __future__ import annotations

from pathlib import Path

import pytest

from onmodel import paths


def test_xdg_variables_place_config_data_and_sockets(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "c"))
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "d"))
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(tmp_path / "r"))
    assert paths.config_dir() == tmp_path / "c" / "onmodel"
    assert paths.bookmarks_db() == tmp_path / "d" / "onmodel" / "bookmarks.sqlite"
    assert paths.local_endpoint("control") == f"ipc://{tmp_path / 'r' / 'onmodel' / 'control'}"
    assert (tmp_path / "r" / "onmodel").stat().st_mode & 0o777 == 0o700


def test_unset_or_empty_variables_fall_back_to_the_home_folders(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("XDG_CONFIG_HOME", "")
    monkeypatch.delenv("XDG_DATA_HOME", raising=False)
    assert paths.config_dir() == Path.home() / ".config" / "onmodel"
    assert paths.data_dir() == Path.home() / ".local" / "share" / "onmodel"
