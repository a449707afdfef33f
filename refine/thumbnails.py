"""Preview thumbnails: the face rendered by the viewer when it can render here, a bar chart of the weights otherwise.

The viewer's :class:`onmodel.viewer.render.Renderer` needs pyrender, an OpenGL platform (EGL or OSMesa) and the rig
bundle; any of those can be missing on a server, so a :class:`Thumbnailer` tries it once and falls back to drawing the
52 weights as bars (coloured by region), which still tells faces apart at a glance.
"""

from __future__ import annotations

import base64
import io
import logging
from typing import Any

import numpy as np

from onmodel.schema import DEFAULT_REGIONS, INDEX, N_CHANNELS

log = logging.getLogger(__name__)

#: Thumbnail side in pixels.
THUMB_SIZE = 128
_REGION_COLOURS = {"top": (70, 130, 200), "bottom": (220, 110, 60), "gaze": (120, 170, 90)}


def _bar_colours() -> np.ndarray:
    colours = np.full((N_CHANNELS, 3), 128, np.uint8)
    for region, names in DEFAULT_REGIONS.items():
        for n in names:
            colours[INDEX[n]] = _REGION_COLOURS.get(region, (128, 128, 128))
    return colours


_BAR_COLOURS = _bar_colours()


def bar_chart(weights: np.ndarray, width: int = THUMB_SIZE, height: int = THUMB_SIZE) -> np.ndarray:
    """The 52 weights (52,) as vertical bars in canonical order: an (height, width, 3) uint8 image."""
    w = np.clip(np.asarray(weights, dtype=np.float64).reshape(N_CHANNELS), 0.0, 1.0)
    img = np.full((height, width, 3), 245, np.uint8)
    pad = max(2, height // 16)
    usable = height - 2 * pad
    edges = np.linspace(pad, width - pad, N_CHANNELS + 1).astype(int)
    img[height - pad, pad:width - pad] = 90  # baseline
    for i in range(N_CHANNELS):
        top = height - pad - int(round(w[i] * usable))
        left, right = edges[i], max(edges[i] + 1, edges[i + 1] - 1)
        img[top:height - pad, left:right] = _BAR_COLOURS[i]
    return img


class Thumbnailer:
    """Makes thumbnails (n, H, W, 3) uint8 for faces (n, 52); ``kind`` says which: ``"render"`` or ``"bars"``.

    The renderer is created on first use, in the calling thread (its OpenGL context belongs to that thread).
    """

    def __init__(self, size: int = THUMB_SIZE, *, use_renderer: bool = True) -> None:
        self.size = int(size)
        self._use_renderer = use_renderer
        self._renderer: Any = None
        self._tried = False

    @property
    def kind(self) -> str:
        self._ensure()
        return "render" if self._renderer is not None else "bars"

    def _ensure(self) -> None:
        if self._tried or not self._use_renderer:
            return
        self._tried = True
        try:
            from onmodel.viewer.render import Renderer

            self._renderer = Renderer(width=self.size, height=self.size)
        except Exception as err:  # noqa: BLE001 - no renderer here, for whatever reason: draw bars instead
            log.warning("face renderer unavailable (%s: %s); thumbnails are bar charts of the weights",
                        type(err).__name__, err)
            self._renderer = None

    def images(self, faces: np.ndarray) -> np.ndarray:
        """(n, size, size, 3) uint8 thumbnails of ``faces`` (n, 52)."""
        rows = np.asarray(faces, dtype=np.float32).reshape(-1, N_CHANNELS)
        self._ensure()
        if self._renderer is not None:
            try:
                return np.stack(self._renderer.render_batch(rows))
            except Exception as err:  # noqa: BLE001 - a renderer that fails once is not trusted again
                log.warning("face renderer failed (%s: %s); falling back to bar charts", type(err).__name__, err)
                self.close()
        return np.stack([bar_chart(r, self.size, self.size) for r in rows])

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


def png_base64(image: np.ndarray) -> str:
    """An (H, W, 3) uint8 image as base64-encoded PNG text (for JSON replies)."""
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(image, dtype=np.uint8)).save(buf, format="PNG")
    return base64.b64encode(buf.getvalue()).decode("ascii")
