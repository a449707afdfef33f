"""With only the core installed, every command whose extra is missing says so in one line and exits 2.

The environment is real: a fresh virtualenv holding the onmodel wheel (no dependencies) and the core's four
dependencies (numpy, pyzmq, python-osc, tqdm) linked in from this one, and nothing else.
"""

from __future__ import annotations

import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

from onmodel.extras import EXTRAS

#: The core's dependencies as folders in site-packages (pyproject.toml's ``dependencies``).
CORE = ("numpy", "numpy.libs", "zmq", "pyzmq.libs", "pythonosc", "tqdm")


@pytest.fixture(scope="module")
def core_python(wheel: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    venv = tmp_path_factory.mktemp("core") / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    python = venv / "bin" / "python"
    site = Path(subprocess.run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                               capture_output=True, text=True, check=True).stdout.strip())
    subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--target", str(site),
                    str(wheel)], check=True)
    here = Path(sysconfig.get_paths()["purelib"])
    for name in CORE:
        if (here / name).exists():
            (site / name).symlink_to(here / name)
    return python


COMMANDS = [
    (["view", "--snapshot", "face.png"], "viewer"),
    (["eval", "-o", "report"], "train"),
    (["train", "-o", "model"], "train"),
    (["refine", "show", "take.csv", "-o", "map.png"], "refine"),
    (["refine", "serve"], "refine"),
    (["export", "-o", "model.onnx"], "onnx"),
    (["rig", "export", "-o", "face.glb"], "viewer"),
]


def test_the_core_environment_has_the_core_and_nothing_more(core_python: Path) -> None:
    code = ("import importlib.util as u, onmodel, numpy, zmq, pythonosc, tqdm\n"
            f"print([m for _, pairs in {EXTRAS!r}.items() for m, _ in pairs if u.find_spec(m)])")
    done = subprocess.run([str(core_python), "-c", code], capture_output=True, text=True)
    assert done.returncode == 0 and done.stdout.strip() == "[]", done.stderr + done.stdout


@pytest.mark.parametrize("argv, extra", COMMANDS, ids=[" ".join(a[:2]) for a, _ in COMMANDS])
def test_a_missing_extra_is_one_actionable_line(core_python: Path, tmp_path: Path, argv: list[str],
                                                extra: str) -> None:
    (tmp_path / "take.csv").write_text("jawOpen\n0.5\n")
    done = subprocess.run([str(core_python), "-m", "onmodel.cli", *argv], cwd=tmp_path, capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 2, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in done.stderr, done.stderr
    assert f"the '{extra}' extra" in lines[0] and lines[0].endswith(f"pip install 'onmodel[{extra}]'"), lines[0]
    command = " ".join(argv[:2]) if argv[0] in ("refine", "rig") else argv[0]
    assert f"onmodel {command} needs" in lines[0], lines[0]


def test_the_core_commands_run_without_any_extra(core_python: Path, tmp_path: Path) -> None:
    for argv in (["--help"], ["ctl", "--help"], ["daemon", "--help"], ["project", "--help"]):
        done = subprocess.run([str(core_python), "-m", "onmodel.cli", *argv], cwd=tmp_path, capture_output=True,
                              text=True, timeout=120)
        assert done.returncode == 0, (argv, done.stderr)


def test_onnx_export_does_not_need_torch(tmp_path: Path) -> None:
    code = ("import sys; sys.modules['torch'] = None\n"  # any import of torch now fails
            "from onmodel.cli import main\n"
            f"sys.exit(main(['export', '-o', {str(tmp_path / 'm.onnx')!r}]))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "m.onnx").stat().st_size > 1000
