"""The control channel's requests: JSON objects in, JSON objects out (docs/protocol.md, "Control channel").

Every request is ``{"cmd": NAME, ...}``; every reply has ``"ok"``: true with the result, or false with ``"error"``.
Bad requests get an error reply, never an exception: the daemon keeps serving whatever it is sent.
"""

from __future__ import annotations

import functools
import json
import logging
from collections.abc import Callable
from typing import Any, Protocol

from onmodel import __version__
from onmodel.daemon.filter import FrameFilter
from onmodel.errors import OnmodelError

log = logging.getLogger(__name__)

Reply = dict[str, Any]


class Controlled(Protocol):
    """What the control channel needs of the service."""

    filter: FrameFilter

    def stats(self) -> dict[str, Any]: ...

    def info(self) -> dict[str, Any]: ...

    def request_reload(self, model: str | None) -> None:
        """Start loading a model in the background; the service replies once it is swapped in (or failed)."""


class ControlError(ValueError):
    """A request that cannot be honoured; its message goes back as the reply's error."""


def decode_request(data: bytes) -> dict[str, Any]:
    try:
        request = json.loads(data)
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ControlError(f"request is not JSON: {err}") from None
    if not isinstance(request, dict) or not isinstance(request.get("cmd"), str):
        raise ControlError('request must be a JSON object with a string "cmd", e.g. {"cmd": "stats"}')
    return request


def encode_reply(reply: Reply) -> bytes:
    return json.dumps(reply, allow_nan=False, default=str).encode()


class ControlHandler:
    """Dispatches decoded requests to the service. ``handle`` returns None when the reply comes later (reload)."""

    def __init__(self, target: Controlled) -> None:
        self.target = target
        self._last_on_mode = target.filter.config.mode if target.filter.config.mode != "off" else "project"
        self._commands: dict[str, Callable[[dict[str, Any]], Reply | None]] = {
            "ping": lambda r: {"version": __version__, "model": self.target.filter.manifold.version},
            "get": lambda r: {**self.target.filter.state(), **self.target.info()},
            "stats": lambda r: self.target.stats(),
            "set_mode": self._set_mode,
            "set_pins": self._set_pins,
            "set_smoothing": self._set_smoothing,
            "reload": self._reload,
            # device commands forwarded by the driver host (DriverFrame.commands)
            "mode:toggle": lambda r: self._apply_mode("off" if self._mode() != "off" else self._last_on_mode),
            "smoothing:toggle": lambda r: self._smoothing(enabled=not self.target.filter.smoothing.enabled),
            "smoothing:on": lambda r: self._smoothing(enabled=True),
            "smoothing:off": lambda r: self._smoothing(enabled=False),
        }
        for mode in ("off", "project", "blend", "pinned"):
            self._commands[f"mode:{mode}"] = functools.partial(self._mode_command, mode)

    def handle_bytes(self, data: bytes) -> bytes | None:
        """The encoded reply to one raw request (None: the reply comes later)."""
        try:
            request = decode_request(data)
        except ControlError as err:
            return encode_reply({"ok": False, "error": str(err)})
        reply = self.handle(request)
        return None if reply is None else encode_reply(reply)

    def handle(self, request: dict[str, Any]) -> Reply | None:
        cmd = request["cmd"]
        action = self._commands.get(cmd)
        if action is None:
            return {"ok": False, "error": f"unknown command {cmd!r} (known: {', '.join(sorted(self._commands))})"}
        try:
            result = action(request)
        except (ControlError, OnmodelError, ValueError, TypeError) as err:
            log.info("control: %s refused: %s", cmd, err)
            return {"ok": False, "error": str(err)}
        except Exception as err:  # a bug of ours must not take the daemon down with it: report it, keep serving
            log.exception("control: %s failed", cmd)
            return {"ok": False, "error": f"internal error: {err!r}"}
        if result is None:
            return None
        log.debug("control: %s -> ok", cmd)
        return {"ok": True, **result}

    def _mode_command(self, mode: str, request: dict[str, Any]) -> Reply:
        return self._apply_mode(mode)

    def _mode(self) -> str:
        return self.target.filter.config.mode

    def _apply_mode(self, mode: str, alpha: float | None = None) -> Reply:
        self.target.filter.set_mode(mode, alpha)
        if mode != "off":
            self._last_on_mode = mode
        log.info("mode set to %s (alpha %.2f)", mode, self.target.filter.config.alpha)
        return self.target.filter.state()

    def _set_mode(self, r: dict[str, Any]) -> Reply:
        mode = r.get("mode")
        if not isinstance(mode, str):
            raise ControlError('set_mode needs "mode": one of off, project, blend, pinned')
        return self._apply_mode(mode, r.get("alpha"))

    def _set_pins(self, r: dict[str, Any]) -> Reply:
        pins = r.get("pins")
        if not isinstance(pins, dict):
            raise ControlError('set_pins needs "pins": {arkit_name: value}, e.g. {"jawOpen": 0.3} ({} clears)')
        self.target.filter.set_pins(pins)
        log.info("pins set: %s", pins or "none")
        return self.target.filter.state()

    def _set_smoothing(self, r: dict[str, Any]) -> Reply:
        return self._smoothing(**{k: v for k, v in r.items() if k != "cmd"})

    def _smoothing(self, **changes: Any) -> Reply:
        self.target.filter.set_smoothing(**changes)
        log.info("smoothing: %s", self.target.filter.smoothing)
        return self.target.filter.state()

    def _reload(self, r: dict[str, Any]) -> None:
        model = r.get("model")
        if model is not None and not isinstance(model, str):
            raise ControlError('reload: "model" must be a directory path (omit it to reload the current model)')
        self.target.request_reload(model)
        return None
