"""The studio in headless Chromium (SwiftShader's software WebGL) against a real daemon and refinement service: how
long until the page shows what the user did.

- slider moved -> the daemon's corrected value drawn (the red bar, in the page's next animation frame): the page's
  input event to the end of the requestAnimationFrame callback that drew it; target p95 <= 30 ms;
- refinement drag -> face drawn: a pointer move over the map to the refined face drawn with the decoded weights
  (the worker's draw, or the page's animation frame without one); target p95 <= 60 ms;
- "Refine" click -> the distance map drawn; target <= 1 s;
- the face while a replay drives the daemon: faces drawn a second in the main view; target >= 20.

Four pages in the same run: the studio as it is (faces drawn in a worker on OffscreenCanvases), the same page with
its faces on the main thread (``?main-thread``), the way it drew before, as the baseline, the page without its
faces' FXAA pass (``?no-fxaa``: what the edge smoothing costs, printed as a ratio), and the page drawing the main
face during a drag over the map too (``?all-faces-while-dragging``, as it did before it let that face wait: the drag's
baseline, printed as a ratio). Baselines within each page:
the bare WebSocket round trip (a ``ping``) for the slider and the drag, the corrected frames a second the page
receives for the face, and the refinement service's own ``embed`` round trip (REQ/REP from Python, same face and
options) for the Refine click.

    python benchmarks/studio_latency.py [--moves 200] [--refines 5] [--replay-s 6] [--cpu-compositing]
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402

from onmodel.net import JsonRequester  # noqa: E402

CHROMIUM_ARGS = ["--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist"]
#: The page as it is, the baseline (its faces drawn on the main thread), the page without its faces' edge smoothing
#: (what the FXAA pass costs), and the page drawing every face during a map drag; each with whether its main face
#: says it smooths.
PAGES = {"faces in a worker": ("", True), "faces on the main thread (baseline)": ("&main-thread=1", True),
         "faces in a worker, no FXAA": ("&no-fxaa=1", False),
         "faces in a worker, every face drawn during a drag": ("&all-faces-while-dragging=1", True)}

# In the page: move a slider `n` times, 20-40 ms apart, each time waiting until the page has drawn its answer.
SLIDERS_JS = """async n => {
  const m = window.studio.metrics, el = document.querySelector('.slider[data-name=jawOpen] input');
  const seen = () => new Promise(r => { const k = m.slider.length; const t = () => m.slider.length > k ? r() :
    setTimeout(t, 1); t(); });
  m.slider.length = 0;
  m.sliderArrived.length = 0;
  for (let i = 0; i < n; i++) {
    const got = seen();
    el.value = String(0.2 + 0.6 * ((i * 37) % 100) / 100);
    el.dispatchEvent(new Event('input', {bubbles: true}));
    await got;
    await new Promise(r => setTimeout(r, 20 + (i % 3) * 10));
  }
  return m.slider.slice();
}"""
# In the page: a drag over the map, one pointer move per animation frame, waiting for each decoded face.
DRAG_JS = """async n => {
  const m = window.studio.metrics, map = document.getElementById('map'), r = map.getBoundingClientRect();
  const at = (i) => ({clientX: r.left + r.width * (0.3 + 0.4 * ((i * 13) % 50) / 50),
                      clientY: r.top + r.height * (0.3 + 0.4 * ((i * 7) % 50) / 50), pointerId: 1, bubbles: true});
  const seen = () => new Promise(res => { const k = m.decode.length; const t = () => m.decode.length > k ? res() :
    setTimeout(t, 1); t(); });
  m.decode.length = 0;
  let got = seen();
  map.dispatchEvent(new PointerEvent('pointerdown', at(0)));
  await got;
  for (let i = 1; i < n; i++) {
    got = seen();
    map.dispatchEvent(new PointerEvent('pointermove', at(i)));
    await got;
    await new Promise(res => requestAnimationFrame(res));
  }
  map.dispatchEvent(new PointerEvent('pointerup', at(n)));
  return m.decode.slice();
}"""
ECHO_JS = """async n => { const m = window.studio.metrics; m.echo.length = 0;
  for (let i = 0; i < n; i++) await window.studio.echo(); return m.echo.slice(); }"""
# In the page: faces drawn in the main view and corrected frames received, over `ms` milliseconds.
RATES_JS = """async ms => { const f = window.studio.faces.main, m = window.studio.metrics;
  const faces0 = f.stats().frames, frames0 = m.frames, t0 = performance.now();
  await new Promise(r => setTimeout(r, ms));
  const s = (performance.now() - t0) / 1000;
  return {face: (f.stats().frames - faces0) / s, frames: (m.frames - frames0) / s}; }"""


def endpoints(folder: Path) -> dict[str, str]:
    return {role: f"ipc://{folder}/{role}" for role in ("control", "input", "output", "refine")}


def start_studio(folder: Path) -> tuple[subprocess.Popen[str], str]:
    """``onmodel studio`` (which starts the daemon and the refinement service) on private endpoints; its URL."""
    from onmodel.viewer.studio.launch import start_child

    return start_child(["--port", "0", "--db", str(folder / "bm.sqlite"),
                        *[a for role, ep in endpoints(folder).items() for a in (f"--{role}", ep)]],
                       dict(os.environ, XDG_RUNTIME_DIR=str(folder)))


def start_replay(folder: Path) -> subprocess.Popen[bytes]:
    """A bundled take replayed in a loop into the studio's daemon."""
    from onmodel.paths import bundled_takes

    eps = endpoints(folder)
    return subprocess.Popen([sys.executable, "-m", "onmodel.cli", "drive", "replay", str(bundled_takes()[0]), "--loop",
                             "--input", eps["input"], "--control", eps["control"]], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, env=dict(os.environ, XDG_RUNTIME_DIR=str(folder)))


def stats(ms: list[float]) -> str:
    a = np.asarray(ms)
    return f"p50 {np.percentile(a, 50):6.1f} ms  p95 {np.percentile(a, 95):6.1f} ms  (n={len(a)})"


def bare_embed_s(endpoint: str, face: list[float], repeats: int) -> list[float]:
    from onmodel.viewer.studio.server import EMBED_GRID, EMBED_SIZE

    times = []
    with JsonRequester(endpoint, 30.0) as req:
        for _ in range(repeats):
            t0 = time.perf_counter()
            req.request({"op": "embed", "face": face, "size": EMBED_SIZE, "grid": EMBED_GRID})
            times.append(time.perf_counter() - t0)
    return times


def measure(p: Any, chromium: str, flags: list[str], url: str, fxaa: bool, folder: Path, args: argparse.Namespace
            ) -> dict[str, Any]:
    """One browser with ``flags`` on the page at ``url`` (whose face smooths its edges if ``fxaa``): every figure of
    the page, in ms (rates a second)."""
    browser = p.chromium.launch(executable_path=chromium, args=flags)
    page = browser.new_context(viewport={"width": 1280, "height": 800}).new_page()
    page.goto(url)
    page.wait_for_function("() => window.studio && window.studio.state.connected && "
                           "window.studio.state.channels.length === 52", timeout=60_000)
    page.wait_for_function("() => window.studio.faces || window.studio.faceError", timeout=120_000)
    if page.evaluate("() => window.studio.faceError || null"):
        raise SystemExit(f"the page drew no face: {page.evaluate('() => window.studio.faceError')}")
    if page.evaluate("() => Boolean(window.studio.faces.main.fxaa)") != fxaa:
        raise SystemExit(f"{url}: the face should {'' if fxaa else 'not '}smooth its edges (FXAA)")
    out: dict[str, Any] = {"echo": page.evaluate(ECHO_JS, args.moves)}
    out["slider"] = page.evaluate(SLIDERS_JS, args.moves)
    out["arrived"] = page.evaluate("() => window.studio.metrics.sliderArrived.slice()")
    out["echo"] += page.evaluate(ECHO_JS, args.moves)
    out["face"] = page.evaluate("() => Array.from(window.studio.state.frame.corrected)")
    out["refine"] = []
    for _ in range(args.refines):
        n = page.evaluate("() => window.studio.metrics.refine.length")
        page.click("#refine")
        page.wait_for_function(f"() => window.studio.metrics.refine.length > {n}", timeout=60_000)
        out["refine"].append(page.evaluate("() => window.studio.metrics.refine.at(-1)"))
        page.wait_for_timeout(300)
    out["drag"] = page.evaluate(DRAG_JS, args.moves)
    out["draw"] = page.evaluate("() => window.studio.metrics.draw.slice()")
    replay = start_replay(folder)
    try:
        page.wait_for_function("() => window.studio.state.frame && window.studio.state.frame.mask.length > 40",
                               timeout=60_000)
        page.click("#reset")  # the replay's face, not the drag's held one
        page.wait_for_timeout(1000)
        out["rates"] = page.evaluate(RATES_JS, int(1000 * args.replay_s))
    finally:
        replay.terminate()
        replay.wait(timeout=10)
    browser.close()
    return out


def report(name: str, m: dict[str, Any], embed: list[float]) -> None:
    def verdict(ms: list[float], limit: float) -> str:
        return f"target p95 <= {limit:g} ms: {'met' if np.percentile(ms, 95) <= limit else 'NOT met'}"

    base = np.percentile(m["echo"], 95)
    print(f"== Chromium, {name}")
    print(f"WebSocket echo (baseline)          {stats(m['echo'])}")
    print(f"slider -> corrected value drawn    {stats(m['slider'])}  p95 {np.percentile(m['slider'], 95) / base:.1f}x "
          f"echo ({verdict(m['slider'], 30)})")
    print(f"  of which: the corrected frame in {stats(m['arrived'])}")
    print(f"refinement drag -> face drawn      {stats(m['drag'])}  p95 {np.percentile(m['drag'], 95) / base:.1f}x "
          f"echo ({verdict(m['drag'], 60)})")
    refine = m["refine"]
    print(f"Refine click -> map drawn          {stats(refine)}  median {np.median(refine) / np.median(embed):.2f}x "
          f"the bare embed (target <= 1 s: {'met' if max(refine) <= 1000 else 'NOT met'}, worst {max(refine):.0f} ms)")
    print(f"page draw (bars, distances)        {stats(m['draw'])}")
    r = m["rates"]
    print(f"face while a replay drives it      {r['face']:5.1f} frames/s of {r['frames']:.1f} corrected frames/s "
          f"received ({r['face'] / max(r['frames'], 1e-9):.2f}x; target >= 20 frames/s: "
          f"{'met' if r['face'] >= 20 else 'NOT met'})")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--moves", type=int, default=200, help="slider moves and drag steps (default: 200)")
    parser.add_argument("--refines", type=int, default=5, help="Refine clicks (default: 5)")
    parser.add_argument("--replay-s", type=float, default=6.0, help="seconds the face is watched under a replay")
    parser.add_argument("--cpu-compositing", action="store_true",
                        help="composite on the CPU (--disable-gpu-compositing; WebGL still on SwiftShader)")
    args = parser.parse_args()
    flags = [*CHROMIUM_ARGS, *(["--disable-gpu-compositing"] if args.cpu_compositing else [])]
    chromium = shutil.which("chromium")
    if chromium is None:
        raise SystemExit("needs Debian's chromium (apt-get install chromium)")
    from playwright.sync_api import sync_playwright

    folder = Path(tempfile.mkdtemp(prefix="omb", dir="/tmp"))
    proc, url = start_studio(folder)
    try:
        with sync_playwright() as p:
            # A short pass first, its figures dropped: the services' first requests (imports, the first fits) are
            # slow and would otherwise fall on whichever page comes first.
            measure(p, chromium, flags, url, True, folder, argparse.Namespace(moves=20, refines=1, replay_s=1.0))
            runs = {name: measure(p, chromium, flags, url + query, fxaa, folder, args)
                    for name, (query, fxaa) in PAGES.items()}
        face = next(iter(runs.values()))["face"]
        embed = [1000 * s for s in bare_embed_s(f"ipc://{folder}/refine", face, args.refines)]
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=30)
        shutil.rmtree(folder, ignore_errors=True)
    print(f"refine service embed (baseline)    {stats(embed)}  (REQ/REP from Python, same face and options)")
    print(f"Chromium flags: {' '.join(flags)}")
    for name, m in runs.items():
        report(name, m, embed)
    smooth, sharp = runs["faces in a worker"], runs["faces in a worker, no FXAA"]
    fps_on, fps_off = smooth["rates"]["face"], sharp["rates"]["face"]
    print(f"FXAA on / off (faces in a worker): face under a replay {fps_on:.1f} / {fps_off:.1f} frames/s "
          f"({fps_on / max(fps_off, 1e-9):.2f}x), "
          + ", ".join(f"{label} p95 {np.percentile(smooth[k], 95):.0f} / {np.percentile(sharp[k], 95):.0f} ms "
                      f"({np.percentile(smooth[k], 95) / np.percentile(sharp[k], 95):.2f}x)"
                      for label, k in (("slider", "slider"), ("drag", "drag"))))
    every = runs["faces in a worker, every face drawn during a drag"]["drag"]
    print(f"main face waiting during a map drag / drawn too: drag -> face p95 {np.percentile(smooth['drag'], 95):.0f}"
          f" / {np.percentile(every, 95):.0f} ms ({np.percentile(smooth['drag'], 95) / np.percentile(every, 95):.2f}x)"
          f", p50 {np.percentile(smooth['drag'], 50):.0f} / {np.percentile(every, 50):.0f} ms")
    print(f"load average while measured: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    return 0


if __name__ == "__main__":
    sys.exit(main())
