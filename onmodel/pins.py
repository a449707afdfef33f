"""Pins on the command line: ``NAME=VALUE`` holds a channel at a value. One parser for ``onmodel project --pin``,
``onmodel daemon --pin`` and ``onmodel ctl pin``; names are ARKit's (``jawOpen``) or Live Link Face's (``JawOpen``)."""

from __future__ import annotations

from collections.abc import Iterable

from onmodel.errors import ConfigError
from onmodel.schema import INDEX, LIVELINK_NAMES

_FROM_LIVELINK = {v: k for k, v in LIVELINK_NAMES.items()}


def parse_pins(specs: Iterable[str], flag: str = "--pin") -> dict[str, float]:
    """``["jawOpen=0.3", "BrowInnerUp=1"]`` -> {ARKit name: value in [0, 1]}; ConfigError naming ``flag`` and the
    spec at fault otherwise (not NAME=VALUE, an unknown name, not a number, outside [0, 1], pinned twice)."""
    pins: dict[str, float] = {}
    for spec in specs:
        given, sep, text = spec.partition("=")
        name = _FROM_LIVELINK.get(given.strip(), given.strip())
        if not sep:
            raise ConfigError(f"{flag} {spec!r}: expected NAME=VALUE, e.g. jawOpen=0.3")
        if name not in INDEX:
            raise ConfigError(f"{flag} {spec!r}: {given.strip()!r} is not an ARKit blendshape name (e.g. jawOpen; "
                              "Live Link names such as JawOpen work too)")
        try:
            value = float(text)
        except ValueError:
            raise ConfigError(f"{flag} {spec!r}: {text.strip()!r} is not a number") from None
        if not 0.0 <= value <= 1.0:
            raise ConfigError(f"{flag} {spec!r}: value must be in [0, 1]")
        if name in pins:
            raise ConfigError(f"{flag} {spec!r}: {name} is pinned twice")
        pins[name] = value
    return pins
