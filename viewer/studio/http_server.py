"""How the studio's HTTP server treats clients that misbehave below the routes: request headers that never finish
time out, and a malformed request is refused (400) with one rate-limited log line instead of a traceback each."""

from __future__ import annotations

import logging
from typing import Any

from aiohttp.http_exceptions import HttpProcessingError

from onmodel.logs import RateLimitedLog

#: A connection that has not finished its request headers this long after it opened (or after its last answer) is
#: closed: a page's browser sends them at once, and a client trickling them must not hold a connection for good.
HEADER_TIMEOUT_S = 10.0

log = logging.getLogger(__name__)


class _MalformedRequests(logging.Filter):
    """aiohttp logs each request it cannot parse with a traceback: a client's fault, logged as one line a second."""

    def __init__(self) -> None:
        super().__init__()
        self._log = RateLimitedLog(log, "refused a malformed HTTP request")

    def filter(self, record: logging.LogRecord) -> bool:
        exc = record.exc_info[1] if record.exc_info else None
        if not isinstance(exc, HttpProcessingError):
            return True
        what = " ".join(str(exc.message).split())[:200]
        self._log.warn(type(exc).__name__, f"{exc.code}: {what}")
        return False


log.addFilter(_MalformedRequests())


def runner_options() -> dict[str, Any]:
    """What ``aiohttp.web.AppRunner`` needs for the above: its idle timeout (which aiohttp also applies before the
    first request's headers are in) and the logger its request handlers log to."""
    return {"keepalive_timeout": HEADER_TIMEOUT_S, "logger": log}
