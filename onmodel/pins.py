"""Pins on the command line: ``NAME=VALUE`` holds a channel at a value. One parser for ``onmodel project --pin``,
``onmodel daemon --pin`` and ``onmodel ctl pin``; names are ARKit's (``jawOpen``) or Live Link Face's (``JawOpen``).
Set channels too (``onmodel project --set jawOpen,mouthSmileLeft``): channels a person set, which hold at their own
values frame by frame, where a pin holds one value.

A take's pins may hold over some frames only: ``NAME=VALUE@FIRST-LAST`` (or ``@FRAME``), frames counted from 0 and
both ends included. :class:`Pin` is one such pin; :func:`parse_take_pins` reads them and :func:`pin_spec` writes one
back, so a pin made in the studio's timeline is the same ``--pin`` that ``onmodel project`` takes.
"""

from __future__ import annotations

import re
from collections.abc import Iterable
from dataclasses import dataclass

from onmodel.errors import ConfigError
from onmodel.schema import INDEX, LIVELINK_NAMES

_FROM_LIVELINK = {v: k for k, v in LIVELINK_NAMES.items()}
_FRAMES_RE = re.compile(r"^\s*(\d+)\s*(?:-\s*(\d+)\s*)?$")


@dataclass(frozen=True)
class Pin:
    """``name`` (ARKit) held at ``value`` in [0, 1] over ``frames`` (first, last; 0-based, both included), or in
    every frame when ``frames`` is None."""

    name: str
    value: float
    frames: tuple[int, int] | None = None

    def covers(self, first: int, last: int) -> bool:
        """Whether the pin holds in every frame of ``first..last``."""
        return self.frames is None or (self.frames[0] <= first and last <= self.frames[1])


def parse_pins(specs: Iterable[str], flag: str = "--pin") -> dict[str, float]:
    """``["jawOpen=0.3", "BrowInnerUp=1"]`` -> {ARKit name: value in [0, 1]}; ConfigError naming ``flag`` and the
    spec at fault otherwise (not NAME=VALUE, an unknown name, not a number, outside [0, 1], pinned twice)."""
    pins: dict[str, float] = {}
    for spec in specs:
        pin = _parse(spec, flag, frames_allowed=False)
        if pin.name in pins:
            raise ConfigError(f"{flag} {spec!r}: {pin.name} is pinned twice")
        pins[pin.name] = pin.value
    return pins


def parse_take_pins(specs: Iterable[str], flag: str = "--pin") -> list[Pin]:
    """Pins of a take, in the order given: ``NAME=VALUE`` (every frame) or ``NAME=VALUE@FIRST-LAST``. Where pins of
    one channel overlap, the later one holds; a channel pinned twice over every frame is refused (ConfigError)."""
    pins: list[Pin] = []
    seen: set[str] = set()
    for spec in specs:
        pin = _parse(spec, flag, frames_allowed=True)
        pins.append(pin)
        if pin.frames is None:
            if pin.name in seen:
                raise ConfigError(f"{flag} {spec!r}: {pin.name} is pinned twice")
            seen.add(pin.name)
    return pins


def pin_spec(pin: Pin) -> str:
    """The ``--pin`` text of ``pin`` (what :func:`parse_take_pins` reads back to the same pin)."""
    where = "" if pin.frames is None else f"@{pin.frames[0]}" + (
        f"-{pin.frames[1]}" if pin.frames[1] != pin.frames[0] else "")
    return f"{pin.name}={pin.value!r}{where}"


def check_frames(pins: Iterable[Pin], n_frames: int, flag: str = "--pin") -> None:
    """ConfigError naming the first pin whose frames lie outside a take of ``n_frames`` frames."""
    for pin in pins:
        if pin.frames is not None and pin.frames[1] >= n_frames:
            raise ConfigError(f"{flag} {pin_spec(pin)!r}: frame {pin.frames[1]} is past the end of the take "
                              f"({n_frames} frames, 0..{n_frames - 1})")


def parse_set_channels(specs: Iterable[str], flag: str = "--set") -> tuple[str, ...]:
    """ARKit names of ``specs``, each a comma-separated list of names (ARKit or Live Link), in the order given;
    ConfigError naming the spec at fault (an unknown or empty name, a name given twice)."""
    names: list[str] = []
    for spec in specs:
        for given in spec.split(","):
            name = _FROM_LIVELINK.get(given.strip(), given.strip())
            if name not in INDEX:
                raise ConfigError(f"{flag} {spec!r}: {given.strip()!r} is not an ARKit blendshape name (e.g. "
                                  "jawOpen; Live Link names such as JawOpen work too)")
            if name in names:
                raise ConfigError(f"{flag} {spec!r}: {name} is given twice")
            names.append(name)
    return tuple(names)


def _parse(spec: str, flag: str, frames_allowed: bool) -> Pin:
    given, sep, text = spec.partition("=")
    name = _FROM_LIVELINK.get(given.strip(), given.strip())
    if not sep:
        raise ConfigError(f"{flag} {spec!r}: expected NAME=VALUE, e.g. jawOpen=0.3")
    if name not in INDEX:
        raise ConfigError(f"{flag} {spec!r}: {given.strip()!r} is not an ARKit blendshape name (e.g. jawOpen; "
                          "Live Link names such as JawOpen work too)")
    text, at, where = text.partition("@")
    frames = None
    if at:
        if not frames_allowed:
            raise ConfigError(f"{flag} {spec!r}: frame ranges (@FIRST-LAST) belong to a take's pins, not here")
        m = _FRAMES_RE.match(where)
        if m is None:
            raise ConfigError(f"{flag} {spec!r}: {where.strip()!r} is not a frame or a range of frames (e.g. @120 or "
                              "@120-180, counted from 0)")
        first = int(m.group(1))
        last = int(m.group(2)) if m.group(2) is not None else first
        if last < first:
            raise ConfigError(f"{flag} {spec!r}: the range ends ({last}) before it starts ({first})")
        frames = (first, last)
    try:
        value = float(text)
    except ValueError:
        raise ConfigError(f"{flag} {spec!r}: {text.strip()!r} is not a number") from None
    if not 0.0 <= value <= 1.0:
        raise ConfigError(f"{flag} {spec!r}: value must be in [0, 1]")
    return Pin(name, value, frames)
