"""One request/reply layer for onmodel's JSON services over REQ/REP: the daemon's control channel and the
refinement service (docs/protocol.md, "Requests and replies").

A request is one JSON object ``{"op": NAME, ...fields}``, optionally with ``"id"`` (a string or an integer, echoed)
and ``"version"`` (the protocol version; refused when not :data:`PROTOCOL_VERSION`). The old key ``"cmd"`` is still
accepted for ``"op"`` for one release. A reply is ``{"ok": true, "version": 1, ...result}`` or
``{"ok": false, "version": 1, "error": {"code", "message", "field"}}``.

:class:`Dispatcher` maps bytes to bytes through a table of handlers and never raises: whatever arrives (not UTF-8,
not JSON, nested past the parser's recursion limit, not an object, far too large) gets an error reply, and a handler's
bug is logged and answered with ``internal``. Encoding a reply cannot fail either: a result JSON cannot carry (a NaN,
an object it does not know) becomes an ``internal`` error reply.
"""

from __future__ import annotations

import json
import logging
from collections import Counter
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from onmodel.errors import RequestError

log = logging.getLogger(__name__)

PROTOCOL_VERSION = 1
#: The request's operation name.
REQUEST_KEY = "op"
#: The control channel's former key for the operation, accepted for one release.
LEGACY_REQUEST_KEY = "cmd"
#: Requests larger than this are answered with ``too_large`` without being parsed.
MAX_REQUEST_BYTES = 1 << 20

#: Error codes every service may answer; services add their own (docs/protocol.md lists them all).
COMMON_ERROR_CODES = ("bad_json", "too_large", "bad_version", "unknown_op", "bad_argument", "internal")

Reply = dict[str, Any]
#: A handler takes the decoded request and returns its result fields, or None when the reply comes later.
Handler = Callable[[dict[str, Any]], Reply | None]


def request(op: str, **fields: Any) -> dict[str, Any]:
    """The request message for ``op`` (``fields`` may add ``id`` and ``version``)."""
    return {REQUEST_KEY: op, **fields}


def error_reply(err: RequestError, request_id: str | int | None = None) -> Reply:
    reply: Reply = {"ok": False, "version": PROTOCOL_VERSION,
                    "error": {"code": err.code, "message": err.message, "field": err.field}}
    if request_id is not None:
        reply["id"] = request_id
    return reply


def ok_reply(result: Mapping[str, Any], request_id: str | int | None = None) -> Reply:
    reply: Reply = {**result, "ok": True, "version": PROTOCOL_VERSION}
    if request_id is not None:
        reply["id"] = request_id
    return reply


def _plain(value: Any) -> Any:
    """What json cannot encode by itself but we send anyway: numpy values, paths."""
    if isinstance(value, np.ndarray | np.generic):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"{type(value).__name__} is not JSON")


def encode_reply(reply: Reply) -> bytes:
    """``reply`` as compact JSON; never raises: what JSON cannot carry becomes an ``internal`` error reply."""
    try:
        return json.dumps(reply, allow_nan=False, separators=(",", ":"), default=_plain).encode()
    except (TypeError, ValueError, RecursionError) as err:
        log.error("reply could not be encoded: %s", err)
        rid = reply.get("id") if isinstance(reply.get("id"), str | int) else None
        return json.dumps(error_reply(RequestError("internal", f"reply could not be encoded: {err}"), rid)).encode()


def parse_json(data: bytes | str, max_bytes: int, what: str = "request") -> Any:
    """``data`` parsed as JSON, bounded: RequestError ``too_large`` past ``max_bytes`` (unparsed), ``bad_json`` for
    whatever the parser refuses, however it refuses (not UTF-8, nested past its recursion limit, an integer of more
    digits than Python converts). ``what`` names the message in the error."""
    size = len(data) if isinstance(data, bytes) else len(data.encode(errors="surrogatepass"))
    if size > max_bytes:
        raise RequestError("too_large", f"{what} is {size} bytes, the limit is {max_bytes}")
    try:
        return json.loads(data)
    except (UnicodeDecodeError, ValueError, RecursionError) as err:  # RecursionError: "[[[[..." past the limit
        raise RequestError("bad_json", f"{what} is not JSON: {err}") from None


def decode_request(data: bytes, max_bytes: int = MAX_REQUEST_BYTES) -> dict[str, Any]:
    """One request message as a dict with a string :data:`REQUEST_KEY`; RequestError otherwise."""
    req = parse_json(data, max_bytes)
    if not isinstance(req, dict):
        raise RequestError("bad_json", f'a request is a JSON object with an "{REQUEST_KEY}", '
                                       f'e.g. {{"{REQUEST_KEY}": "ping"}}')
    return req


def _request_id(req: dict[str, Any]) -> str | int | None:
    rid = req.get("id")
    return rid if isinstance(rid, str | int) and not isinstance(rid, bool) else None


class Dispatcher:
    """A table of named handlers behind the protocol; ``handle_bytes`` turns any message into a reply.

    ``refusals`` are the exception types a handler raises for bad input beside RequestError (e.g. ValueError from a
    setter that checks its arguments): they are answered ``bad_argument``; anything else is a bug, logged and
    answered ``internal``. ``unknown(op)`` may name the error for an op not in the table (None: the default).
    """

    def __init__(self, service: str, handlers: Mapping[str, Handler], *,
                 refusals: tuple[type[Exception], ...] = (),
                 unknown: Callable[[str], RequestError | None] | None = None,
                 max_request_bytes: int = MAX_REQUEST_BYTES) -> None:
        self.service = service
        self.handlers = dict(handlers)
        self.refusals = refusals
        self.unknown = unknown
        self.max_request_bytes = max_request_bytes
        self.requests: Counter[str] = Counter()
        self.errors: Counter[str] = Counter()
        self.legacy_requests = 0
        #: The id of the request whose handler deferred its reply (returned None), for :meth:`deferred_reply`.
        self.pending_id: str | int | None = None

    @property
    def operations(self) -> tuple[str, ...]:
        return tuple(self.handlers)

    def handle_bytes(self, data: bytes) -> bytes | None:
        """The encoded reply to one raw message (None: the handler replies later, see :meth:`deferred_reply`)."""
        try:
            req = decode_request(data, self.max_request_bytes)
        except RequestError as err:
            return encode_reply(self.refused(err))
        reply = self.handle(req)
        return None if reply is None else encode_reply(reply)

    def handle(self, req: Any) -> Reply | None:
        """One decoded request to its reply (None: deferred); never raises."""
        if not isinstance(req, dict):
            return self.refused(RequestError("bad_json", f'a request is a JSON object with an "{REQUEST_KEY}"'))
        rid = _request_id(req)
        try:
            op = self._op(req)
            handler = self.handlers.get(op)
            if handler is None:
                raise (self.unknown(op) if self.unknown else None) or RequestError(
                    "unknown_op", f"unknown op {op!r} (known: {', '.join(sorted(self.handlers))})", REQUEST_KEY)
            self.requests[op] += 1
            result = handler(req)
        except RequestError as err:
            return self.refused(err, rid)
        except self.refusals as err:
            return self.refused(RequestError("bad_argument", str(err)), rid)
        except Exception as err:  # noqa: BLE001 - the service outlives any request
            log.exception("%s: request %r failed", self.service, req.get(REQUEST_KEY))
            return self.refused(RequestError("internal", f"{type(err).__name__}: {err}"), rid)
        if result is None:
            self.pending_id = rid
            return None
        return ok_reply(result, rid)

    def deferred_reply(self, result: Reply | RequestError) -> bytes:
        """The encoded reply a handler deferred, once its ``result`` (or refusal) is known."""
        rid, self.pending_id = self.pending_id, None
        if isinstance(result, RequestError):
            return encode_reply(self.refused(result, rid))
        return encode_reply(ok_reply(result, rid))

    def refused(self, err: RequestError, request_id: str | int | None = None) -> Reply:
        """The error reply for ``err``, counted by code and logged."""
        self.errors[err.code] += 1
        log.info("%s: refused request: %s: %s", self.service, err.code, err.message)
        return error_reply(err, request_id)

    def _op(self, req: dict[str, Any]) -> str:
        version = req.get("version", PROTOCOL_VERSION)
        if version != PROTOCOL_VERSION or isinstance(version, bool):
            raise RequestError("bad_version", f"protocol version {version!r} is not {PROTOCOL_VERSION}", "version")
        op = req.get(REQUEST_KEY)
        if op is None and LEGACY_REQUEST_KEY in req:
            op = req[LEGACY_REQUEST_KEY]
            if not self.legacy_requests:
                log.warning('%s: a request used "%s" (deprecated; send "%s")', self.service, LEGACY_REQUEST_KEY,
                            REQUEST_KEY)
            self.legacy_requests += 1
        if not isinstance(op, str):
            raise RequestError("unknown_op", f'a request needs a string "{REQUEST_KEY}", e.g. {{"{REQUEST_KEY}": '
                                           f'"ping"}}', REQUEST_KEY)
        return op


def fields(req: Mapping[str, Any]) -> dict[str, Any]:
    """A request's own fields, without the envelope (op, its legacy key, id, version)."""
    return {k: v for k, v in req.items() if k not in (REQUEST_KEY, LEGACY_REQUEST_KEY, "id", "version")}


def check_reply(reply: Any, error: type[RequestError] = RequestError) -> Reply:
    """A decoded reply, or ``error`` (a RequestError kind) raised from its error object."""
    if not isinstance(reply, dict):
        raise error("bad_reply", f"a reply is a JSON object, not {type(reply).__name__}")
    if reply.get("ok") is True:
        return reply
    err = reply.get("error")
    if isinstance(err, dict):
        raise error(str(err.get("code", "unknown")), str(err.get("message", "no message")),
                    err.get("field") if isinstance(err.get("field"), str) else None)
    raise error("bad_reply", f"the service refused the request: {err!r}")
