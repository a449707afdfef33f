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
from onmodel.projector.manifold import COMPLETE_PASSES, FAR_BLEND, Manifold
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


def write_back(model: Manifold, x: np.ndarray, held: np.ndarray, passes: int = COMPLETE_PASSES) -> np.ndarray:
    """The completion spelled out: ``passes`` rounds of (P, write the held channels of the clipped input back)."""
    x = np.clip(x, 0, 1)
    y = x.copy()
    for _ in range(passes):
        y = model.project_raw(y)
        y[..., held] = x[..., held]
    return y


def test_pinned_mode_completes_the_pinned_region_around_the_pins(model, faces):
    """Pinned mode is COMPLETE_PASSES rounds of (P, write the pins back) on the pinned region."""
    pins = {"jawOpen": 0.9, "mouthFunnel": 0.1}
    bottom = model.region_indices("bottom")
    x = faces.copy()
    held = np.zeros(N_CHANNELS, bool)
    for name, value in pins.items():
        x[:, INDEX[name]] = value
        held[INDEX[name]] = True
    expected = write_back(model, x, held)
    np.testing.assert_allclose(model.project(faces, pins=pins)[:, bottom], expected[:, bottom], atol=1e-6)
    np.testing.assert_allclose(model.project(x, set_channels=held)[:, bottom], expected[:, bottom], atol=1e-6)


def _with_trust(model: Manifold, faces: np.ndarray, gate: str, far_passes: int = 1, band_q: float = 50,
                far_q: float = 90) -> Manifold:
    """``model`` with a trust region: band and far distance at these percentiles of the distances of ``faces``."""
    d = model.distance(faces)
    band, far = np.percentile(d, band_q, axis=0), np.percentile(d, far_q, axis=0)
    return model.with_projection({"operator": "trust_region", "gate": gate, "far_passes": far_passes,
                                  "natural_band": dict(zip(model.regions, band.tolist(), strict=True)),
                                  "far": dict(zip(model.regions, far.tolist(), strict=True))})


@pytest.mark.parametrize("gate", ["soft", "ramp"])
def test_trust_region_passes_natural_faces_and_corrects_by_distance(model, faces, gate):
    trusted = _with_trust(model, faces, gate)
    band = trusted.natural_band()
    p, x = model.project(faces), np.clip(faces, 0, 1)
    d = model.distance(faces)
    y = trusted.project(faces)
    for j, region in enumerate(model.regions):
        idx = model.region_indices(region)
        inside, outside = d[:, j] <= band[j], d[:, j] > band[j]
        assert inside.any() and outside.any()
        np.testing.assert_allclose(y[inside][:, idx], x[inside][:, idx], atol=1e-6)  # natural: untouched
        left = np.linalg.norm(y[:, idx] - p[:, idx], axis=1)  # how far the output stays from P(x)
        if gate == "soft":  # the point nearest x within the band of P(x)
            np.testing.assert_allclose(left[outside], band[j], rtol=1e-4)
        else:  # a ramp from the band to full correction at twice the band
            full = d[:, j] >= 2 * band[j]
            np.testing.assert_allclose(left[full], 0.0, atol=1e-5)
            ramp = outside & ~full
            g = d[ramp, j] / band[j] - 1.0
            np.testing.assert_allclose(left[ramp], (1.0 - g) * d[ramp, j], rtol=1e-3, atol=1e-5)
    np.testing.assert_array_equal(trusted.is_natural(d), np.all(d <= band, axis=1))
    np.testing.assert_allclose(trusted.project(faces[3]), y[3], atol=1e-6)  # a frame as its batch row


def test_trust_region_far_faces_take_more_passes(model, faces):
    """Beyond ``far`` the target slides to P(P(x)); the ramp gate then scales the move towards it by its distance."""
    one, two = (_with_trust(model, faces, "ramp", n, band_q=10, far_q=60) for n in (1, 2))
    far_dist = np.array(list(two.manifest["projection"]["far"].values()), np.float32)
    far = np.all(model.distance(faces) > far_dist, axis=1)
    near = np.all(model.distance(faces) <= far_dist, axis=1)
    assert far.any() and near.any()
    np.testing.assert_allclose(two.project(faces[near]), one.project(faces[near]), atol=1e-6)
    x = np.clip(faces[far], 0, 1)
    once = model.project(x)
    d, far_dist = model.distance(x), np.array(list(two.manifest["projection"]["far"].values()))
    share = np.clip((d - far_dist) / (FAR_BLEND * far_dist), 0, 1)  # the target slides to P(P(x)) beyond far
    move = once - x
    for j, region in enumerate(model.regions):
        idx = model.region_indices(region)
        move[:, idx] += share[:, j, None] * (model.project(once)[:, idx] - once[:, idx])
    expected = x.copy()
    for j, region in enumerate(model.regions):
        idx = model.region_indices(region)
        g = np.clip(np.linalg.norm(move[:, idx], axis=1) / two.natural_band()[j] - 1.0, 0.0, 1.0)
        expected[:, idx] += g[:, None] * move[:, idx]
    np.testing.assert_allclose(two.project(faces[far]), expected, atol=1e-5)


@pytest.mark.parametrize("gate", ["ramp", "soft"])
def test_trust_region_frames_equal_batch_rows(model, faces, gate):
    """A frame takes its own (float) path through the operator: it must give its batch row in every regime."""
    trusted = _with_trust(model, faces, gate, 2, band_q=20, far_q=70)
    section = dict(trusted.manifest["projection"], full=1.5,
                   partial={"sparse": [2, 4], "active": [0.02, 0.08]})
    trusted = trusted.with_projection(section)
    x = faces.copy()
    x[:20] *= np.random.default_rng(3).uniform(0, 1, (20, N_CHANNELS)) < 0.08  # partial faces
    # A bottom with 3.5 active channels (three up, one halfway up the activity ramp): between the partial face
    # (at most 2) and the estimated one (4 or more), where the frame's count must agree with the batch's; under a
    # natural top, so the bottom alone is beyond the far distance and its estimate needs its own far target.
    far = np.array(list(section["far"].values()))
    bottom = model.region_indices("bottom")
    x[20:30] = faces[np.flatnonzero(model.distance(faces)[:, 0] <= far[0])[:10]]
    x[20:30, bottom] = 0.0
    x[20:30, bottom[:3]] = 0.6
    x[20:30, bottom[3]] = 0.05
    batch, d_batch, d_out = trusted.project_with_distance(x)
    for i in range(len(x)):
        np.testing.assert_allclose(trusted.project(x[i]), batch[i], atol=1e-6)
        y, d_in, d_after = trusted.project_with_distance(x[i])
        np.testing.assert_allclose(y, batch[i], atol=1e-6)
        np.testing.assert_allclose(d_in, d_batch[i], atol=1e-6)
        np.testing.assert_allclose(d_after, d_out[i], atol=1e-5)
    estimated = np.zeros(N_CHANNELS, bool)  # said to be a model's face: every region estimated, near or far
    batch, d_batch, d_out = trusted.project_with_distance(x, set_channels=estimated)
    for i in range(len(x)):
        y, d_in, d_after = trusted.project_with_distance(x[i], set_channels=estimated)
        np.testing.assert_allclose(y, batch[i], atol=1e-6)
        np.testing.assert_allclose(d_in, d_batch[i], atol=1e-6)
        np.testing.assert_allclose(d_after, d_out[i], atol=1e-5)
    assert (model.distance(x) > far).any() and (model.distance(x) <= far).all(axis=1).any()  # both paths taken
    assert (model.distance(x[20:30])[:, 1] > far[1]).all()


def test_trust_region_pins_and_distances(model, faces):
    trusted = _with_trust(model, faces, "soft", 2)
    pins = {"jawOpen": 0.8, "eyeBlinkLeft": 0.1}
    y, d_in, d_out = trusted.project_with_distance(faces, pins=pins)
    for name, value in pins.items():
        assert np.all(y[:, INDEX[name]] == np.float32(value))
    np.testing.assert_allclose(d_in, model.distance(faces), atol=1e-6)
    np.testing.assert_allclose(d_out, model.distance(y), atol=1e-6)
    y, d_in, d_out = trusted.project_with_distance(faces)
    np.testing.assert_allclose(y, trusted.project(faces), atol=1e-6)
    np.testing.assert_allclose(d_out, model.distance(y), atol=1e-6)


def test_a_bundle_without_trust_region_has_no_natural_band(model, faces):
    assert model.trust is None and model.natural_band() is None
    assert not model.is_natural(model.distance(faces)).any()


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
def test_default_model_output_is_continuous_in_the_input(default_model, held_out):
    """No jumps where the operator changes regime (the band, full correction, far faces, partial faces): walked in
    small steps, the output moves in small steps."""
    rng = np.random.default_rng(5)
    walks = []
    for start, end in ((held_out[0], rng.uniform(0, 1, N_CHANNELS)),  # natural -> random: band, 2 bands, far
                       (np.zeros(N_CHANNELS), held_out[100]),  # neutral -> natural: partial -> whole faces
                       (np.zeros(N_CHANNELS), np.eye(N_CHANNELS)[INDEX["jawOpen"]])):  # a slider's sweep
        t = np.linspace(0, 1, 2001)[:, None]
        walks.append(((1 - t) * start + t * end).astype(np.float32))
    for x in walks:
        y = default_model.project(x)
        step_in = np.linalg.norm(np.diff(x, axis=0), axis=1).max()
        assert np.linalg.norm(np.diff(y, axis=0), axis=1).max() < 20 * step_in
        assert np.linalg.norm(np.diff(y, axis=0), axis=1).max() < 0.02


@needs_default
def test_default_model_pins_on_real_frames(default_model, held_out):
    frames = held_out[::10]
    for pins in ({"jawOpen": 0.6}, {"mouthSmileLeft": 0.7, "mouthSmileRight": 0.7}):
        y = default_model.project(frames, pins=pins)
        for name, value in pins.items():
            assert np.all(y[:, INDEX[name]] == np.float32(value))
        top = default_model.region_indices("top")
        np.testing.assert_array_equal(y[:, top], default_model.project(frames)[:, top])
        # The rest of the region follows the pins towards natural faces: nearer the manifold than the input with the
        # pins merely written in, and at the edge of the natural band (where the trust region stops correcting).
        raw = frames.copy()
        for name, value in pins.items():
            raw[:, INDEX[name]] = value
        j = default_model.regions.index("bottom")
        after, before = default_model.distance(y)[:, j], default_model.distance(raw)[:, j]
        assert after.mean() < 0.9 * before.mean() and np.all(after <= before + 1e-3)
        assert after.mean() < 1.15 * default_model.natural_band()[j]


def test_set_channels_hold_and_estimated_faces_are_denoised(model, faces):
    set_mask = np.zeros(N_CHANNELS, bool)
    set_mask[[INDEX["jawOpen"], INDEX["eyeBlinkLeft"]]] = True
    for x in (faces, faces[0]):
        y = model.project(x, set_channels=set_mask)
        np.testing.assert_array_equal(y[..., set_mask], np.clip(x, 0, 1)[..., set_mask])
        assert not np.allclose(y[..., ~set_mask], x[..., ~set_mask])
        corrected, d_in, d_out = model.project_with_distance(x, set_channels=set_mask)
        np.testing.assert_array_equal(corrected, y)
        np.testing.assert_allclose(d_in, model.distance(x), atol=1e-6)
        np.testing.assert_allclose(d_out, model.distance(y), atol=1e-6)
    # Per-face masks: each row holds its own channels; a face with none set is the estimated face's correction.
    rows = np.zeros((len(faces), N_CHANNELS), bool)
    rows[::2, INDEX["mouthSmileLeft"]] = True
    y = model.project(faces, set_channels=rows)
    np.testing.assert_array_equal(y[::2, INDEX["mouthSmileLeft"]], faces[::2, INDEX["mouthSmileLeft"]])
    nothing_set = model.project(faces, set_channels=np.zeros(N_CHANNELS, bool))
    np.testing.assert_array_equal(y[1::2], nothing_set[1::2])
    with pytest.raises(ValueError, match="bool"):
        model.project(faces, set_channels=np.zeros(N_CHANNELS))
    with pytest.raises(ValueError, match="broadcast"):
        model.project(faces, set_channels=np.zeros(51, bool))


def test_set_channels_complete_their_region_and_estimated_regions_are_denoised(model, faces):
    """A region holding a set channel is the write-back completion around it (the set values exact); a region
    without one gets the estimated face's trust region, exactly as when no channel is set at all."""
    trusted = _with_trust(model, faces, "ramp", 2, band_q=20, far_q=70)
    held = np.zeros(N_CHANNELS, bool)
    held[[INDEX["jawOpen"], INDEX["mouthSmileLeft"]]] = True
    bottom, top = trusted.region_indices("bottom"), trusted.region_indices("top")
    y = trusted.project(faces, set_channels=held)
    np.testing.assert_allclose(y[:, bottom], write_back(trusted, faces, held)[:, bottom], atol=1e-6)
    np.testing.assert_array_equal(y[:, held], np.clip(faces, 0, 1)[:, held])
    estimated = trusted.project(faces, set_channels=np.zeros(N_CHANNELS, bool))
    np.testing.assert_allclose(y[:, top], estimated[:, top], atol=1e-6)
    np.testing.assert_allclose(estimated, trusted.project(faces), atol=1e-6)  # full faces: nothing is guessed


def test_unknown_intent_takes_a_partial_face_s_active_channels_as_set(model, faces):
    """Without set_channels, a region with one to ``sparse[0]`` active channels completes around them; from
    ``sparse[1]`` on, or with none, it is an estimated face; in between the output moves continuously."""
    trusted = _with_trust(model, faces, "ramp", 2, band_q=20, far_q=70)
    trusted = trusted.with_projection(dict(trusted.manifest["projection"],
                                           partial={"sparse": [2, 4], "active": [0.02, 0.08]}))
    lone = np.zeros(N_CHANNELS, np.float32)
    lone[INDEX["jawForward"]] = 0.5
    held = lone > 0.08
    y = trusted.project(lone)
    bottom = trusted.region_indices("bottom")
    np.testing.assert_allclose(y[bottom], write_back(trusted, lone, held)[bottom], atol=1e-6)
    assert y[INDEX["jawForward"]] == np.float32(0.5)
    np.testing.assert_allclose(y, trusted.project(lone, set_channels=held), atol=1e-6)
    # A walk from the lone channel to a full face crosses the blend without a jump: steps ten times finer, moves
    # about ten times smaller (every channel passes the activity ramp at once here, so the blend is steep).
    full = np.clip(faces[0] + 0.1, 0, 1)
    steps = []
    for n in (1001, 10001):
        t = np.linspace(0, 1, n, dtype=np.float32)[:, None]
        out = trusted.project((1 - t) * lone + t * full)
        steps.append(np.linalg.norm(np.diff(out, axis=0), axis=1).max())
    assert steps[1] < 0.2 * steps[0]
    np.testing.assert_allclose(out[-1], trusted.project(full, set_channels=np.zeros(N_CHANNELS, bool)), atol=1e-6)


@needs_default
def test_default_model_neutral_face_is_natural_and_stays(default_model):
    """An idle gamepad, a neutral slider board, a reset: the all-zero face reads natural and passes untouched."""
    neutral = np.zeros(N_CHANNELS, np.float32)
    assert default_model.is_natural(default_model.distance(neutral))
    y, d_in, d_out = default_model.project_with_distance(neutral)
    np.testing.assert_array_equal(y, neutral)
    np.testing.assert_array_equal(d_in, d_out)


@needs_default
def test_default_model_a_slider_set_over_live_frames_holds(default_model, held_out):
    """A studio slider held while a capture drives the face: the set channel shows the thumb's value and the rest
    of its region follows it towards a natural face; the other region is denoised as an estimated face."""
    frames = held_out[::8]
    held = np.zeros(N_CHANNELS, bool)
    for channel, value in (("jawOpen", 0.62), ("mouthSmileLeft", 0.86)):
        x = frames.copy()
        x[:, INDEX[channel]] = value
        held[:] = False
        held[INDEX[channel]] = True
        y, _, d_out = default_model.project_with_distance(x, set_channels=held)
        assert np.all(y[:, INDEX[channel]] == np.float32(value))
        j = default_model.regions.index("bottom")
        assert d_out[:, j].mean() < default_model.distance(x)[:, j].mean()
        top = default_model.region_indices("top")
        np.testing.assert_allclose(y[:, top], default_model.project(x)[:, top], atol=1e-6)


@needs_default
def test_default_model_completes_a_lone_jaw_forward_as_the_corpus_does(default_model):
    x = np.zeros(N_CHANNELS, np.float32)
    x[INDEX["jawForward"]] = 0.5
    for y in (default_model.project(x), default_model.project(x, set_channels=x > 0)):
        assert y[INDEX["jawForward"]] == np.float32(0.5) and y[INDEX["jawOpen"]] >= 0.2
        # Nearer the manifold than the lone channel by far (0.5 is above the corpus's usual jawForward: at the edge
        # of the natural band rather than inside it).
        j = default_model.regions.index("bottom")
        assert default_model.distance(y)[j] < 0.6 * default_model.distance(x)[j]


def test_a_face_with_every_channel_estimated_guesses_nothing(model, faces):
    """An all-False mask (a webcam's frame) is the estimated face's correction even where the face is sparse:
    nothing is taken as set, unlike unknown intent."""
    trusted = _with_trust(model, faces, "ramp", 2, band_q=20, far_q=70)
    trusted = trusted.with_projection(dict(trusted.manifest["projection"],
                                           partial={"sparse": [2, 4], "active": [0.02, 0.08]}))
    x = faces.copy()
    x[:20] *= np.random.default_rng(4).uniform(0, 1, (20, N_CHANNELS)) < 0.08  # sparse faces
    none = np.zeros(N_CHANNELS, bool)
    batch = trusted.project(x, set_channels=none)
    guessed = trusted.project(x)
    assert not np.allclose(batch[:20], guessed[:20], atol=1e-3)  # the guess completes; estimation does not
    np.testing.assert_allclose(batch[20:], guessed[20:], atol=1e-6)  # full faces: the same either way
    per_row = np.zeros(x.shape, bool)
    np.testing.assert_allclose(trusted.project(x, set_channels=per_row), batch, atol=1e-6)
    for i in (0, 5, 30):
        y, d_in, d_out = trusted.project_with_distance(x[i], set_channels=none)
        np.testing.assert_allclose(y, batch[i], atol=1e-6)
        np.testing.assert_allclose(d_in, trusted.distance(x[i]), atol=1e-6)
        np.testing.assert_allclose(d_out, trusted.distance(y), atol=1e-5)


@needs_default
def test_default_model_frames_equal_batch_rows_where_a_completion_replaces_part_of_a_far_estimate(
        default_model, held_out):
    """A frame skips the far target of a region its completion replaces whole; where the completion weighs less
    than 1 the far target counts, as in the batch. Real weights: a random model's P barely moves (P∘P ≈ P)."""
    m, far = default_model, default_model.trust.far
    bottom = m.region_indices("bottom")
    x = held_out[np.flatnonzero(m.distance(held_out)[:, 0] <= far[0])[::97][:12]].copy()
    x[:, bottom] = 0.0
    x[:, [INDEX["mouthSmileLeft"], INDEX["mouthFrownLeft"], INDEX["mouthPucker"]]] = 0.9  # conflicting: far
    x[:, INDEX["jawOpen"]] = 0.05  # halfway up the activity ramp: 3.5 active, a completion weighing 0.25
    assert (m.distance(x)[:, 1] > far[1]).all() and (m.distance(x)[:, 0] <= far[0]).all()
    jaw = np.zeros(N_CHANNELS, bool)
    jaw[INDEX["mouthPucker"]] = True
    for kwargs in ({}, {"pins": {"browInnerUp": 0.7}}, {"set_channels": jaw}):
        batch = m.project(x, **kwargs)
        for i in range(len(x)):
            np.testing.assert_allclose(m.project(x[i], **kwargs), batch[i], atol=1e-6)
