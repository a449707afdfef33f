"""The takes pages open (``load_take``, the timeline's ``take.open``): at most :data:`MAX_TAKE_BYTES`, read one at a
time for the whole studio.

A read holds the GIL from start to end, so every page's frames wait on it, and about twice the take's size in
memory: reads side by side only add both up. One lock for every page queues them instead.
"""

from __future__ import annotations

import asyncio
from pathlib import Path

from onmodel.takes import Take, read_take

#: The largest take a page may open (about 50 minutes of Live Link Face at 60 fps; longer ones are for
#: ``onmodel project``): refused before it is read.
MAX_TAKE_BYTES = 128 << 20


class TakeReads:
    """The studio's take reads, one at a time whichever page asks (an ``InputFormatError`` names a bad file)."""

    def __init__(self) -> None:
        self._lock = asyncio.Lock()

    async def read(self, path: Path) -> Take:
        async with self._lock:
            return await asyncio.to_thread(read_take, path, MAX_TAKE_BYTES)
