"""The bookmark store: CRUD, export to a corpus CSV, and durability across a kill -9 in the middle of a write loop."""

from __future__ import annotations

import os
import signal
import sqlite3
import subprocess
import sys
import textwrap
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from onmodel.bookmarks import (
    EXPORT_NAME_COLUMN,
    BookmarkError,
    BookmarkStore,
    StorageError,
    default_db_path,
    load_bookmark_frames,
)
from onmodel.errors import InputFormatError
from onmodel.takes import read_take
from tests.filesystems import small_filesystem


@pytest.fixture()
def store(tmp_path: Path) -> Iterator[BookmarkStore]:
    with BookmarkStore(tmp_path / "bookmarks.sqlite") as s:
        yield s


def _face(seed: int) -> np.ndarray:
    return np.random.default_rng(seed).uniform(0, 1, 52).astype(np.float32)


def test_add_get_list_rename_delete(store: BookmarkStore) -> None:
    a = store.add(_face(0), "wide smile", source=_face(1), model_version="abc123")
    b = store.add(_face(2))
    assert b.name == f"bookmark {b.id}" and b.source is None and b.model_version is None
    assert np.array_equal(store.get("wide smile").weights, _face(0))
    assert np.array_equal(store.get(a.id).source, _face(1))
    assert store.get(a.id).model_version == "abc123" and a.created.endswith("Z")
    assert [m.id for m in store.list()] == [a.id, b.id]
    renamed = store.rename(b.id, "squint")
    assert renamed.name == "squint" and store.get("squint").id == b.id
    gone = store.delete("wide smile")
    assert gone.id == a.id and len(store) == 1
    with pytest.raises(BookmarkError):
        store.get(a.id)
    # a deleted id is never handed out again
    assert store.add(_face(3)).id > b.id


def test_names_are_unique_and_must_be_usable(store: BookmarkStore) -> None:
    store.add(_face(0), "a")
    with pytest.raises(BookmarkError, match="exists"):
        store.add(_face(1), "a")
    b = store.add(_face(1), "b")
    with pytest.raises(BookmarkError, match="exists"):
        store.rename(b.id, "a")
    for bad in ("", "   ", "12", "two\nlines", "x" * 300):
        with pytest.raises(BookmarkError):
            store.add(_face(2), bad)
    with pytest.raises(BookmarkError, match="no bookmark"):
        store.rename("nobody", "c")
    with pytest.raises(BookmarkError, match="no bookmark"):
        store.delete(999)
    assert [m.name for m in store.list()] == ["a", "b"]  # failed writes changed nothing


@pytest.mark.parametrize("bad", [np.full(51, 0.5), np.r_[np.full(51, 0.5), np.nan], "x"])
def test_bad_weights_are_refused_and_nothing_is_written(store: BookmarkStore, bad: object) -> None:
    with pytest.raises(ValueError):
        store.add(bad)
    assert len(store) == 0


def test_store_persists_across_reopen(tmp_path: Path) -> None:
    path = tmp_path / "sub" / "marks.sqlite"
    with BookmarkStore(path) as s:
        s.add(_face(4), "kept")
    with BookmarkStore(path) as s:
        assert s.get("kept").name == "kept"
    np.testing.assert_array_equal(load_bookmark_frames(path), _face(4)[None, :])


def test_export_is_an_arkit_csv_that_takes_reads(store: BookmarkStore, tmp_path: Path) -> None:
    faces = [_face(i) for i in range(5)]
    for i, f in enumerate(faces):
        store.add(f, f"face, {i}")  # a comma in a name must survive the CSV
    out = tmp_path / "bookmarks.csv"
    assert store.export_csv(out) == 5
    take = read_take(out)
    assert take.format == "arkit" and take.weights.shape == (5, 52)
    np.testing.assert_array_equal(take.weights, np.stack(faces))
    assert take.extra_columns[EXPORT_NAME_COLUMN] == [f"face, {i}" for i in range(5)]
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []  # no temp file left


def test_export_of_an_empty_store_says_so(store: BookmarkStore, tmp_path: Path) -> None:
    with pytest.raises(BookmarkError, match="no bookmarks"):
        store.export_csv(tmp_path / "x.csv")


def test_missing_or_foreign_database_gets_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(InputFormatError, match="no such bookmark database"):
        load_bookmark_frames(tmp_path / "none.sqlite")
    assert not (tmp_path / "none.sqlite").exists()
    junk = tmp_path / "junk.sqlite"
    junk.write_bytes(b"this is not sqlite at all" * 100)
    with pytest.raises(InputFormatError, match="not a bookmark database"):
        load_bookmark_frames(junk)


def test_default_db_lives_under_the_users_data_dir(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path))
    assert default_db_path() == tmp_path / "onmodel" / "bookmarks.sqlite"
    monkeypatch.delenv("XDG_DATA_HOME")
    assert default_db_path() == Path.home() / ".local" / "share" / "onmodel" / "bookmarks.sqlite"


_WRITER = textwrap.dedent("""
    import sys
    import numpy as np
    from onmodel.bookmarks import BookmarkStore
    store = BookmarkStore(sys.argv[1])
    i = 0
    while True:
        # bookmark i's weights all equal (i % 997) / 997, so a torn row would show as mixed values
        store.add(np.full(52, (i % 997) / 997.0), f"k{i}", source=np.full(52, 0.5), model_version=f"v{i}")
        if i % 3 == 0:
            store.rename(f"k{i}", f"r{i}")
        print(i, flush=True)  # printed only after the commit returned
        i += 1
""")


def test_kill_9_mid_write_loses_no_committed_bookmark_and_tears_none(tmp_path: Path) -> None:
    path = tmp_path / "marks.sqlite"
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")
    proc = subprocess.Popen([sys.executable, "-c", _WRITER, str(path)], stdout=subprocess.PIPE, text=True, env=env)
    acked = []
    try:
        assert proc.stdout is not None
        while len(acked) < 40:
            line = proc.stdout.readline()
            assert line, "writer died before it was killed"
            acked.append(int(line))
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
        # acknowledgements the writer printed before it died but the loop above had not read yet count too
        acked += [int(line) for line in proc.stdout.read().split()]
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == -signal.SIGKILL

    with sqlite3.connect(path) as db:
        assert db.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    with BookmarkStore(path) as s:
        marks = {m.name: m for m in s.list()}
    # every acknowledged write is there, renames included; at most the write in flight got through unacknowledged
    for i in acked:
        assert (f"r{i}" if i % 3 == 0 else f"k{i}") in marks
    assert len(acked) <= len(marks) <= len(acked) + 1
    for name, m in marks.items():
        i = int(name[1:])
        assert np.allclose(m.weights, (i % 997) / 997.0) and m.model_version == f"v{i}"
        assert m.source is not None and np.allclose(m.source, 0.5)


# -- damaged, foreign, full and read-only databases ------------------------------------------------------------------
def test_a_database_damaged_in_the_middle_refuses_changes_and_says_so(tmp_path: Path) -> None:
    """It used to acknowledge ``add`` into a file that could not be read back."""
    path = tmp_path / "bookmarks.sqlite"
    with BookmarkStore(path) as store:
        for i in range(2000):
            store.add(_face(i), f"kept {i}")
    size = path.stat().st_size
    with path.open("r+b") as fh:  # one page in the middle overwritten with noise
        fh.seek(size // 2 // 4096 * 4096)
        fh.write(np.random.default_rng(0).bytes(4096))
    with BookmarkStore(path) as store:
        assert store.damaged is not None and "integrity check" in store.damaged
        with pytest.raises(StorageError, match=f"{path}: it fails SQLite's integrity check") as info:
            store.add(_face(1), "one more")
        assert info.value.code == "storage_damaged"
        with pytest.raises(StorageError) as info:  # what cannot be read says so, never as a bare sqlite3 error
            store.list()
        assert info.value.code == "storage_damaged" and "damaged" in str(info.value)


@pytest.mark.parametrize("version", [0, 1])
def test_another_applications_sqlite_file_is_refused_and_left_as_it_was(tmp_path: Path, version: int) -> None:
    """With user_version 1 it used to open, and every operation then failed as ``internal``."""
    path = tmp_path / "notes.sqlite"
    with sqlite3.connect(path) as db:
        db.execute("CREATE TABLE notes (id INTEGER PRIMARY KEY, text TEXT)")
        db.execute(f"PRAGMA user_version = {version}")
    before = path.read_bytes()
    with pytest.raises(InputFormatError, match=f"{path}: not a bookmark database: .*notes"):
        BookmarkStore(path)
    assert path.read_bytes() == before


def test_a_full_disk_refuses_the_change_and_every_acknowledged_bookmark_reads_back() -> None:
    with small_filesystem("256k") as fs:
        acked = []
        with BookmarkStore(fs / "bookmarks.sqlite") as store:
            with pytest.raises(StorageError, match="the disk is full: nothing was changed") as info:
                for i in range(10_000):
                    acked.append(store.add(_face(i), f"kept {i}").id)
            assert info.value.code == "storage_full" and acked
            assert [m.id for m in store.list()] == acked
            with pytest.raises(StorageError):
                store.add(_face(0), "still full")
        with BookmarkStore(fs / "bookmarks.sqlite") as store:
            assert [m.id for m in store.list()] == acked


def test_a_read_only_filesystem_serves_reads_and_refuses_changes() -> None:
    """The store used to refuse to open at all, so even ``bookmark list`` failed."""
    with small_filesystem("4m") as fs:
        path = fs / "bookmarks.sqlite"
        with BookmarkStore(path) as store:
            names = [store.add(_face(i), f"kept {i}").name for i in range(3)]
        subprocess.run(["mount", "-o", "remount,ro", str(fs)], check=True, timeout=30)
        with BookmarkStore(path) as store:
            assert [m.name for m in store.list()] == names and store.read_only == "on a read-only filesystem"
            with pytest.raises(StorageError, match="bookmarks can be listed, not changed") as info:
                store.add(_face(9), "new")
            assert info.value.code == "storage_read_only"
        with pytest.raises(InputFormatError, match="cannot create a bookmark database there"):
            BookmarkStore(fs / "new.sqlite")
        listed = subprocess.run([sys.executable, "-m", "onmodel.cli", "refine", "bookmark", "list", "--db", str(path)],
                                capture_output=True, text=True, timeout=120)
        assert listed.returncode == 0 and all(n in listed.stdout for n in names), listed.stderr
        assert "Traceback" not in listed.stderr
