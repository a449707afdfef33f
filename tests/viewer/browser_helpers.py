"""Shared pieces of the browser tests: headless Chromium (Debian's package, driven by Playwright) on SwiftShader's
software WebGL, a static HTTP server on an ephemeral loopback port, and canvas pixels as numpy arrays.

    with static_server(STATIC_DIR, extra={"/face.glb": glb}) as base_url, chromium() as browser:
        page = browser.new_page()
        page.goto(base_url + "/face_demo.html")

Playwright's own browser downloads are not used (``playwright install`` is never run): the system Chromium is.
"""

from __future__ import annotations

import functools
import http.server
import io
import shutil
import threading
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import pytest

STATIC_DIR = Path(__file__).resolve().parents[2] / "viewer" / "studio" / "static"
#: Software WebGL in a headless browser without a GPU (Chromium refuses SwiftShader's WebGL without the flag).
CHROMIUM_ARGS = ["--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist"]


def chromium_path() -> str:
    """The system Chromium, or skip the test saying why."""
    path = shutil.which("chromium") or shutil.which("chromium-browser")
    if path is None:
        pytest.skip("no chromium on PATH (Debian package 'chromium'; .ci/run installs it)")
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        pytest.skip("playwright (Python) is not installed (the dev extra has it)")
    return path


@contextmanager
def chromium(extra_args: tuple[str, ...] = ()) -> Iterator[Any]:
    """A headless Chromium browser (Playwright ``Browser``) on SwiftShader's WebGL."""
    from playwright.sync_api import sync_playwright

    executable = chromium_path()
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=executable, args=[*CHROMIUM_ARGS, *extra_args])
        try:
            yield browser
        finally:
            browser.close()


class _Handler(http.server.SimpleHTTPRequestHandler):
    extra: Mapping[str, Path] = {}

    def translate_path(self, path: str) -> str:
        route = path.split("?", 1)[0]
        if route in self.extra:
            return str(self.extra[route])
        return super().translate_path(path)

    def log_message(self, format: str, *args: Any) -> None:  # quiet: pytest shows failures, not every GET
        pass


_Handler.extensions_map = {**_Handler.extensions_map, ".js": "text/javascript", ".glb": "model/gltf-binary"}


@contextmanager
def static_server(root: Path, extra: Mapping[str, Path] | None = None) -> Iterator[str]:
    """Serve ``root`` (and ``extra`` URL paths → files) on 127.0.0.1, an ephemeral port; yields the base URL."""
    handler = type("Handler", (_Handler,), {"extra": dict(extra or {})})
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), functools.partial(handler, directory=str(root)))
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{server.server_address[1]}"
    finally:
        server.shutdown()
        server.server_close()
        thread.join()


def canvas_pixels(page: Any, selector: str = "canvas") -> np.ndarray:
    """What the element shows, as an (H, W, 3) uint8 array (a screenshot of it: the composited page, as seen)."""
    from PIL import Image

    png = page.locator(selector).first.screenshot()
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))


def wait_for_face(page: Any, timeout_ms: float = 30_000) -> None:
    """Wait until the page set ``window.faceReady`` (face_demo.html's contract); fail with its error if it set
    ``window.faceError`` instead."""
    page.wait_for_function("window.faceReady || window.faceError", timeout=timeout_ms)
    error = page.evaluate("window.faceError")
    if error:
        pytest.fail(f"the page failed to load the face: {error}")
