"""`onmodel train` and `onmodel eval` end to end on slices of the bundled corpus: the main path in real
subprocesses, the error paths through the same entry point in-process."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from onmodel.cli import main
from onmodel.schema import INDEX
from tests.projector.training_helpers import write_slices

SMALL = ["--epochs", "2", "--samples", "400", "--restarts", "1", "--grid", "top=7-4-7", "--grid", "bottom=12-7-12",
         "--quiet"]


def onmodel(*args, env=None):
    environ = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", **(env or {})}
    return subprocess.run([sys.executable, "-m", "onmodel.cli", *map(str, args)], capture_output=True, text=True,
                          env=environ, timeout=300)


@pytest.fixture(scope="module")
def corpus(tmp_path_factory):
    return write_slices(tmp_path_factory.mktemp("corpus"))


def test_train_then_eval(corpus, tmp_path):
    model = tmp_path / "model"
    done = onmodel("train", *corpus, "-o", model, *SMALL)
    assert done.returncode == 0, done.stderr
    assert "top: chose 7-4-7" in done.stdout and "wrote" in done.stdout
    manifest = json.loads((model / "manifest.json").read_text())
    assert manifest["training"]["epochs"] == 2
    assert [c["file"] for c in manifest["corpus"]] == [p.name for p in corpus]
    assert (model / "training_curve.png").exists()

    out = tmp_path / "report"
    done = onmodel("eval", "--model", model, "--corpus", corpus[0].parent, "-o", out)
    assert done.returncode == 0, done.stderr
    assert "gaussian" in done.stdout and (out / "report.md").exists()
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["frames"] == sum(b["stop"] - b["start"] for b in manifest["training"]["holdout"])


def test_with_bookmarks_adds_the_bookmarked_faces(corpus, tmp_path, capsys):
    from onmodel.bookmarks import BookmarkStore

    db = tmp_path / "bookmarks.sqlite"
    face = np.zeros(52, dtype=np.float32)
    face[INDEX["jawOpen"]] = 0.8
    with BookmarkStore(db) as store:
        store.add(face, "open jaw")
        store.add(face * 0.5, "half open")
    assert main(["train", *map(str, corpus), "-o", str(tmp_path / "model"), *SMALL, "--with-bookmarks", str(db)]) == 0
    assert "2 bookmarks" in capsys.readouterr().out
    training = json.loads((tmp_path / "model" / "manifest.json").read_text())["training"]
    assert training["extra_frames"] == 2 and training["extra_share"] == 0.1


@pytest.mark.parametrize("args, message", [
    (["--grid", "top=7-x-7"], "widths must be integers"),
    (["--grid", "nose=7-4-7"], "REGION one of"),
    (["--epochs", "0"], "--epochs"),
    (["--restarts", "0"], "--restarts"),
    (["--with-bookmarks", "{tmp}/none.sqlite"], "none.sqlite"),
])
def test_bad_flags_are_one_line_errors(corpus, tmp_path, capsys, args, message):
    argv = ["train", *map(str, corpus), "-o", str(tmp_path / "m"), *(a.format(tmp=tmp_path) for a in args)]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1


def test_missing_takes_and_models_are_one_line_errors(tmp_path, capsys):
    assert main(["train", str(tmp_path / "nothing.csv"), "-o", str(tmp_path / "m")]) == 2
    assert "nothing.csv" in capsys.readouterr().err
    assert main(["eval", "--model", str(tmp_path / "nowhere"), "-o", str(tmp_path / "r")]) == 2
    assert "nowhere" in capsys.readouterr().err
