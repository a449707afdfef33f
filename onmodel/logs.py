"""One verbosity story for every command: ``-v`` (more, ``-vv`` debug) and ``-q`` (less, ``-qq`` errors only) move
the ``onmodel`` logger's level from the command's default (warning; the daemon's is info, as a service logs its
state changes). Other libraries' loggers stay at warning."""

from __future__ import annotations

import argparse
import logging
import sys
import time

#: The logger every onmodel module logs under (``logging.getLogger(__name__)`` inside the package).
LOGGER = "onmodel"
_FORMAT = "%(asctime)s %(levelname)s %(name)s: %(message)s"


def add_verbosity(parser: argparse.ArgumentParser, *, defaults: bool = False) -> None:
    """Add ``-v/--verbose`` and ``-q/--quiet`` to ``parser``. Off the top parser (``defaults`` False) they default
    to nothing, so a subcommand's parser does not reset what was given before the subcommand's name."""
    default = 0 if defaults else argparse.SUPPRESS
    parser.add_argument("-v", "--verbose", action="count", default=default, help="more logging (-vv: debug)")
    parser.add_argument("-q", "--quiet", action="count", default=default, help="less logging (-qq: errors only)")


def level(verbose: int = 0, quiet: int = 0, default: int = logging.WARNING) -> int:
    """The level ``verbose`` steps down and ``quiet`` steps up from ``default``, within debug..critical."""
    return min(max(default - 10 * verbose + 10 * quiet, logging.DEBUG), logging.CRITICAL)


def configure(verbose: int = 0, quiet: int = 0, default: int = logging.WARNING) -> None:
    """Log to stderr, the ``onmodel`` logger at :func:`level`; safe to call again (a driver's own flags)."""
    logging.basicConfig(level=logging.WARNING, format=_FORMAT, stream=sys.stderr)
    logging.getLogger(LOGGER).setLevel(level(verbose, quiet, default))


class RateLimitedLog:
    """Logs a warning per reason at most once per ``interval_s``, with the count of those it held back: what a peer
    can provoke at will (malformed input, a page that does not read) must not flood the log."""

    def __init__(self, logger: logging.Logger, what: str, interval_s: float = 1.0) -> None:
        self._logger, self._what = logger, what
        self._interval_ns = int(interval_s * 1e9)
        self._last: dict[str, int] = {}
        self._held: dict[str, int] = {}

    def warn(self, reason: str, message: str, now_ns: int | None = None) -> None:
        """Log ``what (reason): message``, unless ``reason`` was logged less than ``interval_s`` ago."""
        now_ns = time.monotonic_ns() if now_ns is None else now_ns
        if now_ns - self._last.get(reason, -self._interval_ns) >= self._interval_ns:
            held = self._held.pop(reason, 0)
            self._logger.warning("%s (%s): %s%s", self._what, reason, message,
                                 f" (+{held} more like it)" if held else "")
            self._last[reason] = now_ns
        else:
            self._held[reason] = self._held.get(reason, 0) + 1
