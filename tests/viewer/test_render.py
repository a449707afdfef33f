"""Rendering: a render is a face, and expressions change the right pixels (real offscreen pyrender renders)."""

from __future__ import annotations

import gc
from collections.abc import Iterator

import numpy as np
import pytest

from onmodel.schema import INDEX
from onmodel.viewer.compose import distance_text, side_by_side
from onmodel.viewer.render import BACKGROUND, Renderer, render
from onmodel.viewer.rig import identity_preset


@pytest.fixture(scope="module")
def renderer() -> Iterator[Renderer]:
    with Renderer() as r:
        yield r


def _weights(**channels: float) -> np.ndarray:
    w = np.zeros(52, np.float32)
    for name, value in channels.items():
        w[INDEX[name]] = value
    return w


def _box(r: Renderer, landmarks: range, margin: int = 8, shift: tuple[int, int] = (0, 0),
         weights: np.ndarray | None = None) -> tuple[slice, slice]:
    """Rows and columns around the projected landmarks (Multi-PIE numbering) of the face for ``weights`` (default:
    neutral), grown by ``margin`` pixels."""
    vertices = r.rig.evaluate(weights if weights is not None else np.zeros(52))
    px = r.project(vertices[r.rig.landmarks[list(landmarks)]])
    c0, r0 = np.floor(px.min(axis=0)).astype(int) - margin + np.array(shift)
    c1, r1 = np.ceil(px.max(axis=0)).astype(int) + margin + np.array(shift)
    return slice(max(r0, 0), r1), slice(max(c0, 0), c1)


def _changed(a: np.ndarray, b: np.ndarray, box: tuple[slice, slice]) -> float:
    """Fraction of pixels in ``box`` that differ by more than 8/255 in any channel."""
    diff = np.abs(a[box].astype(int) - b[box].astype(int)).max(axis=2)
    return float((diff > 8).mean())


def _is_skin(img: np.ndarray) -> np.ndarray:
    r, g, b = (img[..., i].astype(int) for i in range(3))
    return (r > 120) & (r > g + 10) & (g > b)


def test_a_render_is_a_face(renderer: Renderer) -> None:
    img = renderer.render(_weights())
    assert img.shape == (512, 512, 3) and img.dtype == np.uint8
    middle = img[180:330, 180:330]
    assert _is_skin(middle).mean() > 0.85  # the face fills the middle of the frame
    background = np.round(np.array(BACKGROUND) * 255)
    assert np.abs(img[5, 5].astype(int) - background).max() <= 1  # and the corners are background
    # The eyes read as eyes: white sclera and a dark pupil inside each eye's landmarks.
    for eye in (range(36, 42), range(42, 48)):
        region = img[_box(renderer, eye, margin=0)]
        assert (region.min(axis=2) > 200).mean() > 0.1
        assert (region.max(axis=2) < 60).any()
    # Painted brows: darker than the skin just above them.
    brow = img[_box(renderer, range(17, 22), margin=0)]
    assert (brow.mean(axis=2) < 110).mean() > 0.2


def test_jaw_open_changes_the_mouth_not_the_forehead(renderer: Renderer) -> None:
    neutral = renderer.render(_weights())
    jaw = renderer.render(_weights(jawOpen=1.0))
    mouth = _box(renderer, range(48, 68))
    forehead = _box(renderer, range(17, 27), margin=0, shift=(0, -70))
    assert _changed(neutral, jaw, mouth) > 0.3
    assert _changed(neutral, jaw, forehead) < 0.005
    # The open mouth shows its dark inside and the teeth.
    inner = jaw[_box(renderer, range(60, 68), margin=0, weights=_weights(jawOpen=1.0))]
    assert (inner.max(axis=2) < 120).mean() > 0.05
    assert (inner.min(axis=2) > 150).mean() > 0.01  # teeth


def test_one_sided_shapes_move_their_own_side(renderer: Renderer) -> None:
    neutral = renderer.render(_weights())
    blink = renderer.render(_weights(eyeBlinkLeft=1.0))
    left_eye, right_eye = _box(renderer, range(42, 48)), _box(renderer, range(36, 42))
    # ARKit's Left is the subject's left: the right-hand side of the image.
    assert left_eye[1].start > 256 > right_eye[1].stop
    assert _changed(neutral, blink, left_eye) > 0.2
    assert _changed(neutral, blink, right_eye) < 0.02
    smile = renderer.render(_weights(mouthSmileLeft=1.0, mouthSmileRight=1.0))
    assert _changed(neutral, smile, _box(renderer, range(48, 60))) > 0.2


def test_head_and_eye_turns_move_the_face_and_leave_no_trace(renderer: Renderer) -> None:
    """Turning the head or the eyes changes the picture; the identity changes nothing, and a turn does not stay in the
    rig's buffers for the next frame."""
    neutral = renderer.render(_weights())
    eye = np.eye(3)
    assert np.array_equal(renderer.render(_weights(), eye, (eye, eye)), neutral)
    c, s = np.cos(0.3), np.sin(0.3)
    yaw = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    eyes = renderer.render(_weights(), None, (yaw, yaw))
    left_eye = _box(renderer, range(42, 48))
    assert _changed(neutral, eyes, left_eye) > 0.05
    assert _changed(neutral, eyes, _box(renderer, range(48, 60))) == 0  # the mouth stays
    assert _changed(neutral, renderer.render(_weights(), yaw), _box(renderer, range(48, 60))) > 0.2
    assert np.array_equal(renderer.render(_weights()), neutral)


def test_batch_and_module_render_agree(renderer: Renderer) -> None:
    rows = np.stack([_weights(), _weights(jawOpen=0.6), _weights(browInnerUp=1.0)])
    batch = renderer.render_batch(rows)
    assert len(batch) == 3
    assert np.array_equal(batch[1], renderer.render(rows[1]))
    assert not np.array_equal(batch[0], batch[2])
    assert np.array_equal(render(rows[2]), batch[2])
    with pytest.raises(ValueError, match=r"\(n, 52\)"):
        renderer.render_batch(rows[0])


def test_closing_one_renderer_leaves_the_others_working(renderer: Renderer) -> None:
    before = renderer.render(_weights(jawOpen=0.5))
    other = Renderer(width=64, height=64)
    assert other.render(_weights()).shape == (64, 64, 3)
    other.close()
    other.close()  # twice is fine
    dropped = Renderer(width=64, height=64)
    dropped.render(_weights())
    del dropped  # dropped without close(): its finaliser must not take the others down either
    gc.collect()
    assert np.array_equal(renderer.render(_weights(jawOpen=0.5)), before)
    assert render(_weights()).shape == (512, 512, 3)  # the module's cached renderer too


def test_identities_are_other_faces(renderer: Renderer) -> None:
    neutral = renderer.render(_weights())
    renderer.set_identity(identity_preset(2, len(renderer.rig.identity_names)))
    try:
        other = renderer.render(_weights())
    finally:
        renderer.set_identity(None)
    assert _changed(neutral, other, (slice(0, 512), slice(0, 512))) > 0.05
    assert _is_skin(other[200:320, 200:320]).mean() > 0.85
    assert np.array_equal(renderer.render(_weights()), neutral)


def test_side_by_side_shows_both_distances() -> None:
    a = np.full((64, 64, 3), 90, np.uint8)
    b = np.full((64, 64, 3), 160, np.uint8)
    img = side_by_side(a, b, np.array([0.2, 0.1, np.nan, np.nan]), np.array([0.05, np.nan, np.nan, np.nan]))
    assert img.shape == (64, 128, 3)
    assert (img[:, 64:][48:] == 160).all() and (img[:, :64][48:] == 90).all()
    assert not (img[:20, :64] == 90).all()  # the caption is drawn
    assert distance_text(np.array([0.3, 0.4, np.nan])) == "d = 0.500 (0.300, 0.400)"
    assert distance_text(np.full(4, np.nan)) == "d = n/a"
