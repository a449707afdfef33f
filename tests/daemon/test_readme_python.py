"""The README's Python section runs as written: against the bundled model, a real take and a live daemon."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

from onmodel.paths import bundled_takes
from onmodel.projector.bundle import DEFAULT_MODEL_DIR
from onmodel.schema import INDEX
from onmodel.takes import read_take
from tests.daemon.daemon_helpers import Daemon, Publisher, child_env, short_dir

README = Path(__file__).resolve().parents[2] / "README.md"


def _python_block() -> str:
    section = README.read_text(encoding="utf-8").split("\n## Python\n", 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"```python\n(.*?)```", section, re.S)
    assert len(blocks) == 1, "the README's Python section has one example"
    return str(blocks[0])


def test_the_readme_python_example_runs(tmp_path: Path) -> None:
    code = _python_block()
    assert len(code.strip().splitlines()) <= 17
    shutil.copy(bundled_takes()[0], tmp_path / "take.csv")
    runtime = short_dir()
    (runtime / "onmodel").mkdir(mode=0o700)
    default_output = f"ipc://{runtime}/onmodel/output"  # where default_output_endpoint() points in this runtime dir
    with Daemon(DEFAULT_MODEL_DIR, "--output-endpoint", default_output, sock_dir=runtime) as d:
        pub = Publisher(d.input, "cam", "--rate", "100", env=d.env)
        try:
            done = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=d.env, capture_output=True,
                                  text=True, timeout=120)
        finally:
            pub.stop()
    assert done.returncode == 0, done.stderr
    lines = done.stdout.strip().splitlines()
    assert len(lines) == 3 and all(line.split()[1] == "PROJECT" for line in lines), done.stdout
    clean = read_take(tmp_path / "take.clean.csv")
    original = read_take(tmp_path / "take.csv")
    assert clean.n_frames == original.n_frames and clean.format == original.format
    assert abs(clean.weights[:, INDEX["jawOpen"]] - 0.3).max() < 1e-3  # the pin held in every frame


def test_the_readme_python_example_says_so_when_no_daemon_runs(tmp_path: Path) -> None:
    shutil.copy(bundled_takes()[0], tmp_path / "take.csv")
    runtime = short_dir()
    (runtime / "onmodel").mkdir(mode=0o700)
    done = subprocess.run([sys.executable, "-c", _python_block()], cwd=tmp_path, env=child_env(runtime),
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "no frames: is `onmodel daemon` running?"
    assert (tmp_path / "take.clean.csv").exists()
