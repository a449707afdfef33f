"""The checks gamepad and MIDI mappings share, and the deadline of a blocking read."""

from __future__ import annotations

import time

from onmodel.drivers.common import Deadline, channel_problem, command_problem


def test_channel_problem_accepts_arkit_names_and_suggests_close_ones() -> None:
    assert channel_problem("jawOpen") is None
    assert channel_problem("jawOpn") == "unknown ARKit channel 'jawOpn' (did you mean jawOpen?)"
    assert channel_problem("xyzzy") == "unknown ARKit channel 'xyzzy' (expected an ARKit name such as 'jawOpen')"
    assert channel_problem(3) == "unknown ARKit channel 3 (expected an ARKit name such as 'jawOpen')"


def test_command_problem_follows_the_grammar() -> None:
    for good in ("mode:toggle", "preset:next", "preset:my-look", "smoothing:toggle"):
        assert command_problem(good) is None
    for bad in ("", "mode toggle", ":toggle", "mode:", 7):
        assert command_problem(bad) == f'expected a command such as "mode:toggle", got {bad!r}'


def test_a_deadline_of_none_never_ends() -> None:
    forever = Deadline(None)
    assert forever.left() is None
    assert forever.cap(5.0) == 5.0
    assert not forever.passed()
    assert not forever.before(time.monotonic() + 1e9)


def test_a_deadline_caps_waits_and_passes() -> None:
    soon = Deadline(0.05)
    left = soon.left()
    assert left is not None and 0.0 < left <= 0.05
    assert soon.cap(10.0) <= 0.05
    assert soon.cap(0.001) == 0.001
    assert soon.before(time.monotonic() + 1.0)
    assert not soon.passed()
    time.sleep(0.06)
    assert soon.passed()
    assert soon.left() == 0.0
    assert soon.cap(10.0) == 0.0
