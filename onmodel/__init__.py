"""onmodel: keeps facial expressions on-model.

The public Python API is the names below, imported on first use (``import onmodel`` itself loads nothing but this
file, so the command line and light tools stay fast)::

    import onmodel
    manifold = onmodel.Manifold.load()               # the bundled model
    take = onmodel.read_take("take.csv")
    onmodel.write_take("clean.csv", take, manifold.project(take.weights, pins={"jawOpen": 0.3}))
    with onmodel.FrameSubscriber(onmodel.default_output_endpoint()) as live:
        frame = live.latest(timeout_s=1.0)           # a CorrectedFrame, or None when none came in 1 s

The shared core lives in this folder (the blendshape schema, the wire protocol, takes, bookmarks, the request/reply
layer, errors, paths); the folders beside it are installed as ``onmodel.projector``, ``onmodel.daemon``,
``onmodel.drivers``, ``onmodel.viewer`` and ``onmodel.refine``.
"""

# No ``from __future__ import annotations`` and only underscored imports: ``dir(onmodel)`` lists the API and nothing
# this file needs to provide it.
import importlib as _importlib
from typing import TYPE_CHECKING as _TYPE_CHECKING

__version__ = "0.1.0"

#: Public name -> the module that defines it.
_EXPORTS: dict[str, str] = {
    "Manifold": "onmodel.projector.manifold",
    "Take": "onmodel.takes", "read_take": "onmodel.takes", "write_take": "onmodel.takes",
    "RawFrame": "onmodel.wire", "CorrectedFrame": "onmodel.wire", "Mode": "onmodel.wire",
    "Pose": "onmodel.pose",
    "ARKIT_NAMES": "onmodel.schema",
    "FrameSubscriber": "onmodel.subscriber",
    "ControlClient": "onmodel.daemon.client",
    "RefineClient": "onmodel.refine.client",
    "BookmarkStore": "onmodel.bookmarks",
    "Driver": "onmodel.drivers.base", "DriverFrame": "onmodel.drivers.base",
    "default_output_endpoint": "onmodel.paths", "default_control_endpoint": "onmodel.paths",
    "OnmodelError": "onmodel.errors", "InputFormatError": "onmodel.errors", "ConfigError": "onmodel.errors",
    "BundleError": "onmodel.errors", "ProtocolError": "onmodel.errors", "DeviceError": "onmodel.errors",
    "SecurityError": "onmodel.errors", "RequestError": "onmodel.errors", "RequestTimeout": "onmodel.errors",
}

__all__ = [  # spelled out for tools that read it statically; a test checks it matches _EXPORTS
    "__version__", "Manifold", "Take", "read_take", "write_take", "RawFrame", "CorrectedFrame", "Mode", "Pose",
    "ARKIT_NAMES", "FrameSubscriber", "ControlClient", "RefineClient", "BookmarkStore", "Driver", "DriverFrame",
    "default_output_endpoint", "default_control_endpoint", "OnmodelError", "InputFormatError", "ConfigError",
    "BundleError", "ProtocolError", "DeviceError", "SecurityError", "RequestError", "RequestTimeout",
]

if _TYPE_CHECKING:  # for type checkers and editors; at run time __getattr__ imports on first use
    from onmodel.bookmarks import BookmarkStore
    from onmodel.daemon.client import ControlClient
    from onmodel.drivers.base import Driver, DriverFrame
    from onmodel.errors import (
        BundleError,
        ConfigError,
        DeviceError,
        InputFormatError,
        OnmodelError,
        ProtocolError,
        RequestError,
        RequestTimeout,
        SecurityError,
    )
    from onmodel.paths import default_control_endpoint, default_output_endpoint
    from onmodel.pose import Pose
    from onmodel.projector.manifold import Manifold
    from onmodel.refine.client import RefineClient
    from onmodel.schema import ARKIT_NAMES
    from onmodel.subscriber import FrameSubscriber
    from onmodel.takes import Take, read_take, write_take
    from onmodel.wire import CorrectedFrame, Mode, RawFrame


def __getattr__(name: str) -> object:
    """PEP 562: import a public name's module the first time the name is asked for."""
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'onmodel' has no attribute {name!r}")
    value = getattr(_importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    """The public API (``__all__``) and the module's own dunders; none of the helpers above."""
    return sorted({*__all__, *(n for n in globals() if n.startswith("__") and n.endswith("__"))})
