"""``onmodel view`` on real streams: the real daemon fed by the real replay driver, each its own process."""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import zmq
from PIL import Image

from onmodel.paths import bundled_takes
from onmodel.viewer.view import ViewOptions, run_view
from onmodel.wire import CorrectedFrame


def _env(runtime: Path) -> dict[str, str]:
    return dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1", XDG_RUNTIME_DIR=str(runtime),
                PYTHONUNBUFFERED="1")


def _onmodel(*args: str) -> list[str]:
    return [sys.executable, "-m", "onmodel.cli", *args]


@pytest.fixture(scope="module")
def daemon_stream() -> Iterator[str]:
    """The output endpoint of a real ``onmodel daemon`` that a real ``onmodel drive replay`` feeds (looping)."""
    sock_dir = Path(tempfile.mkdtemp(prefix="omv", dir="/tmp"))  # ipc paths must stay short
    inp, out, ctl = (f"ipc://{sock_dir}/{n}" for n in ("in", "out", "ctl"))
    env = _env(sock_dir)
    log = (sock_dir / "procs.log").open("wb")
    procs = [
        subprocess.Popen(_onmodel("daemon", "--input-endpoint", inp, "--output-endpoint", out, "--control-endpoint",
                                  ctl, "--no-osc"),
                         stdout=log, stderr=log, env=env),
        subprocess.Popen(_onmodel("drive", "replay", str(bundled_takes()[0]), "--loop", "--input", inp,
                                  "--control", ctl), stdout=log, stderr=log, env=env),
    ]
    try:
        yield out
    finally:
        for p in procs:
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
        log.close()


def test_view_renders_the_daemon_stream_to_a_snapshot(daemon_stream: str, tmp_path: Path) -> None:
    snap = tmp_path / "face.png"
    done = subprocess.run(_onmodel("view", "--output-endpoint", daemon_stream, "--side-by-side", "--snapshot",
                                   str(snap), "--frames", "3", "--timeout", "30", "--no-window"),
                          capture_output=True, text=True, env=_env(tmp_path), timeout=120)
    assert done.returncode == 0, done.stderr
    assert "3 frames rendered" in done.stdout
    img = np.asarray(Image.open(snap).convert("RGB"))
    assert img.shape == (512, 1024, 3)
    for half in (img[:, :512], img[:, 512:]):  # raw | corrected: a face on each side
        middle = half[200:320, 200:320].astype(int)
        assert ((middle[..., 0] > 120) & (middle[..., 0] > middle[..., 2] + 20)).mean() > 0.85


def test_view_records_a_video(daemon_stream: str, tmp_path: Path) -> None:
    pytest.importorskip("imageio_ffmpeg")
    import imageio.v3 as iio

    video = tmp_path / "face.mp4"
    stats = run_view(ViewOptions(stream=daemon_stream, record=video, frames=4, timeout_s=30, width=256,
                                 height=256))
    assert stats.rendered == 4
    frames = list(iio.imiter(video))
    assert len(frames) == 4 and frames[0].shape == (256, 256, 3)


def test_malformed_messages_are_counted_and_dropped(tmp_path: Path) -> None:
    endpoint = f"ipc://{tempfile.mkdtemp(prefix='omv', dir='/tmp')}/pub"
    ctx = zmq.Context()
    pub = ctx.socket(zmq.PUB)
    pub.bind(endpoint)
    frame = CorrectedFrame(source="test", seq=1, raw=np.zeros(52), corrected=np.full(52, 0.2),
                           distance_raw=[0.1, 0.2], distance_corrected=[0.05, 0.1])
    stop = threading.Event()

    def publish() -> None:  # garbage then a good frame, over and over, until the viewer has what it needs
        while not stop.is_set():
            pub.send(b"garbage")
            pub.send(frame.to_bytes()[:-4])  # truncated
            time.sleep(0.02)
            pub.send(frame.to_bytes())
            time.sleep(0.05)

    thread = threading.Thread(target=publish, daemon=True)
    thread.start()
    try:
        snap = tmp_path / "s.png"
        stats = run_view(ViewOptions(stream=endpoint, snapshot=snap, frames=2, timeout_s=10, width=128,
                                     height=128))
    finally:
        stop.set()
        thread.join()
        pub.close()
        ctx.term()
    assert stats.rendered == 2 and stats.malformed >= 2
    assert Image.open(snap).size == (128, 128)


def test_no_stream_is_a_clear_error(tmp_path: Path) -> None:
    endpoint = f"ipc://{tempfile.mkdtemp(prefix='omv', dir='/tmp')}/nobody"
    done = subprocess.run(_onmodel("view", "--stream", endpoint, "--snapshot", str(tmp_path / "x.png"),
                                   "--timeout", "0.5", "--no-window"),
                          capture_output=True, text=True, env=_env(tmp_path), timeout=60)
    assert done.returncode == 2
    assert "no frame from" in done.stderr and "Traceback" not in done.stderr
    assert not (tmp_path / "x.png").exists()


def test_nothing_to_show_is_a_clear_error(tmp_path: Path) -> None:
    env = {k: v for k, v in _env(tmp_path).items() if k != "DISPLAY"}
    done = subprocess.run(_onmodel("view", "--timeout", "0.5"), capture_output=True, text=True, env=env,
                          timeout=60)
    assert done.returncode == 2 and "--snapshot" in done.stderr and "Traceback" not in done.stderr


WINDOW_CHECK = """
import numpy as np, pyglet
from pyglet import gl
from onmodel.viewer.render import Renderer
from onmodel.viewer.view import Window
r = Renderer(width=128, height=128)
img = r.render(np.zeros(52, np.float32))
w = Window(128, 128)
w.show(img)
w._window.switch_to()
w._window.clear()
pyglet.image.ImageData(128, 128, "RGB", np.ascontiguousarray(img[::-1]).tobytes()).blit(0, 0)
out = (gl.GLubyte * (128 * 128 * 3))()
gl.glReadPixels(0, 0, 128, 128, gl.GL_RGB, gl.GL_UNSIGNED_BYTE, out)
shown = np.frombuffer(bytes(out), np.uint8).reshape(128, 128, 3)[::-1]
assert np.array_equal(shown, img), "the window differs from the offscreen render"
assert (r.render(np.eye(52, dtype=np.float32)[17]) != img).any()  # EGL rendering still works beside the window
w.close()
r.close()
print("ok")
"""


def test_window_shows_the_offscreen_render(tmp_path: Path) -> None:
    """With a display (a real X server: Xvfb), the window shows exactly the offscreen render."""
    import shutil

    xvfb = shutil.which("Xvfb")
    if xvfb is None:
        pytest.skip("Xvfb is not installed (apt install xvfb)")
    display = f":{90 + os.getpid() % 100}"
    server = subprocess.Popen([xvfb, display, "-screen", "0", "640x480x24"], stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL)
    try:
        time.sleep(1.0)
        done = subprocess.run([sys.executable, "-c", WINDOW_CHECK], capture_output=True, text=True,
                              env=dict(_env(tmp_path), DISPLAY=display), timeout=120)
    finally:
        server.terminate()
        server.wait(timeout=10)
    assert done.returncode == 0 and "ok" in done.stdout, done.stderr
