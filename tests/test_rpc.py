"""The core request/reply layer: any bytes get one reply of the one shape, ids are echoed, handlers' bugs and
unencodable results become error replies, and the former request key still works."""

from __future__ import annotations

import json
from typing import Any

from hypothesis import given, settings
from hypothesis import strategies as st

from onmodel import rpc
from onmodel.errors import RequestError


def _dispatcher() -> rpc.Dispatcher:
    def fail(req: dict[str, Any]) -> dict[str, Any]:
        raise KeyError("a bug")

    def refuse(req: dict[str, Any]) -> dict[str, Any]:
        raise ValueError("x must be positive")

    return rpc.Dispatcher("test", {
        "echo": lambda r: {"got": rpc.fields(r)},
        "nan": lambda r: {"value": float("nan")},
        "object": lambda r: {"value": object()},
        "later": lambda r: None,
        "fail": fail, "refuse": refuse,
    }, refusals=(ValueError,), max_request_bytes=1000)


def _reply(d: rpc.Dispatcher, data: bytes) -> dict[str, Any]:
    raw = d.handle_bytes(data)
    assert raw is not None
    reply = json.loads(raw)
    assert reply["version"] == rpc.PROTOCOL_VERSION and isinstance(reply["ok"], bool)
    if not reply["ok"]:
        assert set(reply["error"]) == {"code", "message", "field"} and reply["error"]["message"]
    return reply


def _code(d: rpc.Dispatcher, data: bytes) -> str:
    return str(_reply(d, data)["error"]["code"])


def test_a_request_gets_its_result_and_its_id_back() -> None:
    reply = _reply(_dispatcher(), b'{"op": "echo", "id": 7, "x": [1, 2]}')
    assert reply == {"ok": True, "version": 1, "id": 7, "got": {"x": [1, 2]}}
    assert _reply(_dispatcher(), b'{"op": "nope", "id": "q"}')["id"] == "q"


def test_hostile_bytes_get_error_replies() -> None:
    d = _dispatcher()
    assert _code(d, b"\xff\xfe\x00") == "bad_json"  # not UTF-8
    assert _code(d, b"[" * 900) == "bad_json"  # nested past the parser's recursion limit
    assert _code(d, b"[1, 2]") == "bad_json"  # not an object
    assert _code(d, b'"op"') == "bad_json"
    assert _code(d, b" " * 1001) == "too_large"  # refused before parsing
    assert _code(d, b'{"op": 5}') == "unknown_op"
    assert _code(d, b"{}") == "unknown_op"
    assert _code(d, b'{"op": "echo", "version": 2}') == "bad_version"
    assert _code(d, b'{"op": "echo", "version": true}') == "bad_version"
    assert d.errors["bad_json"] == 4 and d.errors["too_large"] == 1


def test_deep_nesting_at_the_default_limit_is_refused_not_raised() -> None:
    d = rpc.Dispatcher("test", {})
    assert _code(d, b"[" * 50000) == "bad_json"


def test_handler_bugs_refusals_and_unencodable_results_become_error_replies() -> None:
    d = _dispatcher()
    assert _code(d, b'{"op": "fail"}') == "internal"
    refused = _reply(d, b'{"op": "refuse"}')["error"]
    assert refused["code"] == "bad_argument" and refused["message"] == "x must be positive"
    nan = _reply(d, b'{"op": "nan", "id": 3}')
    assert nan["error"]["code"] == "internal" and nan["id"] == 3
    assert _code(d, b'{"op": "object"}') == "internal"


def test_the_legacy_key_is_accepted_and_counted() -> None:
    d = _dispatcher()
    assert _reply(d, b'{"cmd": "echo", "y": 1}')["got"] == {"y": 1}
    assert d.legacy_requests == 1 and d.requests["echo"] == 1


def test_a_deferred_reply_keeps_the_request_id() -> None:
    d = _dispatcher()
    assert d.handle_bytes(b'{"op": "later", "id": "r1"}') is None
    done = json.loads(d.deferred_reply({"model": "abc"}))
    assert done == {"ok": True, "version": 1, "id": "r1", "model": "abc"}
    d.handle_bytes(b'{"op": "later"}')
    failed = json.loads(d.deferred_reply(RequestError("reload_failed", "no such bundle", "model")))
    assert failed["error"] == {"code": "reload_failed", "message": "no such bundle", "field": "model"}
    assert "id" not in failed


def test_check_reply_raises_the_error_it_carries() -> None:
    assert rpc.check_reply({"ok": True, "x": 1}) == {"ok": True, "x": 1}
    for reply, code in (({"ok": False, "error": {"code": "busy", "message": "m", "field": None}}, "busy"),
                        ({"ok": False, "error": "old style"}, "bad_reply"), ([1], "bad_reply")):
        try:
            rpc.check_reply(reply)
        except RequestError as err:
            assert err.code == code
        else:
            raise AssertionError(f"{reply!r} was taken for a success")


@settings(max_examples=300, deadline=None)
@given(data=st.binary(max_size=400) | st.recursive(
    st.none() | st.booleans() | st.floats(allow_nan=False) | st.text(max_size=8),
    lambda kids: st.lists(kids, max_size=3) | st.dictionaries(st.sampled_from(["op", "cmd", "id", "version", "x"]),
                                                               kids, max_size=4),
    max_leaves=12).map(lambda v: json.dumps(v).encode()))
def test_any_message_gets_exactly_one_well_formed_reply(data: bytes) -> None:
    raw = _dispatcher().handle_bytes(data)
    if raw is not None:  # only "later" defers
        reply = json.loads(raw)
        assert reply["version"] == 1 and (reply["ok"] or reply["error"]["code"] in rpc.COMMON_ERROR_CODES)
