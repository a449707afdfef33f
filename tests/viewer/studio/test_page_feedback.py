"""The studio page says what went wrong, fits the screen and keeps its token, in a real browser (Debian's chromium,
headless, through Playwright) against a real daemon, refinement service and studio server: errors in words next to
their cause, each page's own acknowledgements, nothing clipped at 1280x800, typed values and the mirror lock, undo of
pins and mode, the token in no cookie and no request to another port, and the train-and-reload command the page shows
working from another directory."""

from __future__ import annotations

import os
import shlex
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from onmodel.paths import bundled_takes
from onmodel.schema import INDEX
from tests.viewer.studio.helpers import Studio
from tests.viewer.studio.page_helpers import move_slider, open_page, other_local_server, wait

pytestmark = pytest.mark.slow
#: The page fixture's window: the smaller of the two screens the page is laid out for.
VIEWPORT = (1280, 800)


def message(page: Any, selector: str) -> tuple[str, str]:
    """(text, class) of a message line."""
    return page.eval_on_selector(selector, "el => [el.textContent, el.className]")


def bookmark_names(page: Any) -> list[str]:
    return page.eval_on_selector_all("#bookmarks .bname", "els => els.map(e => e.textContent)")


def test_every_error_reply_is_said_in_words_next_to_its_cause(page: Any) -> None:
    page.fill("#take-path", "/no/such/take.csv")
    page.click("#take-form button[type=submit]")
    wait(page, "document.getElementById('take-msg').textContent.includes('no such file')")
    text, cls = message(page, "#take-msg")
    assert "/no/such/take.csv" in text and "error" in cls
    page.fill("#take-path", str(bundled_takes()[0]))
    page.fill("#take-row", "999999")
    page.click("#take-form button[type=submit]")
    wait(page, "document.getElementById('take-msg').textContent.includes('999999')")
    assert "out of range" in message(page, "#take-msg")[0]
    page.fill("#take-row", "3")
    page.click("#take-form button[type=submit]")
    wait(page, "document.getElementById('take-msg').textContent.startsWith('row 3 of')")
    assert "ok" in message(page, "#take-msg")[1]  # a success is not styled as an error

    def line_height() -> float:
        return page.locator("#bookmark-msg").bounding_box()["height"]

    empty = line_height()
    page.fill("#bookmark-name", "twice")
    page.click("#bookmark-form button[type=submit]")
    wait(page, "[...document.querySelectorAll('#bookmarks .bname')].some(e => e.textContent === 'twice')")
    text, cls = message(page, "#bookmark-msg")
    assert "twice" in text and "ok" in cls and line_height() == empty  # a message moves nothing below it
    assert page.locator("#no-bookmarks").is_hidden()
    page.fill("#bookmark-name", "twice")
    page.click("#bookmark-form button[type=submit]")
    wait(page, "document.getElementById('bookmark-msg').textContent.includes('exists already')")
    assert "error" in message(page, "#bookmark-msg")[1] and line_height() == empty

    n = len(bookmark_names(page))
    page.fill("#bookmark-name", "")  # B without a name: the time, which the second press within a second shares
    page.locator("#take-form button").focus()
    page.keyboard.press("b")
    page.keyboard.press("b")  # twice within a second: two bookmarks, neither lost to a name taken
    wait(page, f"document.querySelectorAll('#bookmarks li').length === {n + 2}", timeout=60_000)

    mark = page.locator("#bookmarks li", has_text="twice").first.get_attribute("data-id")
    item = page.locator(f"#bookmarks li[data-id='{mark}']")  # by id: once renaming, its name is in a field
    item.locator("button", has_text="rename").click()
    field = item.locator("input")
    field.fill(bookmark_names(page)[0])  # another bookmark's name
    field.press("Enter")
    wait(page, "[...document.querySelectorAll('#bookmarks li .msg')].some(e => e.textContent.includes('exists'))")
    assert field.is_visible()  # the field stays open beside the reason

    delete = page.locator("#bookmarks li").first.locator("button.delete")
    delete.click()  # the first click only asks
    wait(page, "document.querySelector('#bookmarks li button.delete').classList.contains('confirm')")
    assert page.locator("#bookmarks li").count() == n + 2
    delete.click()
    wait(page, f"document.querySelectorAll('#bookmarks li').length === {n + 1}")
    assert "deleted" in message(page, "#bookmark-msg")[0]


def test_two_pages_each_see_their_own_acknowledgements(browser: Any, studio: Studio) -> None:
    busy, quiet = open_page(browser, studio), open_page(browser, studio)
    try:
        for k in range(30):
            move_slider(busy, "jawOpen", 0.2 + 0.01 * k)
        move_slider(quiet, "browInnerUp", 0.3)
        for p in (busy, quiet):
            wait(p, "window.studio.state.frame.input === window.studio.state.lastInput")
        mine, theirs = quiet.evaluate("window.studio.state.lastInput"), busy.evaluate("window.studio.state.lastInput")
        assert mine < theirs  # each page counts its own: the quiet page's figure is its own, not the busy one's
        assert quiet.evaluate("window.studio.state.frame.input") == mine
    finally:
        busy.context.close()
        quiet.context.close()


CLIPPED_JS = """() => {
  const width = document.documentElement.clientWidth, out = [];
  for (const el of document.querySelectorAll('body *')) {
    const r = el.getBoundingClientRect();
    if (!r.width || !r.height || el.closest('[hidden]')) continue;
    if (r.left < -0.5 || r.right > width + 0.5) out.push(`${el.tagName}#${el.id}.${el.className}: ${r.right}`);
  }
  for (const el of document.querySelectorAll('.slider .name, #sources, figcaption, .preview li, #refine-info, .msg')) {
    if (el.scrollWidth > el.clientWidth + 1) out.push(`${el.textContent} is cut`);
  }
  const path = document.getElementById('take-path'), ctx = document.createElement('canvas').getContext('2d');
  ctx.font = getComputedStyle(path).font;
  if (ctx.measureText(path.placeholder).width > path.clientWidth - 8) out.push('the take placeholder is cut');
  const sliders = document.getElementById('sliders');
  if (sliders.scrollHeight > sliders.clientHeight + 1) out.push('the slider list scrolls on its own');
  if (document.documentElement.scrollWidth > width) out.push('the page scrolls sideways');
  return out;
}"""


def test_nothing_is_clipped_at_1280x800_after_refine_and_a_drag(page: Any, studio: Studio) -> None:
    with studio.replaying():
        wait(page, "document.getElementById('sources').textContent.includes('Hz')", timeout=60_000)
        page.keyboard.press("r")
        wait(page, "window.studio.metrics.refine.length > 0", timeout=60_000)
        wait(page, "document.querySelectorAll('#previews .preview').length === 5")
        box = page.locator("#map").bounding_box()
        page.mouse.click(box["x"] + box["width"] * 0.95, box["y"] + box["height"] * 0.05)
        wait(page, "document.getElementById('refine-caption').textContent.includes('d ')")
        assert page.evaluate(CLIPPED_JS) == []
        width = page.eval_on_selector(".slider[data-name=jawOpen] .track", "el => el.getBoundingClientRect().width")
        assert width >= 150, width  # a track long enough to set a value to the hundredth


def test_typed_values_the_mirror_lock_reset_and_undo_of_pins_and_mode(page: Any) -> None:
    box = page.locator(".slider[data-name=jawOpen] input.set")
    box.fill("0.42")
    box.press("Enter")
    wait(page, f"Math.abs(window.studio.state.frame.raw[{INDEX['jawOpen']}] - 0.42) < 1e-4")
    # the thumb follows on the page's next drawn frame, which a loaded machine can hold back after the frame arrived
    wait(page, "Number(document.querySelector('.slider[data-name=jawOpen] input[type=range]').value) === 0.42")
    box.fill("2")
    box.press("Enter")
    wait(page, "document.getElementById('slider-msg').textContent.includes('outside')")
    assert page.evaluate(f"window.studio.state.frame.raw[{INDEX['jawOpen']}]") == pytest.approx(0.42, abs=1e-4)
    untouched = page.eval_on_selector(".slider[data-name=cheekPuff]", "el => [el.className, "
                                      "el.querySelector('input.set').value, el.querySelector('input').value]")
    assert "unset" in untouched[0] and untouched[1:] == ["", "0"]

    page.check("#mirror")
    move_slider(page, "mouthSmileLeft", 0.7)
    wait(page, f"Math.abs(window.studio.state.frame.raw[{INDEX['mouthSmileRight']}] - 0.7) < 1e-4")
    page.uncheck("#mirror")
    move_slider(page, "mouthSmileLeft", 0.2)
    wait(page, f"Math.abs(window.studio.state.frame.raw[{INDEX['mouthSmileLeft']}] - 0.2) < 1e-4")
    assert page.evaluate(f"window.studio.state.frame.raw[{INDEX['mouthSmileRight']}]") == pytest.approx(0.7, abs=1e-4)

    page.click(".slider[data-name=mouthSmileLeft] .reset")
    wait(page, "!window.studio.state.driven.has('mouthSmileLeft') && "
               f"window.studio.state.frame.raw[{INDEX['mouthSmileLeft']}] === 0")
    assert page.evaluate("window.studio.state.driven.has('mouthSmileRight')")

    page.click(".slider[data-name=jawOpen] .pin")
    wait(page, "'jawOpen' in window.studio.state.pins")
    page.check("input[name=mode][value=off]")
    wait(page, "window.studio.state.frame.mode === 'off'")
    page.click("#undo")  # the mode back
    wait(page, "window.studio.state.frame.mode === 'pinned'")
    page.click("#undo")  # the pin back
    wait(page, "!('jawOpen' in window.studio.state.pins) && window.studio.state.frame.mode === 'project'")
    page.focus(".slider[data-name=browInnerUp] input[type=range]")
    for _ in range(5):
        page.keyboard.press("ArrowRight")
    wait(page, f"window.studio.state.frame.raw[{INDEX['browInnerUp']}] > 0.04")
    page.click("#undo")  # the five key presses are one edit
    wait(page, f"window.studio.state.frame.raw[{INDEX['browInnerUp']}] === 0")

    page.fill("#search", "nosuchchannel")
    wait(page, "document.getElementById('no-match').textContent.includes('nosuchchannel')")
    assert page.locator("#no-match").is_visible()


def test_an_answer_older_than_an_edit_does_not_undo_it(page: Any) -> None:
    """The reply to a release sent in the same moment as a typed value leaves the server before that value arrives:
    applied as it was, it put the slider back to nothing while the daemon held the typed value."""
    page.evaluate("""() => {
        document.getElementById('reset').click();
        const box = document.querySelector('.slider[data-name=jawOpen] input.set');
        box.value = '0.37';
        box.dispatchEvent(new KeyboardEvent('keydown', { key: 'Enter' }));
    }""")
    wait(page, f"Math.abs(window.studio.state.frame.raw[{INDEX['jawOpen']}] - 0.37) < 1e-4")
    # the server sent the release's reply before it took in the value: the page has it by now
    row = "document.querySelector('.slider[data-name=jawOpen]')"
    wait(page, f"window.studio.state.driven.has('jawOpen') && !{row}.classList.contains('unset') && "
               f"{row}.querySelector('input.set').value === '0.37' && "
               f"{row}.querySelector('input[type=range]').value === '0.37'")


def test_a_typed_value_the_box_still_shows_after_a_reset_is_set_again(page: Any) -> None:
    """A box with focus is not rewritten by updates: after a reset it still shows the old value, which, typed
    again, must be an edit (the state no longer holds it), not "nothing typed"."""
    box = page.locator(".slider[data-name=jawOpen] input.set")
    box.fill("0.55")
    box.press("Enter")
    wait(page, f"Math.abs(window.studio.state.frame.raw[{INDEX['jawOpen']}] - 0.55) < 1e-4")
    page.focus("#search")  # away, so the box is rewritten with the value held ...
    wait(page, "document.querySelector('.slider[data-name=jawOpen] input.set').dataset.shown === '0.55'")
    box.focus()  # ... and back, as a user about to type over it
    page.evaluate("() => document.getElementById('reset').click()")  # a click that leaves the focus in the box
    wait(page, f"!window.studio.state.driven.has('jawOpen') && window.studio.state.frame.raw[{INDEX['jawOpen']}] === 0")
    assert page.evaluate("document.activeElement === document.querySelector('.slider[data-name=jawOpen] input.set') "
                         "&& document.activeElement.value === '0.55'")
    box.press("Enter")
    wait(page, f"Math.abs(window.studio.state.frame.raw[{INDEX['jawOpen']}] - 0.55) < 1e-4")


def test_the_token_stays_with_the_page(page: Any, studio: Studio) -> None:
    assert page.evaluate("document.cookie") == "" and page.context.cookies() == []
    assert studio.token not in page.url  # taken out of the address bar
    with other_local_server() as (base, seen):
        other = page.context.new_page()
        other.goto(f"{base}/page")
        other.goto(f"{base}/again")
        assert len(seen) >= 2
        assert not [r for r in seen if studio.token in r]
        assert other.evaluate("sessionStorage.length") == 0  # another origin: the tab's storage is not shared
        other.close()
    page.reload()  # the tab keeps its token: the page reconnects without it in the URL
    wait(page, "window.studio && window.studio.state.connected && window.studio.state.channels.length === 52")
    move_slider(page, "jawOpen", 0.33)
    wait(page, f"Math.abs(window.studio.state.frame.raw[{INDEX['jawOpen']}] - 0.33) < 1e-4")


# A model in seconds (as tests/projector's): few epochs and samples on slices of the bundled takes.
QUICK_TRAIN = "--epochs 4 --samples 600 --restarts 1 --grid top=7-4-7 --grid bottom=12-7-12 --bookmark-share 0.3 -q"


def test_the_shown_train_command_run_elsewhere_reloads_the_model_and_the_page_shows_its_band(
        browser: Any, tmp_path: Path) -> None:
    from onmodel.projector.manifold import Manifold
    from tests.projector.training_helpers import write_slices

    corpus = write_slices(tmp_path / "corpus")[0].parent
    with Studio(tmp_path / "studio") as studio:
        page = open_page(browser, studio)
        before = page.inner_text("#model")
        page.keyboard.press("b")
        wait(page, "document.querySelectorAll('#bookmarks li').length === 1")
        command = page.inner_text("#train-command")
        assert command.startswith("onmodel train ") and "ctl" in command and "reload my-model" in command
        elsewhere = tmp_path / "elsewhere"
        elsewhere.mkdir()
        quick = command.replace("onmodel train ", f"onmodel train {shlex.quote(str(corpus))} {QUICK_TRAIN} ", 1)
        env = dict(studio.env, PATH=f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}")
        done = subprocess.run(["bash", "-c", quick], cwd=elsewhere, env=env, capture_output=True, text=True,
                              timeout=600)
        assert done.returncode == 0, done.stdout + done.stderr
        model = Manifold.load(elsewhere / "my-model")
        band = dict(zip(model.regions, model.natural_band().tolist(), strict=True))
        wait(page, f"document.getElementById('model').textContent.includes('{model.version}')", timeout=60_000)
        assert page.inner_text("#model") != before
        shown = page.evaluate("window.studio.state.threshold")
        assert shown["values"] == pytest.approx(band, rel=1e-6) and model.version in shown["source"]
        wait(page, f"document.getElementById('distances').textContent.includes('{model.version}')")
        page.context.close()
