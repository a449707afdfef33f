"""The studio page in a real browser (Debian's chromium, headless, through Playwright) against a real daemon,
refinement service and studio server: the face is drawn and follows the sliders and the daemon, the red bars show
the daemon's corrected values, refinement and bookmarks work, and the page survives what it should."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from onmodel.schema import INDEX
from tests.viewer.browser_helpers import edges_compared, png_pixels
from tests.viewer.studio.helpers import Studio
from tests.viewer.studio.page_helpers import (
    TIMEOUT_MS,
    differs,
    move_slider,
    open_page,
    other_local_server,
    pixels,
    pixels_once,
    wait,
)

pytestmark = pytest.mark.slow


def bar(page: Any, name: str) -> tuple[float, float]:
    """The red bar of a slider: its width as a fraction of the track, and the number beside it."""
    return page.eval_on_selector(f".slider[data-name={name}]", """el => [
        el.querySelector(".bar").getBoundingClientRect().width
            / el.querySelector(".track").getBoundingClientRect().width,
        Number(el.querySelector(".value").textContent)]""")


def corrected_now(page: Any, name: str) -> float:
    return float(page.evaluate(f"window.studio.state.frame.corrected[{INDEX[name]}]"))


def settle(page: Any, name: str) -> tuple[float, float, int, float]:
    """Wait until the bar of ``name`` shows the newest frame's corrected value; what it showed then, read in the same
    turn of the page as the frame (a frame arriving later cannot come between them): (bar width as a fraction of the
    track, the number beside it, the frame's seq, its corrected value)."""
    i = INDEX[name]
    shown = page.wait_for_function(f"""() => {{
        try {{
            const el = document.querySelector('.slider[data-name={name}]');
            const f = window.studio.state.frame, c = f.corrected[{i}];
            const text = el.querySelector('.value').textContent;
            if (Math.abs(Number(el.dataset.corrected) - c) >= 1e-6 || text !== c.toFixed(2)) return null;
            return [el.querySelector(".bar").getBoundingClientRect().width
                        / el.querySelector(".track").getBoundingClientRect().width,
                    Number(text), f.seq, c];
        }} catch (e) {{ return null; }}
    }}""", timeout=TIMEOUT_MS)
    width, number, seq, corrected = shown.json_value()
    return float(width), float(number), int(seq), float(corrected)


def test_the_page_draws_the_face_and_it_changes_when_a_slider_moves(page: Any) -> None:
    before = pixels_once(page, "#face", lambda p: p.std() > 10)
    assert before.std() > 10 and len(np.unique(before.reshape(-1, 3), axis=0)) > 20  # a face, not a blank canvas
    move_slider(page, "jawOpen", 0.9)
    move_slider(page, "mouthSmileLeft", 0.9)
    move_slider(page, "mouthSmileRight", 0.9)
    wait(page, f"window.studio.state.frame.raw[{INDEX['mouthSmileRight']}] > 0.89")
    after = pixels_once(page, "#face", differs(before))
    changed = np.abs(after - before).sum(axis=2) > 30
    assert changed.mean() > 0.005, changed.mean()


def test_the_worker_smooths_the_faces_edges_unless_asked_not_to(page: Any) -> None:
    """Two faces drawn by the page's worker, its default and one asked for no FXAA (what ?no-fxaa gives every face):
    same weights, size and view, their pictures sent back."""
    assert page.evaluate("window.studio.faces.inWorker")
    shots = page.evaluate("""async () => {
        const host = window.studio.faces.main.host, weights = new Float32Array(52), out = {};
        weights[17] = 0.4;  // jawOpen
        for (const [name, options] of [["smooth", {}], ["sharp", {fxaa: false}]]) {
            const canvas = Object.assign(document.createElement("canvas"), {width: 400, height: 400});
            const face = host.face(canvas, {width: 400, height: 400, ...options});
            const bitmap = await face.snapshot(weights);  // after its first draw, which says whether it smoothed
            const copy = Object.assign(document.createElement("canvas"), {width: bitmap.width, height: bitmap.height});
            copy.getContext("2d").drawImage(bitmap, 0, 0);
            out[name] = copy.toDataURL("image/png");
            out[name + " fxaa"] = face.fxaa;
        }
        return out; }""")
    assert [shots["smooth fxaa"], shots["sharp fxaa"]] == [True, False]
    compared = edges_compared(png_pixels(shots["sharp"]), png_pixels(shots["smooth"]))
    assert compared["flat_changed"] <= 1, compared
    assert compared["silhouette_blended"] > 0.2, compared
    assert compared["edge_contrast"] < 0.95, compared


def test_the_red_bar_shows_the_daemons_corrected_value(page: Any, studio: Studio) -> None:
    from onmodel.schema import ARKIT_NAMES
    from onmodel.subscriber import FrameSubscriber

    with FrameSubscriber(studio.endpoints["output"]) as sub:
        page.click("#random")  # a face the manifold must change: the bars part from the thumbs
        wait(page, "window.studio.state.frame.mask.length === 52")
        page.wait_for_timeout(300)
        frame = page.evaluate("window.studio.state.frame")
        moved = np.abs(np.subtract(frame["corrected"], frame["raw"]))
        name = ARKIT_NAMES[int(np.argmax(moved))]
        assert moved.max() > 0.05, "the manifold left a random face as it was"
        width, number, seq, shown = settle(page, name)
        # the daemon's frame of the same number, read by an independent subscriber (the face may still be settling
        # under smoothing: frames before or after it can differ)
        daemon = None
        for _ in range(2000):
            f = sub.next(timeout_s=5)
            if f is not None and f.seq >= seq:
                daemon = f.corrected[INDEX[name]] if f.seq == seq else None
                break
    assert width == pytest.approx(shown, abs=0.01) and number == pytest.approx(shown, abs=0.005)
    assert daemon is not None, f"the subscriber never saw frame {seq}"
    assert shown == pytest.approx(float(daemon), abs=1e-4)  # the daemon's value, not the thumb's
    thumb = float(page.eval_on_selector(f".slider[data-name={name}] input", "el => el.value"))
    assert abs(thumb - shown) > 0.04, (name, thumb, shown)


def test_a_pinned_slider_comes_back_exactly_and_mode_off_makes_bars_equal_thumbs(page: Any) -> None:
    move_slider(page, "jawOpen", 0.5)
    page.click(".slider[data-name=jawOpen] .pin")
    wait(page, "'jawOpen' in window.studio.state.pins")
    move_slider(page, "jawOpen", 0.45)
    wait(page, f"window.studio.state.frame.mode === 'pinned' && "
                           f"Math.abs(window.studio.state.frame.corrected[{INDEX['jawOpen']}] - 0.45) < 1e-4")
    settle(page, "jawOpen")
    assert bar(page, "jawOpen")[1] == pytest.approx(0.45)
    page.click(".slider[data-name=jawOpen] .pin")
    wait(page, "!('jawOpen' in window.studio.state.pins) && window.studio.state.frame.mode === 'project'")

    move_slider(page, "mouthSmileLeft", 0.8)
    page.check("input[name=mode][value=off]")
    wait(page, "window.studio.state.frame.mode === 'off'")
    page.wait_for_timeout(300)
    rows = page.eval_on_selector_all(".slider", "els => els.map(el => [el.dataset.name, Number(el.querySelector("
                                                "'input').value), Number(el.dataset.corrected || 0)])")
    assert len(rows) == 52
    for name, thumb, corrected in rows:
        assert corrected == pytest.approx(thumb, abs=0.006), name  # the thumb snaps to its 0.01 step


def test_a_replay_driving_the_daemon_moves_face_and_bars_without_page_input(page: Any, studio: Studio) -> None:
    with studio.replaying():
        wait(page, "window.studio.state.frame.mask.length > 40", timeout=60_000)
        wait(page, "document.getElementById('sources').textContent.includes('Hz')")
        seen_bars, seen_faces = [], []
        for _ in range(4):
            page.wait_for_timeout(700)
            seen_bars.append(page.eval_on_selector_all(".slider .value", "els => els.map(e => e.textContent)"))
            seen_faces.append(pixels(page, "#face"))
        assert len({tuple(b) for b in seen_bars}) > 1, "the bars did not move"
        assert max(np.abs(f - seen_faces[0]).sum(axis=2).max() for f in seen_faces[1:]) > 30, "the face did not move"
        sources = page.inner_text("#sources")
        assert "replay" in sources or "take" in sources or "Hz" in sources


def test_refine_map_drag_previews_and_a_bookmark_that_survives_a_restart(browser: Any, tmp_path: Path) -> None:
    with Studio(tmp_path) as studio:
        page = open_page(browser, studio)
        move_slider(page, "jawOpen", 0.5)
        move_slider(page, "mouthSmileLeft", 0.6)
        move_slider(page, "mouthSmileRight", 0.6)
        wait(page, f"window.studio.state.frame.raw[{INDEX['mouthSmileRight']}] > 0.59")
        blank_map = pixels(page, "#map")
        page.keyboard.press("r")
        wait(page, "window.studio.metrics.refine.length > 0", timeout=60_000)
        drawn = pixels(page, "#map")
        h, w = min(drawn.shape[0], blank_map.shape[0]), min(drawn.shape[1], blank_map.shape[1])  # subpixel layout
        assert np.abs(drawn[:h, :w] - blank_map[:h, :w]).sum(axis=2).mean() > 20  # the distance map is there
        wait(page, "document.querySelectorAll('#previews .preview').length === 5")
        labels = page.eval_on_selector_all("#previews .preview li", "els => els.map(e => e.textContent)")
        assert labels and all(any(n in text for n in INDEX) and text[0] in "+−" for text in labels)

        face_before = pixels_once(page, "#refine-face", lambda p: p.std() > 10)
        values_before = page.evaluate("Array.from(window.studio.state.values)")
        box = page.locator("#map").bounding_box()
        page.mouse.move(box["x"] + box["width"] * 0.5, box["y"] + box["height"] * 0.5)
        page.mouse.down()
        for k in range(1, 16):
            page.mouse.move(box["x"] + box["width"] * (0.5 - 0.02 * k), box["y"] + box["height"] * (0.5 + 0.015 * k))
        page.mouse.up()
        wait(page, "window.studio.metrics.decode.length > 0")
        followed = pixels_once(page, "#refine-face", lambda p: np.abs(p - face_before).sum(axis=2).max() > 30)
        assert np.abs(followed - face_before).sum(axis=2).max() > 30  # the face followed
        values_after = page.evaluate("Array.from(window.studio.state.values)")
        assert np.abs(np.subtract(values_after, values_before)).max() > 0.01  # and so did the sliders

        page.fill("#bookmark-name", "keeper")
        page.click("#bookmark-form button[type=submit]")
        wait(page, "[...document.querySelectorAll('#bookmarks .bname')].some(e => e.textContent === "
                               "'keeper')")
        assert "--with-bookmarks" in page.inner_text("#train-command")
        page.context.close()
    with Studio(tmp_path) as studio:  # a new server (and token), daemon and refinement service; the same store
        page = open_page(browser, studio)
        wait(page, "[...document.querySelectorAll('#bookmarks .bname')].some(e => e.textContent === "
                               "'keeper')")
        page.context.close()


# How many times the page's faces were drawn, and whether the page gave the main face the newest corrected frame.
FACES_DRAWN_JS = """async () => { const f = window.studio.faces, c = window.studio.state.frame.corrected;
    await new Promise(r => requestAnimationFrame(() => requestAnimationFrame(r)));  // the page's draw has run
    return {main: f.main.stats().frames, refine: f.refine.stats().frames,
            mainGivenNewest: f.main.weights.every((w, i) => Math.abs(w - c[i]) < 1e-5)}; }"""
MAIN_SHOWS_NEWEST = ("() => { const f = window.studio.faces.main, c = window.studio.state.frame.corrected; "
                     "return f.weights.every((w, i) => Math.abs(w - c[i]) < 1e-5) && f.frames > 0 "
                     "&& f.shownSeq >= f.seq; }")


@pytest.mark.parametrize("query", ["", "&all-faces-while-dragging"])
def test_while_the_map_is_dragged_only_the_refined_face_is_drawn(browser: Any, studio: Studio, query: str) -> None:
    """Every decoded point the daemon answers with a new corrected face; while the pointer is down on the map the
    main face is not given it (unless the page is asked to draw every face), and shows the newest once it is up."""
    page = open_page(browser, studio, query=query)
    move_slider(page, "jawOpen", 0.5)
    page.keyboard.press("r")
    wait(page, "window.studio.metrics.refine.length > 0", timeout=60_000)
    wait(page, MAIN_SHOWS_NEWEST)
    box = page.locator("#map").bounding_box()
    points = [(box["x"] + box["width"] * (0.3 + 0.04 * k), box["y"] + box["height"] * (0.35 + 0.03 * k))
              for k in range(10)]
    before = page.evaluate(FACES_DRAWN_JS)
    page.mouse.move(*points[0])
    page.mouse.down()
    for k, point in enumerate(points[1:], start=2):
        page.mouse.move(*point)
        wait(page, f"window.studio.metrics.decode.length >= {k}")
    # the daemon's answer to the last point: its raw face is the decoded one the page holds
    wait(page, "() => { const s = window.studio.state; "
               "return s.frame.raw.every((v, i) => Math.abs(v - s.values[i]) < 1e-3); }")
    during = page.evaluate(FACES_DRAWN_JS)
    assert during["refine"] > before["refine"]  # the dragged face followed
    if query:
        wait(page, MAIN_SHOWS_NEWEST)
        assert page.evaluate("window.studio.faces.main.stats().frames") > before["main"]
        page.mouse.up()
    else:
        assert during["main"] == before["main"] and not during["mainGivenNewest"], (before, during)
        page.mouse.up()
        wait(page, MAIN_SHOWS_NEWEST)
        assert page.evaluate("window.studio.faces.main.stats().frames") > during["main"]
    assert not page.errors, page.errors
    page.context.close()


def test_a_malformed_message_gets_an_error_in_words_and_the_page_keeps_working(page: Any) -> None:
    page.evaluate("window.studio.sendRaw('{\"type\": \"set\", \"values\": {\"jawOpen\": 5}}')")
    wait(page, "document.getElementById('errors').textContent.includes('[0, 1]')")
    page.evaluate("window.studio.sendRaw('garbage')")
    wait(page, "document.getElementById('errors').textContent.includes('not JSON')")
    move_slider(page, "browInnerUp", 0.66)
    wait(page, f"Math.abs(window.studio.state.frame.raw[{INDEX['browInnerUp']}] - 0.66) < 1e-4")
    settle(page, "browInnerUp")


def test_a_page_of_another_origin_cannot_open_the_websocket(page: Any, studio: Studio, browser: Any) -> None:
    """Another port on 127.0.0.1 is the same *site*, so the browser sends the SameSite cookie along: only the
    Origin check keeps that page out."""
    probe = """url => new Promise(done => { const ws = new WebSocket(url);
        ws.onopen = () => { ws.close(); done("open"); }; ws.onclose = () => done("refused"); })"""
    ws_url = studio.base.replace("http://", "ws://") + "/ws"
    assert page.evaluate(probe, ws_url) == "open"  # the studio's own page, with its cookie
    with other_local_server() as (base, _):
        other = page.context.new_page()
        other.goto(f"{base}/")
        assert other.evaluate(probe, ws_url) == "refused"
        assert other.evaluate(probe, f"{ws_url}?token=wrong") == "refused"
        other.close()


def _child_daemon(studio: Studio) -> int:
    """The pid of the daemon the studio started (its child running ``onmodel daemon``)."""
    assert studio.proc is not None
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            if int(stat.read_text().rsplit(")", 1)[1].split()[1]) == studio.proc.pid and \
                    b" daemon " in (stat.parent / "cmdline").read_bytes().replace(b"\0", b" "):
                return int(stat.parent.name)
        except (OSError, ValueError, IndexError):
            continue
    raise AssertionError("the studio started no daemon")


def test_the_page_says_the_daemon_is_down_in_words_and_recovers_when_it_returns(browser: Any,
                                                                                 tmp_path: Path) -> None:
    with Studio(tmp_path) as studio:
        page = open_page(browser, studio)
        os.kill(_child_daemon(studio), signal.SIGTERM)
        wait(page, "document.getElementById('errors').textContent.includes('daemon is not answering')")
        assert "down" in page.inner_text("#daemon-status")
        eps = studio.endpoints
        daemon = subprocess.Popen([sys.executable, "-m", "onmodel.cli", "daemon", "--no-osc", "--control",
                                   eps["control"], "--input", eps["input"], "--output", eps["output"]],
                                  env=studio.env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            wait(page, "!document.getElementById('daemon-status').classList.contains('down')", timeout=60_000)
            wait(page, "!document.getElementById('errors').textContent.includes('daemon is not answering')")
            move_slider(page, "jawOpen", 0.3)
            wait(page, f"Math.abs(window.studio.state.frame.raw[{INDEX['jawOpen']}] - 0.3) < 1e-4")
            page.context.close()
        finally:
            daemon.terminate()
            daemon.wait(timeout=15)


def test_keys_compare_projection_undo_and_bookmark_and_a_random_face(page: Any) -> None:
    move_slider(page, "jawOpen", 0.2)
    move_slider(page, "jawOpen", 0.6)
    wait(page, f"Math.abs(window.studio.state.frame.raw[{INDEX['jawOpen']}] - 0.6) < 1e-4")
    page.keyboard.press("Space")
    wait(page, "document.getElementById('face-caption').textContent.startsWith('raw')")
    page.keyboard.press("Space")
    wait(page, "document.getElementById('face-caption').textContent.startsWith('corrected')")
    page.keyboard.press("p")
    wait(page, "window.studio.state.frame.mode === 'off'")
    page.keyboard.press("p")
    wait(page, "window.studio.state.frame.mode === 'project'")
    page.keyboard.press("z")  # undo goes back through the mode changes first
    wait(page, "window.studio.state.frame.mode === 'off'")
    page.keyboard.press("z")
    wait(page, "window.studio.state.frame.mode === 'project'")
    page.keyboard.press("z")  # then to before the last drag: jawOpen 0.2
    wait(page, f"Math.abs(window.studio.state.frame.raw[{INDEX['jawOpen']}] - 0.2) < 1e-4")
    n = page.eval_on_selector_all("#bookmarks li", "els => els.length")
    page.keyboard.press("b")
    wait(page, f"document.querySelectorAll('#bookmarks li').length === {n + 1}")

    page.click("#random")
    wait(page, "window.studio.state.driven.size === 52 && window.studio.state.frame.mask.length === 52")
    values = np.array(page.evaluate("Array.from(window.studio.state.values)"))
    wait(page, f"Math.abs(window.studio.state.frame.raw[0] - {values[0]}) < 1e-3")
    frame = page.evaluate("window.studio.state.frame")
    assert np.abs(np.array(frame["raw"]) - values).max() < 1e-3  # the random face went in as it was
    assert np.abs(np.array(frame["corrected"]) - values).mean() > 0.05  # and came back snapped towards natural
