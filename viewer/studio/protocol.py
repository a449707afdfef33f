"""The studio's WebSocket messages (docs/studio.md): one JSON object per text message, each validated here.

A page sends ``{"type": T, "id": N, ...}``; ``id`` (optional, an integer) comes back in the answer, so the page can
match answers to requests. :func:`parse` turns a message into a :class:`Request` or raises :class:`MessageError`
naming the field at fault; the server answers that with an ``error`` message and keeps the connection.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from onmodel.errors import RequestError
from onmodel.rpc import parse_json
from onmodel.schema import ARKIT_NAMES, INDEX, N_CHANNELS

#: Text messages larger than this are answered ``too_large`` unparsed, the connection kept (a face with every field
#: is far below 8 KiB).
MAX_MESSAGE_BYTES = 64 * 1024
#: WebSocket messages larger than this are not even read: the server closes the connection (1009, message too big),
#: so a page cannot make the server buffer more than this for one message.
MAX_WEBSOCKET_BYTES = 256 * 1024
#: The slider groups of the page, in the order it shows them: (group, name prefixes).
GROUPS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("brows", ("brow",)),
    ("eyes", ("eyeBlink", "eyeSquint", "eyeWide")),
    ("gaze", ("eyeLook",)),
    ("cheeks and nose", ("cheek", "nose")),
    ("jaw", ("jaw",)),
    ("mouth", ("mouth",)),
    ("tongue", ("tongue",)),
)
MODES = ("project", "off", "blend")
BOOKMARK_NAME_MAX = 120
TAKE_PATH_MAX = 4096


def slider_groups() -> list[dict[str, Any]]:
    """``[{"name": group, "channels": [ARKit names]}]``: every channel in exactly one group."""
    groups = [{"name": g, "channels": [n for n in ARKIT_NAMES if n.startswith(prefixes)]} for g, prefixes in GROUPS]
    assert sorted(n for g in groups for n in g["channels"]) == sorted(ARKIT_NAMES)
    return groups


class MessageError(ValueError):
    """A message the studio refuses: ``code`` (``bad_json``, ``too_large``, ``unknown_type``, ``bad_field``),
    the message's ``id`` when it had a usable one, and the ``field`` to blame."""

    def __init__(self, code: str, message: str, field: str | None = None, id: int | None = None) -> None:
        self.code, self.field, self.id = code, field, id
        super().__init__(message)

    def reply(self, op: str | None = None, request_id: int | None = None) -> dict[str, Any]:
        """The ``error`` message; ``request_id`` (the request's id) when the error was raised without one, so the
        page can always match the error to what it asked."""
        return error_message(self.code, str(self), field=self.field,
                             id=self.id if self.id is not None else request_id, op=op)


def error_message(code: str, message: str, field: str | None = None, id: int | None = None,
                  op: str | None = None) -> dict[str, Any]:
    """The ``error`` message the server sends (docs/studio.md, "Errors")."""
    out: dict[str, Any] = {"type": "error", "code": code, "message": message}
    for key, value in (("field", field), ("id", id), ("op", op)):
        if value is not None:
            out[key] = value
    return out


@dataclass(frozen=True)
class Request:
    """A validated message: its ``type``, its ``id`` (or None) and its fields, already checked and converted."""

    type: str
    id: int | None
    fields: dict[str, Any] = field(default_factory=dict)


# --- field checks: each takes (message, key) and returns the converted value or raises MessageError
def _number(value: Any, key: str, lo: float, hi: float) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise MessageError("bad_field", f"{key} must be a finite number, got {value!r}", key)
    if not lo <= value <= hi:
        raise MessageError("bad_field", f"{key} must be in [{lo:g}, {hi:g}], got {value!r}", key)
    return float(value)


def _values(value: Any, key: str) -> dict[str, float]:
    """``{ARKit name: weight in [0, 1]}``, at least one entry."""
    if not isinstance(value, dict) or not value:
        raise MessageError("bad_field", f'{key} must be an object of ARKit names to weights, e.g. {{"jawOpen": 0.4}}',
                           key)
    out = {}
    for name, weight in value.items():
        out[_name(name, f"{key}.{name}")] = _number(weight, f"{key}.{name}", 0.0, 1.0)
    return out


def _face(value: Any, key: str) -> list[float]:
    if not isinstance(value, list) or len(value) != N_CHANNELS:
        raise MessageError("bad_field", f"{key} must be a list of {N_CHANNELS} weights in ARKit order", key)
    return [_number(v, f"{key}[{i}]", 0.0, 1.0) for i, v in enumerate(value)]


def _point(value: Any, key: str) -> list[float]:
    if not isinstance(value, list) or len(value) != 2:
        raise MessageError("bad_field", f"{key} must be a latent point [u, v]", key)
    return [_number(v, f"{key}[{i}]", -1e6, 1e6) for i, v in enumerate(value)]


def _text(value: Any, key: str, limit: int) -> str:
    if not isinstance(value, str) or not value.strip() or len(value) > limit or "\n" in value:
        raise MessageError("bad_field", f"{key} must be a one-line text of 1..{limit} characters", key)
    return value.strip()


def _bookmark_ref(value: Any, key: str) -> int | str:
    if isinstance(value, int) and not isinstance(value, bool) and value > 0:
        return value
    return _text(value, key, BOOKMARK_NAME_MAX)


def _bool(value: Any, key: str) -> bool:
    if not isinstance(value, bool):
        raise MessageError("bad_field", f"{key} must be true or false", key)
    return value


def _name(value: Any, key: str) -> str:
    if not isinstance(value, str) or value not in INDEX:
        raise MessageError("bad_field", f"{key}: unknown blendshape {value!r} (expected an ARKit name such as "
                                        "'jawOpen')", key)
    return value


def _integer(value: Any, key: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise MessageError("bad_field", f"{key} must be an integer, got {value!r}", key)
    return value


Check = Callable[[Any, str], Any]

#: Per message type: (required fields, optional fields), each field with its check.
SPEC: dict[str, tuple[dict[str, Check], dict[str, Check]]] = {
    "ping": ({}, {"t": lambda v, k: _number(v, k, -1e300, 1e300)}),
    "set": ({"values": _values}, {"replace": _bool}),
    "face": ({"face": _face}, {}),
    "release": ({}, {}),
    "pin": ({"name": _name, "pinned": _bool}, {}),
    "mode": ({"mode": lambda v, k: _choice(v, k, MODES)}, {"alpha": lambda v, k: _number(v, k, 0.0, 1.0)}),
    "preset": ({"name": lambda v, k: _text(v, k, 64)}, {}),
    "load_take": ({"path": lambda v, k: _text(v, k, TAKE_PATH_MAX)},
                  {"row": _integer}),
    "refine": ({}, {"face": _face}),
    "reembed": ({}, {"point": _point}),
    "decode": ({"point": _point}, {}),
    "previews": ({}, {"point": _point}),
    "compare_start": ({"show": lambda v, k: _choice(v, k, ("original", "current"))}, {}),
    "bookmark.add": ({"name": lambda v, k: _text(v, k, BOOKMARK_NAME_MAX)}, {}),
    "bookmark.list": ({}, {}),
    "bookmark.rename": ({"bookmark": _bookmark_ref, "name": lambda v, k: _text(v, k, BOOKMARK_NAME_MAX)}, {}),
    "bookmark.delete": ({"bookmark": _bookmark_ref}, {}),
    # the take timeline (timeline.py)
    "take.open": ({"take": lambda v, k: _text(v, k, TAKE_PATH_MAX)}, {}),
    "take.frames": ({"start": _integer}, {"count": _integer}),
    "take.pin": ({"first": _integer, "pins": _values}, {"last": _integer}),
    "take.unpin": ({"fix": _integer}, {}),
    "take.export": ({}, {}),
    "take.record": ({"on": _bool}, {}),
}


def _choice(value: Any, key: str, choices: tuple[str, ...]) -> str:
    if value not in choices:
        raise MessageError("bad_field", f"{key} must be one of {', '.join(choices)}, got {value!r}", key)
    return str(value)


def parse(text: str | bytes) -> Request:
    """Validate one WebSocket message; MessageError says what is wrong and where."""
    try:
        message = parse_json(text, MAX_MESSAGE_BYTES, "message")
    except RequestError as err:
        raise MessageError(err.code, err.message) from None
    if not isinstance(message, dict):
        raise MessageError("bad_json", 'a message is a JSON object, e.g. {"type": "ping"}')
    raw_id = message.get("id")
    msg_id = raw_id if isinstance(raw_id, int) and not isinstance(raw_id, bool) else None
    if raw_id is not None and msg_id is None:
        raise MessageError("bad_field", f"id must be an integer, got {raw_id!r}", "id")
    kind = message.get("type")
    if kind not in SPEC:
        raise MessageError("unknown_type", f"unknown message type {kind!r} (known: {', '.join(sorted(SPEC))})",
                           "type", msg_id)
    required, optional = SPEC[kind]
    unknown = set(message) - set(required) - set(optional) - {"type", "id"}
    if unknown:
        raise MessageError("bad_field", f"{kind}: unexpected field(s) {', '.join(sorted(unknown))}",
                           sorted(unknown)[0], msg_id)
    fields = {}
    try:
        for key, check in required.items():
            if key not in message:
                raise MessageError("bad_field", f"{kind} needs {key!r}", key)
            fields[key] = check(message[key], key)
        for key, check in optional.items():
            if key in message:
                fields[key] = check(message[key], key)
    except MessageError as err:
        err.id = msg_id
        raise
    except (TypeError, ValueError, OverflowError) as err:  # a check meeting a value of the wrong kind
        raise MessageError("bad_field", f"{kind}: {err}", None, msg_id) from None
    return Request(kind, msg_id, fields)
