"""The control channel's operations (docs/protocol.md, "Control channel") behind the core request/reply layer.

Requests and replies are :mod:`onmodel.rpc`'s: ``{"op": NAME, ...}`` in, ``{"ok": true, ...}`` or
``{"ok": false, "error": {"code", "message", "field"}}`` out. Bad requests get an error reply, never an exception:
the daemon keeps serving whatever it is sent.
"""

from __future__ import annotations

import functools
import logging
from typing import Any, Protocol

from onmodel import __version__, rpc
from onmodel.daemon.config import PresetConfig, default_presets
from onmodel.daemon.filter import FrameFilter
from onmodel.daemon.response import Responses
from onmodel.errors import ConfigError, OnmodelError, RequestError

log = logging.getLogger(__name__)

Reply = dict[str, Any]
#: Control requests are a few hundred bytes; larger ones are answered ``too_large`` unparsed (the socket cuts a
#: peer off past service.SOCKET_MAX_MESSAGE_BYTES, above this).
MAX_REQUEST_BYTES = 16 * 1024


class Controlled(Protocol):
    """What the control channel needs of the service."""

    filter: FrameFilter
    responses: Responses

    def response_report(self) -> dict[str, Any]: ...

    def stats(self) -> dict[str, Any]: ...

    def info(self) -> dict[str, Any]: ...

    def served(self) -> dict[str, Any]:
        """What the daemon serves: its bound ZeroMQ endpoints, whether TCP is among them, and its UDP targets."""

    def request_reload(self, model: str | None) -> None:
        """Start loading a model in the background; the service replies once it is swapped in (or failed)."""

    def start_recording(self, path: str) -> dict[str, Any]:
        """Record the corrected frames to a new Live Link Face CSV at ``path``."""

    def stop_recording(self) -> dict[str, Any]:
        """Stop that recording; say where it went and how many frames it holds."""


class ControlError(RequestError):
    """A control request the daemon refuses (code ``bad_argument`` unless given)."""

    def __init__(self, message: str, field: str | None = None, code: str = "bad_argument") -> None:
        super().__init__(code, message, field)


class ControlHandler:
    """The daemon's operations as an :class:`onmodel.rpc.Dispatcher`. ``handle`` returns None when the reply comes
    later (reload: :meth:`onmodel.rpc.Dispatcher.deferred_reply` sends it).

    ``presets`` (default: the built-in list) are what ``preset:next``, ``preset:prev`` and ``preset:NAME`` apply.
    """

    def __init__(self, target: Controlled, presets: list[PresetConfig] | None = None) -> None:
        self.target = target
        self._last_on_mode = target.filter.config.mode if target.filter.config.mode != "off" else "project"
        self._presets = default_presets() if presets is None else list(presets)
        # where next/prev step from: the preset the starting settings are, if any
        self._position = next((i for i, p in enumerate(self._presets) if self._matches(p)), None)
        self._commands: dict[str, rpc.Handler] = {
            "ping": lambda r: {"onmodel": __version__, "model": self.target.filter.manifold.version},
            "get": lambda r: {**self._state(), **self.target.info()},
            "endpoints": lambda r: self.target.served(),
            "stats": lambda r: {**self.target.stats(), "preset": self._current_preset()},
            "set_mode": self._set_mode,
            "set_pins": self._set_pins,
            "set_smoothing": self._set_smoothing,
            "set_response": self._set_response,
            "reload": self._reload,
            "record_start": self._record_start,
            "record_stop": lambda r: self.target.stop_recording(),
            # device commands forwarded by the driver host (DriverFrame.commands)
            "mode:toggle": lambda r: self._apply_mode("off" if self._mode() != "off" else self._last_on_mode),
            "smoothing:toggle": lambda r: self._smoothing(enabled=not self.target.filter.smoothing.enabled),
            "smoothing:on": lambda r: self._smoothing(enabled=True),
            "smoothing:off": lambda r: self._smoothing(enabled=False),
            "preset:next": lambda r: self._step_preset(+1),
            "preset:prev": lambda r: self._step_preset(-1),
        }
        for mode in ("off", "project", "blend", "pinned"):
            self._commands[f"mode:{mode}"] = functools.partial(self._mode_command, mode)
        for i, preset in enumerate(self._presets):
            self._commands[f"preset:{preset.name}"] = functools.partial(self._preset_command, i)

        self.rpc = rpc.Dispatcher("control", self._commands, refusals=(OnmodelError, ValueError, TypeError),
                                  unknown=self._unknown, max_request_bytes=MAX_REQUEST_BYTES)

    def handle_bytes(self, data: bytes) -> bytes | None:
        """The encoded reply to one raw request (None: the reply comes later)."""
        return self.rpc.handle_bytes(data)

    def handle(self, request: Any) -> Reply | None:
        """The reply to one decoded request (None: the reply comes later)."""
        return self.rpc.handle(request)

    def _unknown(self, op: str) -> RequestError | None:
        if op.startswith("preset:"):
            return ControlError(f"unknown preset {op[7:]!r} (known: next, prev, "
                                f"{', '.join(p.name for p in self._presets) or 'none configured'})", "op",
                                code="unknown_preset")
        return None

    def _mode_command(self, mode: str, request: dict[str, Any]) -> Reply:
        return self._apply_mode(mode)

    def _mode(self) -> str:
        return self.target.filter.config.mode

    def _apply_mode(self, mode: str, alpha: float | None = None) -> Reply:
        self.target.filter.set_mode(mode, alpha)
        if mode != "off":
            self._last_on_mode = mode
        log.info("mode set to %s (alpha %.2f)", mode, self.target.filter.config.alpha)
        return self._state()

    def _set_mode(self, r: dict[str, Any]) -> Reply:
        mode = r.get("mode")
        if not isinstance(mode, str):
            raise ControlError('set_mode needs "mode": one of off, project, blend, pinned', "mode")
        return self._apply_mode(mode, r.get("alpha"))

    def _set_pins(self, r: dict[str, Any]) -> Reply:
        pins = r.get("pins")
        if not isinstance(pins, dict):
            raise ControlError('set_pins needs "pins": {arkit_name: value}, e.g. {"jawOpen": 0.3} ({} clears)', "pins")
        self.target.filter.set_pins(pins)
        log.info("pins set: %s", pins or "none")
        return self._state()

    def _set_response(self, r: dict[str, Any]) -> Reply:
        name, table, replace = r.get("name"), r.get("response", {}), r.get("replace", False)
        if not isinstance(name, str):
            raise ControlError('set_response needs "name": the response to change (a [responses.NAME] table), and '
                               '"response": {"gain": 1.2, "shapes": {"jawOpen": {"gamma": 0.8}}, ...}', "name")
        if not isinstance(replace, bool):
            raise ControlError('"replace" must be true (set the whole response) or false (change what it names)',
                               "replace")
        try:
            self.target.responses.set(name, table, replace)
        except ConfigError as err:
            raise ControlError(str(err), "response") from None
        log.info("response %s: %s", name, self.target.responses.report()[name])
        return self.target.response_report()

    def _set_smoothing(self, r: dict[str, Any]) -> Reply:
        return self._smoothing(**rpc.fields(r))

    def _smoothing(self, **changes: Any) -> Reply:
        self.target.filter.set_smoothing(**changes)
        log.info("smoothing: %s", self.target.filter.smoothing)
        return self._state()

    # --- presets
    def _state(self) -> Reply:
        return {**self.target.filter.state(), "preset": self._current_preset(),
                "presets": [p.name for p in self._presets]}

    def _matches(self, preset: PresetConfig) -> bool:
        """Whether the filter's settings are the preset's (alpha counts in blend mode only, pins in pinned only)."""
        f, s = self.target.filter.config, self.target.filter.smoothing
        return (f.mode == preset.mode and (f.mode != "blend" or f.alpha == preset.alpha)
                and (f.mode != "pinned" or f.pins == preset.pins)
                and all(getattr(s, k) == v for k, v in preset.smoothing_changes().items()))

    def _current_preset(self) -> str | None:
        """The last preset applied, while the settings are still its own (None once something changed them)."""
        if self._position is None or not self._matches(self._presets[self._position]):
            return None
        return self._presets[self._position].name

    def _step_preset(self, step: int) -> Reply:
        if not self._presets:
            raise ControlError("no presets configured (add [[presets]] tables to the daemon's config)")
        if self._position is None:  # not on a preset yet: next starts at the first, prev at the last
            return self._preset_command(0 if step > 0 else len(self._presets) - 1, {})
        return self._preset_command((self._position + step) % len(self._presets), {})

    def _preset_command(self, index: int, request: dict[str, Any]) -> Reply:
        p = self._presets[index]
        self.target.filter.set_all(p.mode, p.alpha, p.pins, p.smoothing_changes())
        self._position = index
        if p.mode != "off":
            self._last_on_mode = p.mode
        log.info("preset %s: mode %s, alpha %.2f, smoothing %s", p.name, p.mode, p.alpha,
                 "on" if self.target.filter.smoothing.enabled else "off")
        return self._state()

    def _record_start(self, r: dict[str, Any]) -> Reply:
        path = r.get("path")
        if not isinstance(path, str) or not path.startswith("/"):
            raise ControlError('record_start needs "path": an absolute path of a new CSV file (the daemon\'s working '
                               "directory is not the caller's)", "path")
        return self.target.start_recording(path)

    def _reload(self, r: dict[str, Any]) -> None:
        model = r.get("model")
        if model is not None and not isinstance(model, str):
            raise ControlError('reload: "model" must be a directory path (omit it to reload the current model)',
                               "model")
        self.target.request_reload(model)
        return None
