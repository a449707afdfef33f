"""The take timeline in a real browser (Debian's chromium through Playwright) against a real studio, daemon and
refinement service: a take opened by name, scrubbed, a worst frame jumped to, a range pinned, the cleaned take
downloaded and equal to what the real `onmodel project` writes with the same pins; errors shown in words."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from onmodel.paths import bundled_takes
from onmodel.schema import INDEX
from onmodel.takes import read_take
from tests.viewer.studio.helpers import Studio
from tests.viewer.studio.page_helpers import differs, move_slider, pixels_once, wait
from tests.viewer.studio.test_timeline import onmodel_cli

pytestmark = pytest.mark.slow
TAKE = bundled_takes()[0]


def shown_frame(page: Any, frame: int) -> None:
    wait(page, f"window.studio.timeline.shown && window.studio.timeline.shown.frame === {frame}", timeout=60_000)


def test_load_scrub_pin_and_export_equal_onmodel_project(page: Any, tmp_path: Path) -> None:
    page.fill("#tl-take", TAKE.stem)
    page.click("#tl-open-form button[type=submit]")
    shown_frame(page, 0)
    take = read_take(TAKE)
    assert page.evaluate("window.studio.timeline.take.frames") == take.n_frames
    assert TAKE.stem in page.inner_text("#tl-info") and "fps" in page.inner_text("#tl-info")
    wait(page, "window.studio.timeline.faces", timeout=60_000)

    # scrubbing shows that frame's raw face, as the take has it, and the faces follow
    before = pixels_once(page, "#tl-face-raw", lambda p: p.std() > 10)  # faces are drawn in a worker: on screen later
    page.eval_on_selector("#tl-scrub", "el => { el.value = '1630'; el.dispatchEvent(new Event('input')); }")
    shown_frame(page, 1630)
    raw = page.evaluate("window.studio.timeline.shown.raw")
    np.testing.assert_allclose(raw, take.weights[1630], atol=1e-4)
    assert page.input_value("#tl-frame") == "1630"
    wait(page, "() => { const c = document.querySelector('#tl-caption-raw').textContent; return c.includes('1630') "
               "|| c.includes('band'); }")
    after = pixels_once(page, "#tl-face-raw", differs(before, 0.002))
    assert (np.abs(after - before).sum(axis=2) > 30).mean() > 0.002  # the raw face moved with the scrub

    # the worst frames are buttons that jump there
    worst = page.evaluate("window.studio.timeline.take.worst[0].frame")
    page.click(f"#tl-worst button[data-frame='{worst}']")
    shown_frame(page, worst)

    # pin jawOpen over a range starting at this frame
    page.select_option("#tl-pin-name", "jawOpen")
    page.fill("#tl-pin-value", "0.3")
    page.fill("#tl-last", str(worst + 20))
    page.click("#tl-pin")
    wait(page, "window.studio.timeline.take.fixes.length === 1", timeout=60_000)
    shown_frame(page, worst)
    wait(page, f"window.studio.timeline.shown.corrected[{INDEX['jawOpen']}] === 0.3", timeout=60_000)
    assert f"frames {worst}–{worst + 20}" in page.inner_text("#tl-fixes")
    command = page.inner_text("#tl-command")
    assert f"--pin jawOpen=0.3@{worst}-{worst + 20}" in command

    with page.expect_download(timeout=60_000) as download:
        page.click("#tl-export")
    exported = tmp_path / "from-the-page.csv"
    download.value.save_as(exported)
    assert download.value.suggested_filename == f"{TAKE.stem}.clean.csv"
    wait(page, "document.querySelector('#tl-message').textContent.startsWith('exported')")

    run = onmodel_cli(command, tmp_path)  # the command the page shows, run for real
    assert run.returncode == 0, run.stderr
    cli = tmp_path / f"{TAKE.stem}.clean.csv"
    assert exported.read_text() == cli.read_text()
    got, expected = read_take(exported), read_take(cli)
    assert np.array_equal(got.weights, expected.weights) and got.timecodes == expected.timecodes
    assert np.all(got.weights[worst:worst + 21, INDEX["jawOpen"]] == np.float32(0.3))


def test_a_bad_take_and_a_bad_frame_are_said_in_words(page: Any, tmp_path: Path) -> None:
    missing = tmp_path / "no-such-take.csv"
    page.fill("#tl-take", str(missing))
    page.click("#tl-open-form button[type=submit]")
    wait(page, "document.querySelector('#tl-message').className === 'error'")
    assert page.inner_text("#tl-message") == f"{missing}: no such file"

    page.fill("#tl-take", TAKE.stem)
    page.click("#tl-open-form button[type=submit]")
    shown_frame(page, 0)
    n = read_take(TAKE).n_frames
    past_the_end = f"{TAKE.stem}: frame 999999 is out of range (the take has {n} frames, 0..{n - 1})"
    page.fill("#tl-frame", "999999")
    page.press("#tl-frame", "Enter")
    wait(page, "document.querySelector('#tl-message').className === 'error'")
    assert page.inner_text("#tl-message") == past_the_end
    assert page.input_value("#tl-frame") == "0"  # the frame shown stays, and says so

    page.click("#tl-next")
    shown_frame(page, 1)
    page.fill("#tl-pin-value", "0.5")
    page.fill("#tl-first", "999999")
    page.click("#tl-pin")
    wait(page, "document.querySelector('#tl-message').className === 'error' && "
               "document.querySelector('#tl-message').textContent.includes('999999')")
    assert page.inner_text("#tl-message") == past_the_end
    assert page.evaluate("window.studio.timeline.take.fixes.length") == 0


def test_the_record_button_records_the_live_stream_and_opens_the_take(page: Any, studio: Studio) -> None:
    page.click("#tl-record")
    wait(page, "document.querySelector('#tl-message').textContent.startsWith('recording')")
    assert page.inner_text("#tl-record") == "■ stop recording"
    for k in range(1, 6):  # the sliders drive the daemon: its corrected stream is what is recorded
        move_slider(page, "jawOpen", 0.15 * k)
        wait(page, f"window.studio.state.frame && Math.abs(window.studio.state.frame.raw[{INDEX['jawOpen']}] - "
                   f"{0.15 * k}) < 1e-3")
    page.click("#tl-record")
    wait(page, "document.querySelector('#tl-message').textContent.startsWith('recorded')", timeout=60_000)
    shown_frame(page, 0)
    path = Path(page.evaluate("window.studio.timeline.take.path"))
    assert path.parent == studio.folder / "onmodel" / "takes" and page.inner_text("#tl-record") == "● record"
    take = read_take(path)
    assert take.n_frames == page.evaluate("window.studio.timeline.take.frames") >= 5
    assert take.timecodes is not None and take.timecodes == sorted(take.timecodes)
    assert take.weights[:, INDEX["jawOpen"]].max() == pytest.approx(0.75, abs=0.05)  # what the sliders did
