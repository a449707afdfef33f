"""The TOML mapping: the default layout, dead zones and curves, command edges, and errors that name file and key."""

from __future__ import annotations

from pathlib import Path

import pytest

from onmodel.drivers.gamepad.mapping import AxisBinding, load_mapping, mapping_from_dict
from onmodel.drivers.gamepad.reports import GamepadState
from onmodel.errors import ConfigError


def pad(**kw: object) -> GamepadState:
    buttons = kw.pop("buttons", {})
    return GamepadState(buttons=dict.fromkeys(buttons, True), **kw)  # type: ignore[arg-type]


@pytest.fixture(scope="module")
def default():
    return load_mapping()


def test_default_layout_drives_jaw_mouth_blinks_and_brows(default) -> None:
    assert {"jawOpen", "jawLeft", "jawRight", "mouthSmileLeft", "mouthSmileRight", "mouthFrownLeft",
            "mouthFrownRight", "mouthLeft", "mouthRight", "eyeBlinkLeft", "eyeBlinkRight",
            "browDownLeft", "browDownRight", "browInnerUp"} <= set(default.channels)
    rest = default.apply(pad())
    assert set(rest) == set(default.channels) and not any(rest.values())

    down = default.apply(pad(left_y=-1.0))
    assert down["jawOpen"] == 1.0 and sum(down.values()) == 1.0
    assert default.apply(pad(left_x=-1.0))["jawLeft"] == 1.0
    assert default.apply(pad(left_x=1.0))["jawRight"] == 1.0
    smile = default.apply(pad(right_y=1.0))
    assert smile["mouthSmileLeft"] == smile["mouthSmileRight"] == 1.0 and smile["mouthFrownLeft"] == 0.0
    frown = default.apply(pad(right_y=-1.0))
    assert frown["mouthFrownLeft"] == frown["mouthFrownRight"] == 1.0
    blink = default.apply(pad(left_trigger=1.0))
    assert blink["eyeBlinkLeft"] == 1.0 and blink["eyeBlinkRight"] == 0.0
    brows = default.apply(pad(buttons=["lb"]))
    assert brows["browDownLeft"] == brows["browDownRight"] == 1.0
    raised = default.apply(pad(buttons=["rb"]))
    assert raised["browInnerUp"] == 1.0 and raised["browOuterUpLeft"] == pytest.approx(0.8)


def test_default_commands_on_press_edges(default) -> None:
    idle, a_down, y_down = pad(), pad(buttons=["a"]), pad(buttons=["y"])
    assert default.commands(None, idle) == ()
    assert default.commands(idle, a_down) == ("mode:toggle",)
    assert default.commands(a_down, a_down) == ()  # held: no repeat
    assert default.commands(a_down, idle) == ()
    assert default.commands(idle, y_down) == ("preset:next",)
    assert default.commands(idle, pad(buttons=["x"])) == ("preset:prev",)
    assert default.commands(idle, pad(buttons=["b"])) == ("smoothing:toggle",)


def test_dead_zone_and_rescaling(default) -> None:
    assert default.apply(pad(left_y=-0.1))["jawOpen"] == 0.0  # inside the 12 % dead zone
    half = default.apply(pad(right_trigger=0.5))["eyeBlinkRight"]
    assert half == pytest.approx((0.5 - 0.04) / (1 - 0.04))  # linear beyond a 4 % dead zone


@pytest.mark.parametrize("curve, gamma, expected", [
    ("linear", 2.0, 0.5), ("quadratic", 2.0, 0.25), ("expo", 3.0, 0.125), ("expo", 0.5, 0.5 ** 0.5)])
def test_response_curves(curve: str, gamma: float, expected: float) -> None:
    binding = AxisBinding("left_trigger", (("jawOpen", 1.0),), dead_zone=0.2, curve=curve, gamma=gamma)
    assert binding.respond(0.6) == pytest.approx(expected)  # (0.6 - 0.2) / 0.8 = 0.5 before the curve
    assert binding.respond(0.2) == 0.0 and binding.respond(1.0) == pytest.approx(1.0)


def test_largest_source_wins_and_gains_scale() -> None:
    m = mapping_from_dict({
        "response": {"dead_zone": 0.0, "curve": "linear"},
        "axes": {"left_trigger": {"channels": {"jawOpen": 0.5}}, "right_trigger": {"channels": ["jawOpen"]}},
        "buttons": {"cross": {"channels": {"jawOpen": 0.3}}, "dpad_up": {"command": "preset:next"}},
    })
    assert m.apply(pad(left_trigger=1.0))["jawOpen"] == 0.5
    assert m.apply(pad(left_trigger=1.0, right_trigger=0.4))["jawOpen"] == 0.5
    assert m.apply(pad(left_trigger=0.2, right_trigger=0.4))["jawOpen"] == pytest.approx(0.4)
    assert m.apply(pad(buttons=["a"]))["jawOpen"] == pytest.approx(0.3)  # "cross" is an alias of "a"
    assert m.commands(pad(), GamepadState(dpad=(0, 1))) == ("preset:next",)


def test_generic_button_numbers_are_accepted() -> None:
    m = mapping_from_dict({"buttons": {"button3": {"command": "mode:toggle"}}})
    assert m.commands(pad(), pad(buttons=["button3"])) == ("mode:toggle",)


def test_load_from_file(tmp_path: Path) -> None:
    f = tmp_path / "pad.toml"
    f.write_text('[axes]\n"left_stick.up" = { channels = ["browInnerUp"], dead_zone = 0.0 }\n')
    m = load_mapping(f)
    assert m.channels == ("browInnerUp",) and m.origin == str(f)
    assert m.apply(pad(left_y=0.5))["browInnerUp"] == pytest.approx(0.5)


@pytest.mark.parametrize("toml, key, words", [
    ('[axes]\n"left_stik.down" = { channels = ["jawOpen"] }\n', 'axes."left_stik.down"', "left_stick.down"),
    ('[axes]\nleft_trigger = { channels = ["jawOpn"] }\n', "axes.left_trigger.channels", "jawOpen"),
    ('[axes]\nleft_trigger = { channels = ["jawOpen"], deadzone = 0.1 }\n', "axes.left_trigger.deadzone",
     "dead_zone"),
    ('[axes]\nleft_trigger = { channels = ["jawOpen"], dead_zone = 1.5 }\n', "axes.left_trigger.dead_zone",
     "[0, 1)"),
    ('[axes]\nleft_trigger = { channels = ["jawOpen"], curve = "cubic" }\n', "axes.left_trigger.curve", "expo"),
    ('[response]\ngamma = 0\n[axes]\nleft_trigger = { channels = ["jawOpen"] }\n', "response.gamma", "(0, 10]"),
    ('[axes]\nleft_trigger = { channels = { jawOpen = 2.0 } }\n', "axes.left_trigger.channels.jawOpen", "gain"),
    ('[axes]\nleft_trigger = { dead_zone = 0.1 }\n', "axes.left_trigger", "channels"),
    ('[buttons]\nturbo = { command = "mode:toggle" }\n', "buttons.turbo", "unknown button"),
    ('[buttons]\na = { }\n', "buttons.a", "'channels' or 'command'"),
    ('[buttons]\na = { command = "toggle projection" }\n', "buttons.a.command", "mode:toggle"),
    ('[axis]\n', "axis", "did you mean 'axes'"),
    ('[axes]\n', "axes", "drives no channel"),
])
def test_bad_mappings_name_file_and_key(tmp_path: Path, toml: str, key: str, words: str) -> None:
    f = tmp_path / "bad.toml"
    f.write_text(toml)
    with pytest.raises(ConfigError) as info:
        load_mapping(f)
    message = str(info.value)
    assert message.startswith(f"{f}: {key}:"), message
    assert words in message, message


def test_toml_syntax_error_and_missing_file(tmp_path: Path) -> None:
    f = tmp_path / "broken.toml"
    f.write_text("[axes\n")
    with pytest.raises(ConfigError, match=r"broken\.toml: not valid TOML"):
        load_mapping(f)
    with pytest.raises(ConfigError, match=r"absent\.toml: no such gamepad mapping"):
        load_mapping(tmp_path / "absent.toml")


@pytest.mark.parametrize(("content", "message"), [
    (b"[axes]\nleft_x = '\xe9'\n", "not UTF-8 text"),
    (b"x = " + b"[" * 5000 + b"]" * 5000, "nested too deeply to be a gamepad mapping"),
])
def test_non_utf8_and_deeply_nested_mappings_are_config_errors(tmp_path: Path, content: bytes, message: str) -> None:
    """Each used to be a traceback: UnicodeDecodeError, RecursionError."""
    path = tmp_path / "bad.toml"
    path.write_bytes(content)
    with pytest.raises(ConfigError, match=message):
        load_mapping(path)
