"""The Linux fallback: a gamepad through its evdev node, for pads a kernel driver already owns (xpad,
hid-playstation, xpadneo, hid-generic).

Events accumulate into a :class:`~..reports.GamepadState` that is handed over at each ``SYN_REPORT``.
Axes follow the kernel's gamepad API (Documentation/input/gamepad.rst): left stick ABS_X/ABS_Y, right stick
ABS_RX/ABS_RY with the triggers on ABS_Z/ABS_RZ (or ABS_BRAKE/ABS_GAS); a pad without ABS_RX/RY (hid-generic)
has its right stick on ABS_Z/ABS_RZ. Each axis is scaled by its own absinfo range.

Face buttons: the kernel's BTN_X and BTN_NORTH are one code. xpad and most Xbox-style drivers report the X button
there, while hid-playstation reports triangle (the north button) there, so Sony pads are read by position and the
rest by letter.

The ``evdev`` device object is the hardware boundary (``read_one()``, ``fileno()``, ``capabilities()``,
``absinfo()``, ``active_keys()``, ``close()``); tests pass a stand-in that replays events.
"""

from __future__ import annotations

import logging
import select
from dataclasses import dataclass
from typing import Any

from onmodel.drivers.common import Deadline
from onmodel.drivers.gamepad.reports import GamepadState, axis_centered, axis_unit
from onmodel.errors import DeviceError

log = logging.getLogger(__name__)

# Codes from linux/input-event-codes.h (stable kernel ABI), so this module imports without the evdev package.
EV_SYN, EV_KEY, EV_ABS = 0x00, 0x01, 0x03
SYN_REPORT, SYN_DROPPED = 0, 3
ABS_X, ABS_Y, ABS_Z, ABS_RX, ABS_RY, ABS_RZ = 0x00, 0x01, 0x02, 0x03, 0x04, 0x05
ABS_GAS, ABS_BRAKE, ABS_HAT0X, ABS_HAT0Y = 0x09, 0x0A, 0x10, 0x11
BTN_JOYSTICK, BTN_GAMEPAD = 0x120, 0x130
BTN_SOUTH, BTN_EAST, BTN_NORTH, BTN_WEST = 0x130, 0x131, 0x133, 0x134
BTN_DPAD_UP, BTN_DPAD_DOWN, BTN_DPAD_LEFT, BTN_DPAD_RIGHT = 0x220, 0x221, 0x222, 0x223
VENDOR_SONY = 0x054C

_COMMON_KEYS = {
    BTN_SOUTH: "a", BTN_EAST: "b", 0x136: "lb", 0x137: "rb", 0x13A: "back", 0x13B: "start", 0x13C: "guide",
    0x13D: "ls", 0x13E: "rs",
}
_BY_LETTER = {BTN_NORTH: "x", BTN_WEST: "y"}  # xpad: BTN_X / BTN_Y
_BY_POSITION = {BTN_NORTH: "y", BTN_WEST: "x"}  # hid-playstation: triangle north, square west
_DPAD_KEYS = (BTN_DPAD_UP, BTN_DPAD_DOWN, BTN_DPAD_LEFT, BTN_DPAD_RIGHT)


def is_gamepad(capabilities: dict[int, list[Any]]) -> bool:
    """Absolute X/Y axes and gamepad or joystick buttons."""
    abs_codes = {c[0] if isinstance(c, tuple) else c for c in capabilities.get(EV_ABS, [])}
    keys = set(capabilities.get(EV_KEY, []))
    return {ABS_X, ABS_Y} <= abs_codes and any(BTN_JOYSTICK <= k < BTN_GAMEPAD + 16 for k in keys)


class EvdevSource:
    """One evdev gamepad node: events in, a state per SYN_REPORT out."""

    def __init__(self, device: Any) -> None:
        self._device = device
        info = getattr(device, "info", None)
        vendor, product = (getattr(info, "vendor", 0), getattr(info, "product", 0))
        self.description = f"{getattr(device, 'name', 'gamepad')} ({vendor:04x}:{product:04x}) via evdev " \
                           f"{getattr(device, 'path', '')}".rstrip()
        caps = device.capabilities(absinfo=True)
        self._ranges = {code: (ai.min, ai.max) for code, ai in caps.get(EV_ABS, [])}
        keys = sorted(caps.get(EV_KEY, []))
        self._keys = dict(_COMMON_KEYS)
        self._keys.update(_BY_POSITION if vendor == VENDOR_SONY else _BY_LETTER)
        # Generic joysticks number their buttons (BTN_TRIGGER, BTN_THUMB, …): button1 … in code order.
        generic = [k for k in keys if BTN_JOYSTICK <= k < BTN_GAMEPAD]
        self._keys.update({k: f"button{i + 1}" for i, k in enumerate(generic)})
        self._keys = {k: v for k, v in self._keys.items() if k in keys}
        if ABS_RX in self._ranges and ABS_RY in self._ranges:
            self._right, triggers = (ABS_RX, ABS_RY), (ABS_Z, ABS_RZ)
        else:
            self._right, triggers = (ABS_Z, ABS_RZ), (ABS_BRAKE, ABS_GAS)
        if ABS_BRAKE in self._ranges or ABS_GAS in self._ranges:
            triggers = (ABS_BRAKE, ABS_GAS)
        self._triggers = triggers
        self._abs = {code: ai.value for code, ai in caps.get(EV_ABS, [])}
        self._pressed = {name: False for name in self._keys.values()}
        self._dpad_keys = dict.fromkeys(_DPAD_KEYS, False)
        self._syncing = False  # after SYN_DROPPED, ignore events up to the next SYN_REPORT, then re-read the device

    def read_state(self, timeout: float | None) -> GamepadState | None:
        deadline = Deadline(timeout)
        try:
            while True:
                event = self._device.read_one()
                if event is not None:
                    state = self._apply(event)
                    if state is not None:
                        return state
                    continue
                ready, _, _ = select.select([self._device], [], [], deadline.left())
                if not ready:
                    return None
        except OSError as err:  # ENODEV once the pad is unplugged
            raise DeviceError(f"{self.description}: read failed (unplugged?): {err}") from err

    def _apply(self, event: Any) -> GamepadState | None:
        if event.type == EV_SYN:
            if event.code == SYN_DROPPED:
                self._syncing = True
                return None
            if event.code == SYN_REPORT:
                if self._syncing:
                    self._resync()
                return self.state()
            return None
        if self._syncing:
            return None
        if event.type == EV_ABS:
            self._abs[event.code] = event.value
        elif event.type == EV_KEY:
            if event.code in self._dpad_keys:
                self._dpad_keys[event.code] = bool(event.value)
            elif event.code in self._keys:
                self._pressed[self._keys[event.code]] = bool(event.value)
        return None

    def _resync(self) -> None:
        """The kernel dropped events: read the current state instead of guessing."""
        self._syncing = False
        for code in self._abs:
            self._abs[code] = self._device.absinfo(code).value
        active = set(self._device.active_keys())
        for code, name in self._keys.items():
            self._pressed[name] = code in active
        for code in self._dpad_keys:
            self._dpad_keys[code] = code in active

    def _centered(self, code: int) -> float:
        if code not in self._ranges:
            return 0.0
        lo, hi = self._ranges[code]
        return axis_centered(self._abs.get(code, (lo + hi + 1) // 2), lo, hi)

    def _unit(self, code: int) -> float:
        if code not in self._ranges:
            return 0.0
        lo, hi = self._ranges[code]
        return axis_unit(self._abs.get(code, lo), lo, hi)

    def state(self) -> GamepadState:
        """The state as the events so far leave it."""
        hx, hy = self._abs.get(ABS_HAT0X, 0), self._abs.get(ABS_HAT0Y, 0)
        up, down, left, right = (self._dpad_keys[k] for k in _DPAD_KEYS)
        dx = (hx > 0) - (hx < 0) or int(right) - int(left)
        dy = (hy < 0) - (hy > 0) or int(up) - int(down)  # evdev's HAT0Y grows downwards
        return GamepadState(
            left_x=self._centered(ABS_X), left_y=-self._centered(ABS_Y),
            right_x=self._centered(self._right[0]), right_y=-self._centered(self._right[1]),
            left_trigger=self._unit(self._triggers[0]), right_trigger=self._unit(self._triggers[1]),
            buttons=dict(self._pressed), dpad=(dx, dy),
        )

    def close(self) -> None:
        try:
            self._device.close()
        except OSError as err:
            log.debug("%s: close: %s", self.description, err)


@dataclass(frozen=True)
class EvdevPadInfo:
    """An evdev gamepad node, as discovery saw it."""

    path: str
    name: str
    vendor_id: int
    product_id: int

    @property
    def ids(self) -> str:
        return f"{self.vendor_id:04x}:{self.product_id:04x}"


def _evdev(evdev_api: Any) -> Any:
    if evdev_api is not None:
        return evdev_api
    try:
        import evdev
    except ImportError:
        return None
    return evdev


def find_evdev_pads(evdev_api: Any = None) -> list[EvdevPadInfo]:
    """The evdev gamepad nodes (each opened to look at it, then closed); empty without the evdev package."""
    evdev_api = _evdev(evdev_api)
    if evdev_api is None:
        return []
    pads = []
    for path in evdev_api.list_devices():
        try:
            dev = evdev_api.InputDevice(path)
        except OSError as err:
            log.debug("evdev: cannot open %s: %s", path, err)
            continue
        try:
            if is_gamepad(dev.capabilities()):
                pads.append(EvdevPadInfo(str(path), str(dev.name), dev.info.vendor, dev.info.product))
        finally:
            dev.close()
    return pads


def open_evdev_pad(info: EvdevPadInfo, evdev_api: Any = None) -> EvdevSource:
    """Open a pad's node for reading. DeviceError when it is gone or unreadable."""
    evdev_api = _evdev(evdev_api)
    if evdev_api is None:
        raise DeviceError("the evdev package is not installed")
    try:
        return EvdevSource(evdev_api.InputDevice(info.path))
    except OSError as err:
        raise DeviceError(f"cannot open {info.name} ({info.ids}) at {info.path}: {err}") from err
