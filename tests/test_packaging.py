"""The distribution installs as one `onmodel` namespace: no generic top-level modules land in site-packages."""

from __future__ import annotations

import os
import subprocess
import sys
import zipfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
FOLDERS = ("projector", "daemon", "drivers", "viewer", "refine")


def test_wheel_has_only_the_onmodel_namespace(wheel: Path) -> None:
    with zipfile.ZipFile(wheel) as zf:
        tops = {name.split("/", 1)[0] for name in zf.namelist()}
    assert tops == {"onmodel", next(t for t in tops if t.endswith(".dist-info"))}


def test_wheel_carries_the_studios_static_files(wheel: Path) -> None:
    with zipfile.ZipFile(wheel) as zf:
        names = set(zf.namelist())
    static = "onmodel/viewer/studio/static/"
    for name in ("face.js", "vendor/three/LICENSE", "vendor/three/build/three.module.js",
                 "vendor/three/examples/jsm/loaders/GLTFLoader.js"):
        assert static + name in names, name


def test_installed_package_imports_as_onmodel_folders(wheel: Path, tmp_path: Path) -> None:
    target = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--target", str(target),
                    str(wheel)], check=True)
    code = (
        "import importlib, sys\n"
        f"for f in {FOLDERS!r}:\n"
        "    m = importlib.import_module('onmodel.' + f)\n"
        f"    assert m.__file__.startswith({str(target)!r}), m.__file__\n"
        "for generic in ('daemon', 'drivers', 'viewer', 'projector', 'refine'):\n"
        "    assert importlib.util.find_spec(generic) is None, generic\n"
        "print('ok')\n"
    )
    env = {**os.environ, "PYTHONPATH": str(target)}
    # Run outside the checkout so the source folders cannot shadow the installed package.
    done = subprocess.run([sys.executable, "-c", "import importlib.util\n" + code], cwd=tmp_path, env=env,
                          capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "ok"


def test_editable_install_maps_folders() -> None:
    import onmodel.projector

    assert Path(onmodel.projector.__file__).resolve().parent == REPO / "projector"


def test_cli_help_lists_without_heavy_imports() -> None:
    code = "import sys; from onmodel.cli import build_parser; build_parser(); " \
           "print(sorted(m for m in ('torch', 'GPy', 'pyrender', 'cv2') if m in sys.modules))"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout.strip() == "[]"


def test_import_onmodel_is_light_and_the_facade_resolves_every_name() -> None:
    code = ("import sys, onmodel\n"
            "print(sorted(m for m in sys.modules if m.startswith('onmodel') or m in ('numpy', 'zmq')))\n"
            "assert set(onmodel.__all__) == {'__version__', *onmodel._EXPORTS}, 'spelled-out __all__ drifted'\n"
            "public = [n for n in dir(onmodel) if not n.startswith('__')]\n"
            "assert public == sorted(set(onmodel.__all__) - {'__version__'}), public  # no Any, importlib...\n"
            "for name in onmodel.__all__: getattr(onmodel, name)\n"
            "print(sorted(m for m in ('torch', 'GPy', 'pyrender', 'cv2', 'sklearn', 'matplotlib') "
            "if m in sys.modules))\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert done.stdout.splitlines() == ["['onmodel']", "[]"]


def test_onmodel_help_imports_nothing_heavy() -> None:
    code = ("import sys\nfrom onmodel.cli import main\n"
            "try:\n    main(['--help'])\nexcept SystemExit:\n    pass\n"
            "print(sorted(m for m in ('torch', 'GPy', 'pyrender', 'cv2', 'sklearn', 'matplotlib', 'scipy') "
            "if m in sys.modules), file=sys.stderr)\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0 and done.stderr.strip() == "[]", done.stderr
