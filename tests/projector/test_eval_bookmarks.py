"""`onmodel eval --bookmarks`: a real short training --with-bookmarks on slices of the bundled corpus, then the eval
report's Bookmarks section shows the bookmarked (random, off-manifold) faces pulled onto the retrained manifold; the
database the training recorded is found without the flag; a missing or empty database or a missing refine package is
a one-line error."""

import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

from onmodel.bookmarks import BookmarkStore
from onmodel.cli import main
from onmodel.paths import bundled_takes
from onmodel.projector.evaluate import METRICS_FILE, REPORT_FILE, EvalConfig, evaluate, measure_bookmarks
from onmodel.projector.manifold import Manifold
from onmodel.takes import read_take
from tests.projector.training_helpers import write_slices

# Seconds on the slices, yet enough steps for four faces to be learned: the bookmarks get 0.3 of each region's
# balanced samples (see tests/refine/test_retrain_bookmarks.py for why few faces need both steps and weight).
TRAIN = ["--epochs", "150", "--samples", "3000", "--restarts", "1", "--grid", "top=12-6-12", "--grid",
         "bottom=16-8-16", "--bookmark-share", "0.3", "--quiet"]


def onmodel(*args, env=None):
    environ = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", **(env or {})}
    return subprocess.run([sys.executable, "-m", "onmodel.cli", *map(str, args)], capture_output=True, text=True,
                          env=environ, timeout=300)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """(corpus folder, bookmark database of 4 random faces, a model trained with them)."""
    folder = tmp_path_factory.mktemp("evalmarks")
    corpus = write_slices(folder / "corpus")[0].parent
    db = folder / "marks.sqlite"
    rng = np.random.default_rng(0)
    with BookmarkStore(db) as store:
        for i in range(4):
            store.add(rng.uniform(0.0, 1.0, 52), f"random {i}")
    done = onmodel("train", corpus, "-o", folder / "mine", *TRAIN, "--with-bookmarks", db)
    assert done.returncode == 0, done.stderr
    return corpus, db, folder / "mine"


def test_eval_shows_the_bookmarks_pulled_onto_the_retrained_manifold(trained, tmp_path):
    corpus, db, model = trained
    out = tmp_path / "report"
    done = onmodel("eval", "--model", model, "--corpus", corpus, "--bookmarks", db, "-o", out)
    assert done.returncode == 0, done.stderr
    assert "bookmarks (4): mean distance" in done.stdout
    metrics = json.loads((out / METRICS_FILE).read_text())
    marks = metrics["bookmarks"]
    before, after = marks["before"], marks["after"]
    assert marks["bookmarks"] == [f"random {i}" for i in range(4)] and metrics["bookmarks_db"] == str(db.resolve())
    assert before["model_version"] == Manifold.load(None).version  # the default baseline: the bundled model
    assert after["model_version"] == Manifold.load(model).version
    assert after["mean"] < 0.5 * before["mean"], (before, after)
    assert before["on_manifold"] == 0 < after["on_manifold"]  # random faces are far off the general manifold
    text = (out / REPORT_FILE).read_text()
    section = text[text.index("## Bookmarks"):text.index("## Figures")]
    assert f"{after['mean']:.3f} under this model" in section and f"{before['mean']:.3f} under the baseline" in section
    assert section.count("| random ") == 4 and str(db.resolve()) in section


def test_a_model_trained_with_bookmarks_finds_its_database(trained, tmp_path, caplog):
    corpus, db, model = trained
    training = json.loads((model / "manifest.json").read_text())["training"]
    assert training["bookmarks_db"] == str(db.resolve()) and training["extra_frames"] == 4
    takes = sorted(corpus.glob("*.csv"))
    report = evaluate(model, takes, EvalConfig(random_faces=100), baseline=model)
    assert report.bookmarks is not None and report.bookmarks_db == str(db.resolve())
    np.testing.assert_allclose(report.bookmarks.before.total, report.bookmarks.after.total)  # baseline = itself

    moved = tmp_path / "moved"
    shutil.copytree(model, moved)
    manifest = json.loads((moved / "manifest.json").read_text())
    manifest["training"]["bookmarks_db"] = str(tmp_path / "gone.sqlite")
    (moved / "manifest.json").write_text(json.dumps(manifest))
    report = evaluate(moved, takes, EvalConfig(random_faces=100))
    assert report.bookmarks is None and report.to_json()["bookmarks"] is None
    assert "gone.sqlite" in caplog.text and "Bookmarks" not in report.summary()


@pytest.fixture
def default_model_and_frames():
    return Manifold.load(None), read_take(bundled_takes()[0]).weights[::50]


def test_bare_flag_reads_the_default_database(default_model_and_frames, tmp_path, monkeypatch):
    manifold, frames = default_model_and_frames
    db = tmp_path / "default.sqlite"
    with BookmarkStore(db) as store:
        store.add(frames[0], "natural")
    monkeypatch.setattr("onmodel.bookmarks.DEFAULT_DB", db)
    result = measure_bookmarks(manifold, "", None, frames)
    assert result is not None and result[1] == db.resolve()
    marks = result[0]
    assert marks.names == ["natural"] and marks.after.on_manifold is not None and marks.after.on_manifold.all()


def test_measuring_bookmarks_needs_nothing_of_refine(default_model_and_frames, tmp_path, monkeypatch):
    manifold, frames = default_model_and_frames
    db = tmp_path / "marks.sqlite"
    with BookmarkStore(db) as store:
        store.add(frames[0], "natural")
    for name in [m for m in sys.modules if m.startswith("onmodel.refine")]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, "onmodel.refine", None)  # importing anything of refine now raises ImportError
    assert measure_bookmarks(manifold, None, None, frames) is None
    result = measure_bookmarks(manifold, db, None, frames)
    assert result is not None and result[0].names == ["natural"]


def test_missing_or_empty_databases_are_one_line_errors(trained, tmp_path, capsys):
    corpus, _, model = trained
    empty = tmp_path / "empty.sqlite"
    BookmarkStore(empty).close()
    for db, message in ((tmp_path / "none.sqlite", "no bookmark database at"), (empty, "no bookmarks in")):
        argv = ["eval", "--model", str(model), "--corpus", str(corpus), "--bookmarks", str(db), "--out",
                str(tmp_path / "r")]
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert message in err and str(db) in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "r").exists()  # failed before any measuring or writing
