"""One pins parser for `onmodel project --pin`, `onmodel daemon --pin` and `onmodel ctl pin`."""

from __future__ import annotations

import re

import pytest

from onmodel.cli import build_parser
from onmodel.daemon.cli import config_from_args, ctl_request
from onmodel.errors import ConfigError
from onmodel.pins import Pin, check_frames, parse_pins, parse_take_pins, pin_spec


def test_arkit_and_live_link_names_are_accepted() -> None:
    assert parse_pins(["jawOpen=0.3", "BrowInnerUp = 1", "mouthClose=0"]) == \
        {"jawOpen": 0.3, "browInnerUp": 1.0, "mouthClose": 0.0}
    assert parse_pins([]) == {}


@pytest.mark.parametrize("spec, message", [
    ("jawOpen", "expected NAME=VALUE"), ("jawopen=0.3", "not an ARKit blendshape name"),
    ("jawOpen=wide", "is not a number"), ("jawOpen=1.5", "in [0, 1]"), ("jawOpen=-0.1", "in [0, 1]"),
])
def test_bad_pins_name_the_flag_and_the_spec(spec: str, message: str) -> None:
    with pytest.raises(ConfigError, match=re.escape(message)) as err:
        parse_pins([spec], "--pin")
    assert str(err.value).startswith(f"--pin {spec!r}")


def test_a_channel_pinned_twice_is_refused_whatever_its_spelling() -> None:
    with pytest.raises(ConfigError, match="pinned twice"):
        parse_pins(["jawOpen=0.1", "JawOpen=0.2"])


def test_the_daemon_and_ctl_read_pins_as_project_does() -> None:
    parser = build_parser()
    config = config_from_args(parser.parse_args(["daemon", "--pin", "JawOpen=0.3", "--pin", "mouthClose=0.1"]))
    assert config.filter.pins == {"jawOpen": 0.3, "mouthClose": 0.1}
    request = ctl_request(parser.parse_args(["ctl", "pin", "BrowInnerUp=0.5"]))
    assert request == {"op": "set_pins", "pins": {"browInnerUp": 0.5}}
    project = parser.parse_args(["project", "in.csv", "-o", "out.csv", "--pin", "JawOpen=0.3"])
    assert parse_pins(project.pin) == {"jawOpen": 0.3}


def test_take_pins_hold_over_frames_and_write_back_as_read() -> None:
    pins = parse_take_pins(["jawOpen=0.3", "JawOpen=0.5@120-180", "mouthClose=0.25@7"])
    assert pins == [Pin("jawOpen", 0.3), Pin("jawOpen", 0.5, (120, 180)), Pin("mouthClose", 0.25, (7, 7))]
    assert [pin_spec(p) for p in pins] == ["jawOpen=0.3", "jawOpen=0.5@120-180", "mouthClose=0.25@7"]
    assert parse_take_pins([pin_spec(p) for p in pins]) == pins


@pytest.mark.parametrize("spec, message", [
    ("jawOpen=0.3@", "is not a frame or a range"), ("jawOpen=0.3@a-b", "is not a frame or a range"),
    ("jawOpen=0.3@-4", "is not a frame or a range"), ("jawOpen=0.3@9-3", "ends (3) before it starts (9)"),
])
def test_bad_frame_ranges_say_what_is_wrong(spec: str, message: str) -> None:
    with pytest.raises(ConfigError, match=re.escape(message)):
        parse_take_pins([spec])


def test_frame_ranges_are_for_takes_only_and_checked_against_the_take() -> None:
    with pytest.raises(ConfigError, match="belong to a take's pins"):
        parse_pins(["jawOpen=0.3@4"])
    with pytest.raises(ConfigError, match="pinned twice"):
        parse_take_pins(["jawOpen=0.3", "jawOpen=0.4"])
    assert len(parse_take_pins(["jawOpen=0.3@0-4", "jawOpen=0.4@2-9"])) == 2  # overlapping ranges: the later holds
    check_frames(parse_take_pins(["jawOpen=0.3@0-9"]), 10)
    with pytest.raises(ConfigError, match=re.escape("frame 10 is past the end of the take (10 frames, 0..9)")):
        check_frames(parse_take_pins(["jawOpen=0.3@5-10"]), 10)
