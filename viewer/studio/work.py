"""What one page has asked for and not been answered yet: bounded, newest-wins where only the newest request counts,
and cancelled when the page goes.

A page's slow requests (the refinement service, the disk) run as tasks beside its sliders. Without a bound a page
could queue thousands of them, each waiting its turn at the one refinement service and outliving the page: other
pages would wait behind work no one will read. So a page has at most :data:`MAX_IN_FLIGHT` of them; a ``refine``
replaces the page's previous unanswered one (a new face to refine makes the old embedding moot); and when the page
closes its tasks are cancelled (a request already sent to a service finishes there, its answer unread).
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable, Coroutine
from typing import Any

#: Slow requests one page may have unanswered at once; more are answered ``busy`` at once.
MAX_IN_FLIGHT = 8
#: Request types of which only a page's newest counts: an older one still unanswered is cancelled and answered
#: ``superseded``.
NEWEST_WINS = frozenset({"refine", "reembed"})


class PageWork:
    """One page's slow requests in flight."""

    def __init__(self) -> None:
        self._tasks: set[asyncio.Task[None]] = set()
        self._newest: dict[str, tuple[asyncio.Task[None], int | None]] = {}

    def __len__(self) -> int:
        return len(self._tasks)

    def start(self, kind: str, request_id: int | None, work: Callable[[], Coroutine[Any, Any, None]],
              superseded: Callable[[int | None], None]) -> bool:
        """Run ``work()`` as a task of this page; False (nothing started) when the page is at its bound. For a
        :data:`NEWEST_WINS` kind the page's previous one is cancelled first and ``superseded(its id)`` called."""
        if kind in NEWEST_WINS and (old := self._newest.pop(kind, None)) is not None and not old[0].done():
            old[0].cancel()
            self._tasks.discard(old[0])
            superseded(old[1])
        if len(self._tasks) >= MAX_IN_FLIGHT:
            return False
        task = asyncio.create_task(work())
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)
        if kind in NEWEST_WINS:
            self._newest[kind] = (task, request_id)
        return True

    def cancel(self) -> None:
        """The page is gone: cancel everything it asked for."""
        for task in self._tasks:
            task.cancel()
        self._tasks.clear()
        self._newest.clear()
