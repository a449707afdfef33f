"""The studio's face in headless Chromium (SwiftShader's software WebGL, as the browser tests run it): GLB size and
export time, load time (fetch + parse, and to the first frame drawn), and frames per second at 640×480 driven by a
bundled take's frames (the best of five interleaved passes) with face.js's defaults (CPU morphing), against
baselines in the same run: three.js's GPU morph targets (`morph: "gpu"`), the same meshes with nothing moving (what
the morphing costs), the defaults before (GPU morphing, MSAA, Phong per pixel), and pyrender offscreen at the same
size (the desktop viewer, viewer/render.py); then what each setting costs (shading, FXAA, MSAA,
preserveDrawingBuffer, pixel ratio, cheaper materials, canvas size). Writes docs/images/face.png (neutral | jawOpen 1
| a take's frame) unless --no-image.

    python benchmarks/studio_face.py [--seconds S] [--size WxH] [--no-knobs] [--no-image]
"""

from __future__ import annotations

import argparse
import base64
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))  # the browser fixtures the tests use

from onmodel.paths import bundled_takes  # noqa: E402
from onmodel.takes import read_take  # noqa: E402
from tests.viewer.browser_helpers import STATIC_DIR, chromium, static_server, wait_for_face  # noqa: E402

ROUNDS = 5

# The faces measured, each a clone of the demo's face on a canvas of its own: name, createFace options, material
# ("" keeps the viewer's look; "lambert"/"basic" are cheaper shadings), size factor, and whether it is driven by the
# take (the static one is the no-morphing baseline: the same plain meshes, nothing moving).
Variant = tuple[str, dict[str, object], str, float, bool]
VARIANTS: list[Variant] = [
    ("cpu", {}, "", 1, True),
    ("gpu", {"morph": "gpu"}, "", 1, True),
    ("static", {}, "", 1, False),
    ("before", {"morph": "gpu", "antialias": True, "shading": "pixel"}, "", 1, True),  # the defaults before
]
# What each renderer setting costs against the defaults (software GL: no MSAA but FXAA, pixel ratio 1, skin and
# sockets lit per vertex).
KNOBS: list[Variant] = [
    ("shading: 'pixel' (all Phong)", {"shading": "pixel"}, "", 1, True),
    ("fxaa: false (no edge smoothing)", {"fxaa": False}, "", 1, True),
    ("antialias (MSAA instead of FXAA)", {"antialias": True}, "", 1, True),
    ("preserveDrawingBuffer", {"preserveDrawingBuffer": True}, "", 1, True),
    ("pixelRatio 2", {"pixelRatio": 2}, "", 1, True),
    ("MeshLambert", {}, "lambert", 1, True),
    ("MeshBasic (unlit)", {}, "basic", 1, True),
    ("half size", {}, "", 0.5, True),
    ("double size", {}, "", 2, True),
]

SETUP_SCRIPT = """async ([variants, width, height]) => {
  const THREE = await import("three");  // the page's import map resolves it to the vendored copy
  const cheaper = {lambert: THREE.MeshLambertMaterial, basic: THREE.MeshBasicMaterial};
  window.bench = {};
  for (const [name, options, material, scale] of variants) {
    const canvas = document.createElement("canvas");
    const w = Math.round(width * scale), h = Math.round(height * scale);
    Object.assign(canvas.style, {width: `${w}px`, height: `${h}px`});
    document.getElementById("faces").append(canvas);
    const face = window.face.clone(canvas, {...options, width: w, height: h});
    if (material) {
      const made = new Map();
      for (const mesh of face.meshes) {
        const m = mesh.material;
        if (!made.has(m)) made.set(m, new cheaper[material]({color: m.color, vertexColors: true,
          transparent: m.transparent, depthWrite: m.depthWrite, side: m.side}));
        mesh.material = made.get(m);
      }
    }
    window.bench[name] = face;
  }
}"""

# Draw one face for `seconds`, each frame with the next take frame's weights (unless static) and read back (one
# pixel: the draw is finished before the next starts; an animation-frame loop was seen starving for minutes in
# headless Chromium on a loaded machine).
FPS_SCRIPT = """([name, frames, seconds, animate]) => {
  const face = window.bench[name];
  const gl = face.renderer.getContext();
  const pixel = new Uint8Array(4);
  const draw = (i) => {
    if (animate) face.setWeights(frames[i % frames.length]);
    face.render();
    gl.readPixels(0, 0, 1, 1, gl.RGBA, gl.UNSIGNED_BYTE, pixel);
  };
  draw(0);
  let n = 0;
  const t0 = performance.now();
  while (performance.now() - t0 < seconds * 1000) draw(++n);
  return n / ((performance.now() - t0) / 1000);
}"""


# Page times from navigation start (ms): the scripts fetched, the GLB fetched, createFace done (fetch + parse +
# materials), and the first frame drawn to the end (gl.finish: shaders compiled, morph textures uploaded).
TIMING_SCRIPT = """() => {
  window.face.renderer.getContext().finish();
  const first = performance.now();
  const entry = (name) => performance.getEntriesByType("resource").find((e) => e.name.endsWith(name));
  const glb = entry("/face.glb");
  return {scripts_ms: entry("/three.core.js").responseEnd, glb_fetch_ms: glb.responseEnd - glb.startTime,
          load_ms: window.faceLoadMs, first_frame_ms: first};
}"""


def browser_figures(glb: Path, frames: np.ndarray, seconds: float, width: int, height: int,
                    image: Path | None, knobs: bool) -> dict[str, float]:
    out: dict[str, float] = {}
    weights = frames.tolist()
    with static_server(STATIC_DIR, extra={"/face.glb": glb}) as url, chromium() as browser:
        loads = []
        for _ in range(3):  # a fresh page each time: nothing cached in the page, the best of three on a shared box
            page = browser.new_page(viewport={"width": width + 40, "height": height + 120})
            page.goto(url + "/face_demo.html")
            wait_for_face(page, 120_000)
            loads.append(page.evaluate(TIMING_SCRIPT))
            page.close()
            print(f"  page load {len(loads)}: {loads[-1]}", flush=True)
        best = min(loads, key=lambda t: t["first_frame_ms"])
        out.update(best)

        page = browser.new_page(viewport={"width": 3 * width + 40, "height": height + 120})
        page.goto(url + "/face_demo.html")
        wait_for_face(page, 120_000)
        variants = VARIANTS + (KNOBS if knobs else [])
        page.evaluate(SETUP_SCRIPT, [[v[:4] for v in variants], width, height])
        # Alternate the faces, the best pass of each: all meet the same load on this shared machine.
        fps = dict.fromkeys((v[0] for v in variants), 0.0)
        for _ in range(ROUNDS):
            for name, _options, _material, _scale, animate in variants:
                fps[name] = max(fps[name], page.evaluate(FPS_SCRIPT, [name, weights, seconds, animate]))
            print("  fps pass (best so far): " + ", ".join(f"{k} {v:.1f}" for k, v in fps.items()), flush=True)
        out.update({f"fps {name}": value for name, value in fps.items()})
        if image is not None:
            shots = []
            for script in ("window.face.setWeights(new Float32Array(52))", "window.face.setWeights({jawOpen: 1})",
                           f"window.face.setWeights({weights[len(weights) // 2]})"):
                # The canvas's own pixels (the demo keeps its drawing buffer): an element screenshot waits for the
                # page to settle, which an unthrottled animation-frame loop may never let it do.
                url_data = page.evaluate(f"() => {{ {script}; window.face.render(); "
                                         "return window.face.canvas.toDataURL('image/png'); }")
                shots.append(base64.b64decode(url_data.split(",", 1)[1]))
            _write_strip(shots, image)
        page.close()
    return out


def _write_strip(pngs: list[bytes], path: Path) -> None:
    import io

    from PIL import Image

    images = [Image.open(io.BytesIO(p)).convert("RGB") for p in pngs]
    strip = Image.new("RGB", (sum(i.width for i in images), images[0].height))
    x = 0
    for i in images:
        strip.paste(i, (x, 0))
        x += i.width
    path.parent.mkdir(parents=True, exist_ok=True)
    strip.save(path, optimize=True)


def pyrender_fps(frames: np.ndarray, seconds: float, width: int, height: int) -> float:
    from onmodel.viewer.render import Renderer

    best = 0.0
    with Renderer(width=width, height=height) as r:
        r.render(frames[0])
        for _ in range(ROUNDS):
            n, t0 = 0, time.perf_counter()
            while time.perf_counter() - t0 < seconds:
                r.render(frames[n % len(frames)])
                n += 1
            best = max(best, n / (time.perf_counter() - t0))
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=1.0, help="drawing time of one fps pass")
    parser.add_argument("--size", default="640x480")
    parser.add_argument("--no-image", action="store_true", help="do not write docs/images/face.png")
    parser.add_argument("--no-knobs", dest="knobs", action="store_false",
                        help="skip the renderer settings' costs (antialias, pixel ratio, materials, sizes)")
    args = parser.parse_args()
    width, height = (int(x) for x in args.size.split("x"))
    frames = read_take(bundled_takes()[0]).weights[:300].astype(np.float32)
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores; {width}x{height}, "
          f"{len(frames)} take frames")
    glb = Path(tempfile.mkdtemp(prefix="omface")) / "face.glb"
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "onmodel.cli", "rig", "export", "-o", str(glb)], check=True,
                   capture_output=True)
    export_s = time.perf_counter() - t0
    image = None if args.no_image else REPO / "docs" / "images" / "face.png"
    b = browser_figures(glb, frames, args.seconds, width, height, image, args.knobs)
    fps_pyrender = pyrender_fps(frames, args.seconds, width, height)
    print(f"GLB: {glb.stat().st_size / 1e6:.2f} MB, exported in {export_s:.2f} s (a cold onmodel process)")
    print(f"load in headless Chromium (best of 3 fresh pages): GLB fetch {b['glb_fetch_ms']:.0f} ms, "
          f"fetch + parse + materials {b['load_ms']:.0f} ms (aim <= 1000 ms); from navigation: three.js "
          f"fetched at {b['scripts_ms']:.0f} ms, first frame drawn at {b['first_frame_ms']:.0f} ms")
    cpu, gpu, static, before = b["fps cpu"], b["fps gpu"], b["fps static"], b["fps before"]
    print(f"face driven by the take, morphing on the CPU (default): {cpu:6.1f} fps (aim >= 30)")
    print(f"same, three.js's GPU morph targets (morph: 'gpu'):      {gpu:6.1f} fps -> CPU / GPU {cpu / gpu:.2f}x")
    print(f"same meshes, nothing moving (baseline):                 {static:6.1f} fps "
          f"-> CPU morphing keeps {cpu / static:.2f}x of it, GPU morphing {gpu / static:.2f}x")
    print(f"the defaults before (GPU, MSAA, Phong):                 {before:6.1f} fps -> now {cpu / before:.2f}x")
    print(f"pyrender offscreen, viewer/render.py (baseline):        {fps_pyrender:6.1f} fps "
          f"-> browser / pyrender {cpu / fps_pyrender:.2f}x")
    for name, *_ in KNOBS if args.knobs else []:
        print(f"  with {name + ',':36} CPU morphing: {b['fps ' + name]:6.1f} fps -> {b['fps ' + name] / cpu:.2f}x "
              "the default")
    if image is not None:
        print(f"wrote {image.relative_to(REPO)}")


if __name__ == "__main__":
    main()
