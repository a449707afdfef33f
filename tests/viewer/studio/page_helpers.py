"""Driving the studio page in a real browser: opening it on a known state, waiting on its state, reading what it
shows, moving a slider as a hand would, and another local web server for the page to visit."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

import numpy as np

from tests.viewer.browser_helpers import canvas_pixels
from tests.viewer.studio.helpers import Studio

TIMEOUT_MS = 30_000


def open_page(browser: Any, studio: Studio, viewport: tuple[int, int] = (1500, 950), query: str = "") -> Any:
    """A new page on the studio (its URL with ``query`` appended, e.g. ``"&no-fxaa"``), connected, its face loaded,
    with every channel released and the mode `project`."""
    page = browser.new_context(viewport={"width": viewport[0], "height": viewport[1]}).new_page()
    page.set_default_timeout(TIMEOUT_MS)
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.errors = errors
    page.goto(studio.url + query)
    wait(page, "window.studio && window.studio.state.channels.length === 52 && window.studio.state.connected")
    wait(page, "window.studio.faces || window.studio.faceError", timeout=60_000)
    assert page.evaluate("window.studio.faceError || null") is None, page.evaluate("window.studio.faceError")
    page.click("#reset")
    page.check("input[name=mode][value=project]")
    wait(page, "window.studio.state.driven.size === 0 && window.studio.state.mode === 'project'")
    return page


def wait(page: Any, condition: str, timeout: float = TIMEOUT_MS) -> None:
    """Wait until a JavaScript condition holds (as a function: the page's CSP forbids evaluating strings)."""
    body = condition if condition.lstrip().startswith("()") else f"() => ({condition})"
    page.wait_for_function(f"() => {{ try {{ return ({body})(); }} catch (e) {{ return false; }} }}", timeout=timeout)


def pixels(page: Any, selector: str) -> np.ndarray:
    """What the browser shows of an element, as an (h, w, 3) array (signed, for differences)."""
    return canvas_pixels(page, selector).astype(np.int16)


def pixels_once(page: Any, selector: str, shown: Callable[[np.ndarray], bool], timeout_s: float = 30.0
                ) -> np.ndarray:
    """What the browser shows of an element once ``shown`` holds for it (the faces are drawn in a worker and reach
    the screen a frame or more after the page gave their weights), or what it shows at the deadline."""
    deadline = time.monotonic() + timeout_s
    while True:
        seen = pixels(page, selector)
        if shown(seen) or time.monotonic() > deadline:
            return seen


def differs(before: np.ndarray, share: float = 0.005) -> Callable[[np.ndarray], bool]:
    """Whether a picture differs from ``before`` in more than ``share`` of its pixels."""
    return lambda now: now.shape == before.shape and (np.abs(now - before).sum(axis=2) > 30).mean() > share


def move_slider(page: Any, name: str, value: float) -> None:
    page.eval_on_selector(f".slider[data-name={name}] input", """(el, v) => {
        el.dispatchEvent(new PointerEvent("pointerdown")); el.value = String(v);
        el.dispatchEvent(new Event("input", {bubbles: true})); el.dispatchEvent(new PointerEvent("pointerup")); }""",
                          value)


@contextmanager
def other_local_server() -> Iterator[tuple[str, list[str]]]:
    """Another web server on 127.0.0.1 (another port: the same site, another origin), serving a small page at every
    path: (its base URL, each request it got as its path and headers)."""
    seen: list[str] = []

    class Handler(BaseHTTPRequestHandler):
        def do_GET(self) -> None:
            seen.append(f"{self.path}\n{self.headers}")
            body = b"<!doctype html><title>another local server</title>"
            self.send_response(200)
            self.send_header("Content-Type", "text/html")
            self.send_header("Content-Length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)

        def log_message(self, *args: object) -> None:
            pass

    server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    try:
        yield f"http://127.0.0.1:{server.server_address[1]}", seen
    finally:
        server.shutdown()
        server.server_close()
