"""The studio's WebSocket messages: what parses, and what is refused with which code and field."""

from __future__ import annotations

import json

import pytest

from onmodel.schema import ARKIT_NAMES
from onmodel.viewer.studio.protocol import MAX_MESSAGE_BYTES, SPEC, MessageError, parse, slider_groups


def test_slider_groups_hold_every_channel_once_in_the_page_order() -> None:
    groups = slider_groups()
    assert [g["name"] for g in groups] == ["brows", "eyes", "gaze", "cheeks and nose", "jaw", "mouth", "tongue"]
    names = [n for g in groups for n in g["channels"]]
    assert sorted(names) == sorted(ARKIT_NAMES) and len(names) == 52
    assert all(n.startswith("eyeLook") for n in groups[2]["channels"])


def test_valid_messages_parse_to_checked_fields() -> None:
    r = parse(json.dumps({"type": "set", "id": 4, "values": {"jawOpen": 0.4, "mouthSmileLeft": 1}}))
    assert (r.type, r.id, r.fields) == ("set", 4, {"values": {"jawOpen": 0.4, "mouthSmileLeft": 1.0}})
    assert parse('{"type": "mode", "mode": "blend", "alpha": 0.25}').fields == {"mode": "blend", "alpha": 0.25}
    assert parse('{"type": "decode", "point": [1, -2.5]}').fields == {"point": [1.0, -2.5]}
    assert parse('{"type": "bookmark.rename", "bookmark": 3, "name": " soft smile "}').fields == \
        {"bookmark": 3, "name": "soft smile"}
    assert parse(json.dumps({"type": "face", "face": [0.5] * 52})).fields["face"] == [0.5] * 52
    assert parse('{"type": "load_take", "path": "/x.csv", "row": -1}').fields == {"path": "/x.csv", "row": -1}


@pytest.mark.parametrize(("message", "code", "field"), [
    ("not json", "bad_json", None),
    ("[1, 2]", "bad_json", None),
    ('{"id": 1}', "unknown_type", "type"),
    ('{"type": "explode"}', "unknown_type", "type"),
    ('{"type": "ping", "id": "x"}', "bad_field", "id"),
    ('{"type": "set"}', "bad_field", "values"),
    ('{"type": "set", "values": {}}', "bad_field", "values"),
    ('{"type": "set", "values": {"jawOpen": 2}}', "bad_field", "values.jawOpen"),
    ('{"type": "set", "values": {"jawOpen": "0.4"}}', "bad_field", "values.jawOpen"),
    ('{"type": "set", "values": {"jawopen": 0.4}}', "bad_field", "values.jawopen"),
    ('{"type": "set", "values": {"jawOpen": true}}', "bad_field", "values.jawOpen"),
    ('{"type": "set", "values": {"jawOpen": 0.4}, "extra": 1}', "bad_field", "extra"),
    ('{"type": "face", "face": [0.5, 0.5]}', "bad_field", "face"),
    ('{"type": "mode", "mode": "pinned"}', "bad_field", "mode"),
    ('{"type": "mode", "mode": "blend", "alpha": NaN}', "bad_field", "alpha"),
    ('{"type": "decode", "point": [1]}', "bad_field", "point"),
    ('{"type": "decode", "point": [1, Infinity]}', "bad_field", "point[1]"),
    ('{"type": "pin", "name": "jawOpen", "pinned": 1}', "bad_field", "pinned"),
    ('{"type": "bookmark.add", "name": "two\\nlines"}', "bad_field", "name"),
    ('{"type": "bookmark.add", "name": "   "}', "bad_field", "name"),
    ('{"type": "load_take", "path": "/x.csv", "row": 1.5}', "bad_field", "row"),
])
def test_bad_messages_are_refused_with_a_code_and_the_field(message: str, code: str, field: str | None) -> None:
    with pytest.raises(MessageError) as err:
        parse(message)
    assert (err.value.code, err.value.field) == (code, field)
    reply = err.value.reply("set")
    assert reply["type"] == "error" and reply["code"] == code and reply["message"]


def test_the_id_of_a_refused_message_comes_back_and_oversized_messages_are_not_parsed() -> None:
    with pytest.raises(MessageError) as err:
        parse('{"type": "set", "id": 9, "values": {"jawOpen": -1}}')
    assert err.value.reply()["id"] == 9
    with pytest.raises(MessageError) as err:
        parse("{" + " " * MAX_MESSAGE_BYTES + "}")
    assert err.value.code == "too_large"


def test_every_message_type_is_documented() -> None:
    from pathlib import Path

    doc = (Path(__file__).parents[3] / "docs" / "studio.md").read_text()
    assert all(f"| `{kind}` |" in doc for kind in SPEC), [k for k in SPEC if f"| `{k}` |" not in doc]


@pytest.mark.parametrize("message", [
    '{"type": "ping", "id": ' + "9" * 5000 + "}",  # past the digits Python converts to an int: ValueError
    "[" * 50_000,  # past the parser's recursion limit: RecursionError
])
def test_messages_the_json_parser_chokes_on_are_bad_json(message: str) -> None:
    with pytest.raises(MessageError) as err:
        parse(message)
    assert err.value.code == "bad_json" and "not JSON" in str(err.value)
