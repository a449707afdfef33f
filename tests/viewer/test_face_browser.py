"""The studio's face in a real browser: headless Chromium (SwiftShader WebGL) loads face_demo.html with a GLB from
``onmodel rig export``, draws a face, and the face changes where it should when weights change."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from onmodel.schema import ARKIT_NAMES
from tests.viewer.browser_helpers import (
    STATIC_DIR,
    canvas_pixels,
    chromium,
    edges_compared,
    png_pixels,
    static_server,
    wait_for_face,
)

BACKGROUND = np.array([0.32, 0.35, 0.40]) * 255


@pytest.fixture(scope="module")
def glb(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("face") / "face.glb"
    subprocess.run([sys.executable, "-m", "onmodel.cli", "rig", "export", "-o", str(out)], check=True,
                   capture_output=True, timeout=300)
    return out


@pytest.fixture(scope="module")
def page(glb: Path):
    with static_server(STATIC_DIR, extra={"/face.glb": glb}) as url, chromium() as browser:
        page = browser.new_page(viewport={"width": 1320, "height": 560})
        errors: list[str] = []
        page.on("pageerror", lambda err: errors.append(str(err)))
        page.goto(url + "/face_demo.html?twin=1")
        wait_for_face(page, 60_000)
        yield page
        assert not errors, errors


def _draw(page, script: str) -> np.ndarray:
    page.evaluate(f"() => {{ {script}; window.face.render(); window.twin.render(); }}")
    return canvas_pixels(page, "#face")


def _face_fraction(image: np.ndarray) -> float:
    """Share of pixels that are not the background."""
    return float((np.abs(image.astype(float) - BACKGROUND).max(axis=2) > 12).mean())


def test_face_is_drawn_and_jaw_open_opens_the_mouth(page) -> None:
    neutral = _draw(page, "window.face.setWeights(new Float32Array(52))")
    assert 0.25 < _face_fraction(neutral) < 0.9, "the canvas shows no face"
    assert neutral.std() > 20  # skin, brows, eyes, lips: not one flat colour
    opened = _draw(page, "window.face.setWeights({jawOpen: 1})")
    h, w = neutral.shape[:2]
    changed = np.abs(opened.astype(int) - neutral.astype(int)).max(axis=2) > 30
    mouth, top = changed[int(h * 0.6):, :], changed[: int(h * 0.35), :]
    assert mouth.mean() > 0.02, "jawOpen did not change the lower face"
    assert top.mean() < 0.002, "jawOpen changed the brows and forehead"
    # Inside the open mouth it is dark (the mouth socket's occlusion), below the closed lips' line.
    lower = opened[int(h * 0.6):, int(w * 0.4): int(w * 0.6)].astype(float).mean(axis=2)
    assert (lower < 70).mean() > 0.05


def test_weights_by_array_and_by_name_agree_and_unknown_names_fail(page) -> None:
    by_name = _draw(page, "window.face.setWeights(new Float32Array(52)); window.face.setWeights({mouthSmileLeft: 1})")
    index = ARKIT_NAMES.index("mouthSmileLeft")
    by_array = _draw(page, f"const w = new Float32Array(52); w[{index}] = 1; window.face.setWeights(w)")
    assert np.array_equal(by_name, by_array)
    message = page.evaluate("() => { try { window.face.setWeights({jawOpenn: 1}); } catch (e) { return e.message; } }")
    assert "jawOpenn is not an ARKit blendshape name" in message
    assert page.evaluate("window.face.channels.length") == 51  # ICT has no tongueOut


def test_three_js_reads_the_names_and_vertices_the_rig_has(page) -> None:
    from onmodel.viewer.paint import style_groups
    from onmodel.viewer.rig import Rig

    rig = Rig.load()
    loaded = page.evaluate("""() => ({
        names: Object.entries(window.face.meshes[0].morphTargetDictionary).sort((a, b) => a[1] - b[1])
                   .map(([name]) => name),
        vertices: window.face.meshes.map((m) => m.geometry.attributes.position.count).sort((a, b) => a - b),
        targets: window.face.meshes.map((m) => m.morphTargetInfluences.length)})""")
    mapped = [n for n in ARKIT_NAMES if n not in rig.unmapped()]
    assert loaded["names"] == mapped + list(rig.identity_names)
    assert loaded["vertices"] == sorted(len(np.unique(t)) for t in style_groups(rig).values())
    assert set(loaded["targets"]) == {len(mapped) + len(rig.identity_names)}


def test_twin_shares_the_download_but_not_the_weights_and_identity_changes_the_face(page) -> None:
    page.evaluate("() => { window.face.setWeights(new Float32Array(52)); window.twin.setWeights({jawOpen: 1}); }")
    left = _draw(page, "")
    right = canvas_pixels(page, "#faces canvas:nth-of-type(2)")
    assert np.abs(left.astype(int) - right.astype(int)).max(axis=2).mean() > 1
    assert page.evaluate("window.face.asset === window.twin.asset")
    other = _draw(page, "window.face.setIdentity(2)")
    assert (np.abs(other.astype(int) - left.astype(int)).max(axis=2) > 30).mean() > 0.01
    back = _draw(page, "window.face.setIdentity(0)")
    assert np.abs(back.astype(int) - left.astype(int)).max() <= 2
    stats = page.evaluate("""async () => {
        for (let i = 0; i < 3; i++) { window.face.render(); await new Promise((r) => setTimeout(r, 50)); }
        return window.face.stats(); }""")
    assert stats["frames"] >= 5 and 1 < stats["fps"] < 25  # three frames 50 ms apart
    page.wait_for_timeout(1100)
    assert page.evaluate("window.face.stats().fps") == 0  # nothing drawn in the last second


def test_draws_only_on_change_coalesced_and_orbits_with_the_mouse(page) -> None:
    page.evaluate("() => { window.face.resetView(); window.face.setWeights(new Float32Array(52)); }")
    page.wait_for_timeout(200)
    idle = page.evaluate("window.face.stats().frames")
    page.wait_for_timeout(300)
    assert page.evaluate("window.face.stats().frames") == idle, "drew with nothing changed"
    drawn = page.evaluate("""() => new Promise((done) => {
        const before = window.face.stats().frames;
        for (let i = 0; i < 5; i++) window.face.setWeights({jawOpen: i / 10});
        requestAnimationFrame(() => requestAnimationFrame(() => done(window.face.stats().frames - before)));
    })""")
    assert drawn == 1, "five changes before a frame should draw once"
    front = canvas_pixels(page, "#face")
    box = page.locator("#face").bounding_box()
    x, y = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
    page.mouse.move(x, y)
    page.mouse.down()
    page.mouse.move(x + 150, y, steps=5)
    page.mouse.up()
    page.wait_for_timeout(200)
    turned = canvas_pixels(page, "#face")
    assert (np.abs(turned.astype(int) - front.astype(int)).max(axis=2) > 30).mean() > 0.05, "the drag did not orbit"
    page.evaluate("window.face.resetView()")


def _data_url_pixels(page, script: str) -> np.ndarray:
    """Run ``script`` (it returns a canvas's data URL) and decode the PNG."""
    return png_pixels(page.evaluate(script))


@pytest.mark.parametrize(("option", "other"), [("morph", "gpu"), ("shading", "pixel")])
def test_cpu_and_gpu_morphing_and_vertex_and_pixel_shading_draw_the_same_face(page, option: str, other: str) -> None:
    weights = {"jawOpen": 0.6, "mouthSmileLeft": 0.8, "eyeBlinkRight": 1.0, "browInnerUp": 0.5, "cheekPuff": 0.3}
    page.evaluate(f"""() => {{
        const canvas = Object.assign(document.createElement("canvas"), {{width: 640, height: 480}});
        window.other = window.face.clone(canvas, {{{option}: "{other}", width: 640, height: 480}});
    }}""")
    try:
        assert page.evaluate(f"[window.face.{option}, window.other.{option}]") == [
            {"morph": "cpu", "shading": "vertex"}[option], other]
        if option == "morph":
            # three.js morphs on the GPU only where the geometry has morph attributes: the CPU face's have none.
            assert page.evaluate("window.face.meshes.every((m) => !m.geometry.morphAttributes.position)")
            assert page.evaluate("window.other.meshes.every((m) => m.geometry.morphAttributes.position.length === 55)")
        else:
            assert page.evaluate("window.face.meshes.filter((m) => m.material.isShaderMaterial).length") == 3
            assert page.evaluate("window.other.meshes.every((m) => m.material.isMeshPhongMaterial)")
        shots = {}
        for name in ("face", "other"):
            shots[name] = _data_url_pixels(page, f"""() => {{ const f = window.{name};
                f.setWeights(new Float32Array(52)); f.setWeights({weights}); f.setIdentity(2); f.render();
                return f.canvas.toDataURL("image/png"); }}""")
        neutral = _data_url_pixels(page, """() => { const f = window.other; f.setWeights(new Float32Array(52));
            f.setIdentity(0); f.render(); return f.canvas.toDataURL("image/png"); }""")
    finally:
        page.evaluate("() => { window.other.dispose(); window.face.setIdentity(0); }")
    ours, theirs = (shots[n].astype(int) for n in ("face", "other"))
    assert (np.abs(theirs - neutral.astype(int)).max(axis=2) > 30).mean() > 0.02, "the weights did not move the face"
    differ = np.abs(ours - theirs).max(axis=2)
    assert differ.mean() < 0.5 and (differ > 8).mean() < 0.001, (differ.mean(), (differ > 8).mean())


def test_software_gl_draws_without_msaa_at_css_pixels_unless_asked(page) -> None:
    renderer = page.evaluate("""() => { const gl = window.face.renderer.getContext();
        const info = gl.getExtension("WEBGL_debug_renderer_info");
        return gl.getParameter(info.UNMASKED_RENDERER_WEBGL); }""")
    assert "SwiftShader" in renderer
    settings = page.evaluate("""() => {
        const asked = window.face.clone(document.createElement("canvas"), {antialias: true, pixelRatio: 2,
                                                                           width: 64, height: 48});
        const of = (f) => [f.renderer.getContext().getContextAttributes().antialias, f.renderer.getPixelRatio(),
                           f.fxaa !== null];
        const result = {default: of(window.face), asked: of(asked)};
        asked.dispose();
        return result; }""")
    # Without MSAA the edges are smoothed by FXAA; with it, not twice.
    assert settings == {"default": [False, 1, True], "asked": [True, 2, False]}
    for option, allowed in (("morph", '"cpu" or "gpu"'), ("shading", '"vertex" or "pixel"')):
        message = page.evaluate(f"""() => {{ try {{ window.face.clone(document.createElement("canvas"),
            {{{option}: "x"}}); }} catch (e) {{ return e.message; }} }}""")
        assert message == f"createFace: {option} must be {allowed}, got x"


def test_fxaa_blends_the_faces_edges_and_leaves_the_rest_as_it_was(page) -> None:
    """The default face (FXAA, software GL) against a clone asked for none, same weights, size and view."""
    shots = page.evaluate("""() => {
        const canvas = Object.assign(document.createElement("canvas"), {width: 640, height: 480});
        const sharp = window.face.clone(canvas, {fxaa: false, width: 640, height: 480});
        const sharper = sharp.clone(document.createElement("canvas"), {width: 64, height: 48});
        const out = {fxaa: [window.face.fxaa !== null, sharp.fxaa !== null, sharper.fxaa !== null]};
        for (const [name, f] of [["smooth", window.face], ["sharp", sharp]]) {
            f.resetView(); f.setWeights(new Float32Array(52)); f.setWeights({jawOpen: 0.4, mouthSmileLeft: 0.6});
            f.setIdentity(0); f.render();
            out[name] = f.canvas.toDataURL("image/png");
        }
        sharp.dispose(); sharper.dispose();
        return out; }""")
    assert shots["fxaa"] == [True, False, False]  # a clone keeps its original's fxaa
    sharp, smooth = png_pixels(shots["sharp"]), png_pixels(shots["smooth"])
    compared = edges_compared(sharp, smooth)
    assert compared["flat_changed"] <= 1, compared
    assert compared["silhouette_blended"] > 0.2, compared  # without FXAA: 0 (each is background or face)
    assert compared["edge_contrast"] < 0.95, compared
