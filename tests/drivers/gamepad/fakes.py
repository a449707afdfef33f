"""The hardware boundary of the gamepad tests: raw reports built byte by byte from the documented layouts, and
stand-ins for the ``hid`` module, a libusb transport and an evdev node that replay them.

Everything above these bytes (descriptor parsing, report parsing, identification, mapping, the driver, the host)
runs for real in the tests.
"""

from __future__ import annotations

import os
import time
from collections import deque
from typing import Any

# -- reports, byte by byte ---------------------------------------------------------------------------------------

HAT_NONE_SONY = 0x08  # Sony hats: 0 = north … 7 = north-west, 8 = released


def ds4_usb(lx: int = 0x80, ly: int = 0x80, rx: int = 0x80, ry: int = 0x80, hat: int = HAT_NONE_SONY,
            face: int = 0, shoulders: int = 0, system: int = 0, l2: int = 0, r2: int = 0) -> bytes:
    """DualShock 4 USB input report 0x01, 64 bytes. ``face`` is the high nibble of byte 5 (square 0x10, cross
    0x20, circle 0x40, triangle 0x80); ``shoulders`` byte 6 (L1 0x01, R1 0x02, L2 0x04, R2 0x08, share 0x10,
    options 0x20, L3 0x40, R3 0x80); ``system`` byte 7 (PS 0x01, touchpad 0x02)."""
    r = bytearray(64)
    r[0] = 0x01
    r[1], r[2], r[3], r[4] = lx, ly, rx, ry
    r[5] = (face & 0xF0) | (hat & 0x0F)
    r[6] = shoulders
    r[7] = system | (0x2A << 2)  # the frame counter lives in the upper 6 bits
    r[8], r[9] = l2, r2
    r[10], r[11] = 0x34, 0x12  # timestamp: noise the parser must ignore
    return bytes(r)


def ds4_bt(**fields: int) -> bytes:
    """DualShock 4 Bluetooth report 0x11: 2 header bytes (EnableHID set), then the USB fields; 78 bytes."""
    usb = ds4_usb(**fields)
    r = bytearray(78)
    r[0], r[1], r[2] = 0x11, 0xC0, 0x00
    r[3:3 + 63] = usb[1:64]
    return bytes(r)


def dualsense_usb(lx: int = 0x80, ly: int = 0x80, rx: int = 0x80, ry: int = 0x80, l2: int = 0, r2: int = 0,
                  hat: int = HAT_NONE_SONY, face: int = 0, shoulders: int = 0, system: int = 0) -> bytes:
    """DualSense USB input report 0x01, 64 bytes: sticks 1-4, triggers 5-6, sequence 7, buttons 8-10
    (``system``: PS 0x01, touchpad 0x02, mute 0x04)."""
    r = bytearray(64)
    r[0] = 0x01
    r[1], r[2], r[3], r[4] = lx, ly, rx, ry
    r[5], r[6] = l2, r2
    r[7] = 0x5A  # sequence number
    r[8] = (face & 0xF0) | (hat & 0x0F)
    r[9], r[10] = shoulders, system
    return bytes(r)


def dualsense_bt(**fields: int) -> bytes:
    """DualSense Bluetooth report 0x31: a sequence/tag byte, then the USB fields; 78 bytes."""
    usb = dualsense_usb(**fields)
    r = bytearray(78)
    r[0], r[1] = 0x31, 0x10
    r[2:2 + 63] = usb[1:64]
    return bytes(r)


def xbox_bt(lx: int = 0x8000, ly: int = 0x8000, rx: int = 0x8000, ry: int = 0x8000, lt: int = 0, rt: int = 0,
            hat: int = 0, buttons: int = 0, share: int = 0) -> bytes:
    """Xbox Wireless Controller Bluetooth report 0x01 (firmware 5.x): 17 bytes. ``hat`` 1 = north … 8, 0 = none;
    ``buttons`` bit n-1 = descriptor button n (A 1, B 2, X 4, Y 5, LB 7, RB 8, View 11, Menu 12, Xbox 13, LS 14,
    RS 15)."""
    r = bytearray(17)
    r[0] = 0x01
    for i, v in enumerate((lx, ly, rx, ry)):
        r[1 + 2 * i], r[2 + 2 * i] = v & 0xFF, v >> 8
    r[9], r[10] = lt & 0xFF, lt >> 8
    r[11], r[12] = rt & 0xFF, rt >> 8
    r[13] = hat
    r[14], r[15] = buttons & 0xFF, buttons >> 8
    r[16] = share
    return bytes(r)


def _le16(v: int) -> tuple[int, int]:
    v &= 0xFFFF
    return v & 0xFF, v >> 8


def xinput(lx: int = 0, ly: int = 0, rx: int = 0, ry: int = 0, lt: int = 0, rt: int = 0, lo: int = 0,
           hi: int = 0) -> bytes:
    """Wired Xbox 360 input message: 00 14, buttons (``lo``: up 0x01 down 0x02 left 0x04 right 0x08 start 0x10
    back 0x20 LS 0x40 RS 0x80; ``hi``: LB 0x01 RB 0x02 guide 0x04 A 0x10 B 0x20 X 0x40 Y 0x80), 8-bit triggers,
    int16 sticks with +y up; 20 bytes."""
    r = bytearray(20)
    r[0], r[1] = 0x00, 0x14
    r[2], r[3] = lo, hi
    r[4], r[5] = lt, rt
    for i, v in enumerate((lx, ly, rx, ry)):
        r[6 + 2 * i], r[7 + 2 * i] = _le16(v)
    return bytes(r)


def gip_input(seq: int = 1, lx: int = 0, ly: int = 0, rx: int = 0, ry: int = 0, lt: int = 0, rt: int = 0,
              lo: int = 0, hi: int = 0) -> bytes:
    """Xbox One GIP input message 0x20: header 20 00 seq 0e, buttons (``lo``: sync 0x01 menu 0x04 view 0x08 A 0x10
    B 0x20 X 0x40 Y 0x80; ``hi``: up 0x01 down 0x02 left 0x04 right 0x08 LB 0x10 RB 0x20 LS 0x40 RS 0x80), 10-bit
    triggers in uint16, int16 sticks with +y up; 18 bytes."""
    r = bytearray(18)
    r[0], r[1], r[2], r[3] = 0x20, 0x00, seq, 0x0E
    r[4], r[5] = lo, hi
    r[6], r[7] = _le16(lt)
    r[8], r[9] = _le16(rt)
    for i, v in enumerate((lx, ly, rx, ry)):
        r[10 + 2 * i], r[11 + 2 * i] = _le16(v)
    return bytes(r)


def gip_guide(pressed: bool, seq: int = 7, ack: bool = True) -> bytes:
    """GIP guide-button message 0x07 (option 0x30 asks for an acknowledgement on newer firmware)."""
    return bytes((0x07, 0x30 if ack else 0x20, seq, 0x02, int(pressed), 0x5B))


#: The report descriptor of the Xbox Wireless Controller (Series X|S, 045e:0b13) over Bluetooth, as a public dump
#: shows it (283 bytes): report 1 = X, Y, Z, Rz (16-bit), Brake, Accelerator (10-bit), hat, 15 buttons, Record.
XBOX_SERIES_DESCRIPTOR = bytes.fromhex("""
05 01 09 05 a1 01 85 01 09 01 a1 00 09 30 09 31 15 00 27 ff ff 00 00 95 02 75 10 81 02 c0 09 01 a1 00 09 32 09 35
15 00 27 ff ff 00 00 95 02 75 10 81 02 c0 05 02 09 c5 15 00 26 ff 03 95 01 75 0a 81 02 15 00 25 00 75 06 95 01 81
03 05 02 09 c4 15 00 26 ff 03 95 01 75 0a 81 02 15 00 25 00 75 06 95 01 81 03 05 01 09 39 15 01 25 08 35 00 46 3b
01 66 14 00 75 04 95 01 81 42 75 04 95 01 15 00 25 00 35 00 45 00 65 00 81 03 05 09 19 01 29 0f 15 00 25 01 75 01
95 0f 81 02 15 00 25 00 75 01 95 01 81 03 05 0c 0a b2 00 15 00 25 01 95 01 75 01 81 02 15 00 25 00 75 07 95 01 81
03 05 0f 09 21 85 03 a1 02 09 97 15 00 25 01 75 04 95 01 91 02 15 00 25 00 75 04 95 01 91 03 09 70 15 00 25 64 75
08 95 04 91 02 09 50 66 01 10 55 0e 15 00 26 ff 00 75 08 95 01 91 02 09 a7 15 00 26 ff 00 75 08 95 01 91 02 65 00
55 00 09 7c 15 00 26 ff 00 75 08 95 01 91 02 c0 c0
""")

#: A small generic USB gamepad without report IDs, written here item by item: X, Y, Z, Rz as 8-bit 0..255, an
#: 8-way hat 0..7 with a null state, 12 buttons, 4 bits of padding. Reports are 7 bytes.
GENERIC_DESCRIPTOR = bytes([
    0x05, 0x01,        # Usage Page (Generic Desktop)
    0x09, 0x04,        # Usage (Joystick)
    0xA1, 0x01,        # Collection (Application)
    0x15, 0x00,        #   Logical Minimum (0)
    0x26, 0xFF, 0x00,  #   Logical Maximum (255)
    0x75, 0x08,        #   Report Size (8)
    0x95, 0x04,        #   Report Count (4)
    0x09, 0x30,        #   Usage (X)
    0x09, 0x31,        #   Usage (Y)
    0x09, 0x32,        #   Usage (Z)
    0x09, 0x35,        #   Usage (Rz)
    0x81, 0x02,        #   Input (Data, Var, Abs)
    0x09, 0x39,        #   Usage (Hat switch)
    0x15, 0x00,        #   Logical Minimum (0)
    0x25, 0x07,        #   Logical Maximum (7)
    0x75, 0x04,        #   Report Size (4)
    0x95, 0x01,        #   Report Count (1)
    0x81, 0x42,        #   Input (Data, Var, Abs, Null)
    0x05, 0x09,        #   Usage Page (Button)
    0x19, 0x01,        #   Usage Minimum (1)
    0x29, 0x0C,        #   Usage Maximum (12)
    0x15, 0x00,        #   Logical Minimum (0)
    0x25, 0x01,        #   Logical Maximum (1)
    0x75, 0x01,        #   Report Size (1)
    0x95, 0x0C,        #   Report Count (12)
    0x81, 0x02,        #   Input (Data, Var, Abs)
    0x75, 0x04,        #   Report Size (4)
    0x95, 0x01,        #   Report Count (1)
    0x81, 0x03,        #   Input (Const): padding to a whole byte
    0xC0,              # End Collection
])


def generic_report(x: int = 0x80, y: int = 0x80, z: int = 0x80, rz: int = 0x80, hat: int = 0x0F,
                   buttons: int = 0) -> bytes:
    """A report of GENERIC_DESCRIPTOR: hat in the low nibble of byte 4 (0x0F = null), buttons from bit 36."""
    bits = hat | (buttons << 4)
    return bytes((x, y, z, rz, bits & 0xFF, (bits >> 8) & 0xFF, (bits >> 16) & 0xFF))[:7]


# -- the hid module ---------------------------------------------------------------------------------------------


class FakeHidDevice:
    """The surface of ``hid.device`` the driver uses, replaying a script of reports.

    A script item is report bytes, None (one read in which nothing comes), a float (that many seconds in which
    nothing comes), or an exception instance to raise from ``read`` (an unplug). When the script runs out, reads
    time out (return ``[]``), as a quiet pad does.
    """

    def __init__(self, script: list[Any], descriptor: bytes | None = None) -> None:
        self.script = deque(script)
        self.descriptor = descriptor
        self.opened_path: bytes | None = None
        self.nonblocking = False
        self.closed = False
        self._quiet_until = 0.0

    def open_path(self, path: bytes) -> None:
        self.opened_path = path

    def set_nonblocking(self, flag: int) -> int:
        self.nonblocking = bool(flag)
        return 0

    def get_report_descriptor(self, max_length: int = 4096) -> list[int]:
        if self.descriptor is None:
            raise OSError("descriptor not available")
        return list(self.descriptor)

    def read(self, max_length: int, timeout_ms: int = 0) -> list[int]:
        if self.closed:
            raise ValueError("not open")
        if time.monotonic() < self._quiet_until:
            item = None
        else:
            item = self.script.popleft() if self.script else None
            if isinstance(item, float):
                self._quiet_until, item = time.monotonic() + item, None
        if isinstance(item, BaseException):
            raise item
        if item is not None:
            return list(item[:max_length])
        if timeout_ms > 0:
            time.sleep(min(timeout_ms, 20) / 1000)  # a quiet pad: the wait passes, nothing comes
        return []

    def close(self) -> None:
        self.closed = True


class FakeHid:
    """The ``hid`` module: ``enumerate()`` lists ``entries`` while the pad is plugged; ``device()`` hands out the
    next of ``sessions`` (one per plug-in). After a session raises, the pad stays absent for ``absent_polls``
    enumerations, as a pad being replugged is."""

    def __init__(self, entries: list[dict[str, Any]], sessions: list[FakeHidDevice], absent_polls: int = 0) -> None:
        self.entries, self.sessions = entries, deque(sessions)
        self.absent_polls = absent_polls
        self._absent_left = 0
        self.handed_out: list[FakeHidDevice] = []

    def enumerate(self, vendor_id: int = 0, product_id: int = 0) -> list[dict[str, Any]]:
        if self.handed_out and self.handed_out[-1].closed and self._absent_left > 0:
            self._absent_left -= 1
            return []
        return [dict(e) for e in self.entries] if self.sessions else []

    def device(self) -> FakeHidDevice:
        dev = self.sessions.popleft()
        self.handed_out.append(dev)
        self._absent_left = self.absent_polls
        return dev


def hid_entry(vendor_id: int, product_id: int, path: bytes = b"/dev/hidraw0", product: str = "Wireless Controller",
              usage_page: int = 0x01, usage: int = 0x05) -> dict[str, Any]:
    """One ``hid.enumerate()`` entry, with the keys cython-hidapi gives."""
    return {"path": path, "vendor_id": vendor_id, "product_id": product_id, "serial_number": "",
            "release_number": 0x0100, "manufacturer_string": "", "product_string": product,
            "usage_page": usage_page, "usage": usage, "interface_number": 0}


# -- libusb transport -------------------------------------------------------------------------------------------


class FakeUsbTransport:
    """An interrupt endpoint pair: ``read`` replays ``script``, ``write`` records what the host sent."""

    def __init__(self, script: list[Any]) -> None:
        self.script = deque(script)
        self.written: list[bytes] = []
        self.closed = False

    def read(self, size: int, timeout_ms: int) -> bytes | None:
        if self.script:
            item = self.script.popleft()
            if isinstance(item, BaseException):
                raise item
            return bytes(item[:size])
        return None

    def write(self, data: bytes) -> None:
        self.written.append(bytes(data))

    def close(self) -> None:
        self.closed = True


# -- evdev ------------------------------------------------------------------------------------------------------


class FakeAbsInfo:
    def __init__(self, value: int, min: int, max: int) -> None:  # noqa: A002 - evdev's field names
        self.value, self.min, self.max, self.fuzz, self.flat, self.resolution = value, min, max, 0, 0, 0


class FakeEvdevDevice:
    """An evdev node: capabilities with absinfo, events replayed by ``read_one()``, selectable through a pipe."""

    class Info:
        def __init__(self, vendor: int, product: int) -> None:
            self.bustype, self.vendor, self.product, self.version = 3, vendor, product, 1

    def __init__(self, name: str, vendor: int, product: int, abs_axes: dict[int, FakeAbsInfo], keys: list[int],
                 events: list[Any]) -> None:
        self.name, self.path = name, "/dev/input/event7"
        self.info = self.Info(vendor, product)
        self._abs, self._keys = abs_axes, keys
        self.events = deque(events)
        self._r, self._w = os.pipe()
        os.write(self._w, b"x" * len(events))  # one byte per event: readable exactly while events wait
        self.closed = False

    def capabilities(self, absinfo: bool = True) -> dict[int, list[Any]]:
        abs_list = [(c, ai) for c, ai in self._abs.items()] if absinfo else list(self._abs)
        return {0x03: abs_list, 0x01: list(self._keys)}

    def fileno(self) -> int:
        return self._r

    def read_one(self) -> Any:
        if not self.events:
            return None
        item = self.events.popleft()
        os.read(self._r, 1)
        if isinstance(item, BaseException):
            raise item
        return item

    def absinfo(self, code: int) -> FakeAbsInfo:
        return self._abs[code]

    def active_keys(self) -> list[int]:
        return []

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            os.close(self._r)
            os.close(self._w)


class FakeEvdev:
    """The ``evdev`` module: ``list_devices()`` and ``InputDevice(path)``, each open a fresh node from ``nodes``."""

    def __init__(self, nodes: dict[str, Any]) -> None:
        self.nodes = nodes  # path -> a callable making a FakeEvdevDevice
        self.opened: list[FakeEvdevDevice] = []

    def list_devices(self) -> list[str]:
        return list(self.nodes)

    def InputDevice(self, path: str) -> FakeEvdevDevice:  # noqa: N802 - evdev's name
        dev = self.nodes[path]()
        dev.path = path
        self.opened.append(dev)
        return dev
