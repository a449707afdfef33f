"""Filesystems a test can fill or make read-only: a small tmpfs, mounted for the test (as root)."""

from __future__ import annotations

import subprocess
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest


@contextmanager
def small_filesystem(size: str) -> Iterator[Path]:
    """A tmpfs of ``size`` (mount's syntax, e.g. "256k") to fill or make read-only; skips where mounting is not
    allowed (it needs root)."""
    folder = Path(tempfile.mkdtemp(prefix="onmodel-fs-"))
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size},mode=0755", "tmpfs", str(folder)],
                             capture_output=True, text=True, timeout=30)
    if mounted.returncode != 0:
        folder.rmdir()
        pytest.skip(f"cannot mount a small tmpfs here: {mounted.stderr.strip()}")
    try:
        yield folder
    finally:
        subprocess.run(["umount", "-l", str(folder)], capture_output=True, timeout=30)
        folder.rmdir()
