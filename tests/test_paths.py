"""Every user path comes from onmodel.paths and follows the XDG variables (with the spec's fallbacks); the runtime
directory is used only when it is ours and private, as OpenSSH and tmux check theirs."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from onmodel import paths
from onmodel.errors import SecurityError
from onmodel.paths import runtime_dir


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


def test_a_fresh_runtime_dir_is_made_private(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(tmp_path))
    path = runtime_dir()
    assert path == tmp_path / "onmodel" and (path.stat().st_mode & 0o777) == 0o700


@pytest.mark.parametrize("mode", [0o777, 0o770, 0o722, 0o702])
def test_a_group_or_world_writable_runtime_dir_is_refused(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                          mode: int) -> None:
    """A pre-created world-writable onmodel/ used to get the sockets silently."""
    (tmp_path / "onmodel").mkdir()
    os.chmod(tmp_path / "onmodel", mode)
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(tmp_path))
    with pytest.raises(SecurityError, match="writable by group or others"):
        runtime_dir()


def test_a_runtime_dir_of_another_user_is_refused(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    if os.getuid() != 0:
        pytest.skip("making a directory another user owns needs root")
    (tmp_path / "onmodel").mkdir(mode=0o700)
    os.chown(tmp_path / "onmodel", 65534, 65534)
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(tmp_path))
    with pytest.raises(SecurityError, match="belongs to uid 65534"):
        runtime_dir()


def test_a_symlinked_runtime_dir_is_refused(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    (tmp_path / "elsewhere").mkdir(mode=0o700)
    (tmp_path / "onmodel").symlink_to(tmp_path / "elsewhere")
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(tmp_path))
    with pytest.raises(SecurityError, match="not a directory"):
        runtime_dir()
