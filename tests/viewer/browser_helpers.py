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


def png_pixels(data_url: str) -> np.ndarray:
    """A ``data:image/png;base64,...`` URL (a canvas's toDataURL) as an (H, W, 3) uint8 array."""
    import base64

    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(base64.b64decode(data_url.split(",", 1)[1]))).convert("RGB"))


def _local_contrast(image: np.ndarray) -> np.ndarray:
    """Per pixel, the range of luma (0..255) over it and its 8 neighbours."""
    luma = image.astype(float) @ np.array([0.299, 0.587, 0.114])
    padded = np.pad(luma, 1, mode="edge")
    h, w = luma.shape
    shifted = np.stack([padded[dy:dy + h, dx:dx + w] for dy in range(3) for dx in range(3)])
    return shifted.max(axis=0) - shifted.min(axis=0)


def edges_compared(sharp: np.ndarray, smooth: np.ndarray) -> dict[str, float]:
    """How a picture drawn with FXAA (``smooth``) differs from the same picture without (``sharp``).

    - ``flat_changed``: the largest change where the sharp picture has no edge (FXAA leaves those pixels alone);
    - ``silhouette_blended``: of the background pixels touching the face in the sharp picture (which are exactly
      the background colour there), the share that became a colour between background and face;
    - ``edge_contrast``: the mean local contrast along the edges, smooth / sharp (below 1: the steps are softer).
    """
    contrast = _local_contrast(sharp)
    # face.js's FXAA acts where the luma range of a pixel's neighbourhood is at least 1/24 (less one level for the
    # rounding of 8-bit values): elsewhere a pixel is passed through as it was.
    edge = contrast >= 255 / 24 - 1
    differ = np.abs(smooth.astype(int) - sharp.astype(int)).max(axis=2)
    background = np.all(sharp == sharp[0, 0], axis=2)
    face = ~background
    padded = np.pad(face, 1)
    h, w = face.shape
    touches_face = np.any([padded[dy:dy + h, dx:dx + w] for dy in range(3) for dx in range(3)], axis=0)
    silhouette = background & touches_face
    return {"flat_changed": float(differ[~edge].max(initial=0)),
            "silhouette_blended": float((differ[silhouette] > 8).mean()),
            "edge_contrast": float(_local_contrast(smooth)[edge].mean() / contrast[edge].mean())}
