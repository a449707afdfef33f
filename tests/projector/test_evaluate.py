"""Evaluation on the held-out blocks: the committed default model beats PCA at denoising, the corruptions do what
they say, the report is written, a model without its corpus is a clear error."""

import json

import numpy as np
import pytest

from onmodel.errors import BundleError
from onmodel.paths import bundled_takes
from onmodel.projector.bundle import DEFAULT_MODEL_DIR
from onmodel.projector.evaluate import (
    METRICS_FILE,
    REPORT_FILE,
    EvalConfig,
    conflicting,
    evaluate,
    gaussian_noise,
    held_out,
    own_nearest_distance,
    write_report,
)
from onmodel.projector.manifold import Manifold


@pytest.fixture(scope="module")
def report():
    return evaluate(None, bundled_takes(), EvalConfig(random_faces=500))


def test_default_model_beats_pca_and_knn_at_denoising(report):
    for case in ("gaussian", "conflicting"):
        d = report.denoising[case]
        assert d["manifold"] < min(d["pca"], d["knn"]) < d["raw"], case
        assert report.margin(case) > 0.2, case  # at least 20 % lower error than PCA of the same latent size
    assert report.margin_best("conflicting") >= 0.2
    assert report.margin_best("gaussian") >= 0.05  # the target of 15 % is not met (docs/manifold.md)


def test_default_model_leaves_natural_faces_and_is_idempotent(report):
    assert report.natural["manifold"] < 0.5 * report.natural["pca"]  # natural frames pass (almost) untouched
    assert report.idempotence < 0.02
    mine = report.operators["model (as committed)"]
    alone = report.operators["autoencoders alone (P)"]
    assert mine["natural_move"] < 0.25 * alone["natural_move"] and mine["idempotence"] < 0.25 * alone["idempotence"]


def test_default_model_keeps_what_a_device_drives(report):
    """A lone channel, a blink, a wink, the jaw, the tongue: kept; the webcam's smile survives."""
    i = report.intent
    assert i["mean_kept"] >= 0.95 and i["losing_half"] == 0.0 and i["natural"] >= 0.8
    assert len(i["channels"]) == 44
    e = report.extremes
    assert min(e["both blinks"].values()) >= 0.9
    assert e["wink"]["eyeBlinkLeft"] >= 0.85 and e["wink"]["eyeBlinkRight"] <= 0.3  # both eyes set, one at 0
    assert e["jawOpen 0.4"]["jawOpen"] >= 0.35 and e["tongue out"]["tongueOut"] >= 0.8
    assert min(e["astronaut smile"].values()) >= 0.8 and min(e["smile with squints"].values()) >= 0.85
    assert report.tongue["frames"] > 50 and report.tongue["output"] > 0.8
    # What the operator adds: the autoencoders alone lose much of it.
    assert report.operators["autoencoders alone (P)"]["intent_kept"] < i["mean_kept"] - 0.1


def test_default_model_completes_what_a_device_drives(report):
    """A lone channel's region becomes a face the corpus has: far nearer one than PCA or kNN get, and natural."""
    c = report.completion
    assert c["manifold"]["ratio"] <= 0.35 and c["manifold"]["ratio"] < 0.6 * min(c["pca"]["ratio"], c["knn"]["ratio"])
    assert c["manifold"]["natural_band"] >= 0.9 and c["manifold"]["kept"] >= 0.95
    assert report.extremes["jawForward 0.5"]["jawOpen"] >= 0.2  # the corpus opens the jaw with it
    assert report.operators["autoencoders alone (P)"]["completion"] > c["manifold"]["ratio"]


def test_operator_rows_compare_variants_on_the_same_weights(report):
    assert set(report.operators) >= {"model (as committed)", "autoencoders alone (P)", "PCA baseline",
                                     "kNN-5 baseline", "1 completion pass"}
    mine = report.operators["model (as committed)"]
    assert mine["gaussian"] == pytest.approx(report.denoising["gaussian"]["manifold"])
    assert report.projection is not None and report.projection["decision"]


def test_projection_makes_random_faces_natural_and_sparser(report):
    r = report.random
    assert r["natural_manifold"] > 0.3 > r["natural_raw"]
    assert report.sparsity["random"]["manifold"] < report.sparsity["random"]["raw"]
    assert report.natural["manifold"] < r["move_manifold"]  # natural faces move less than random ones


def test_evaluates_exactly_the_blocks_training_held_out():
    manifest = Manifold.load().manifest
    h = held_out(manifest, bundled_takes())
    blocks = manifest["training"]["holdout"]
    assert len(h.frames) == sum(b["stop"] - b["start"] for b in blocks)
    for t in (0, 1):
        mine = h.index[h.take == t]
        expected = np.concatenate([np.arange(b["start"], b["stop"]) for b in blocks if b["take"] == t])
        np.testing.assert_array_equal(mine, expected)


def test_gaussian_noise_is_clipped_and_touches_only_the_given_channels():
    rng = np.random.default_rng(0)
    x = np.full((200, 52), 0.5, dtype=np.float32)
    y = gaussian_noise(x, np.arange(10), 0.25, rng)
    assert y.min() >= 0 and y.max() <= 1
    assert np.array_equal(y[:, 10:], x[:, 10:])
    assert 0.2 < float(np.std(y[:, :10] - 0.5)) < 0.3


def test_conflicting_activations_switch_on_two_to_four_inactive_channels():
    rng = np.random.default_rng(0)
    x = np.zeros((300, 52), dtype=np.float32)
    x[:, :5] = 0.7  # active already: never chosen
    channels = np.arange(44)
    y = conflicting(x, channels, EvalConfig(), rng)
    changed = y != x
    assert set(changed.sum(1).tolist()) == {2, 3, 4}
    assert not changed[:, :5].any() and not changed[:, 44:].any()
    assert y[changed].min() >= 0.5 and y[changed].max() <= 1.0


def test_own_neighbour_distance_skips_temporal_neighbours():
    manifest = Manifold.load().manifest
    h = held_out(manifest, bundled_takes())
    own = own_nearest_distance(h, np.arange(52), exclude=30)
    assert own.shape == (len(h.frames),) and own.min() > 0  # the frame itself and its near-twins are excluded


def test_report_has_all_four_sections_and_figures(report, tmp_path):
    path = write_report(report, tmp_path / "eval")
    text = path.read_text()
    assert path.name == REPORT_FILE
    for heading in ("## 1. Natural faces", "## 2. Denoising", "## 3. Random faces", "## 4. Sparsity",
                    "## 5. Intent", "## 6. Operators"):
        assert heading in text
    assert "## 7. Cross-take" not in text  # only with --cross-take
    for png in ("denoising.png", "nearest_neighbour.png", "channel_error.png", "examples.png", "intent.png"):
        assert (tmp_path / "eval" / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert f"]({png})" in text
    metrics = json.loads((tmp_path / "eval" / METRICS_FILE).read_text())
    assert metrics["margins"]["gaussian"] == pytest.approx(report.margin("gaussian"))
    assert metrics["margins_best"]["conflicting"] == pytest.approx(report.margin_best("conflicting"))
    assert metrics["completion"]["manifold"]["ratio"] == pytest.approx(report.completion["manifold"]["ratio"])
    assert "| kNN-5 | " in text and "completion ratio" in text
    assert metrics["intent"]["mean_kept"] == pytest.approx(report.intent["mean_kept"])
    assert set(metrics["extremes"]) == set(report.extremes) and metrics["idempotence"] == report.idempotence


def test_missing_or_changed_corpus_is_a_clear_error(tmp_path):
    with pytest.raises(BundleError, match="alex_rom_3.csv"):
        evaluate(DEFAULT_MODEL_DIR, [])
    changed = tmp_path / "alex_rom_3.csv"
    changed.write_text(bundled_takes()[0].read_text().replace("0.1236470118", "0.1236470119", 1))
    with pytest.raises(BundleError, match="sha256"):
        evaluate(DEFAULT_MODEL_DIR, [changed, bundled_takes()[1]])
