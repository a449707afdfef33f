"""``onmodel rig import`` and ``onmodel rig info`` as the user runs them (real processes)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

QUAD = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3 4\n"


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")
    return subprocess.run([sys.executable, "-m", "onmodel.cli", *args], capture_output=True, text=True, env=env,
                          timeout=120)


def test_import_then_info(tmp_path: Path) -> None:
    folder = tmp_path / "rig"
    folder.mkdir()
    (folder / "base.obj").write_text(QUAD)
    (folder / "browInnerUp_L.obj").write_text(QUAD.replace("v 0 1 0", "v 0 1.2 0"))
    (folder / "browInnerUp_R.obj").write_text(QUAD.replace("v 1 1 0", "v 1 1.2 0"))
    (folder / "identity000.obj").write_text(QUAD.replace("v 0 0 0", "v 0 0 0.3"))
    (tmp_path / "map.toml").write_text('[map]\nbrowOuterUpLeft = "browInnerUp_L"\n')
    out = tmp_path / "out.npz"
    done = _run("rig", "import", str(folder), "-o", str(out), "--neutral", "base.obj", "--map",
                str(tmp_path / "map.toml"))
    assert done.returncode == 0, done.stderr
    assert "4 vertices, 2 triangles, 2 shapes, 1 identities" in done.stdout
    info = _run("rig", "info", str(out))
    assert info.returncode == 0, info.stderr
    assert "browInnerUp          -> browInnerUp_L, browInnerUp_R" in info.stdout
    assert "browOuterUpLeft      -> browInnerUp_L" in info.stdout
    assert "unmapped ARKit channels: eyeBlinkLeft" in info.stdout and "tongueOut" in info.stdout


def test_default_rig_info() -> None:
    info = _run("rig", "info")
    assert info.returncode == 0, info.stderr
    assert "26719 vertices" in info.stdout and "53 shapes" in info.stdout and "4 identities" in info.stdout
    assert "cheekPuff            -> cheekPuff_L, cheekPuff_R" in info.stdout
    assert "unmapped ARKit channels: tongueOut" in info.stdout
    assert "rig shapes no channel drives: none" in info.stdout


def test_errors_are_one_line(tmp_path: Path) -> None:
    missing = _run("rig", "import", str(tmp_path / "nowhere"), "-o", str(tmp_path / "x.npz"))
    assert missing.returncode == 2 and "rig folder not found" in missing.stderr
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"junk")
    info = _run("rig", "info", str(bad))
    assert info.returncode == 2 and "not a readable rig bundle" in info.stderr
    for done in (missing, info):
        assert "Traceback" not in done.stderr and len(done.stderr.strip().splitlines()) == 1
