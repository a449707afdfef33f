"""Real training on a slice of the bundled corpus: the export matches torch, seeded runs repeat, the grid is recorded,
the bundle loads and projects, extra (bookmarked) faces count."""

import json

import numpy as np
import pytest
import torch

from onmodel.errors import ConfigError
from onmodel.projector.bundle import load_bundle
from onmodel.projector.manifold import Manifold
from onmodel.projector.train import (
    CORRUPTIONS,
    CURVE_FILE,
    RegionDAE,
    TrustConfig,
    corrupt,
    objective,
    save_model,
    train,
)
from onmodel.schema import DEFAULT_REGIONS, INDEX
from tests.projector.training_helpers import sliced_takes, small_config


@pytest.fixture(scope="module")
def takes():
    return sliced_takes()


@pytest.fixture(scope="module")
def result(takes):
    return train(takes, small_config(grid={"top": ((7, 4, 7), (10, 5, 10)), "bottom": ((12, 7, 12),)}),
                 progress=False)


@pytest.fixture(scope="module")
def model_dir(result, tmp_path_factory):
    return save_model(result, tmp_path_factory.mktemp("model"))


def test_model_shapes_and_output_range():
    model = RegionDAE(15, (7, 4, 7), dropout=0.2).eval()
    with torch.no_grad():
        y = model(torch.rand(5, 15))
    assert y.shape == (5, 15) and float(y.min()) > 0 and float(y.max()) < 1
    assert [w.shape for w, _ in model.export()] == [(15, 7), (7, 4), (4, 7), (7, 15)]


def test_objective_is_mse_plus_lambda_l1():
    y, t = torch.tensor([[0.5, 0.0]]), torch.tensor([[0.0, 0.0]])
    assert float(objective(y, t, 0.1)) == pytest.approx(0.125 + 0.1 * 0.25)


def test_training_lowers_the_validation_loss(result):
    for r in result.regions:
        for f in r.fits:
            assert len(f.val_loss) == 4 and f.val_loss[-1] < f.val_loss[0]


def test_grid_is_recorded_and_the_best_is_chosen(result):
    t = result.training_section()
    assert t["width_grid"]["top"] == [[7, 4, 7], [10, 5, 10]]
    losses = t["validation_loss"]["top"]
    assert set(losses) == {"7-4-7", "10-5-10"}
    assert t["chosen"]["top"] == [int(w) for w in min(losses, key=losses.get).split("-")]
    assert t["chosen"]["bottom"] == [12, 7, 12]


def test_restarts_are_recorded_and_the_best_of_them_kept(takes):
    r = train(takes, small_config(restarts=2), progress=False)
    t = r.training_section()
    losses = t["restart_validation_loss"]["top"]["7-4-7"]
    assert len(losses) == 2 and losses[0] != losses[1]  # different seeds, different fits
    assert t["chosen_restart"]["top"] == losses.index(min(losses))
    assert t["validation_loss"]["top"]["7-4-7"] == min(losses)


def test_learning_rate_decays_by_cosine():
    from onmodel.projector.train import learning_rate

    cfg = small_config(epochs=11, learning_rate=1e-2, final_lr_ratio=0.1)
    lrs = [learning_rate(e, cfg) for e in range(11)]
    assert lrs[0] == pytest.approx(1e-2) and lrs[-1] == pytest.approx(1e-3) and lrs[5] == pytest.approx(5.5e-3)
    assert all(a > b for a, b in zip(lrs, lrs[1:], strict=False))


def test_bundle_records_the_held_out_blocks(model_dir, result):
    manifest = json.loads((model_dir / "manifest.json").read_text())
    hold = manifest["training"]["holdout"]
    assert hold == [b.to_json() for b in result.holdout] and len(hold) == 2  # one block per 900-frame take
    assert manifest["training"]["split"]["train_frames"] == result.train_frames
    assert (model_dir / CURVE_FILE).stat().st_size > 1000


def test_numpy_manifold_matches_torch(model_dir, result, takes):
    """The exported (in, out) matrices reproduce the torch model exactly: the run time sees what training made."""
    manifold = Manifold.load(model_dir)
    x = takes[0].weights[::50]
    y = manifold.project_raw(x)
    for r in result.regions:
        idx = [INDEX[n] for n in r.channels]
        with torch.no_grad():
            expected = r.best.model(torch.from_numpy(np.ascontiguousarray(x[:, idx]))).numpy()
        np.testing.assert_allclose(y[:, idx], expected, atol=1e-5)
    gaze = [INDEX[n] for n in DEFAULT_REGIONS["gaze"]]
    np.testing.assert_array_equal(y[:, gaze], x[:, gaze])
    assert y.min() >= 0 and y.max() <= 1


def test_same_seed_same_weights(takes, result):
    again = train(takes, small_config(grid={"top": ((7, 4, 7), (10, 5, 10)), "bottom": ((12, 7, 12),)}),
                  progress=False)
    for region, layers in result.weights.items():
        for (w1, b1), (w2, b2) in zip(layers, again.weights[region], strict=True):
            np.testing.assert_array_equal(w1, w2)
            np.testing.assert_array_equal(b1, b2)
    other = train(takes, small_config(seed=1), progress=False)
    assert not np.array_equal(other.weights["top"][0][0], result.weights["top"][0][0])


def test_the_saved_bundle_round_trips(model_dir, result):
    manifest, weights = load_bundle(model_dir)
    assert [r["name"] for r in manifest["regions"]] == ["top", "bottom"]
    assert manifest["passthrough"] == list(DEFAULT_REGIONS["gaze"])
    np.testing.assert_array_equal(weights["top"][0][0], result.weights["top"][0][0])


def test_extra_faces_pull_the_manifold_toward_them(takes, tmp_path):
    """A face unlike the corpus, given as a bookmark, is reconstructed much better than without it."""
    face = np.zeros((1, 52), dtype=np.float32)
    face[0, [INDEX["jawOpen"], INDEX["mouthSmileLeft"], INDEX["browInnerUp"], INDEX["cheekPuff"]]] = 0.9
    cfg = small_config(epochs=30, extra_share=0.2)
    errors = []
    for i, extra in enumerate((None, face)):
        r = train(takes, cfg, extra=extra, progress=False)
        manifold = Manifold.load(save_model(r, tmp_path / str(i)))
        errors.append(float(np.linalg.norm(manifold.project(face) - face)))
        if extra is not None:
            assert r.training_section()["extra_frames"] == 1
    assert errors[1] < 0.8 * errors[0]


def test_each_corruption_does_what_it_says():
    x = torch.from_numpy(np.random.default_rng(0).uniform(0, 1, (4000, 29)).astype(np.float32))
    x[x < 0.3] = 0.0  # inactive channels for the conflicts
    out = {}
    for kind in CORRUPTIONS:
        config = small_config(corruption={kind: 1.0}, noise_std=0.2)
        out[kind] = corrupt(x, config, torch.Generator().manual_seed(0))
        assert out[kind].min() >= 0 and out[kind].max() <= 1
    assert torch.equal(out["clean"], x)
    assert 0.1 < float((out["gaussian"] - x).std()) < 0.2  # sigma 0.2, clipped
    kept = out["mask"] != 0
    assert torch.all(out["mask"][kept] == x[kept])  # masking only zeroes channels
    assert torch.all(kept.sum(1) >= 1) and 0.3 < float(kept.float().mean() / (x != 0).float().mean()) < 0.7
    switched = out["conflict"] != x
    room = (x == 0).sum(1) >= 3  # faces with enough inactive channels
    assert set(switched[room].sum(1).tolist()) == {1, 2, 3} and torch.all(x[switched] == 0)
    assert float(out["conflict"][switched].min()) >= 0.3


def test_the_trust_region_is_calibrated_on_the_held_out_frames(model_dir, result):
    manifold = Manifold.load(model_dir)
    section = manifold.manifest["projection"]
    d = manifold.distance(result.held_out)
    for j, region in enumerate(manifold.regions):
        assert section["natural_band"][region] == pytest.approx(float(np.percentile(d[:, j], 90)), rel=1e-5)
        assert section["far"][region] == pytest.approx(TrustConfig().far_factor * section["natural_band"][region])
    assert manifold.is_natural(d).mean() >= 0.8  # 90 % per region, both regions at once
    assert "decision" not in section  # only a model trained with the defaults records the default's reasons


def test_missing_grid_is_a_config_error(takes):
    with pytest.raises(ConfigError):
        train(takes, small_config(grid={"top": ((7, 4, 7),)}), progress=False)


# The settings a model records, each the TrainConfig field of the same name (derived figures are compared apart).
RECORDED_SETTINGS = ("seed", "epochs", "samples", "clusters", "batch_size", "learning_rate", "corruption",
                     "noise_std", "dropout", "dropout_at", "lambda_l1", "neutral_share")

# How far a retrained model's figures may sit from the committed model's. Training is seeded but floating-point
# rounding differs between processors (SIMD widths, fused multiply-add), and 150 epochs of Adam amplify it: the weights
# differ, the model's behaviour must not. Each bound is several times the spread seen between processors.
FIGURE_TOLERANCE = {
    "natural move": 0.02,            # mean L2 move of held-out natural faces
    "gaussian": 0.03,                # mean L2 error after projecting Gaussian-corrupted faces
    "conflicting": 0.03,             # the same for faces with conflicting channels switched on
    "intent kept": 0.05,             # mean share of a lone channel's value kept
    "random natural": 0.10,          # share of projected random faces judged natural
}


def model_figures(report) -> dict[str, float]:
    return {"natural move": report.natural["manifold"],
            "gaussian": report.denoising["gaussian"]["manifold"],
            "conflicting": report.denoising["conflicting"]["manifold"],
            "intent kept": report.intent["mean_kept"],
            "random natural": report.random["natural_manifold"]}


@pytest.mark.slow
def test_default_model_is_what_onmodel_train_makes_with_the_defaults(tmp_path):
    """The committed model records today's defaults exactly, and retraining its chosen widths with them (~1 min; the
    whole grid takes minutes) gives a model that behaves the same: the same split, and eval figures and natural bands
    within stated tolerances. Not bit-equal weights: see docs/manifold.md, "What is reproducible"."""
    from onmodel.paths import bundled_takes
    from onmodel.projector.bundle import DEFAULT_MODEL_DIR
    from onmodel.projector.evaluate import evaluate
    from onmodel.projector.train import DEFAULT_DECISION, TrainConfig, projection_section
    from onmodel.takes import read_takes

    manifest, _ = load_bundle(DEFAULT_MODEL_DIR)
    training, defaults = manifest["training"], TrainConfig()
    assert {k: training[k] for k in RECORDED_SETTINGS} == json.loads(json.dumps(
        {k: getattr(defaults, k) for k in RECORDED_SETTINGS}))
    assert training["width_grid"] == {k: [list(w) for w in v] for k, v in defaults.grid.items()}
    assert manifest["projection"]["decision"] == DEFAULT_DECISION
    # Only the chosen widths, and restarts up to the chosen one: the chosen fit is still the best of those.
    config = TrainConfig(grid={k: (tuple(v),) for k, v in training["chosen"].items()},
                         restarts=max(training["chosen_restart"].values()) + 1)
    corpus = bundled_takes()
    result = train(read_takes(corpus), config, progress=False)
    retrained = result.training_section()
    assert retrained["holdout"] == training["holdout"] and retrained["split"] == training["split"]
    for region, losses in training["validation_loss"].items():
        for width, loss in losses.items():
            assert retrained["validation_loss"][region][width] == pytest.approx(loss, rel=0.25)
    projection = projection_section(result)
    for region, band in manifest["projection"]["natural_band"].items():
        assert projection["natural_band"][region] == pytest.approx(band, rel=0.15)
    assert {k: v for k, v in manifest["projection"].items() if k not in ("natural_band", "far", "decision")} == {
        k: v for k, v in projection.items() if k not in ("natural_band", "far")}

    committed = model_figures(evaluate(DEFAULT_MODEL_DIR, corpus))
    again = model_figures(evaluate(save_model(result, tmp_path / "retrained"), corpus))
    off = {k: (committed[k], again[k]) for k, tol in FIGURE_TOLERANCE.items() if abs(committed[k] - again[k]) > tol}
    assert not off, f"retrained figures (committed, retrained) outside tolerance: {off}"
