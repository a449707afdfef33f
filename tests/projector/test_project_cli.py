"""`onmodel project` and `onmodel export` end to end, in a subprocess, on a real take."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from onmodel.paths import bundled_takes
from onmodel.projector.manifold import Manifold
from onmodel.schema import ARKIT_NAMES, INDEX
from onmodel.takes import read_take


def onmodel(*args: str) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
    return subprocess.run([sys.executable, "-m", "onmodel.cli", *map(str, args)], capture_output=True, text=True,
                          env=env, timeout=120)


@pytest.fixture(scope="module")
def real_take():
    return bundled_takes()[1]


def test_project_a_real_take_end_to_end(tmp_path, bundle_dir, real_take):
    out = tmp_path / "clean.csv"
    run = onmodel("project", real_take, "-o", out, "--model", bundle_dir)
    assert run.returncode == 0, run.stderr
    line = run.stdout.strip()
    assert "\n" not in line and "3809 frames" in line and "mean distance to the manifold" in line
    source, result = read_take(real_take), read_take(out)
    assert result.format == "livelink" and result.header == source.header
    assert result.timecodes == source.timecodes and result.extra_columns == source.extra_columns
    expected = Manifold.load(bundle_dir).project(source.weights)
    np.testing.assert_allclose(result.weights, expected, atol=1e-9)
    # The summary's figures are the real ones.
    before = Manifold.load(bundle_dir).distance(source.weights).mean()
    assert f"{before:.3f} ->" in line


def test_project_arkit_csv_with_pins_and_blend(tmp_path, bundle_dir, real_take):
    take = read_take(real_take)
    src = tmp_path / "arkit.csv"
    rows = ["time,note," + ",".join(ARKIT_NAMES)]
    rows += [f"{k / 30:.4f},n{k}," + ",".join(f"{v:.6f}" for v in take.weights[k]) for k in range(300)]
    src.write_text("\n".join(rows) + "\n")
    out = tmp_path / "out.csv"
    run = onmodel("project", src, "-o", out, "--model", bundle_dir, "--mode", "blend", "--alpha", "0.5",
                  "--pin", "jawOpen=0.25", "--pin", "BrowInnerUp=0.75")
    assert run.returncode == 0, run.stderr
    result = read_take(out)
    assert result.format == "arkit" and result.timecodes[:2] == ["0.0000", "0.0333"]
    assert result.extra_columns == {"note": [f"n{k}" for k in range(300)]}
    assert out.read_text().splitlines()[0] == rows[0]
    assert np.all(result.weights[:, INDEX["jawOpen"]] == np.float32(0.25))
    assert np.all(result.weights[:, INDEX["browInnerUp"]] == np.float32(0.75))
    assert "alpha 0.5" in run.stdout and "2 pinned" in run.stdout


def test_pins_over_frame_ranges_hold_there_only(tmp_path, bundle_dir, real_take):
    out = tmp_path / "pinned.csv"
    run = onmodel("project", real_take, "-o", out, "--model", bundle_dir, "--pin", "JawOpen=0.4@100-199")
    assert run.returncode == 0, run.stderr
    got, j = read_take(out).weights, INDEX["jawOpen"]
    assert np.all(got[100:200, j] == np.float32(0.4))
    expected = Manifold.load(bundle_dir).project(read_take(real_take).weights)
    np.testing.assert_allclose(np.r_[got[:100], got[200:]], np.r_[expected[:100], expected[200:]], atol=1e-6)


def test_set_channels_hold_frame_by_frame(tmp_path, real_take):
    """`--set` is the projection's set_channels: jawOpen and mouthSmileLeft keep each frame's own value on the
    bundled model, exactly what Manifold.project gives with the same mask."""
    out = tmp_path / "set.csv"
    run = onmodel("project", real_take, "-o", out, "--set", "jawOpen,MouthSmileLeft")
    assert run.returncode == 0, run.stderr
    assert "2 set" in run.stdout
    source, got = read_take(real_take).weights, read_take(out).weights
    held = np.zeros(52, bool)
    held[[INDEX["jawOpen"], INDEX["mouthSmileLeft"]]] = True
    np.testing.assert_allclose(got, Manifold.load().project(source, set_channels=held), atol=1e-5)
    for name in ("jawOpen", "mouthSmileLeft"):
        j = INDEX[name]
        assert np.abs(got[:, j] - np.clip(source[:, j], 0, 1)).mean() < 0.02, name


def test_off_mode_writes_the_take_back_unchanged(tmp_path, bundle_dir, real_take):
    out = tmp_path / "same.csv"
    assert onmodel("project", real_take, "-o", out, "--mode", "off", "--model", bundle_dir).returncode == 0
    original, written = real_take.read_text().splitlines(), out.read_text().splitlines()
    # Identical but for the lines holding a value above 1, which reading clips.
    assert len(original) == len(written)
    differing = {i for i, (a, b) in enumerate(zip(original, written, strict=True)) if a != b}
    shapes = slice(2, 54)  # Timecode, BlendShapeCount, the 52 shapes, then the angles
    over_one = {i for i, line in enumerate(original[1:], 1) if max(map(float, line.split(",")[shapes])) > 1}
    assert differing == over_one and len(over_one) < 0.03 * len(original)


@pytest.mark.parametrize("args, message", [
    (["--pin", "jawOpened=0.3"], "--pin 'jawOpened=0.3': 'jawOpened' is not an ARKit blendshape name"),
    (["--pin", "jawOpen"], "expected NAME=VALUE"),
    (["--pin", "jawOpen=high"], "'high' is not a number"),
    (["--pin", "jawOpen=1.5"], "value must be in [0, 1]"),
    (["--pin", "jawOpen=0.1", "--pin", "JawOpen=0.2"], "pinned twice"),
    (["--pin", "jawOpen=0.1@3809"], "frame 3809 is past the end of the take (3809 frames, 0..3808)"),
    (["--mode", "blend", "--alpha", "1.5"], "--alpha must be in [0, 1]"),
    (["--alpha", "0.5"], "--alpha only applies with --mode blend"),
    (["--set", "jawOpen,jawOpened"], "--set 'jawOpen,jawOpened': 'jawOpened' is not an ARKit blendshape name"),
    (["--set", "jawOpen", "--set", "JawOpen"], "jawOpen is given twice"),
])
def test_bad_flags_are_one_line_errors(tmp_path, bundle_dir, real_take, args, message):
    run = onmodel("project", real_take, "-o", tmp_path / "o.csv", "--model", bundle_dir, *args)
    assert run.returncode == 2
    assert run.stderr.strip() == f"onmodel project: error: {run.stderr.strip().split('error: ', 1)[1]}"
    assert message in run.stderr and "Traceback" not in run.stderr
    assert not (tmp_path / "o.csv").exists()


def test_missing_and_malformed_files_are_one_line_errors(tmp_path, bundle_dir, real_take):
    run = onmodel("project", tmp_path / "nope.csv", "-o", tmp_path / "o.csv", "--model", bundle_dir)
    assert run.returncode == 2 and "nope.csv: no such file" in run.stderr and "Traceback" not in run.stderr
    bad = tmp_path / "bad.csv"
    bad.write_text(",".join(ARKIT_NAMES) + "\n" + ",".join(["0.1"] * 51 + ["x"]) + "\n")
    run = onmodel("project", bad, "-o", tmp_path / "o.csv", "--model", bundle_dir)
    assert run.returncode == 2 and "bad.csv:2 [tongueOut]: not a number: 'x'" in run.stderr
    run = onmodel("project", real_take, "-o", tmp_path / "o.csv", "--model", tmp_path / "no-model")
    assert run.returncode == 2 and "no such model directory" in run.stderr
    run = onmodel("project", real_take, "-o", real_take, "--model", bundle_dir)
    assert run.returncode == 2 and "refusing to overwrite the input" in run.stderr
    run = onmodel("project", real_take, "-o", tmp_path / "no" / "dir.csv", "--model", bundle_dir)
    assert run.returncode == 2 and "cannot write" in run.stderr


def test_export_onnx_end_to_end(tmp_path, bundle_dir):
    ort = pytest.importorskip("onnxruntime")
    out = tmp_path / "projection.onnx"
    run = onmodel("export", "-o", out, "--model", bundle_dir)
    assert run.returncode == 0, run.stderr
    assert f"wrote {out}" in run.stdout
    x = read_take(bundled_takes()[0]).weights[:100]
    corrected, distance = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"]).run(
        None, {"weights": x})
    np.testing.assert_allclose(corrected, Manifold.load(bundle_dir).project(x), atol=1e-5)


def test_the_docs_spell_export_with_the_flags_its_help_lists():
    import re

    repo = Path(__file__).resolve().parents[2]
    help_text = onmodel("export", "--help").stdout
    spelled = [m for doc in (repo / "README.md", *sorted((repo / "docs").glob("*.md")))
               for m in re.findall(r"`onmodel export ([^`]*)`", doc.read_text(encoding="utf-8"))]
    assert len(spelled) >= 3
    for flags in spelled:
        for flag in re.findall(r"(?<![\w-])(--?[a-z][\w-]*)", flags):
            assert re.search(rf"(?<![\w-]){re.escape(flag)}\b", help_text), f"`onmodel export {flags}`: {flag}"
