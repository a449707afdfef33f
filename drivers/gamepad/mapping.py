"""The TOML mapping from gamepad sticks, triggers and buttons to blendshape channels and control commands.

A mapping file has three tables (the packaged ``default.toml`` is the reference):

``[response]``
    defaults for every axis: ``dead_zone`` (the fraction of travel ignored at rest, in [0, 1)), ``curve``
    (``"linear"``, ``"quadratic"`` or ``"expo"``) and ``gamma`` (the exponent of ``"expo"``, > 0).
``[axes]``
    one entry per axis *source*: a half stick (``left_stick.up``/``down``/``left``/``right``, ``right_stick.…``) or
    a trigger (``left_trigger``, ``right_trigger``), each giving ``channels`` (a list of ARKit names, or a table of
    name = gain) and optionally its own ``dead_zone``, ``curve``, ``gamma``.
``[buttons]``
    one entry per button (canonical names ``a b x y lb rb back start guide ls rs capture touchpad mute``, the
    aliases ``cross circle square triangle l1 r1 …``, ``dpad_up``/``down``/``left``/``right``, or ``buttonN`` of a
    generic pad), giving ``channels`` (held = gain) and/or ``command`` (sent once per press, e.g. ``"mode:toggle"``,
    ``"preset:next"``).

Where several sources drive one channel the largest wins, so two inputs never add up past what either asks.
A bad file raises :class:`~onmodel.errors.ConfigError` naming the file and the key.
"""

from __future__ import annotations

import difflib
import functools
import re
import tomllib
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from onmodel.drivers.common import channel_problem, command_problem
from onmodel.drivers.gamepad.reports import BUTTON_ALIASES, BUTTONS, DPAD_BUTTONS, GamepadState, canonical_button
from onmodel.errors import ConfigError
from onmodel.files import read_toml
from onmodel.schema import ARKIT_NAMES

__all__ = ["AXIS_SOURCES", "CURVES", "AxisBinding", "ButtonBinding", "GamepadMapping", "load_mapping",
           "mapping_from_dict", "DEFAULT_MAPPING"]

#: The packaged default mapping's resource name.
DEFAULT_MAPPING = "default.toml"

#: Axis sources: each reads a value in [0, 1] off a state (a half of a stick, or a trigger).
AXIS_SOURCES: Mapping[str, Callable[[GamepadState], float]] = {
    "left_stick.up": lambda s: s.left_y if s.left_y > 0 else 0.0,
    "left_stick.down": lambda s: -s.left_y if s.left_y < 0 else 0.0,
    "left_stick.left": lambda s: -s.left_x if s.left_x < 0 else 0.0,
    "left_stick.right": lambda s: s.left_x if s.left_x > 0 else 0.0,
    "right_stick.up": lambda s: s.right_y if s.right_y > 0 else 0.0,
    "right_stick.down": lambda s: -s.right_y if s.right_y < 0 else 0.0,
    "right_stick.left": lambda s: -s.right_x if s.right_x < 0 else 0.0,
    "right_stick.right": lambda s: s.right_x if s.right_x > 0 else 0.0,
    "left_trigger": lambda s: s.left_trigger,
    "right_trigger": lambda s: s.right_trigger,
}
CURVES: tuple[str, ...] = ("linear", "quadratic", "expo")
_GENERIC_BUTTON = re.compile(r"^(button[1-9]\d*|consumer[0-9a-f]+)$")


@dataclass(frozen=True, slots=True)
class AxisBinding:
    """One axis source driving channels through a dead zone and a response curve."""

    source: str
    channels: tuple[tuple[str, float], ...]
    dead_zone: float = 0.1
    curve: str = "linear"
    gamma: float = 2.0

    def respond(self, x: float) -> float:
        """The response to a source value ``x`` in [0, 1]: 0 inside the dead zone, then rescaled to reach 1 at
        full travel and shaped by the curve."""
        if x <= self.dead_zone:
            return 0.0
        u = min((x - self.dead_zone) / (1.0 - self.dead_zone), 1.0)
        if self.curve == "quadratic":
            return u * u
        if self.curve == "expo":
            return u ** self.gamma
        return u


@dataclass(frozen=True, slots=True)
class ButtonBinding:
    """One button: the channels it holds at their gains while pressed, and the command a press sends."""

    button: str
    channels: tuple[tuple[str, float], ...] = ()
    command: str | None = None

    def held(self, state: GamepadState) -> bool:
        # A canonical name is a plain lookup; only the d-pad's names need GamepadState.pressed.
        return state.pressed(self.button) if self.button in DPAD_BUTTONS else state.buttons.get(self.button, False)


@dataclass(frozen=True)
class GamepadMapping:
    """A compiled mapping. ``channels`` is every channel it drives, in ARKit order (the driver's RawFrame mask)."""

    axes: tuple[AxisBinding, ...]
    buttons: tuple[ButtonBinding, ...]
    origin: str = "<mapping>"

    @functools.cached_property
    def channels(self) -> tuple[str, ...]:
        names = {n for b in self.axes for n, _ in b.channels} | {n for b in self.buttons for n, _ in b.channels}
        return tuple(n for n in ARKIT_NAMES if n in names)

    def apply(self, state: GamepadState) -> dict[str, float]:
        """Channel weights in [0, 1] for ``state``: every channel of the mapping, 0 when nothing drives it."""
        out = dict.fromkeys(self.channels, 0.0)
        for binding in self.axes:
            r = binding.respond(AXIS_SOURCES[binding.source](state))
            if r > 0.0:
                for name, gain in binding.channels:
                    v = min(r * gain, 1.0)
                    if v > out[name]:
                        out[name] = v
        for button in self.buttons:
            if button.channels and button.held(state):
                for name, gain in button.channels:
                    v = min(gain, 1.0)
                    if v > out[name]:
                        out[name] = v
        return out

    def commands(self, previous: GamepadState | None, state: GamepadState) -> tuple[str, ...]:
        """Commands of the buttons pressed in ``state`` that were not pressed in ``previous`` (press edges)."""
        return tuple(b.command for b in self.buttons
                     if b.command is not None and b.held(state) and not (previous is not None and b.held(previous)))


# -- loading -------------------------------------------------------------------------------------------------------


def load_mapping(path: str | Path | None = None) -> GamepadMapping:
    """Read a mapping file; None reads the packaged default. ConfigError naming file and key when it is bad."""
    if path is None:
        text = resources.files("onmodel.drivers.gamepad").joinpath(DEFAULT_MAPPING).read_text(encoding="utf-8")
        return mapping_from_dict(tomllib.loads(text), origin=DEFAULT_MAPPING)
    # a user's file: bounded, regular, UTF-8, not nested past the parser's recursion (each a one-line error)
    return mapping_from_dict(read_toml(path, ConfigError, what="gamepad mapping"), origin=str(path))


def mapping_from_dict(data: Mapping[str, Any], *, origin: str = "<mapping>") -> GamepadMapping:
    """Validate and compile a parsed mapping (the TOML's tables as dicts)."""

    def fail(key: str, problem: str) -> ConfigError:
        return ConfigError(f"{origin}: {key}: {problem}")

    _only(data, {"response", "axes", "buttons"}, "", fail)
    response = _table(data.get("response", {}), "response", fail)
    _only(response, {"dead_zone", "curve", "gamma"}, "response", fail)
    defaults = {
        "dead_zone": _dead_zone(response.get("dead_zone", 0.1), "response.dead_zone", fail),
        "curve": _curve(response.get("curve", "linear"), "response.curve", fail),
        "gamma": _gamma(response.get("gamma", 2.0), "response.gamma", fail),
    }

    axes = []
    for source, entry in _table(data.get("axes", {}), "axes", fail).items():
        key = f"axes.{_quote(source)}"
        if source not in AXIS_SOURCES:
            raise fail(key, f"unknown axis source {source!r}{_suggest(source, AXIS_SOURCES)}")
        entry = _table(entry, key, fail)
        _only(entry, {"channels", "dead_zone", "curve", "gamma"}, key, fail)
        if "channels" not in entry:
            raise fail(key, "missing 'channels'")
        axes.append(AxisBinding(
            source=source,
            channels=_channels(entry["channels"], f"{key}.channels", fail),
            dead_zone=_dead_zone(entry.get("dead_zone", defaults["dead_zone"]), f"{key}.dead_zone", fail),
            curve=_curve(entry.get("curve", defaults["curve"]), f"{key}.curve", fail),
            gamma=_gamma(entry.get("gamma", defaults["gamma"]), f"{key}.gamma", fail),
        ))

    buttons = []
    known_buttons = set(BUTTONS) | set(DPAD_BUTTONS) | set(BUTTON_ALIASES)
    for name, entry in _table(data.get("buttons", {}), "buttons", fail).items():
        key = f"buttons.{_quote(name)}"
        if name not in known_buttons and not _GENERIC_BUTTON.match(name):
            raise fail(key, f"unknown button {name!r}{_suggest(name, known_buttons)} (generic pads: button1 …)")
        entry = _table(entry, key, fail)
        _only(entry, {"channels", "command"}, key, fail)
        if "channels" not in entry and "command" not in entry:
            raise fail(key, "needs 'channels' or 'command'")
        command = entry.get("command")
        if command is not None and (problem := command_problem(command)):
            raise fail(f"{key}.command", problem)
        channels = _channels(entry["channels"], f"{key}.channels", fail) if "channels" in entry else ()
        buttons.append(ButtonBinding(button=canonical_button(name), channels=channels, command=command))

    mapping = GamepadMapping(axes=tuple(axes), buttons=tuple(buttons), origin=origin)
    if not mapping.channels and not any(b.command for b in mapping.buttons):
        raise fail("axes", "the mapping drives no channel and sends no command")
    return mapping


FailFn = Callable[[str, str], ConfigError]


def _quote(name: str) -> str:
    return name if re.fullmatch(r"[A-Za-z0-9_-]+", name) else f'"{name}"'


def _suggest(name: str, choices: Any) -> str:
    close = difflib.get_close_matches(name, list(choices), n=1)
    return f" (did you mean {close[0]!r}?)" if close else ""


def _table(value: Any, key: str, fail: FailFn) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise fail(key or "(top level)", f"expected a table, got {type(value).__name__}")
    return value


def _only(table: Mapping[str, Any], allowed: set[str], key: str, fail: FailFn) -> None:
    for k in table:
        if k not in allowed:
            where = f"{key}.{_quote(k)}" if key else _quote(k)
            raise fail(where, f"unknown key{_suggest(k, allowed)}; expected one of {sorted(allowed)}")


def _number(value: Any, key: str, fail: FailFn) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise fail(key, f"expected a number, got {value!r}")
    return float(value)


def _dead_zone(value: Any, key: str, fail: FailFn) -> float:
    x = _number(value, key, fail)
    if not 0.0 <= x < 1.0:
        raise fail(key, f"a dead zone is a fraction of travel in [0, 1), got {x}")
    return x


def _gamma(value: Any, key: str, fail: FailFn) -> float:
    x = _number(value, key, fail)
    if not 0.0 < x <= 10.0:
        raise fail(key, f"gamma must be in (0, 10], got {x}")
    return x


def _curve(value: Any, key: str, fail: FailFn) -> str:
    if value not in CURVES:
        raise fail(key, f"unknown curve {value!r}; expected one of {list(CURVES)}")
    return str(value)


def _channels(value: Any, key: str, fail: FailFn) -> tuple[tuple[str, float], ...]:
    if isinstance(value, str):
        value = [value]
    if isinstance(value, list):
        pairs = [(name, 1.0) for name in value]
    elif isinstance(value, Mapping):
        pairs = [(name, _number(gain, f"{key}.{_quote(str(name))}", fail)) for name, gain in value.items()]
    else:
        raise fail(key, f"expected a list of ARKit names or a table of name = gain, got {value!r}")
    if not pairs:
        raise fail(key, "names no channel")
    for name, gain in pairs:
        if problem := channel_problem(name):
            raise fail(key, problem)
        if not 0.0 < gain <= 1.0:
            raise fail(f"{key}.{name}", f"a gain is in (0, 1], got {gain}")
    return tuple(pairs)
