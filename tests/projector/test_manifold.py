"""The run-time projection (onmodel.projector.manifold): properties on bundles of known weights, then the
committed default model on the held-out blocks of the real corpus."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from onmodel.errors import BundleError
from onmodel.paths import bundled_takes
from onmodel.projector import manifold as manifold_module
from onmodel.projector.bundle import DEFAULT_MODEL_DIR, RegionSpec, load_bundle
from onmodel.projector.manifold import PIN_WEIGHT, Manifold
from onmodel.schema import DEFAULT_REGIONS, INDEX, N_CHANNELS
from onmodel.takes import read_takes
from tests.projector.projector_helpers import write_bundle

GAZE = np.array([INDEX[n] for n in DEFAULT_REGIONS["gaze"]])


def reference_project(bundle_dir, x: np.ndarray) -> np.ndarray:
    """Textbook float64 forward pass from the raw bundle: per region, ReLU hidden layers, sigmoid output."""
    manifest, weights = load_bundle(bundle_dir)
    x = np.clip(np.asarray(x, np.float64), 0, 1)
    out = x.copy()
    for r in manifest["regions"]:
        idx = [INDEX[c] for c in r["channels"]]
        h = x[..., idx]
        for (w, b), layer in zip(weights[r["name"]], r["layers"], strict=True):
            h = h @ w.astype(np.float64) + b
            h = {"relu": lambda a: np.maximum(a, 0), "linear": lambda a: a,
                 "sigmoid": lambda a: 1 / (1 + np.exp(-a))}[layer["activation"]](h)
        out[..., idx] = h
    return out


@pytest.fixture
def model(bundle_dir) -> Manifold:
    return Manifold.load(bundle_dir)


@pytest.fixture
def faces() -> np.ndarray:
    return np.random.default_rng(7).uniform(0, 1, size=(64, N_CHANNELS)).astype(np.float32)


def test_load_exposes_manifest_version_and_regions(model, bundle_dir):
    assert model.regions == ("top", "bottom")
    assert model.version == model.manifest["weights_sha256"][:12] and len(model.version) == 12
    assert [INDEX[n] for n in DEFAULT_REGIONS["top"]] == list(model.region_indices("top"))
    assert model.latent_dim("top") == 4 and model.latent_dim("bottom") == 7
    assert model.path == bundle_dir


def test_projection_matches_a_textbook_forward_pass(model, bundle_dir, faces):
    np.testing.assert_allclose(model.project(faces), reference_project(bundle_dir, faces), atol=2e-6)
    np.testing.assert_allclose(model.project(faces[0]), reference_project(bundle_dir, faces[0]), atol=2e-6)


def test_fused_regions_of_different_depths_and_activations(tmp_path, faces):
    specs = [RegionSpec("top", DEFAULT_REGIONS["top"], (9, 3, 9, 5), encoder_layers=2, hidden_activation="linear"),
             RegionSpec("mouth", DEFAULT_REGIONS["bottom"][:10], (6,)),
             RegionSpec("bottom", DEFAULT_REGIONS["bottom"][10:], (12, 7, 12))]
    path = write_bundle(tmp_path / "mixed", specs, seed=5)
    model = Manifold.load(path)
    assert model.regions == ("top", "mouth", "bottom")
    np.testing.assert_allclose(model.project(faces), reference_project(path, faces), atol=2e-6)
    np.testing.assert_allclose(model.project(faces[3]), reference_project(path, faces[3]), atol=2e-6)
    for region in model.regions:
        idx = model.region_indices(region)
        np.testing.assert_allclose(model.decode(model.encode(faces, region), region), model.project(faces)[:, idx],
                                   atol=2e-6)


def test_shapes_and_dtypes(model, faces):
    assert model.project(faces).shape == (64, 52) and model.project(faces).dtype == np.float32
    assert model.project(faces[0]).shape == (52,)
    assert model.encode(faces, "top").shape == (64, 4) and model.encode(faces[0], "bottom").shape == (7,)
    assert model.decode(model.encode(faces, "bottom"), "bottom").shape == (64, 29)
    assert model.decode(np.zeros(4), "top").shape == (15,)
    assert model.distance(faces).shape == (64, 2) and model.distance(faces[0]).shape == (2,)
    corrected, d_in, d_out = model.project_with_distance(faces[0])
    assert corrected.shape == (52,) and d_in.shape == (2,) and d_out.shape == (2,)


def test_batch_equals_frame_by_frame(model, faces):
    for mode, kw in (("project", {}), ("off", {}), ("blend", {"alpha": 0.3}),
                     ("project", {"pins": {"jawOpen": 0.7, "browInnerUp": 0.2}})):
        batch = model.project(faces[:16], mode, **kw)
        single = np.stack([model.project(f, mode, **kw) for f in faces[:16]])
        np.testing.assert_allclose(batch, single, atol=1e-5)
    np.testing.assert_allclose(model.distance(faces), np.stack([model.distance(f) for f in faces]), atol=1e-6)


def test_output_stays_in_unit_range_for_any_input(model):
    rng = np.random.default_rng(1)
    wild = rng.normal(0.5, 3.0, size=(200, 52)).astype(np.float32)
    wild[0, :5] = [np.nan, np.inf, -np.inf, 1e30, -1e30]
    for mode in ("project", "off", "blend"):
        for x in (wild, wild[0]):
            y = model.project(x, mode, alpha=0.5)
            assert np.all(np.isfinite(y)) and y.min() >= 0.0 and y.max() <= 1.0


def test_gaze_passes_through_clipped(model, faces):
    x = faces.copy()
    x[:, GAZE] = np.linspace(-0.5, 1.5, len(GAZE))
    y = model.project(x)
    np.testing.assert_array_equal(y[:, GAZE], np.clip(x[:, GAZE], 0, 1))
    assert model.project(x[0])[GAZE].tolist() == np.clip(x[0, GAZE], 0, 1).tolist()


def test_off_mode_is_clipped_identity(model, faces):
    x = faces * 1.4 - 0.2
    np.testing.assert_array_equal(model.project(x, "off"), np.clip(x, 0, 1))
    np.testing.assert_array_equal(model.project(x[0], "off"), np.clip(x[0], 0, 1))


def test_blend_interpolates_between_off_and_project(model, faces):
    off, proj = model.project(faces, "off"), model.project(faces)
    for alpha in (0.0, 0.25, 1.0):
        np.testing.assert_allclose(model.project(faces, "blend", alpha), (1 - alpha) * off + alpha * proj, atol=1e-6)
    np.testing.assert_allclose(model.project(faces[0], "blend", 0.5), 0.5 * off[0] + 0.5 * proj[0], atol=1e-6)


def test_distance_is_the_per_region_norm_of_the_move(model, faces):
    moved = faces - model.project(faces)
    for j, region in enumerate(model.regions):
        expected = np.linalg.norm(moved[:, model.region_indices(region)], axis=1)
        np.testing.assert_allclose(model.distance(faces)[:, j], expected, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("mode, kw", [("project", {}), ("off", {}), ("blend", {"alpha": 0.6}),
                                      ("project", {"pins": {"mouthSmileLeft": 0.9}}),
                                      ("off", {"pins": {"mouthSmileLeft": 0.9}})])
def test_project_with_distance_agrees_with_project_and_distance(model, faces, mode, kw):
    for x in (faces[:8], faces[0]):
        corrected, d_in, d_out = model.project_with_distance(x, mode, **kw)
        np.testing.assert_allclose(corrected, model.project(x, mode, **kw), atol=1e-6)
        np.testing.assert_allclose(d_in, model.distance(x), atol=1e-6)
        np.testing.assert_allclose(d_out, model.distance(corrected), atol=1e-6)


def test_pins_are_kept_exactly_and_leave_other_regions_alone(model, faces):
    pins = {"jawOpen": 0.8, "mouthClose": 0.05, "eyeLookUpLeft": 0.9}
    for mode in ("project", "blend", "off"):
        y = model.project(faces, mode, alpha=0.5, pins=pins)
        for name, value in pins.items():
            assert np.all(y[:, INDEX[name]] == np.float32(value)), (mode, name)
    y = model.project(faces, pins=pins)
    top = model.region_indices("top")
    np.testing.assert_array_equal(y[:, top], model.project(faces)[:, top])


def test_pinned_fit_does_not_lose_to_its_starting_point(model, faces):
    """The latent fit starts at decode(encode(target)) and only accepts steps that lower its objective."""
    pins = {"jawOpen": 0.9, "mouthFunnel": 0.1}
    bottom = model.region_indices("bottom")
    weights = np.where(np.isin(bottom, [INDEX[n] for n in pins]), PIN_WEIGHT, 1.0)
    target = faces.copy()
    for name, value in pins.items():
        target[:, INDEX[name]] = value

    def objective(y: np.ndarray) -> np.ndarray:
        return ((y[:, bottom] - target[:, bottom]) ** 2 * weights).sum(axis=1)

    fitted, start = objective(model.project(faces, pins=pins)), objective(model.project(target))
    assert np.all(fitted <= start + 1e-6) and fitted.mean() < 0.5 * start.mean()


def test_pinned_fit_recovers_the_natural_face_that_agrees_with_the_pins(tmp_path):
    """On a face of the manifold, pinning two of its own channels must give that face back: the fit finds the
    latent code behind it (here a decoder that is linear up to its sigmoid, so the answer is unique)."""
    specs = [RegionSpec("top", DEFAULT_REGIONS["top"], (7, 4, 7), hidden_activation="linear"),
             RegionSpec("bottom", DEFAULT_REGIONS["bottom"], (12, 7, 12))]
    model = Manifold.load(write_bundle(tmp_path / "lin", specs, seed=11))
    top = model.region_indices("top")
    rng = np.random.default_rng(2)
    face = model.project(rng.uniform(0, 1, N_CHANNELS).astype(np.float32))
    face[top] = model.decode(rng.normal(0, 1, 4), "top")
    pins = {"browInnerUp": float(face[INDEX["browInnerUp"]]), "eyeBlinkLeft": float(face[INDEX["eyeBlinkLeft"]])}
    exact = model.project(face, pins=pins)
    np.testing.assert_allclose(exact[top], face[top], atol=1e-4)
    # With the rest of the region a little off, the fit stays near the face, nearer than plain projection.
    noisy = face.copy()
    noisy[top] = np.clip(face[top] + rng.normal(0, 0.05, len(top)), 0, 1)
    for name, value in pins.items():
        noisy[INDEX[name]] = value
    err_fit = np.abs(model.project(noisy, pins=pins)[top] - face[top]).max()
    assert err_fit < 0.05 and err_fit < np.abs(model.project(noisy)[top] - face[top]).max()


def test_bad_arguments_raise_value_errors(model, faces):
    with pytest.raises(ValueError, match="unknown mode 'loud'"):
        model.project(faces, "loud")
    for alpha in (-0.1, 1.5, float("nan"), "half"):
        with pytest.raises(ValueError, match="alpha must be a number in"):
            model.project(faces, "blend", alpha)
    with pytest.raises(ValueError, match="unknown blendshape 'jawOpened'"):
        model.project(faces, pins={"jawOpened": 0.5})
    for value in (1.2, -0.01, float("nan")):
        with pytest.raises(ValueError, match="must be in"):
            model.project(faces, pins={"jawOpen": value})
    with pytest.raises(ValueError, match="faces must be"):
        model.project(np.zeros(51))
    with pytest.raises(ValueError, match="faces must be"):
        model.distance(np.zeros((2, 3, 52)))
    with pytest.raises(ValueError, match="unknown region 'gaze'"):
        model.encode(faces, "gaze")
    with pytest.raises(ValueError, match="k=4"):
        model.decode(np.zeros(5), "top")


def test_accepts_lists_float64_and_strided_views(model, faces):
    expected = model.project(faces[:4])
    np.testing.assert_allclose(model.project(faces[:4].astype(np.float64)), expected, atol=1e-7)
    np.testing.assert_allclose(model.project(faces[:4].tolist()), expected, atol=1e-7)
    wide = np.zeros((4, 104), np.float32)
    wide[:, ::2] = faces[:4]
    np.testing.assert_allclose(model.project(wide[:, ::2]), expected, atol=1e-7)
    np.testing.assert_allclose(model.project(wide[0, ::2]), expected[0], atol=1e-7)


def test_results_are_fresh_arrays_not_buffers(model, faces):
    a = model.project(faces[0])
    a_copy = a.copy()
    model.project(faces[1])
    np.testing.assert_array_equal(a, a_copy)


def test_threads_share_one_manifold(model, faces):
    expected = model.project(faces)
    errors = []

    def worker(offset: int) -> None:
        for k in range(300):
            i = (offset + k) % len(faces)
            if not np.allclose(model.project(faces[i]), expected[i], atol=1e-6):
                errors.append(i)

    threads = [threading.Thread(target=worker, args=(o,)) for o in (0, 17, 33)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == []


def test_missing_default_model_is_a_clear_bundle_error(tmp_path, monkeypatch):
    monkeypatch.setattr(manifold_module, "DEFAULT_MODEL_DIR", tmp_path / "nowhere")
    with pytest.raises(BundleError, match="default model is missing"):
        Manifold.load()


# --- the committed default model ---------------------------------------------------------------------------------

needs_default = pytest.mark.skipif(not (DEFAULT_MODEL_DIR / "manifest.json").exists(),
                                   reason="the default model is not committed yet")


@pytest.fixture(scope="module")
def default_model() -> Manifold:
    return Manifold.load()


@pytest.fixture(scope="module")
def held_out(default_model) -> np.ndarray:
    """Natural frames the default model did not train on: the held-out blocks its manifest records."""
    takes = {t.path.name: t for t in read_takes(bundled_takes())}
    blocks = default_model.manifest["training"]["holdout"]
    return np.concatenate([takes[b["file"]].weights[b["start"]:b["stop"]] for b in blocks])


def _mean_norm(a: np.ndarray) -> float:
    return float(np.linalg.norm(a, axis=-1).mean())


@needs_default
def test_default_model_loads_without_a_path(default_model):
    assert default_model.path == DEFAULT_MODEL_DIR and default_model.regions == ("top", "bottom")
    assert default_model.manifest["passthrough"] == list(DEFAULT_REGIONS["gaze"])


@needs_default
def test_default_model_natural_frames_move_little(default_model, held_out):
    random_faces = np.random.default_rng(0).uniform(0, 1, held_out.shape).astype(np.float32)
    natural = _mean_norm(default_model.project(held_out) - held_out)
    random = _mean_norm(default_model.project(random_faces) - random_faces)
    assert natural < 0.25 * random
    assert np.all(default_model.distance(held_out).mean(axis=0) < 0.25 * default_model.distance(random_faces).mean(0))


@needs_default
def test_default_model_project_twice_is_close_to_project_once(default_model, held_out):
    random_faces = np.random.default_rng(1).uniform(0, 1, held_out.shape).astype(np.float32)
    moves = {}
    for name, faces in (("natural", held_out), ("random", random_faces)):
        once = default_model.project(faces)
        moves[name] = _mean_norm(once - faces), _mean_norm(default_model.project(once) - once)
    # A second projection moves a face much less than the first: projected faces are (nearly) fixed points.
    assert moves["natural"][1] < 0.5 * moves["natural"][0]
    assert moves["random"][1] < 0.25 * moves["random"][0]


@needs_default
def test_default_model_moves_corrupted_frames_toward_their_originals(default_model, held_out):
    rng = np.random.default_rng(2)
    noisy = np.clip(held_out + rng.normal(0, 0.25, held_out.shape), 0, 1).astype(np.float32)
    conflicting = held_out.copy()
    projected = np.concatenate([default_model.region_indices(r) for r in default_model.regions])
    for row in conflicting:
        k = rng.integers(2, 5)
        row[rng.choice(projected, k, replace=False)] = rng.uniform(0.5, 1.0, k)
    for corrupted in (noisy, conflicting):
        raw_error = np.linalg.norm(corrupted - held_out, axis=1)
        fixed_error = np.linalg.norm(default_model.project(corrupted) - held_out, axis=1)
        assert fixed_error.mean() < 0.75 * raw_error.mean()
        assert np.mean(fixed_error < raw_error) > 0.8


@needs_default
def test_default_model_pins_on_real_frames(default_model, held_out):
    frames = held_out[::10]
    bottom = default_model._regions["bottom"]
    for pins in ({"jawOpen": 0.6}, {"mouthSmileLeft": 0.7, "mouthSmileRight": 0.7}):
        y = default_model.project(frames, pins=pins)
        for name, value in pins.items():
            assert np.all(y[:, INDEX[name]] == np.float32(value))
        top = default_model.region_indices("top")
        np.testing.assert_array_equal(y[:, top], default_model.project(frames)[:, top])
        # Before the pins are written back, the fitted face decode(z*) already (nearly) has them, where plain
        # projection of the pinned input lands far from them: the rest of the region has moved along.
        local = np.flatnonzero(np.isin(bottom.index, [INDEX[n] for n in pins]))
        target = frames.copy()
        for name, value in pins.items():
            target[:, INDEX[name]] = value
        values = target[:, bottom.index][:, local]
        fitted = default_model._fit_pinned(bottom, target[:, bottom.index], local)
        plain = default_model.project(target)[:, bottom.index]
        assert np.abs(fitted[:, local] - values).mean() < 0.1 * np.abs(plain[:, local] - values).mean()
        np.testing.assert_allclose(y[:, bottom.index][:, np.setdiff1d(np.arange(len(bottom.index)), local)],
                                   np.delete(fitted, local, axis=1), atol=1e-6)
