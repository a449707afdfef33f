"""Bookmarks: faces a person kept while refining, in a SQLite store that survives a kill -9 mid-write.

Each bookmark holds a name, its weights (52 float32), the face it was refined from, the model version it was made
with, and the time. Every change is one SQLite transaction in WAL mode with ``synchronous=FULL``: a process killed at
any point leaves each bookmark either fully there or not there, and a committed one is never lost. Weights are stored
as 208-byte little-endian float32 blobs with a CHECK on their length, so a half-written row cannot exist.

Opening checks the file is ours (another application's SQLite file is refused) and whole (``PRAGMA quick_check``): a
damaged one is served for reading, and every change to it is refused with :class:`StorageError`, since a change
acknowledged into a damaged file may not read back. On a read-only filesystem the store opens read-only and serves
reads; a full disk refuses the change it could not commit, and the store keeps serving.

``load_bookmark_frames(db)`` gives the weights as training frames (``onmodel train --with-bookmarks``);
``BookmarkStore.export_csv`` writes them as an ARKit CSV that :func:`onmodel.takes.read_take` reads.
"""

from __future__ import annotations

import logging
import os
import sqlite3
import tempfile
import uuid
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np

from onmodel.errors import InputFormatError, OnmodelError
from onmodel.paths import bookmarks_db
from onmodel.schema import N_CHANNELS, check_face
from onmodel.takes import Take, write_take

log = logging.getLogger(__name__)

#: Bumped when the table layout changes; stored as SQLite's ``user_version``.
SCHEMA_VERSION = 1
_BLOB_BYTES = N_CHANNELS * 4
_DTYPE = np.dtype("<f4")
#: The largest id SQLite can hold (a signed 64-bit rowid).
_MAX_ID = 2**63 - 1
#: Longest bookmark name accepted.
MAX_NAME = 200
#: Column of the exported CSV that holds each bookmark's name.
EXPORT_NAME_COLUMN = "bookmark"

_SCHEMA = f"""
CREATE TABLE IF NOT EXISTS bookmarks (
    id INTEGER PRIMARY KEY AUTOINCREMENT,  -- AUTOINCREMENT: a deleted bookmark's id is never handed out again
    name TEXT NOT NULL UNIQUE,
    weights BLOB NOT NULL CHECK (length(weights) = {_BLOB_BYTES}),
    source BLOB CHECK (source IS NULL OR length(source) = {_BLOB_BYTES}),
    model_version TEXT,
    created TEXT NOT NULL
);
"""


def default_db_path() -> Path:
    """The user's bookmark database, :func:`onmodel.paths.bookmarks_db` (read from the environment each call)."""
    return bookmarks_db()


#: The user's bookmark database (as the environment stood at import time; :func:`default_db_path` re-reads it).
DEFAULT_DB: Path = default_db_path()


class BookmarkError(OnmodelError, LookupError):
    """A bookmark operation the store refuses (one of the three kinds below)."""


class UnknownBookmark(BookmarkError):
    """No bookmark has that id or name."""


class NameTaken(BookmarkError):
    """Another bookmark has that name already."""


class BadName(BookmarkError):
    """The name is empty, too long, more than one line, or a bare number."""


class StorageError(OnmodelError, OSError):
    """The database cannot take (or give) what was asked. ``code``: ``storage_full`` (the disk), ``storage_read_only``
    (opened read-only), ``storage_damaged`` (failed its integrity check), ``storage_failed`` (any other I/O error)."""

    def __init__(self, code: str, message: str) -> None:
        super().__init__(message)
        self.code = code


#: The columns of our table, in order: a file with ``user_version`` 1 and another layout is another application's.
_COLUMNS = ("id", "name", "weights", "source", "model_version", "created")
#: SQLite's primary result codes (``sqlite3.Error.sqlite_errorcode & 0xFF``) and what each means for a change.
_STORAGE_CODES = {13: "storage_full", 8: "storage_read_only", 11: "storage_damaged", 26: "storage_damaged"}
_STORAGE_SAYS = {"storage_full": "the disk is full: nothing was changed", "storage_read_only": "read-only",
                 "storage_damaged": "the bookmark database is damaged"}


@dataclass(frozen=True)
class Bookmark:
    """One kept face: ``weights`` (52,) float32, ``source`` (52,) float32 or None, ``created`` ISO-8601 UTC."""

    id: int
    name: str
    weights: np.ndarray
    source: np.ndarray | None
    model_version: str | None
    created: str

    def to_json(self) -> dict[str, Any]:
        return {"id": self.id, "name": self.name, "weights": [float(v) for v in self.weights],
                "source": None if self.source is None else [float(v) for v in self.source],
                "model_version": self.model_version, "created": self.created}


def _blob(face: np.ndarray) -> bytes:
    return face.astype(_DTYPE).tobytes()


def _unblob(blob: bytes | None) -> np.ndarray | None:
    return None if blob is None else np.frombuffer(blob, dtype=_DTYPE).astype(np.float32)


def _check_name(name: str) -> str:
    clean = str(name).strip()
    if not clean:
        raise BadName("a bookmark name must not be empty")
    if len(clean) > MAX_NAME or any(ch in clean for ch in "\r\n\t"):
        raise BadName(f"a bookmark name is one line of at most {MAX_NAME} characters")
    if clean.isdigit():
        raise BadName(f"a bookmark name must not be a bare number ({clean!r} reads as an id)")
    return clean


class BookmarkStore:
    """The bookmark database at ``path`` (created, with its folder, unless ``create=False``).

    A reference to a bookmark (``ref``) is its id (int) or its name (str). Usable as a context manager.
    """

    def __init__(self, path: str | Path | None = None, *, create: bool = True) -> None:
        self.path = Path(path) if path is not None else default_db_path()
        if not create and not self.path.exists():
            raise InputFormatError("no such bookmark database", path=self.path)
        #: Why changes are refused (None: they are not): the file is on a read-only filesystem, or damaged.
        self.read_only: str | None = None
        self.damaged: str | None = None
        #: True on a read-only filesystem: nothing can change the file, so SQLite may read it as immutable.
        self._immutable = False
        if self.path.exists() and not os.access(self.path, os.W_OK):
            self._immutable = bool(os.statvfs(self.path).f_flag & os.ST_RDONLY)
            self.read_only = "on a read-only filesystem" if self._immutable else "not writable by this user"
        elif create:
            try:
                self.path.parent.mkdir(parents=True, exist_ok=True)
            except OSError as err:
                raise InputFormatError(f"cannot create the bookmark database's folder: {err.strerror}",
                                       path=self.path) from err
        existed = self.path.exists()
        try:
            self._db = self._connect()
            self._check_ours()  # before anything is written: another application's file is left as it was
            if self.read_only is None:
                self._db.execute("PRAGMA journal_mode=WAL")
                self._db.execute("PRAGMA synchronous=FULL")
            self._check_whole()
        except sqlite3.DatabaseError as err:
            if not existed:  # e.g. a folder on a read-only filesystem
                raise InputFormatError(f"cannot create a bookmark database there: {err}", path=self.path) from err
            raise InputFormatError(f"not a bookmark database: {err}", path=self.path) from err

    def _connect(self) -> sqlite3.Connection:
        # isolation_level=None: we issue BEGIN/COMMIT ourselves, so each change is exactly one transaction.
        # check_same_thread=False: a service may open the store in one thread and serve from another; it is
        # used by one thread at a time (a store is not for concurrent threads).
        if self.read_only is not None:
            # immutable where no -wal or -shm file can be made beside it and nothing can change it under us
            mode = "immutable=1" if self._immutable else "mode=ro"
            return sqlite3.connect(f"{self.path.resolve().as_uri()}?{mode}", uri=True, timeout=10.0,
                                   isolation_level=None, check_same_thread=False)
        return sqlite3.connect(self.path, timeout=10.0, isolation_level=None, check_same_thread=False)

    def _check_ours(self) -> None:
        """InputFormatError unless the file is an onmodel bookmark database, or empty (then it becomes one)."""
        version = self._db.execute("PRAGMA user_version").fetchone()[0]
        tables = [r[0] for r in self._db.execute(
            "SELECT name FROM sqlite_master WHERE type = 'table' AND name NOT LIKE 'sqlite_%' ORDER BY name")]
        if version > SCHEMA_VERSION:
            raise InputFormatError(f"bookmark database version {version} is newer than this onmodel "
                                   f"({SCHEMA_VERSION})", path=self.path)
        if version == SCHEMA_VERSION:
            columns = tuple(r[1] for r in self._db.execute("PRAGMA table_info(bookmarks)"))
            if columns != _COLUMNS:
                raise InputFormatError(f"not a bookmark database: user_version {version}, but tables "
                                       f"{', '.join(tables) or '(none)'} are not onmodel's bookmarks table (another "
                                       "application's SQLite file?)", path=self.path)
            return
        if tables:
            raise InputFormatError(f"not a bookmark database: an SQLite file with tables {', '.join(tables)} "
                                   "(another application's?)", path=self.path)
        if self.read_only is not None:
            raise InputFormatError(f"an empty database that cannot be made a bookmark database: {self.read_only}",
                                   path=self.path)
        with self._transaction():
            self._db.execute(_SCHEMA)
            self._db.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")

    def _check_whole(self) -> None:
        """Note (and log) a file that fails SQLite's structural check: it is then read, never written."""
        try:
            problems = [r[0] for r in self._db.execute("PRAGMA quick_check(5)")]
        except sqlite3.DatabaseError as err:  # damage the check itself trips over
            problems = [str(err)]
        if problems != ["ok"]:
            self.damaged = f"it fails SQLite's integrity check ({'; '.join(problems)})"
            log.warning("%s: %s; bookmarks are served for reading only", self.path, self.damaged)
        elif self.read_only is not None:
            log.warning("%s: %s; bookmarks are served for reading only", self.path, self.read_only)

    # -- plumbing -------------------------------------------------------------------------------------------------
    def _transaction(self) -> _Transaction:
        return _Transaction(self._db)

    @contextmanager
    def _change(self) -> Iterator[None]:
        """One change, as a transaction: refused up front when the file is read-only or damaged, and SQLite's
        storage failures (disk full, I/O) as :class:`StorageError`, the transaction rolled back."""
        if self.damaged is not None:
            raise StorageError("storage_damaged", f"{self.path}: {self.damaged}: refusing to change it (a change "
                                                  "might not read back); export what reads, then move it away")
        if self.read_only is not None:
            raise StorageError("storage_read_only", f"{self.path}: {self.read_only}: bookmarks can be listed, "
                                                    "not changed")
        with self._storage_errors(), self._transaction():
            yield

    @contextmanager
    def _storage_errors(self) -> Iterator[None]:
        try:
            yield
        except (sqlite3.OperationalError, sqlite3.DatabaseError) as err:
            if isinstance(err, sqlite3.IntegrityError):
                raise
            code = _STORAGE_CODES.get((getattr(err, "sqlite_errorcode", 0) or 0) & 0xFF, "storage_failed")
            if code == "storage_damaged" and self.damaged is None:
                self.damaged = f"it is damaged ({err})"
            raise StorageError(code, f"{self.path}: {_STORAGE_SAYS.get(code, 'cannot use the database')} "
                                     f"({err})") from err

    def close(self) -> None:
        """Close the database; safe to call twice."""
        if self._db is not None:
            self._db.close()
            self._db = None  # type: ignore[assignment]

    def __enter__(self) -> BookmarkStore:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def _row(self, row: tuple[Any, ...]) -> Bookmark:
        weights = _unblob(row[2])
        assert weights is not None  # NOT NULL in the schema
        return Bookmark(id=int(row[0]), name=row[1], weights=weights, source=_unblob(row[3]), model_version=row[4],
                        created=row[5])

    def _find(self, ref: int | str) -> tuple[Any, ...]:
        with self._storage_errors():
            return self._find_row(ref)

    def _find_row(self, ref: int | str) -> tuple[Any, ...]:
        if isinstance(ref, (int, np.integer)):
            if not 1 <= int(ref) <= _MAX_ID:  # SQLite ids are positive int64: anything else names no bookmark
                raise UnknownBookmark(f"no bookmark {ref!r} in {self.path}")
            row = self._db.execute("SELECT * FROM bookmarks WHERE id = ?", (int(ref),)).fetchone()
        else:
            row = self._db.execute("SELECT * FROM bookmarks WHERE name = ?", (str(ref).strip(),)).fetchone()
        if row is None:
            raise UnknownBookmark(f"no bookmark {ref!r} in {self.path}")
        return row

    # -- the store's operations -----------------------------------------------------------------------------------
    def add(self, weights: Any, name: str | None = None, *, source: Any = None,
            model_version: str | None = None) -> Bookmark:
        """Keep ``weights`` (52,); ``name`` defaults to ``"bookmark <id>"``. BookmarkError if the name is taken."""
        face = check_face(weights, "weights")
        src = None if source is None else check_face(source, "source")
        clean = None if name is None else _check_name(name)
        created = datetime.now(UTC).isoformat(timespec="milliseconds").replace("+00:00", "Z")
        with self._change():
            try:
                cur = self._db.execute(
                    "INSERT INTO bookmarks (name, weights, source, model_version, created) VALUES (?, ?, ?, ?, ?)",
                    (clean if clean is not None else f"pending {uuid.uuid4().hex}", _blob(face),
                     None if src is None else _blob(src), model_version, created))
            except sqlite3.IntegrityError as err:
                raise NameTaken(f"a bookmark named {clean!r} exists already") from err
            new_id = int(cur.lastrowid or 0)
            if clean is None:
                self._db.execute("UPDATE bookmarks SET name = ? WHERE id = ?", (f"bookmark {new_id}", new_id))
        log.info("bookmark %d added to %s", new_id, self.path)
        return self.get(new_id)

    def get(self, ref: int | str) -> Bookmark:
        """The bookmark with id or name ``ref``; BookmarkError if there is none."""
        return self._row(self._find(ref))

    def list(self) -> list[Bookmark]:
        """Every bookmark, oldest first."""
        with self._storage_errors():
            return [self._row(r) for r in self._db.execute("SELECT * FROM bookmarks ORDER BY id").fetchall()]

    def __len__(self) -> int:
        with self._storage_errors():
            return int(self._db.execute("SELECT count(*) FROM bookmarks").fetchone()[0])

    def rename(self, ref: int | str, new_name: str) -> Bookmark:
        """Give bookmark ``ref`` the name ``new_name``; BookmarkError if it is taken."""
        clean = _check_name(new_name)
        with self._change():
            row = self._find(ref)
            try:
                self._db.execute("UPDATE bookmarks SET name = ? WHERE id = ?", (clean, row[0]))
            except sqlite3.IntegrityError as err:
                raise NameTaken(f"a bookmark named {clean!r} exists already") from err
        return self.get(int(row[0]))

    def delete(self, ref: int | str) -> Bookmark:
        """Remove bookmark ``ref``; returns what it held."""
        with self._change():
            row = self._find(ref)
            self._db.execute("DELETE FROM bookmarks WHERE id = ?", (row[0],))
        return self._row(row)

    def frames(self) -> np.ndarray:
        """(n, 52) float32: every bookmark's weights, oldest first."""
        with self._storage_errors():
            rows = self._db.execute("SELECT weights FROM bookmarks ORDER BY id").fetchall()
        if not rows:
            return np.empty((0, N_CHANNELS), np.float32)
        return np.frombuffer(b"".join(r[0] for r in rows), dtype=_DTYPE).reshape(-1, N_CHANNELS).astype(np.float32)

    def export_csv(self, path: str | Path) -> int:
        """Write every bookmark as a row of an ARKit CSV (plus a ``bookmark`` name column); returns how many.

        The file is written beside its destination and renamed into place, so a reader never sees half of it.
        """
        marks = self.list()
        if not marks:
            raise BookmarkError(f"no bookmarks to export in {self.path}")
        take = Take(weights=np.stack([m.weights for m in marks]), format="arkit",
                    extra_columns={EXPORT_NAME_COLUMN: [m.name for m in marks]})
        dest = Path(path)
        fd, tmp = tempfile.mkstemp(prefix=f".{dest.name}.", dir=dest.parent or Path("."))
        os.close(fd)
        try:
            write_take(tmp, take)
            os.replace(tmp, dest)
        finally:
            if os.path.exists(tmp):
                os.unlink(tmp)
        return len(marks)


class _Transaction:
    """``BEGIN IMMEDIATE`` … ``COMMIT``, or ``ROLLBACK`` on any exception (the write lock is taken up front)."""

    def __init__(self, db: sqlite3.Connection) -> None:
        self._db = db

    def __enter__(self) -> None:
        self._db.execute("BEGIN IMMEDIATE")

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        try:
            if exc_type is None:
                self._db.execute("COMMIT")
        finally:
            # after a failed statement or COMMIT; SQLite may have rolled back already (a full disk, an I/O error)
            if self._db.in_transaction:
                with suppress(sqlite3.Error):
                    self._db.execute("ROLLBACK")


def load_bookmark_frames(db_path: str | Path | None = None) -> np.ndarray:
    """(n, 52) float32 weights of every bookmark in ``db_path`` (default :func:`default_db_path`), for training.

    InputFormatError if the database does not exist or is not one.
    """
    with BookmarkStore(default_db_path() if db_path is None else db_path, create=False) as store:
        return store.frames()
