"""A HID report descriptor parser, enough to find a gamepad's axes, hat and buttons in its input reports.

It walks the items of a descriptor (Device Class Definition for HID 1.11, section 6.2.2) keeping the global state
(usage page, logical min/max, report size/count/ID, with push/pop) and the local usages, and records every
variable Input field with its bit position in its report. Output and feature reports, array inputs (keyboards)
and physical units are not needed to read a gamepad and are skipped.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field

from onmodel.errors import ProtocolError

__all__ = [
    "InputField", "ReportDescriptor", "parse_report_descriptor",
    "PAGE_GENERIC_DESKTOP", "PAGE_SIMULATION", "PAGE_BUTTON", "PAGE_CONSUMER",
    "USAGE_JOYSTICK", "USAGE_GAMEPAD", "USAGE_X", "USAGE_Y", "USAGE_Z", "USAGE_RX", "USAGE_RY", "USAGE_RZ",
    "USAGE_HAT", "USAGE_BRAKE", "USAGE_ACCELERATOR",
]

PAGE_GENERIC_DESKTOP = 0x01
PAGE_SIMULATION = 0x02
PAGE_BUTTON = 0x09
PAGE_CONSUMER = 0x0C
USAGE_JOYSTICK = 0x04
USAGE_GAMEPAD = 0x05
USAGE_X, USAGE_Y, USAGE_Z, USAGE_RX, USAGE_RY, USAGE_RZ = 0x30, 0x31, 0x32, 0x33, 0x34, 0x35
USAGE_HAT = 0x39
USAGE_ACCELERATOR, USAGE_BRAKE = 0xC4, 0xC5

# Item types and tags (HID 1.11, 6.2.2.4 - 6.2.2.8).
_MAIN, _GLOBAL, _LOCAL = 0, 1, 2
_INPUT, _OUTPUT, _COLLECTION, _FEATURE, _END_COLLECTION = 0x8, 0x9, 0xA, 0xB, 0xC
_USAGE_PAGE, _LOGICAL_MIN, _LOGICAL_MAX, _REPORT_SIZE, _REPORT_ID, _REPORT_COUNT, _PUSH, _POP = (
    0x0, 0x1, 0x2, 0x7, 0x8, 0x9, 0xA, 0xB)
_USAGE, _USAGE_MIN, _USAGE_MAX = 0x0, 0x1, 0x2
_CONSTANT, _VARIABLE = 0x01, 0x02
_COLLECTION_APPLICATION = 0x01


@dataclass(frozen=True, slots=True)
class InputField:
    """One value in an input report: where its bits are, what it means and its logical range.

    ``bit_offset`` counts from the first data byte, after the report ID byte when the device uses report IDs.
    """

    report_id: int
    usage_page: int
    usage: int
    bit_offset: int
    bit_size: int
    logical_min: int
    logical_max: int

    def end_byte(self, uses_report_ids: bool) -> int:
        """The report length needed to hold this field (report ID byte included when there is one)."""
        return int(uses_report_ids) + (self.bit_offset + self.bit_size + 7) // 8

    def extract(self, report: bytes, prefix: int) -> int:
        """The field's value in ``report`` (``prefix`` = 1 when the report starts with its ID), sign-extended
        when its logical range is signed."""
        start = prefix + (self.bit_offset >> 3)
        stop = prefix + ((self.bit_offset + self.bit_size + 7) >> 3)
        raw = (int.from_bytes(report[start:stop], "little") >> (self.bit_offset & 7)) & ((1 << self.bit_size) - 1)
        if self.logical_min < 0 and raw >> (self.bit_size - 1):
            raw -= 1 << self.bit_size
        return raw


@dataclass
class ReportDescriptor:
    """The parsed descriptor: input fields in order, the top-level application collections, report ID use."""

    fields: list[InputField] = field(default_factory=list)
    #: (usage page, usage) of each top-level application collection, e.g. (0x01, 0x05) for a gamepad.
    applications: list[tuple[int, int]] = field(default_factory=list)
    uses_report_ids: bool = False

    def input_fields_by_report(self) -> dict[int, list[InputField]]:
        """Input fields grouped by report ID (0 when the device uses none), in descriptor order."""
        out: dict[int, list[InputField]] = {}
        for f in self.fields:
            out.setdefault(f.report_id, []).append(f)
        return out

    def is_gamepad(self) -> bool:
        """Whether a top-level collection is a Generic Desktop joystick or gamepad."""
        return any(page == PAGE_GENERIC_DESKTOP and usage in (USAGE_JOYSTICK, USAGE_GAMEPAD)
                   for page, usage in self.applications)

    def count(self, usage_page: int) -> int:
        """How many input fields use ``usage_page`` (e.g. the number of buttons)."""
        return sum(1 for f in self.fields if f.usage_page == usage_page)


@dataclass
class _Globals:
    usage_page: int = 0
    logical_min: int = 0
    logical_max: int = 0
    logical_max_unsigned: int = 0
    report_size: int = 0
    report_count: int = 0
    report_id: int = 0

    def copy(self) -> _Globals:
        return _Globals(self.usage_page, self.logical_min, self.logical_max, self.logical_max_unsigned,
                        self.report_size, self.report_count, self.report_id)


def _signed(data: bytes) -> int:
    return int.from_bytes(data, "little", signed=True) if data else 0


def _unsigned(data: bytes) -> int:
    return int.from_bytes(data, "little") if data else 0


def parse_report_descriptor(data: bytes | bytearray | list[int]) -> ReportDescriptor:
    """Parse a HID report descriptor (raw bytes, as hidapi's ``get_report_descriptor()`` returns them).

    ProtocolError (reason ``bad_descriptor``) when an item runs past the end or the nesting is broken.
    """
    parser = _Parser()
    for kind, tag, size, payload in _items(bytes(data)):
        if kind == _GLOBAL:
            parser.global_item(tag, payload)
        elif kind == _LOCAL:
            parser.local_item(tag, size, payload)
        elif kind == _MAIN:
            parser.main_item(tag, payload)
        # else: a reserved item type
    if parser.depth != 0:
        raise ProtocolError("report descriptor: a Collection is never closed", reason="bad_descriptor")
    return parser.out


def _items(data: bytes) -> Iterator[tuple[int, int, int, bytes]]:
    """The short items of a descriptor as (type, tag, payload size, payload); long items are skipped (none is
    defined for reports)."""
    i = 0
    while i < len(data):
        prefix = data[i]
        if prefix == 0xFE:
            if i + 2 >= len(data):
                raise ProtocolError(f"report descriptor: long item at byte {i} runs past the end",
                                    reason="bad_descriptor")
            i += 3 + data[i + 1]
            continue
        size = (0, 1, 2, 4)[prefix & 0x03]
        if i + 1 + size > len(data):
            raise ProtocolError(f"report descriptor: item 0x{prefix:02x} at byte {i} runs past the end",
                                reason="bad_descriptor")
        yield (prefix >> 2) & 0x03, prefix >> 4, size, data[i + 1:i + 1 + size]
        i += 1 + size


class _Parser:
    """The parser's state between items: global state (with its Push/Pop stack), the local usages of the next
    main item, the collection depth and each report's bit position so far."""

    def __init__(self) -> None:
        self.out = ReportDescriptor()
        self.g = _Globals()
        self.stack: list[_Globals] = []
        # (page, usage); a 4-byte Usage item carries its own page, a shorter one (page None) takes the usage page
        # in force at the main item, as Linux does, since some devices declare the page after the usages.
        self.usages: list[tuple[int | None, int]] = []
        self.usage_min: int | None = None
        self.usage_max: int | None = None
        self.depth = 0
        self.bit_offsets: dict[int, int] = {}

    def global_item(self, tag: int, payload: bytes) -> None:
        g = self.g
        if tag == _USAGE_PAGE:
            g.usage_page = _unsigned(payload)
        elif tag == _LOGICAL_MIN:
            g.logical_min = _signed(payload)
        elif tag == _LOGICAL_MAX:
            g.logical_max, g.logical_max_unsigned = _signed(payload), _unsigned(payload)
        elif tag == _REPORT_SIZE:
            g.report_size = _unsigned(payload)
        elif tag == _REPORT_ID:
            g.report_id = _unsigned(payload)
            self.out.uses_report_ids = True
        elif tag == _REPORT_COUNT:
            g.report_count = _unsigned(payload)
        elif tag == _PUSH:
            self.stack.append(g.copy())
        elif tag == _POP:
            if not self.stack:
                raise ProtocolError("report descriptor: Pop without Push", reason="bad_descriptor")
            self.g = self.stack.pop()

    def local_item(self, tag: int, size: int, payload: bytes) -> None:
        if tag == _USAGE:
            value = _unsigned(payload)
            self.usages.append((value >> 16, value & 0xFFFF) if size == 4 else (None, value))
        elif tag == _USAGE_MIN:
            self.usage_min = _unsigned(payload)
        elif tag == _USAGE_MAX:
            self.usage_max = _unsigned(payload)

    def main_item(self, tag: int, payload: bytes) -> None:
        if tag == _COLLECTION:
            if self.depth == 0 and _unsigned(payload) == _COLLECTION_APPLICATION and self.usages:
                page, usage = self.usages[0]
                self.out.applications.append((self.g.usage_page if page is None else page, usage))
            self.depth += 1
        elif tag == _END_COLLECTION:
            if self.depth == 0:
                raise ProtocolError("report descriptor: End Collection without Collection", reason="bad_descriptor")
            self.depth -= 1
        elif tag == _INPUT:
            self._input(_unsigned(payload))
        # Output and Feature items occupy other reports: nothing to record for reading input.
        if tag in (_INPUT, _OUTPUT, _FEATURE, _COLLECTION, _END_COLLECTION):
            self.usages, self.usage_min, self.usage_max = [], None, None

    def _input(self, flags: int) -> None:
        g = self.g
        start = self.bit_offsets.get(g.report_id, 0)
        if not flags & _CONSTANT and flags & _VARIABLE:
            listed = [(g.usage_page if page is None else page, u) for page, u in self.usages]
            if self.usage_min is not None and self.usage_max is not None:
                listed += [(g.usage_page, u) for u in range(self.usage_min, self.usage_max + 1)]
            # A maximum written without room for its sign bit (0x25 0xFF for 255 over a minimum of 0) reads
            # negative when taken as signed, as the spec says; devices mean it unsigned.
            lmax = g.logical_max if g.logical_max >= g.logical_min else g.logical_max_unsigned
            for n in range(g.report_count if listed else 0):
                page, usage = listed[min(n, len(listed) - 1)]
                self.out.fields.append(InputField(g.report_id, page, usage, start + n * g.report_size,
                                                  g.report_size, g.logical_min, lmax))
        self.bit_offsets[g.report_id] = start + g.report_size * g.report_count
