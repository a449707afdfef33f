"""The optional parts of onmodel (pip "extras") and the one-line message when a command's extra is missing.

``pip install onmodel`` gives the run-time core (daemon, drivers' host, projection, ctl). A command that needs more
calls :func:`require` before any heavy import, so a missing extra is one actionable line, not a traceback.
"""

from __future__ import annotations

import importlib.util

from onmodel.errors import OnmodelError

#: Extra -> (import name, pip package) of what it brings, as pyproject.toml's optional-dependencies list them.
EXTRAS: dict[str, tuple[tuple[str, str], ...]] = {
    "train": (("torch", "torch"), ("sklearn", "scikit-learn"), ("imblearn", "imbalanced-learn"),
              ("matplotlib", "matplotlib")),
    "viewer": (("pyrender", "pyrender"), ("trimesh", "trimesh"), ("PIL", "pillow"), ("imageio", "imageio"),
               ("scipy", "scipy"), ("pygltflib", "pygltflib")),
    "refine": (("GPy", "GPy"), ("matplotlib", "matplotlib"), ("threadpoolctl", "threadpoolctl")),
    "onnx": (("onnx", "onnx"),),
}


class MissingExtra(OnmodelError, ImportError):
    """A command needs an optional part that is not installed; the message says which and how to install it."""


def missing(extra: str, modules: tuple[str, ...] | None = None) -> list[str]:
    """The pip packages of ``extra`` (only those importing as ``modules``, if given) that cannot be imported."""
    return [package for module, package in EXTRAS[extra]
            if (modules is None or module in modules) and importlib.util.find_spec(module) is None]


def require(extra: str, what: str, modules: tuple[str, ...] | None = None) -> None:
    """MissingExtra naming ``extra`` and its install command unless what ``extra`` brings is importable.

    ``what`` names the need in the message, e.g. ``"onmodel view"``; ``modules``: check only these of the extra's
    (a command that needs part of it).
    """
    absent = missing(extra, modules)
    if absent:
        raise MissingExtra(f"{what} needs the '{extra}' extra ({', '.join(absent)} not installed): "
                           f"pip install 'onmodel[{extra}]'")
