"""``onmodel view``: subscribe to the daemon's corrected stream and show the face live.

Frames arrive as :class:`~onmodel.wire.CorrectedFrame` bytes on a ZeroMQ SUB socket; the viewer always renders the
newest one (older frames queued behind a slow render are skipped, never shown late). Malformed messages are counted,
logged and dropped. Output goes to any of: a window (when ``$DISPLAY`` is set: pyglet shows the offscreen renders),
a snapshot PNG (the last frame, written on exit) and a recording (MP4 through imageio's ffmpeg plugin).
"""

from __future__ import annotations

import logging
import os
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from onmodel.errors import ConfigError, OnmodelError
from onmodel.paths import default_output_endpoint
from onmodel.signals import signals_to
from onmodel.subscriber import FrameSubscriber

log = logging.getLogger(__name__)

#: How often a window handles its events while the stream is quiet (s).
WINDOW_POLL_S = 0.05


def default_stream() -> str:
    """The daemon's default local output endpoint (its ipc path under the runtime directory)."""
    return default_output_endpoint()


@dataclass
class ViewOptions:
    """What to watch and where the pictures go. ``frames``: stop after this many rendered frames (None: until
    interrupted); ``timeout_s``: give up when no frame arrives for this long."""

    stream: str = field(default_factory=default_stream)
    side_by_side: bool = False
    snapshot: Path | None = None
    record: Path | None = None
    record_fps: float = 30.0
    window: bool = False
    identity: np.ndarray | None = None
    frames: int | None = None
    timeout_s: float = 10.0
    width: int = 512
    height: int = 512
    rig: Path | None = None


@dataclass
class ViewStats:
    """What a view session saw: frames received, rendered, skipped (superseded by newer ones) and malformed."""

    received: int = 0
    rendered: int = 0
    skipped: int = 0
    malformed: int = 0
    render_ms: list[float] = field(default_factory=list)


class Recorder:
    """MP4 (or any format imageio's ffmpeg plugin writes) of the rendered frames."""

    def __init__(self, path: Path, fps: float) -> None:
        try:
            import imageio.v2 as imageio
            import imageio_ffmpeg  # noqa: F401  (imageio's ffmpeg plugin needs it; checked here for a clear error)
        except ImportError as err:
            raise ConfigError("recording needs imageio's ffmpeg backend: pip install imageio-ffmpeg") from err
        path.parent.mkdir(parents=True, exist_ok=True)
        # macro_block_size=1: keep the frame size as rendered (1024x512 side by side) instead of padding it.
        self._writer = imageio.get_writer(path, fps=fps, codec="libx264", quality=7, macro_block_size=1)
        self.path = path

    def write(self, image: np.ndarray) -> None:
        self._writer.append_data(image)

    def close(self) -> None:
        self._writer.close()


class Window:
    """A pyglet window that shows the offscreen renders (so the window looks exactly like snapshots)."""

    def __init__(self, width: int, height: int) -> None:
        try:
            import pyglet
        except ImportError as err:
            raise ConfigError("a window needs pyglet (pip install pyglet)") from err
        self._pyglet = pyglet
        try:
            self._window = pyglet.window.Window(width, height, caption="onmodel view")
        except Exception as err:  # pyglet raises its own NoSuchDisplayException and friends
            raise ConfigError(f"cannot open a window on display {os.environ.get('DISPLAY')!r}: {err}") from err
        self.closed = False
        self._window.on_close = self._on_close

    def _on_close(self) -> None:
        self.closed = True

    def pump(self) -> None:
        """Handle pending window events (close, expose) without drawing."""
        self._window.switch_to()
        self._window.dispatch_events()

    def show(self, image: np.ndarray) -> None:
        h, w = image.shape[:2]
        if (w, h) != self._window.get_size():
            self._window.set_size(w, h)
        self.pump()
        picture = self._pyglet.image.ImageData(w, h, "RGB", np.ascontiguousarray(image[::-1]).tobytes())
        self._window.clear()
        picture.blit(0, 0)
        self._window.flip()

    def close(self) -> None:
        self._window.close()


def run_view(options: ViewOptions, stop: threading.Event | None = None, rig: Any = None) -> ViewStats:
    """Render the stream until ``options.frames`` frames were shown, ``stop`` is set, the window closes or, without
    a window, the stream goes quiet for ``options.timeout_s`` (an error when no frame came at all). ``rig``: a loaded
    :class:`~onmodel.viewer.rig.Rig` (default: loaded from ``options.rig``). SIGTERM/SIGINT stop it cleanly, so the
    snapshot and the recording are written."""
    stop = stop or threading.Event()
    with signals_to(stop):
        return _render_stream(options, stop, rig)


def _render_stream(options: ViewOptions, stop: threading.Event, rig: Any) -> ViewStats:
    from onmodel.viewer.compose import side_by_side
    from onmodel.viewer.render import Renderer
    from onmodel.viewer.rig import Rig

    if not (options.window or options.snapshot or options.record):
        raise ConfigError("nothing to show: no display ($DISPLAY unset) and neither --snapshot nor --record given")
    stats = ViewStats()
    rig = rig if rig is not None else Rig.load(options.rig)
    renderer = Renderer(rig, width=options.width, height=options.height, identity=options.identity)
    source = FrameSubscriber(options.stream, hwm=64, counts=stats)
    sinks: list[Any] = []
    last: np.ndarray | None = None
    try:
        window = Window(options.width * (2 if options.side_by_side else 1), options.height) \
            if options.window else None
        recorder = Recorder(options.record, options.record_fps) if options.record else None
        sinks = [s for s in (window, recorder) if s is not None]
        while not stop.is_set() and (options.frames is None or stats.rendered < options.frames):
            # A window keeps waiting for the stream (the daemon may start later) but must keep handling its events.
            frame = source.latest(WINDOW_POLL_S if window else options.timeout_s)
            if frame is None and window:
                window.pump()
                if window.closed:
                    break
                continue
            if frame is None:
                if stats.rendered == 0:
                    raise OnmodelError(f"no frame from {options.stream} within {options.timeout_s:g} s "
                                       "(is the daemon running and a driver publishing?)")
                log.info("stream quiet for %.1f s: stopping", options.timeout_s)
                break
            t0 = time.perf_counter()
            if options.side_by_side:
                image = side_by_side(renderer.render(frame.raw), renderer.render(frame.corrected),
                                     frame.distance_raw, frame.distance_corrected)
            else:
                image = renderer.render(frame.corrected)
            stats.render_ms.append((time.perf_counter() - t0) * 1000)
            stats.rendered += 1
            last = image
            if recorder:
                recorder.write(image)
            if window:
                window.show(image)
                if window.closed:
                    break
    finally:
        for sink in sinks:
            sink.close()
        source.close()
        renderer.close()
        if options.snapshot is not None and last is not None:
            write_png(options.snapshot, last)
    log.info("view: %d received, %d rendered, %d skipped, %d malformed", stats.received, stats.rendered,
             stats.skipped, stats.malformed)
    return stats


def write_png(path: Path, image: np.ndarray) -> None:
    """Write ``image`` (H, W, 3) uint8 as a PNG."""
    from PIL import Image

    path.parent.mkdir(parents=True, exist_ok=True)
    # Level 1: a third of the default's time (20 vs 60 ms at 512²) for a file 25% larger.
    Image.fromarray(image).save(path, format="PNG", compress_level=1)
