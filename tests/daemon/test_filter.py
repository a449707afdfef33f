"""The frame filter: modes map onto the manifold's projection, smoothing stages, model swaps, validation."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from onmodel.daemon.config import FilterConfig, SmoothingConfig
from onmodel.daemon.filter import FrameFilter
from onmodel.errors import ConfigError
from onmodel.paths import bundled_takes
from onmodel.projector.manifold import Manifold
from onmodel.schema import INDEX
from onmodel.takes import read_take
from onmodel.wire import Mode


@pytest.fixture
def manifold(bundle: Path) -> Manifold:
    return Manifold.load(bundle)


def test_modes(manifold: Manifold) -> None:
    x = np.random.default_rng(0).random(52).astype(np.float32)
    f = FrameFilter(manifold, FilterConfig(), SmoothingConfig())
    c = f(x, 0.0)
    expected, d_raw, d_corr = manifold.project_with_distance(x)
    assert c.mode == Mode.PROJECT
    np.testing.assert_array_equal(c.corrected, expected)
    np.testing.assert_array_equal(c.distance_raw, d_raw)
    f.set_mode("off")
    c = f(x, 0.1)
    assert c.mode == Mode.OFF and np.array_equal(c.corrected, x)
    f.set_mode("blend", 0.3)
    np.testing.assert_allclose(f(x, 0.2).corrected, 0.7 * x + 0.3 * expected, atol=1e-6)
    f.set_pins({"jawOpen": 0.25})
    assert np.array_equal(f(x, 0.3).corrected, manifold.project(x, "blend", 0.3))  # pins only in pinned mode
    f.set_mode("pinned")
    c = f(x, 0.4)
    assert c.mode == Mode.PINNED and c.corrected[INDEX["jawOpen"]] == pytest.approx(0.25, abs=1e-4)


def test_settings_are_validated_before_anything_changes(manifold: Manifold) -> None:
    f = FrameFilter(manifold, FilterConfig(), SmoothingConfig())
    for bad in (lambda: f.set_mode("sideways"), lambda: f.set_mode("blend", 1.5),
                lambda: f.set_pins({"jawOpen": 2.0}), lambda: f.set_smoothing(beta=-1.0)):
        with pytest.raises(ConfigError):
            bad()
    with pytest.raises(ValueError, match="unknown smoothing"):
        f.set_smoothing(speed=3)
    assert f.state()["mode"] == "project" and f.state()["pins"] == {} and f.state()["smoothing"]["beta"] == 0.05


def test_smoothing_before_or_after_projection(manifold: Manifold) -> None:
    rng = np.random.default_rng(1)
    xs = rng.random((30, 52)).astype(np.float32)
    f = FrameFilter(manifold, FilterConfig(mode="off"), SmoothingConfig(enabled=True, stage="after"))
    out = np.array([f(x, i / 60).corrected for i, x in enumerate(xs)])
    assert np.diff(out, axis=0).std() < np.diff(xs, axis=0).std() / 2
    f = FrameFilter(manifold, FilterConfig(), SmoothingConfig(enabled=True, stage="before"))
    for i, x in enumerate(xs):
        c = f(x, i / 60)
        np.testing.assert_array_equal(c.corrected, manifold.project(c.raw))  # raw is the smoothed input
    f = FrameFilter(manifold, FilterConfig(), SmoothingConfig(enabled=True, stage="after"))
    for i, x in enumerate(xs):
        c = f(x, i / 60)
    np.testing.assert_allclose(c.distance_corrected, manifold.distance(c.corrected), atol=1e-6)


def test_swap_model(manifold: Manifold, other_bundle: Path) -> None:
    other = Manifold.load(other_bundle)
    x = np.full(52, 0.4, np.float32)
    f = FrameFilter(manifold, FilterConfig(), SmoothingConfig())
    f.swap_model(other)
    assert f.state()["model"] == other.version
    np.testing.assert_array_equal(f(x, 0).corrected, other.project(x))


def test_state_carries_the_models_natural_band(manifold: Manifold) -> None:
    """One threshold for "natural": the model's band, per region, in the control channel's state."""
    assert FrameFilter(manifold, FilterConfig(), SmoothingConfig()).state()["natural_band"] is None  # no trust region
    default = Manifold.load()
    band = FrameFilter(default, FilterConfig(), SmoothingConfig()).state()["natural_band"]
    assert band == pytest.approx(default.manifest["projection"]["natural_band"])


def test_natural_judges_a_face_by_the_models_band(manifold: Manifold) -> None:
    assert FrameFilter(manifold, FilterConfig(), SmoothingConfig()).natural(np.zeros(2)) is None  # no band
    default = Manifold.load()
    f = FrameFilter(default, FilterConfig(), SmoothingConfig())
    band = np.asarray(default.natural_band())
    assert f.natural(band) is True  # the band itself is still natural
    above = band.copy()
    above[-1] += 1e-3
    assert f.natural(above) is False  # one region past its band is enough
    take = read_take(bundled_takes()[0]).weights[::50]
    out = f(take[0], 0.0)
    assert f.natural(out.distance_corrected) == bool(default.is_natural(out.distance_corrected))


def test_set_channels_reach_the_projection_and_pins_count_as_set(manifold: Manifold) -> None:
    """The merged set mask is the projection's set_channels (the same result as asking the manifold directly);
    pins join it in pinned mode; unknown intent (None) is the projection's own guess."""
    x = np.random.default_rng(3).random(52).astype(np.float32)
    jaw, smile = INDEX["jawOpen"], INDEX["mouthSmileLeft"]
    f = FrameFilter(manifold, FilterConfig(), SmoothingConfig())
    held = np.zeros(52, bool)
    held[jaw] = True
    c = f(x, 0.0, 1 << jaw)
    np.testing.assert_array_equal(c.corrected, manifold.project(x, set_channels=held))
    assert c.set_mask == 1 << jaw
    c = f(x, 0.1, None)
    np.testing.assert_array_equal(c.corrected, manifold.project(x))
    assert c.set_mask is None
    f.set_pins({"mouthSmileLeft": 0.5})
    f.set_mode("pinned")
    c = f(x, 0.2, 1 << jaw)
    assert c.set_mask == (1 << jaw) | (1 << smile)
    held[smile] = True
    np.testing.assert_array_equal(c.corrected, manifold.project(x, pins={"mouthSmileLeft": 0.5}, set_channels=held))
    assert f(x, 0.3, None).set_mask == 1 << smile  # unknown intent, but a pin is known to be set


def test_a_set_slider_over_a_full_face_holds_on_the_bundled_model() -> None:
    """jawOpen 0.62 and mouthSmileLeft 0.86 set over a replayed take's face stay where they were set."""
    take = read_take(bundled_takes()[0])
    f = FrameFilter(Manifold.load(), FilterConfig(), SmoothingConfig())
    jaw, smile = INDEX["jawOpen"], INDEX["mouthSmileLeft"]
    for row in (100, 300, 600):
        x = np.clip(take.weights[row], 0, 1).astype(np.float32)
        x[jaw], x[smile] = 0.62, 0.86
        c = f(x, row / 60, (1 << jaw) | (1 << smile))
        assert abs(c.corrected[jaw] - 0.62) <= 0.05 and abs(c.corrected[smile] - 0.86) <= 0.05, row
