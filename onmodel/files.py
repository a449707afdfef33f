"""Reading the files a user names, safely: regular files only, sizes bounded before anything is read or parsed.

A FIFO would block a reader for ever and ``/dev/zero`` never ends, so both are refused before the first byte; a size
is checked against a limit before a parser can turn a large file into much larger memory. Each function takes
``fail``: it turns a problem (text without the path) into the caller's own error, which names the file.
"""

from __future__ import annotations

import os
import stat
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

#: Config and mapping files are small; anything larger is refused before it is read.
MAX_TOML_BYTES = 1 << 20

Fail = Callable[[str], Exception]


def open_regular(path: Path, fail: Fail, max_bytes: int) -> int:
    """An O_RDONLY descriptor of ``path`` once it is known to be a regular file of at most ``max_bytes``.

    O_NONBLOCK makes opening a FIFO return at once (it is then refused) instead of waiting for a writer.
    """
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    except FileNotFoundError as err:
        raise fail("no such file") from err
    except OSError as err:
        raise fail(f"cannot open: {err.strerror}") from err
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise fail("not a regular file")
        if st.st_size > max_bytes:
            raise fail(f"{st.st_size} bytes, more than the {max_bytes} allowed")
        os.set_blocking(fd, True)
    except BaseException:
        os.close(fd)
        raise
    return fd


def read_regular(path: Path, fail: Fail, max_bytes: int) -> bytes:
    """The bytes of ``path``, a regular file of at most ``max_bytes`` (checked before reading, and while reading)."""
    with os.fdopen(open_regular(path, fail, max_bytes), "rb") as fh:
        data = fh.read(max_bytes + 1)
    if len(data) > max_bytes:  # grew since fstat
        raise fail(f"more than the {max_bytes} bytes allowed")
    return data


def read_toml(path: str | Path, error: type[Exception], max_bytes: int = MAX_TOML_BYTES,
              what: str = "file") -> dict[str, Any]:
    """The TOML document at ``path``; ``error("PATH: problem")`` otherwise (``what`` names the kind of file).

    Non-UTF-8 text and nesting too deep for the parser's recursion are clear errors too, never a traceback.
    """
    path = Path(path)

    def fail(problem: str) -> Exception:
        return error(f"{path}: {problem}")

    if not path.exists():
        raise fail(f"no such {what}")
    raw = read_regular(path, fail, max_bytes)
    try:
        return tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError as err:
        raise fail(f"not UTF-8 text (byte {err.start})") from err
    except tomllib.TOMLDecodeError as err:
        raise fail(f"not valid TOML: {err}") from err
    except RecursionError:
        raise fail(f"nested too deeply to be a {what}") from None
