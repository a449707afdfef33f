"""Driver discovery through the ``onmodel.drivers`` entry-point group.

Any installed distribution may register a driver::

    [project.entry-points."onmodel.drivers"]
    breathing = "onmodel_example_driver:BreathingDriver"

A driver whose import fails (a missing optional dependency, a broken plugin) is listed as unavailable with the
reason; discovery itself never fails because of one plugin.
"""

from __future__ import annotations

import importlib.metadata
import logging
from dataclasses import dataclass

from onmodel.drivers.base import Driver
from onmodel.drivers.common import PACKAGES, missing_message
from onmodel.errors import ConfigError, DeviceError

log = logging.getLogger(__name__)

GROUP = "onmodel.drivers"


@dataclass(frozen=True)
class DriverInfo:
    """One installed driver: where it comes from, and its class or why it cannot be loaded."""

    name: str
    target: str  # "module:attribute" as registered
    distribution: str | None
    driver: type[Driver] | None = None
    error: str | None = None

    @property
    def available(self) -> bool:
        return self.driver is not None

    @property
    def description(self) -> str:
        return self.driver.description if self.driver is not None else ""


def _load(ep: importlib.metadata.EntryPoint) -> DriverInfo:
    dist = _dist(ep)
    try:
        obj = ep.load()
    except ImportError as err:
        if dist == "onmodel" and err.name in PACKAGES:  # a built-in driver whose device library is not installed
            return DriverInfo(ep.name, ep.value, dist, error=missing_message([PACKAGES[err.name]]))
        missing = f" (missing module {err.name!r})" if err.name else ""
        return DriverInfo(ep.name, ep.value, dist, error=f"import failed{missing}: {err}")
    except Exception as err:  # a broken plugin must not break discovery of the others
        log.debug("loading driver %s failed", ep.name, exc_info=True)
        return DriverInfo(ep.name, ep.value, dist, error=f"import failed: {type(err).__name__}: {err}")
    if not (isinstance(obj, type) and issubclass(obj, Driver)):
        return DriverInfo(ep.name, ep.value, dist, error=f"{ep.value} is not an onmodel.drivers.base.Driver subclass")
    driver: type[Driver] = obj
    if driver.name != ep.name:
        log.debug("driver class %s names itself %r but is registered as %r", ep.value, driver.name, ep.name)
    return DriverInfo(ep.name, ep.value, dist, driver=driver)


def entry_points() -> list[importlib.metadata.EntryPoint]:
    """The registered entry points, one per name, sorted. A name registered twice keeps onmodel's own (a plugin
    cannot take over a built-in driver's name), else the first found on sys.path."""
    seen: dict[str, importlib.metadata.EntryPoint] = {}
    for ep in importlib.metadata.entry_points(group=GROUP):
        first = seen.setdefault(ep.name, ep)
        if first.value == ep.value:
            continue
        keep = ep if _dist(ep) == "onmodel" and _dist(first) != "onmodel" else first
        drop = ep if keep is first else first
        log.warning("driver %r registered twice (%s by %s, %s by %s); using %s", ep.name, keep.value, _dist(keep),
                    drop.value, _dist(drop), keep.value)
        seen[ep.name] = keep
    return [seen[name] for name in sorted(seen)]


def _dist(ep: importlib.metadata.EntryPoint) -> str | None:
    return ep.dist.name if ep.dist is not None else None


def discover() -> list[DriverInfo]:
    """Every installed driver, loaded (imports each driver module), sorted by name."""
    return [_load(ep) for ep in entry_points()]


def names() -> list[str]:
    """Names of the installed drivers, without importing them."""
    return [ep.name for ep in entry_points()]


def load(name: str) -> type[Driver]:
    """The driver class registered as ``name``. ConfigError when none is; DeviceError when it cannot be loaded."""
    for ep in entry_points():
        if ep.name == name:
            info = _load(ep)
            if info.driver is None:
                raise DeviceError(f"driver {name!r} is unavailable: {info.error}")
            return info.driver
    known = ", ".join(names()) or "none"
    raise ConfigError(f"no driver named {name!r} is installed (installed: {known}; see `onmodel drive --list`)")
