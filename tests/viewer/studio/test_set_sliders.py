"""A slider a person sets holds over a live replay: the studio sends it as a set channel (the wire's set mask), the
daemon's merge keeps it set, and the projection keeps it where the thumb is while the replay's face is denoised.
A real browser (Debian's chromium through Playwright), studio, daemon and replay driver."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest

from onmodel.schema import INDEX
from onmodel.subscriber import FrameSubscriber
from tests.viewer.browser_helpers import chromium
from tests.viewer.studio.helpers import Studio
from tests.viewer.studio.page_helpers import move_slider, open_page, wait

pytestmark = pytest.mark.slow
#: How far the corrected value may sit from the thumb of a set slider.
HOLD = 0.05


@pytest.fixture(scope="module")
def page(studio: Studio) -> Iterator[Any]:
    with chromium() as browser:  # skips, saying why, without chromium or Playwright
        p = open_page(browser, studio)
        yield p
        assert not p.errors, p.errors


def test_sliders_set_over_a_live_replay_hold_within_005_of_the_thumb(page: Any, studio: Studio) -> None:
    set_values = {"jawOpen": 0.62, "mouthSmileLeft": 0.86}
    with studio.replaying():
        wait(page, "window.studio.state.frame.mask.length === 52", timeout=60_000)  # the replay drives the face
        for name, value in set_values.items():
            move_slider(page, name, value)
        conditions = " && ".join(f"window.studio.state.frame.raw[{INDEX[n]}] > {v - 0.005}"
                                 for n, v in set_values.items())
        wait(page, conditions)  # the daemon has the sliders
        with FrameSubscriber(studio.endpoints["output"]) as sub:
            frames = [f for f in (sub.next(timeout_s=5) for _ in range(40)) if f is not None]
        shown = {n: float(page.evaluate(f"window.studio.state.frame.corrected[{INDEX[n]}]")) for n in set_values}
    assert len(frames) >= 30, "the replay did not keep the daemon sending"
    assert len({round(float(f.raw[INDEX["browInnerUp"]]), 4) for f in frames}) > 1, "the replay's face did not move"
    for name, value in set_values.items():
        got = [float(f.corrected[INDEX[name]]) for f in frames]
        assert max(abs(g - value) for g in got) <= HOLD, (name, min(got), max(got))
        assert abs(shown[name] - value) <= HOLD, (name, shown[name])
    assert {f.set_mask for f in frames} == {(1 << INDEX["jawOpen"]) | (1 << INDEX["mouthSmileLeft"])}
