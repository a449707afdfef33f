"""Closed loop through the rig renderer: render the ICT face with known weights, estimate them back, compare.

Order and margins only (Spearman ρ over a sweep, the rise from neutral, which side moved), not exact values: the
estimator was trained on people, not on this rig. The renders also settle the side convention: the rig's
``eyeBlinkLeft`` closes the subject's left eye (the eye on the image's right, ICT's ``_L`` at +x), and MediaPipe's
``eyeBlinkLeft`` is what rises, so MediaPipe's "Left" is ARKit's subject's left and no swap is needed.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import spearmanr

from onmodel.drivers.webcam.models import load_face_models
from onmodel.drivers.webcam.tracker import FaceTracker
from onmodel.schema import INDEX
from tests.drivers.webcam.helpers import render_bgr, rig_renderer

SWEEPS = {"jawOpen": ("jawOpen",), "eyeBlink": ("eyeBlinkLeft", "eyeBlinkRight"),
          "mouthSmile": ("mouthSmileLeft", "mouthSmileRight")}
STEPS = np.linspace(0.0, 1.0, 6)


@pytest.fixture(scope="module")
def renderer():
    yield from rig_renderer((640, 480))


@pytest.fixture(scope="module")
def estimate(renderer):
    tracker = FaceTracker(load_face_models())

    def run(**weights: float) -> np.ndarray:
        frame = render_bgr(renderer, **weights)
        tracker.reset()
        first = tracker.process(frame)
        assert first is not None, f"no face found in the render of {weights}"
        return tracker.process(frame).weights  # the tracked pass, as on every frame of a video but the first

    return run


@pytest.mark.parametrize("sweep", list(SWEEPS))
def test_sweep_is_estimated_in_order_with_a_clear_rise(estimate, sweep):
    channels = SWEEPS[sweep]
    scores = np.array([estimate(**dict.fromkeys(channels, a)) for a in STEPS])
    for name in channels:
        s = scores[:, INDEX[name]]
        rho = spearmanr(STEPS, s).statistic
        assert rho >= 0.9, f"{name}: ρ = {rho:.2f}, scores {np.round(s, 2)}"
        assert s[-1] - s[0] >= 0.3, f"{name}: weight 1 scores {s[-1]:.2f} over neutral {s[0]:.2f}"


@pytest.mark.parametrize("shape", ["eyeBlink", "mouthSmile"])
@pytest.mark.parametrize("side, other", [("Left", "Right"), ("Right", "Left")])
def test_one_sided_shape_moves_its_own_side(estimate, shape, side, other):
    neutral = estimate()
    one_sided = estimate(**{shape + side: 1.0})
    rise = one_sided[INDEX[shape + side]] - neutral[INDEX[shape + side]]
    assert rise >= 0.3
    assert one_sided[INDEX[shape + side]] - one_sided[INDEX[shape + other]] >= 0.2
