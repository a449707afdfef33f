"""Gamepad input reports, parsed into one normalised :class:`GamepadState` whatever the controller.

Each parser turns the raw bytes of one report (as hidapi or libusb hand them over, report ID first where the device
uses report IDs) into a state; the mapping then reads only the state, so every pad drives the face the same way.

Conventions of the state: sticks in [-1, 1] with +x right and +y *up* (HID pads report y growing downwards, XInput
and GIP upwards; both are normalised here); triggers in [0, 1]; buttons by canonical, Xbox-positional names
(``a`` is the bottom face button, PlayStation's cross); the d-pad as (x, y) in {-1, 0, 1}.

Layouts, from the public documentation of each protocol:

- Xbox Wireless Controller over Bluetooth HID, report 0x01 (firmware 5.x descriptor; the older "Windows mode"
  descriptor has the same byte layout with 10 buttons numbered differently): X, Y, Z, Rz uint16 (0..65535),
  triggers 10-bit (0..1023) in 16-bit slots, a hat (1..8, 0 null), 15 buttons, then the Series share button.
- DualShock 4: USB report 0x01 (64 bytes), the reduced Bluetooth report 0x01 (first 10 bytes alike) and the full
  Bluetooth report 0x11, whose fields sit 2 bytes later and which carries controller state only when EnableHID
  (bit 7 of byte 1) is set.
- DualSense: USB report 0x01 (64 bytes); Bluetooth report 0x31 with the same fields one byte later; the simple
  Bluetooth report 0x01 (before the full mode is enabled) is laid out like the DualShock 4's.
- Wired Xbox 360 (XInput, a vendor-class USB interface): 20-byte message 0x00 0x14, int16 sticks, 8-bit triggers.
- Xbox One (GIP): input message 0x20 (buttons, 10-bit triggers, int16 sticks); the guide button comes apart, in
  message 0x07.
- Any other HID gamepad through its report descriptor (:class:`GenericHidParser`).

A report that is too short for its kind raises :class:`~onmodel.errors.ProtocolError` (the reader counts and drops
it); a report that carries no controller state (battery, audio, heartbeat) parses to None.
"""

from __future__ import annotations

import dataclasses
import struct
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Protocol

from onmodel.drivers.gamepad.descriptor import (
    PAGE_BUTTON,
    PAGE_CONSUMER,
    PAGE_GENERIC_DESKTOP,
    PAGE_SIMULATION,
    USAGE_ACCELERATOR,
    USAGE_BRAKE,
    USAGE_HAT,
    USAGE_RX,
    USAGE_RY,
    USAGE_RZ,
    USAGE_X,
    USAGE_Y,
    USAGE_Z,
    InputField,
    ReportDescriptor,
)
from onmodel.errors import ProtocolError

__all__ = [
    "BUTTON_ALIASES", "BUTTONS", "DPAD_BUTTONS", "GamepadState", "ReportParser",
    "XboxHidParser", "Ds4Parser", "DualSenseParser", "XInputParser", "GipParser", "GenericHidParser",
    "hat_to_dpad", "canonical_button", "axis_centered", "axis_unit",
]

#: Canonical button names (Xbox positions). PlayStation and other names are aliases, see BUTTON_ALIASES.
BUTTONS: tuple[str, ...] = (
    "a", "b", "x", "y", "lb", "rb", "back", "start", "guide", "ls", "rs", "capture", "touchpad", "mute", "sync",
)
#: The d-pad seen as four buttons, for mappings that bind commands to it.
DPAD_BUTTONS: tuple[str, ...] = ("dpad_up", "dpad_down", "dpad_left", "dpad_right")
#: Other names for the canonical buttons: PlayStation labels, Xbox One labels, SDL-style positions.
BUTTON_ALIASES: Mapping[str, str] = MappingProxyType({
    "cross": "a", "circle": "b", "square": "x", "triangle": "y",
    "south": "a", "east": "b", "west": "x", "north": "y",
    "l1": "lb", "r1": "rb", "l3": "ls", "r3": "rs",
    "share": "back", "create": "back", "view": "back", "select": "back",
    "options": "start", "menu": "start",
    "ps": "guide", "xbox": "guide", "home": "guide",
})


_DPAD_TESTS: Mapping[str, Callable[[tuple[int, int]], bool]] = MappingProxyType({
    "dpad_up": lambda d: d[1] > 0, "dpad_down": lambda d: d[1] < 0,
    "dpad_left": lambda d: d[0] < 0, "dpad_right": lambda d: d[0] > 0,
})


def canonical_button(name: str) -> str:
    """The canonical name of a button given by any of its names ("cross" -> "a"); unknown names pass through."""
    return BUTTON_ALIASES.get(name, name)


@dataclass(frozen=True, slots=True)
class GamepadState:
    """One instant of a gamepad, normalised: what every parser produces and the mapping consumes.

    ``buttons`` holds every button the layout has (True when held); generic HID pads name theirs ``button1`` …
    ``buttonN``. ``dpad`` is (x, y), +x right, +y up.
    """

    left_x: float = 0.0
    left_y: float = 0.0
    right_x: float = 0.0
    right_y: float = 0.0
    left_trigger: float = 0.0
    right_trigger: float = 0.0
    buttons: Mapping[str, bool] = field(default_factory=dict)
    dpad: tuple[int, int] = (0, 0)

    def pressed(self, name: str) -> bool:
        """Whether a button (any of its names, or ``dpad_up`` …) is held."""
        test = _DPAD_TESTS.get(name)
        if test is not None:
            return test(self.dpad)
        return self.buttons.get(canonical_button(name), False)

    def with_buttons(self, **held: bool) -> GamepadState:
        """This state with some buttons set (for buttons a protocol reports in a message of their own)."""
        return dataclasses.replace(self, buttons={**self.buttons, **held})


class ReportParser(Protocol):
    """Turns the bytes of one report into a state; None when the report carries no controller state."""

    #: A short name of the layout, for logs ("dualshock4", "xinput", "hid-descriptor", …).
    layout: str

    def parse(self, report: bytes) -> GamepadState | None: ...


# -- shared helpers ------------------------------------------------------------------------------------------------

#: Hat positions 0..7 clockwise from north, as (x, y) with +y up.
_HAT8: tuple[tuple[int, int], ...] = ((0, 1), (1, 1), (1, 0), (1, -1), (0, -1), (-1, -1), (-1, 0), (-1, 1))


def hat_to_dpad(position: int) -> tuple[int, int]:
    """A hat switch position (0 = north, clockwise, 8 positions) as (x, y); anything else is centred."""
    return _HAT8[position] if 0 <= position < 8 else (0, 0)


def axis_centered(value: int, lo: int, hi: int) -> float:
    """Map an integer axis on [lo, hi] to [-1, 1] with its middle at 0 exactly (both halves scaled apart)."""
    mid = (lo + hi + 1) // 2
    if value >= mid:
        return min((value - mid) / (hi - mid), 1.0) if hi > mid else 0.0
    return max((value - mid) / (mid - lo), -1.0) if mid > lo else 0.0


def axis_unit(value: int, lo: int, hi: int) -> float:
    """Map an integer on [lo, hi] to [0, 1], clipped."""
    if hi <= lo:
        return 0.0
    return min(max((value - lo) / (hi - lo), 0.0), 1.0)


def _need(report: bytes, n: int, layout: str) -> None:
    if len(report) < n:
        raise ProtocolError(f"{layout}: report 0x{report[0]:02x} is {len(report)} bytes, expected at least {n}",
                            reason="short_report")


def _bits(value: int, table: Sequence[tuple[str, int]]) -> dict[str, bool]:
    return {name: bool(value & mask) for name, mask in table}


def _dpad_from_bits(up: bool, down: bool, left: bool, right: bool) -> tuple[int, int]:
    return (int(right) - int(left), int(up) - int(down))


# -- Xbox Wireless Controller, Bluetooth HID -----------------------------------------------------------------------

_XBOX_BT = struct.Struct("<B4H2HBH")  # id, lx, ly, rx, ry, lt, rt, hat, buttons (bytes 0..15)
# Button n of the descriptor is bit n-1. Firmware 5.x ("Linux mode", 15 buttons) leaves gaps where the old pads had
# C and Z buttons; the older "Windows mode" descriptor numbers 10 buttons densely.
_XBOX_BUTTONS_15 = (("a", 1 << 0), ("b", 1 << 1), ("x", 1 << 3), ("y", 1 << 4), ("lb", 1 << 6), ("rb", 1 << 7),
                    ("back", 1 << 10), ("start", 1 << 11), ("guide", 1 << 12), ("ls", 1 << 13), ("rs", 1 << 14))
_XBOX_BUTTONS_10 = (("a", 1 << 0), ("b", 1 << 1), ("x", 1 << 2), ("y", 1 << 3), ("lb", 1 << 4), ("rb", 1 << 5),
                    ("back", 1 << 6), ("start", 1 << 7), ("ls", 1 << 8), ("rs", 1 << 9))


class XboxHidParser:
    """Xbox Wireless Controller over Bluetooth HID, input report 0x01 (16 or 17 bytes with the report ID).

    ``dense_buttons`` selects the older 10-button numbering ("Windows mode" firmware), whose guide button comes in
    report 0x02 instead.
    """

    layout = "xbox-bt"

    def __init__(self, *, dense_buttons: bool = False) -> None:
        self._table = _XBOX_BUTTONS_10 if dense_buttons else _XBOX_BUTTONS_15
        self._guide = False
        self._last: GamepadState | None = None

    def parse(self, report: bytes) -> GamepadState | None:
        if not report:
            return None
        if report[0] == 0x02 and len(report) >= 2:  # the Windows-mode guide button, a report of its own
            self._guide = bool(report[1] & 0x01)
            return self._last.with_buttons(guide=self._guide) if self._last is not None else None
        if report[0] != 0x01:
            return None  # battery (0x04) and the like
        _need(report, _XBOX_BT.size, self.layout)
        _, lx, ly, rx, ry, lt, rt, hat, bits = _XBOX_BT.unpack_from(report)
        buttons = _bits(bits, self._table)
        buttons["capture"] = len(report) > 16 and bool(report[16] & 0x01)
        state = GamepadState(
            left_x=axis_centered(lx, 0, 65535), left_y=-axis_centered(ly, 0, 65535),
            right_x=axis_centered(rx, 0, 65535), right_y=-axis_centered(ry, 0, 65535),
            left_trigger=axis_unit(lt & 0x3FF, 0, 1023), right_trigger=axis_unit(rt & 0x3FF, 0, 1023),
            buttons=buttons, dpad=hat_to_dpad((hat & 0x0F) - 1),
        )
        self._last = state
        return state.with_buttons(guide=self._guide) if self._table is _XBOX_BUTTONS_10 else state


# -- Sony DualShock 4 and DualSense --------------------------------------------------------------------------------

# The three button bytes read as one little-endian number: face (high nibble of the hat byte), shoulders, system.
_PS_BUTTONS = (("x", 0x10), ("a", 0x20), ("b", 0x40), ("y", 0x80),  # square, cross, circle, triangle
               ("lb", 0x01 << 8), ("rb", 0x02 << 8), ("back", 0x10 << 8), ("start", 0x20 << 8), ("ls", 0x40 << 8),
               ("rs", 0x80 << 8), ("guide", 0x01 << 16), ("touchpad", 0x02 << 16))
_PS_BUTTONS_MUTE = _PS_BUTTONS + (("mute", 0x04 << 16),)


def _sony_state(report: bytes, sticks: int, triggers: int, buttons: int, *, mute: bool) -> GamepadState:
    """Fields at the given offsets: 4 uint8 sticks; 2 uint8 triggers; 3 button bytes (hat + face, shoulders, system)."""
    bits = report[buttons] | report[buttons + 1] << 8 | report[buttons + 2] << 16
    pressed = _bits(bits, _PS_BUTTONS_MUTE if mute else _PS_BUTTONS)
    return GamepadState(
        left_x=axis_centered(report[sticks], 0, 255), left_y=-axis_centered(report[sticks + 1], 0, 255),
        right_x=axis_centered(report[sticks + 2], 0, 255), right_y=-axis_centered(report[sticks + 3], 0, 255),
        left_trigger=report[triggers] / 255.0, right_trigger=report[triggers + 1] / 255.0,
        buttons=pressed, dpad=hat_to_dpad(bits & 0x0F),
    )


class Ds4Parser:
    """DualShock 4: USB report 0x01 (64 bytes), Bluetooth reduced 0x01 (10 bytes) and full 0x11 (2-byte shift)."""

    layout = "dualshock4"

    def parse(self, report: bytes) -> GamepadState | None:
        if not report:
            return None
        if report[0] == 0x01:
            _need(report, 10, self.layout)
            return _sony_state(report, sticks=1, triggers=8, buttons=5, mute=False)
        if report[0] == 0x11:
            _need(report, 12, self.layout)
            if not report[1] & 0x80:  # EnableHID clear: an audio-only report, no controller state
                return None
            return _sony_state(report, sticks=3, triggers=10, buttons=7, mute=False)
        return None


class DualSenseParser:
    """DualSense: USB report 0x01 (64 bytes), Bluetooth 0x31 (fields 1 byte later), simple Bluetooth 0x01."""

    layout = "dualsense"

    def parse(self, report: bytes) -> GamepadState | None:
        if not report:
            return None
        if report[0] == 0x01:
            if len(report) < 12:  # the simple Bluetooth report, laid out like the DualShock 4's
                _need(report, 10, self.layout)
                return _sony_state(report, sticks=1, triggers=8, buttons=5, mute=False)
            return _sony_state(report, sticks=1, triggers=5, buttons=8, mute=True)
        if report[0] == 0x31:
            _need(report, 12, self.layout)
            return _sony_state(report, sticks=2, triggers=6, buttons=9, mute=True)
        return None


# -- Xbox 360 wired (XInput) and Xbox One (GIP), vendor-class USB --------------------------------------------------

_XINPUT = struct.Struct("<BBBBBB4h")  # type, length, buttons lo, buttons hi, lt, rt, lx, ly, rx, ry
_XINPUT_LO = (("start", 0x10), ("back", 0x20), ("ls", 0x40), ("rs", 0x80))
_XINPUT_HI = (("lb", 0x01), ("rb", 0x02), ("guide", 0x04), ("a", 0x10), ("b", 0x20), ("x", 0x40), ("y", 0x80))


def _signed(value: int) -> float:
    return value / 32768.0 if value < 0 else value / 32767.0


class XInputParser:
    """Wired Xbox 360 pad: the 20-byte input message (type 0x00, length 0x14) from its interrupt IN endpoint."""

    layout = "xinput"

    def parse(self, report: bytes) -> GamepadState | None:
        if len(report) < 2 or report[0] != 0x00:
            return None  # LED status (0x01), headset and other messages
        _need(report, _XINPUT.size, self.layout)
        _, _, lo, hi, lt, rt, lx, ly, rx, ry = _XINPUT.unpack_from(report)
        buttons = _bits(lo, _XINPUT_LO)
        buttons.update(_bits(hi, _XINPUT_HI))
        return GamepadState(
            left_x=_signed(lx), left_y=_signed(ly), right_x=_signed(rx), right_y=_signed(ry),
            left_trigger=lt / 255.0, right_trigger=rt / 255.0,
            buttons=buttons, dpad=_dpad_from_bits(bool(lo & 1), bool(lo & 2), bool(lo & 4), bool(lo & 8)),
        )


_GIP_INPUT = struct.Struct("<BBBBBB2H4h")  # cmd, options, seq, length, buttons lo, hi, lt, rt, lx, ly, rx, ry
_GIP_LO = (("sync", 0x01), ("start", 0x04), ("back", 0x08), ("a", 0x10), ("b", 0x20), ("x", 0x40), ("y", 0x80))
_GIP_HI = (("lb", 0x10), ("rb", 0x20), ("ls", 0x40), ("rs", 0x80))
GIP_INPUT = 0x20
GIP_GUIDE = 0x07


class GipParser:
    """Xbox One pad (GIP): input message 0x20, and the guide button's own message 0x07 (kept across inputs)."""

    layout = "gip"

    def __init__(self) -> None:
        self._guide = False
        self._last: GamepadState | None = None

    def parse(self, report: bytes) -> GamepadState | None:
        if len(report) < 4:
            return None
        if report[0] == GIP_GUIDE:
            _need(report, 5, self.layout)
            self._guide = bool(report[4] & 0x01)
            return self._last.with_buttons(guide=self._guide) if self._last is not None else None
        if report[0] != GIP_INPUT:
            return None  # announce, status, heartbeat …
        _need(report, _GIP_INPUT.size, self.layout)
        _, _, _, _, lo, hi, lt, rt, lx, ly, rx, ry = _GIP_INPUT.unpack_from(report)
        buttons = _bits(lo, _GIP_LO)
        buttons.update(_bits(hi, _GIP_HI))
        self._last = GamepadState(
            left_x=_signed(lx), left_y=_signed(ly), right_x=_signed(rx), right_y=_signed(ry),
            left_trigger=axis_unit(lt & 0x3FF, 0, 1023), right_trigger=axis_unit(rt & 0x3FF, 0, 1023),
            buttons=buttons, dpad=_dpad_from_bits(bool(hi & 1), bool(hi & 2), bool(hi & 4), bool(hi & 8)),
        )
        return self._last.with_buttons(guide=self._guide)


# -- any HID gamepad, through its report descriptor ----------------------------------------------------------------


class GenericHidParser:
    """A HID gamepad read through its report descriptor: axes by usage, buttons by number (``button1`` …).

    Sticks: X/Y on the left; Z/Rz on the right when both exist (the common DirectInput layout), else Rx/Ry.
    Triggers: Simulation Brake/Accelerator when present, else the pair of Rx/Ry or Z/Rz the right stick left over.
    Only the report ID holding the left stick (or, failing that, the most fields) is read; others parse to None.
    """

    layout = "hid-descriptor"

    def __init__(self, descriptor: ReportDescriptor) -> None:
        report_id, fields = _pick_gamepad_report(descriptor)
        self.report_id = report_id
        by_usage = {(f.usage_page, f.usage): f for f in fields}

        def axis(usage: int) -> InputField | None:
            return by_usage.get((PAGE_GENERIC_DESKTOP, usage))

        self._lx, self._ly = axis(USAGE_X), axis(USAGE_Y)
        if axis(USAGE_Z) and axis(USAGE_RZ):
            self._rx, self._ry = axis(USAGE_Z), axis(USAGE_RZ)
            spare = (axis(USAGE_RX), axis(USAGE_RY))
        else:
            self._rx, self._ry = axis(USAGE_RX), axis(USAGE_RY)
            spare = (axis(USAGE_Z), axis(USAGE_RZ))
        brake, accel = by_usage.get((PAGE_SIMULATION, USAGE_BRAKE)), by_usage.get((PAGE_SIMULATION, USAGE_ACCELERATOR))
        self._lt, self._rt = (brake, accel) if brake or accel else spare
        self._hat = axis(USAGE_HAT)
        self._min_size = max((f.end_byte(descriptor.uses_report_ids) for f in fields), default=0)
        self._prefix = 1 if descriptor.uses_report_ids else 0
        # Buttons, and the Xbox Series share button and other consumer-page keys by usage id. One-bit fields (all
        # of them, in practice) are read as bits of the whole report taken as one number.
        keys = [(f"button{f.usage}", f) for f in fields if f.usage_page == PAGE_BUTTON]
        keys += [(f"consumer{f.usage:x}", f) for f in fields if f.usage_page == PAGE_CONSUMER]
        self.button_names = tuple(name for name, _ in keys)
        self._bit_keys = tuple((name, 8 * self._prefix + f.bit_offset) for name, f in keys if f.bit_size == 1)
        self._wide_keys = tuple((name, f) for name, f in keys if f.bit_size != 1)

    def parse(self, report: bytes) -> GamepadState | None:
        if self._prefix and (not report or report[0] != self.report_id):
            return None
        _need(report, self._min_size, self.layout)

        def stick(f: InputField | None, invert: bool = False) -> float:
            if f is None:
                return 0.0
            v = axis_centered(f.extract(report, self._prefix), f.logical_min, f.logical_max)
            return -v if invert else v

        def trigger(f: InputField | None) -> float:
            return 0.0 if f is None else axis_unit(f.extract(report, self._prefix), f.logical_min, f.logical_max)

        whole = int.from_bytes(report, "little")
        buttons = {name: bool(whole >> bit & 1) for name, bit in self._bit_keys}
        buttons.update((name, bool(f.extract(report, self._prefix))) for name, f in self._wide_keys)
        dpad = (0, 0)
        if self._hat is not None:
            span = self._hat.logical_max - self._hat.logical_min + 1
            pos = self._hat.extract(report, self._prefix) - self._hat.logical_min
            # An 8-way hat steps 45 degrees; a 4-way one 90 (positions 0, 2, 4, 6 of the 8-way table).
            dpad = hat_to_dpad(pos if span == 8 else pos * 2 if span == 4 and 0 <= pos < 4 else -1)
        return GamepadState(
            left_x=stick(self._lx), left_y=stick(self._ly, invert=True),
            right_x=stick(self._rx), right_y=stick(self._ry, invert=True),
            left_trigger=trigger(self._lt), right_trigger=trigger(self._rt), buttons=buttons, dpad=dpad,
        )


def _pick_gamepad_report(descriptor: ReportDescriptor) -> tuple[int, list[InputField]]:
    by_id = descriptor.input_fields_by_report()
    if not by_id:
        raise ProtocolError("report descriptor declares no input fields", reason="no_inputs")
    for report_id, fields in by_id.items():
        if any(f.usage_page == PAGE_GENERIC_DESKTOP and f.usage == USAGE_X for f in fields):
            return report_id, fields
    return max(by_id.items(), key=lambda item: len(item[1]))
