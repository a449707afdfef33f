"""Shared pieces of the webcam FACS tests: the astronaut photo, MediaPipe's reference output, test videos.

``scripts/make_webcam_reference.py`` imports ``VARIANTS`` and ``rotated`` from here, so the reference and the tests
see the very same images.
"""

from __future__ import annotations

import functools
import json
import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from onmodel.schema import INDEX, N_CHANNELS

DATA = Path(__file__).resolve().parent / "data"
ASTRONAUT = DATA / "astronaut.png"
REFERENCE = DATA / "astronaut_reference.json"

#: Variant name -> in-plane rotation in degrees (counter-clockwise on screen, about the image centre).
VARIANTS: dict[str, float] = {"upright": 0.0, "rotated_20": 20.0}


def rotated(image: np.ndarray, degrees: float) -> np.ndarray:
    """The image turned about its centre, edges replicated."""
    if degrees == 0.0:
        return image
    h, w = image.shape[:2]
    m = cv2.getRotationMatrix2D((w / 2, h / 2), degrees, 1.0)
    return cv2.warpAffine(image, m, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


@functools.cache
def _astronaut() -> np.ndarray:
    image = cv2.imread(str(ASTRONAUT), cv2.IMREAD_COLOR)
    assert image is not None, ASTRONAUT
    return image


def astronaut(variant: str = "upright") -> np.ndarray:
    """The photo (512, 512, 3) BGR uint8, as a variant of :data:`VARIANTS`; a fresh copy each call."""
    return rotated(_astronaut(), VARIANTS[variant]).copy()


@functools.cache
def reference() -> dict:
    """MediaPipe's own output for each variant: ``landmarks`` (478 × [x, y, z] normalised), ``blendshapes``."""
    return json.loads(REFERENCE.read_text())


def reference_landmarks_px(variant: str) -> np.ndarray:
    """MediaPipe's landmarks for a variant in image pixels, (478, 2)."""
    w, h = reference()["image_size"]
    return np.array(reference()["variants"][variant]["landmarks"])[:, :2] * [w, h]


def on_canvas(image: np.ndarray, dx: int = 64, dy: int = 0, size: tuple[int, int] = (640, 480),
              grey: int = 90) -> np.ndarray:
    """``image`` pasted at (dx, dy) on a grey ``size`` frame (cropped at the frame's edges): a webcam-sized frame."""
    w, h = size
    frame = np.full((h, w, 3), grey, np.uint8)
    ih, iw = image.shape[:2]
    x0, y0 = max(dx, 0), max(dy, 0)
    x1, y1 = min(dx + iw, w), min(dy + ih, h)
    frame[y0:y1, x0:x1] = image[y0 - dy:y1 - dy, x0 - dx:x1 - dx]
    return frame


def write_video(path: Path, frames: list[np.ndarray], fps: float = 30.0) -> Path:
    """Write BGR frames as an MJPG AVI (the codec every OpenCV FFmpeg build has); returns ``path``."""
    h, w = frames[0].shape[:2]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"MJPG"), fps, (w, h))
    assert writer.isOpened(), "OpenCV cannot write MJPG video"
    for frame in frames:
        writer.write(frame)
    writer.release()
    return path


def astronaut_video(path: Path, n: int = 8, fps: float = 30.0, *, blank_after: int | None = None) -> Path:
    """A 640×480 video of the photo drifting right 3 px a frame; frames from ``blank_after`` on are empty."""
    blank = np.full((480, 640, 3), 90, np.uint8)
    frames = [on_canvas(astronaut(), dx=40 + 3 * i) if blank_after is None or i < blank_after else blank
              for i in range(n)]
    return write_video(path, frames, fps)


def rig_renderer(size: tuple[int, int], **options: object) -> Iterator[Any]:
    """For a module fixture: the viewer's renderer of the ICT head at ``size``, closed afterwards; the test skips where
    it cannot render (no pyrender, no EGL, no rig)."""
    try:
        from onmodel.viewer.render import Renderer

        renderer = Renderer(width=size[0], height=size[1], **options)
        renderer.render(np.zeros(N_CHANNELS, np.float32))
    except Exception as err:  # the loop cannot close here
        pytest.skip(f"rig renderer unavailable ({type(err).__name__}: {err})")
    yield renderer
    renderer.close()


def render_bgr(renderer: Any, rotation: np.ndarray | None = None, eyes: np.ndarray | None = None,
               offset: np.ndarray | None = None, **weights: float) -> np.ndarray:
    """A BGR frame of the head with these ARKit ``weights``, the head turned by ``rotation`` and both eyes by
    ``eyes`` (each (3, 3), the rig's frame), the head moved by ``offset`` (cm)."""
    w = np.zeros(N_CHANNELS, np.float32)
    for name, value in weights.items():
        w[INDEX[name]] = value
    rgb = renderer.render(w, rotation, None if eyes is None else (eyes, eyes), offset)
    return cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)


def horizontal_fov(size: tuple[int, int], vertical_fov_deg: float) -> float:
    """The horizontal field of view (degrees) of a ``size`` = (width, height) camera with this vertical one (the
    renderer's camera is given by its vertical one; the pose estimator takes the horizontal)."""
    w, h = size
    return math.degrees(2 * math.atan(math.tan(math.radians(vertical_fov_deg) / 2) * w / h))
