"""``onmodel drive gamepad``: a gamepad puppeteering the face through a TOML mapping.

The driver finds a pad on one of three transports, in this order unless ``--backend`` picks one:

1. hidapi: Xbox Wireless (Bluetooth), DualShock 4, DualSense and any HID gamepad through its report descriptor
   (:mod:`.hid`);
2. libusb (pyusb): wired Xbox 360 (XInput) and Xbox One (GIP) pads, which are not HID-class (:mod:`.usb`);
   in auto mode a pad that a kernel driver holds is left to it;
3. evdev, on Linux: whatever pad a kernel driver already reads (:mod:`.linux.evdev`).

Each pad's reports become one normalised :class:`~.reports.GamepadState`; the mapping
(:mod:`.mapping`, default ``default.toml``) turns a state into channel weights and button presses
into commands (``"mode:toggle"``, ``"preset:next"``) that travel in :attr:`DriverFrame.commands`.

A pad publishes only when the face changes, plus a keep-alive of the current values every ``--keepalive`` seconds
so the daemon knows the source is still there. Unplugging surfaces as DeviceError; the host closes, retries
``open`` (which enumerates again) and logs when the pad is back.
"""

from __future__ import annotations

import argparse
import functools
import importlib
import logging
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from onmodel.drivers.base import Driver, DriverFrame
from onmodel.drivers.common import PACKAGES, Deadline, missing_message
from onmodel.drivers.gamepad.hid import find_hid_pads, open_hid_pad
from onmodel.drivers.gamepad.linux.evdev import find_evdev_pads, open_evdev_pad
from onmodel.drivers.gamepad.mapping import GamepadMapping, load_mapping
from onmodel.drivers.gamepad.reports import GamepadState
from onmodel.drivers.gamepad.source import PadSource
from onmodel.drivers.gamepad.usb import PyUsbTransport, UsbPadInfo, UsbSource, find_usb_pads
from onmodel.errors import ConfigError, DeviceError

log = logging.getLogger(__name__)

BACKENDS = ("auto", "hid", "usb", "evdev")
#: Each backend's library module.
_MODULES = {"hid": "hid", "usb": "usb.core", "evdev": "evdev"}


@dataclass(frozen=True)
class PadCandidate:
    """A pad one backend can see, and how to open it."""

    backend: str
    ids: str  # "vvvv:pppp"
    model: str
    where: str  # a hidapi path, a USB bus/address, an evdev node
    open: Callable[[], PadSource]

    def matches(self, selector: str) -> bool:
        s = selector.lower()
        return s == self.ids or s in self.where.lower() or s in self.model.lower()


class GamepadDriver(Driver):
    """Sticks, triggers and buttons of a gamepad mapped to face channels and commands."""

    name = "gamepad"
    description = ("gamepad over hidapi (Xbox Bluetooth, DualShock 4, DualSense, any HID pad), libusb (Xbox 360/One "
                   "wired) or evdev, mapped to face channels by a TOML file")
    rate_hz = None  # a pad publishes on change (plus keep-alives)
    intent = "set"  # a person holds each stick and trigger where the face should be

    def __init__(self, mapping: GamepadMapping | None = None, *, backend: str = "auto", device: str | None = None,
                 keepalive_s: float = 0.5, hid_api: Any = None, usb_core: Any = None, evdev_api: Any = None) -> None:
        if backend not in BACKENDS:
            raise ConfigError(f"unknown gamepad backend {backend!r}; expected one of {list(BACKENDS)}")
        if keepalive_s < 0:
            raise ConfigError(f"--keepalive must be >= 0 seconds, got {keepalive_s}")
        self.mapping = mapping if mapping is not None else load_mapping()
        self.channels = self.mapping.channels
        self.backend, self.selector, self.keepalive_s = backend, device, keepalive_s
        self._hid_api, self._usb_core, self._evdev_api = hid_api, usb_core, evdev_api
        self._source: PadSource | None = None
        self._previous: GamepadState | None = None
        self._last_values: dict[str, float] | None = None
        self._last_emit = 0.0

    @property
    def source(self) -> PadSource | None:
        """The open pad (its description and counters), None while closed."""
        return self._source

    # -- configuration -------------------------------------------------------------------------------------------

    @classmethod
    def add_arguments(cls, parser: argparse.ArgumentParser) -> None:
        g = parser.add_argument_group("gamepad")
        g.add_argument("--mapping", metavar="FILE.toml",
                       help="stick/trigger/button mapping (default: the packaged gamepad/default.toml)")
        g.add_argument("--backend", choices=BACKENDS, default="auto",
                       help="where to look for the pad: hidapi, libusb (Xbox 360/One wired), evdev, or all in that "
                            "order (default: %(default)s)")
        g.add_argument("--device", metavar="SEL",
                       help="which pad: VID:PID in hex (054c:09cc), or part of its path or name (default: the first)")
        g.add_argument("--keepalive", metavar="S", type=float, default=0.5,
                       help="re-send the current face this often while the pad is idle, 0 for never "
                            "(default: %(default)s)")
        g.add_argument("--list-devices", action="store_true", help="list the pads each backend sees, then exit")

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> GamepadDriver:
        driver = cls(load_mapping(args.mapping), backend=args.backend, device=args.device,
                     keepalive_s=args.keepalive)
        driver.check_libraries()
        return driver

    @classmethod
    def run_tool(cls, args: argparse.Namespace) -> int | None:
        if not getattr(args, "list_devices", False):
            return None
        driver = cls(load_mapping(args.mapping), backend=args.backend)
        driver.check_libraries()
        pads = driver.candidates()
        for pad in pads:
            print(f"{pad.backend:<6} {pad.ids}  {pad.model}  [{pad.where}]")
        if not pads:
            print("no gamepads found (check the pad is connected and readable: udev rules for /dev/hidraw*, "
                  "/dev/bus/usb, /dev/input/event*)")
        sys.stdout.flush()
        return 0

    # -- discovery -----------------------------------------------------------------------------------------------

    def _backends(self) -> tuple[str, ...]:
        if self.backend != "auto":
            return (self.backend,)
        return ("hid", "usb", "evdev") if sys.platform.startswith("linux") or self._evdev_api else ("hid", "usb")

    def missing_packages(self) -> list[str]:
        """The pip packages of the selected backends that are not installed (a library given to the constructor is
        there)."""
        given = {"hid": self._hid_api, "usb": self._usb_core, "evdev": self._evdev_api}
        missing = []
        for backend in self._backends():
            if given[backend] is None:
                try:
                    importlib.import_module(_MODULES[backend])
                except ImportError:
                    missing.append(PACKAGES[_MODULES[backend]])
        return missing

    def check_libraries(self) -> None:
        """ConfigError when no selected backend's library is installed (waiting for a pad would never end); a
        warning naming the backends that are off when only some are."""
        missing = self.missing_packages()
        if len(missing) == len(self._backends()):
            raise ConfigError(f"gamepad: no backend library for --backend {self.backend}: {missing_message(missing)}")
        if missing:
            log.warning("gamepad: %s; the other backends still look for pads", missing_message(missing))

    def candidates(self) -> list[PadCandidate]:
        """The pads the selected backends see now, in the order they are tried."""
        order = ("hid", "usb", "evdev") if self.backend == "auto" else (self.backend,)
        found: list[PadCandidate] = []
        for backend in order:
            found += {"hid": self._hid_candidates, "usb": self._usb_candidates, "evdev": self._evdev_candidates}[
                backend]()
        return found

    def _hid_candidates(self) -> list[PadCandidate]:
        hid_api = self._hid_api or self._library("hid", "hidapi")
        if hid_api is None:
            return []
        return [PadCandidate("hid", p.ids, p.model, p.path.decode(errors="replace"),
                             functools.partial(open_hid_pad, hid_api, p)) for p in find_hid_pads(hid_api)]

    def _usb_candidates(self) -> list[PadCandidate]:
        usb_core = self._usb_core or self._library("usb.core", "pyusb")
        if usb_core is None:
            return []
        detach = self.backend == "usb"  # in auto mode a pad that a kernel driver holds is left to it (evdev)

        def opener(pad: UsbPadInfo) -> PadSource:
            return UsbSource(PyUsbTransport(pad, usb_core, detach_kernel_driver=detach), pad)

        return [PadCandidate("usb", p.ids, p.model, f"bus {p.bus} address {p.address}", functools.partial(opener, p))
                for p in find_usb_pads(usb_core)]

    def _evdev_candidates(self) -> list[PadCandidate]:
        if self._evdev_api is None and not sys.platform.startswith("linux"):
            return []
        return [PadCandidate("evdev", p.ids, p.name, p.path, functools.partial(open_evdev_pad, p, self._evdev_api))
                for p in find_evdev_pads(self._evdev_api)]

    def _library(self, module: str, package: str) -> Any:
        """The backend's library, or None in auto mode when it is not installed."""
        try:
            return importlib.import_module(module)
        except ImportError as err:
            if self.backend != "auto":
                raise DeviceError(f"the {package} package is not installed ({err}); "
                                  "pip install 'onmodel[drivers]'") from err
            log.debug("%s not installed: %s", package, err)
            return None

    # -- hooks ---------------------------------------------------------------------------------------------------

    def _open(self) -> None:
        pads = self.candidates()
        if self.selector:
            pads = [p for p in pads if p.matches(self.selector)]
        if not pads:
            which = f" matching {self.selector!r}" if self.selector else ""
            raise DeviceError(f"no gamepad{which} found (backend {self.backend})")
        errors = []
        for pad in pads:
            try:
                self._source = pad.open()
                break
            except DeviceError as err:
                errors.append(str(err))
        else:
            raise DeviceError("; ".join(errors))
        log.info("gamepad: %s", self._source.description)
        self._previous, self._last_values, self._last_emit = None, None, 0.0

    def _read(self, timeout: float | None) -> DriverFrame | None:
        assert self._source is not None
        deadline = Deadline(timeout)
        while True:
            wait = deadline.left()
            if self.keepalive_s > 0 and self._last_values is not None:  # wake up in time for the next keep-alive
                wait = deadline.cap(max(0.0, self._last_emit + self.keepalive_s - time.monotonic()))
            state = self._source.read_state(wait)
            now = time.monotonic()
            if state is not None:
                t_ns = time.time_ns()
                values = self.mapping.apply(state)
                commands = self.mapping.commands(self._previous, state)
                self._previous = state
                if commands or values != self._last_values or self._keepalive_due(now):
                    return self._emit(values, t_ns, commands, now)
            elif self._last_values is not None and self._keepalive_due(now):
                return self._emit(self._last_values, time.time_ns(), (), now)
            if deadline.passed():
                return None

    def _keepalive_due(self, now: float) -> bool:
        return self.keepalive_s > 0 and now - self._last_emit >= self.keepalive_s

    def _emit(self, values: dict[str, float], t_ns: int, commands: tuple[str, ...], now: float) -> DriverFrame:
        self._last_values, self._last_emit = values, now
        return DriverFrame(values=values, t_capture_ns=t_ns, commands=commands)

    def _close(self) -> None:
        if self._source is not None:
            source, self._source = self._source, None
            source.close()
