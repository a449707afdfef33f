"""HID gamepads through hidapi: find them, tell which layout each speaks, read their input reports.

The ``hid`` module (cython-hidapi) is the hardware boundary: every function here takes it as ``hid_api`` so tests
pass a stand-in with the same ``enumerate()`` / ``device()`` surface that replays recorded reports, and everything
above the raw bytes runs for real.

Identification: Sony and Microsoft pads by USB vendor/product id (their fixed layouts parse fastest and name
their buttons); any other device whose top-level collection is Generic Desktop Joystick (0x04) or Gamepad (0x05)
through its report descriptor.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

from onmodel.drivers.gamepad.descriptor import (
    PAGE_BUTTON,
    PAGE_GENERIC_DESKTOP,
    USAGE_GAMEPAD,
    USAGE_HAT,
    USAGE_JOYSTICK,
    USAGE_X,
    ReportDescriptor,
    parse_report_descriptor,
)
from onmodel.drivers.gamepad.reports import (
    Ds4Parser,
    DualSenseParser,
    GenericHidParser,
    ReportParser,
    XboxHidParser,
)
from onmodel.drivers.gamepad.source import MAX_REPORT, PacketSource
from onmodel.errors import DeviceError, ProtocolError

log = logging.getLogger(__name__)

VENDOR_MICROSOFT = 0x045E
VENDOR_SONY = 0x054C

#: (vendor, product) -> (model, layout). Layout "xbox-bt" is checked against the descriptor when there is one.
KNOWN_PADS: Mapping[tuple[int, int], tuple[str, str]] = MappingProxyType({
    (VENDOR_SONY, 0x05C4): ("DualShock 4", "dualshock4"),
    (VENDOR_SONY, 0x09CC): ("DualShock 4 (2nd gen)", "dualshock4"),
    (VENDOR_SONY, 0x0BA0): ("DualShock 4 USB wireless adaptor", "dualshock4"),
    (VENDOR_SONY, 0x0CE6): ("DualSense", "dualsense"),
    (VENDOR_SONY, 0x0DF2): ("DualSense Edge", "dualsense"),
    (VENDOR_MICROSOFT, 0x02E0): ("Xbox Wireless Controller (One S, Bluetooth)", "xbox-bt"),
    (VENDOR_MICROSOFT, 0x02FD): ("Xbox Wireless Controller (One S, Bluetooth)", "xbox-bt"),
    (VENDOR_MICROSOFT, 0x0B05): ("Xbox Elite Wireless Controller Series 2 (Bluetooth)", "xbox-bt"),
    (VENDOR_MICROSOFT, 0x0B13): ("Xbox Wireless Controller (Series X|S, Bluetooth)", "xbox-bt"),
    (VENDOR_MICROSOFT, 0x0B20): ("Xbox Wireless Controller (Series X|S, Bluetooth LE)", "xbox-bt"),
    (VENDOR_MICROSOFT, 0x0B22): ("Xbox Elite Wireless Controller Series 2 (Bluetooth LE)", "xbox-bt"),
})


@dataclass(frozen=True)
class HidPadInfo:
    """One HID gamepad as enumeration describes it."""

    path: bytes
    vendor_id: int
    product_id: int
    product: str = ""
    usage_page: int = 0
    usage: int = 0
    interface_number: int = -1

    @classmethod
    def from_enumeration(cls, entry: Mapping[str, Any]) -> HidPadInfo:
        path = entry.get("path", b"")
        return cls(path=path if isinstance(path, bytes) else str(path).encode(),
                   vendor_id=int(entry.get("vendor_id", 0)), product_id=int(entry.get("product_id", 0)),
                   product=str(entry.get("product_string") or ""), usage_page=int(entry.get("usage_page") or 0),
                   usage=int(entry.get("usage") or 0), interface_number=int(entry.get("interface_number", -1)))

    @property
    def ids(self) -> str:
        return f"{self.vendor_id:04x}:{self.product_id:04x}"

    @property
    def model(self) -> str:
        known = KNOWN_PADS.get((self.vendor_id, self.product_id))
        return known[0] if known else (self.product or "HID gamepad")

    def is_gamepad(self) -> bool:
        """A known pad, or a Generic Desktop Joystick/Gamepad collection."""
        return ((self.vendor_id, self.product_id) in KNOWN_PADS
                or (self.usage_page == PAGE_GENERIC_DESKTOP and self.usage in (USAGE_JOYSTICK, USAGE_GAMEPAD)))


def find_hid_pads(hid_api: Any) -> list[HidPadInfo]:
    """The HID gamepads connected now, one entry per device path, in enumeration order."""
    seen: dict[bytes, HidPadInfo] = {}
    for entry in hid_api.enumerate():
        info = HidPadInfo.from_enumeration(entry)
        if info.is_gamepad() and info.path not in seen:
            seen[info.path] = info
    return list(seen.values())


def choose_parser(info: HidPadInfo, descriptor: ReportDescriptor | None) -> ReportParser:
    """The parser for a pad: its fixed layout when known (and, for Xbox pads, confirmed by the descriptor), else
    the descriptor's. ProtocolError when neither is available."""
    layout = KNOWN_PADS.get((info.vendor_id, info.product_id), ("", ""))[1]
    if layout == "dualshock4":
        return Ds4Parser()
    if layout == "dualsense":
        return DualSenseParser()
    if layout == "xbox-bt":
        if descriptor is None:
            return XboxHidParser()
        if _has_xbox_layout(descriptor):
            return XboxHidParser(dense_buttons=descriptor.count(PAGE_BUTTON) <= 10)
        log.info("%s: report layout differs from the documented one; reading it through its descriptor", info.ids)
    if descriptor is None:
        raise ProtocolError(f"{info.ids}: no report descriptor from hidapi, and not a pad whose layout is known",
                            reason="no_descriptor")
    return GenericHidParser(descriptor)


def _has_xbox_layout(descriptor: ReportDescriptor) -> bool:
    fields = descriptor.input_fields_by_report().get(1, [])
    where = {(f.usage_page, f.usage): (f.bit_offset, f.bit_size) for f in fields}
    return (where.get((PAGE_GENERIC_DESKTOP, USAGE_X)) == (0, 16)
            and where.get((PAGE_GENERIC_DESKTOP, USAGE_HAT), (0, 0))[0] == 96)


class HidSource(PacketSource):
    """An open hidapi device and its parser."""

    def __init__(self, device: Any, info: HidPadInfo, parser: ReportParser) -> None:
        super().__init__(parser, f"{info.model} ({info.ids}) via hidapi, {parser.layout} layout")
        self.info = info
        self._device = device

    def _read_packet(self, timeout_ms: int) -> bytes | None:
        try:
            # hidapi: a positive timeout waits that long; 0 reads only what is waiting (the device is non-blocking).
            data = self._device.read(MAX_REPORT, timeout_ms) if timeout_ms > 0 else self._device.read(MAX_REPORT)
        except (OSError, ValueError) as err:  # hidapi raises OSError ("read error") when the pad is unplugged
            raise DeviceError(f"{self.description}: read failed (unplugged?): {err}") from err
        return bytes(data) if data else None

    def _close(self) -> None:
        try:
            self._device.close()
        except OSError as err:  # closing a device that already vanished
            log.debug("%s: close: %s", self.description, err)


def open_hid_pad(hid_api: Any, info: HidPadInfo) -> HidSource:
    """Open one pad, read its report descriptor where hidapi can, and pick its parser. DeviceError on failure."""
    device = hid_api.device()
    try:
        device.open_path(info.path)
    except (OSError, ValueError) as err:
        raise DeviceError(f"cannot open {info.model} ({info.ids}) at {info.path!r}: {err} "
                          "(on Linux, check the udev permissions of /dev/hidraw*)") from err
    try:
        device.set_nonblocking(1)
        descriptor = _descriptor(device, info)
        parser = choose_parser(info, descriptor)
    except (ProtocolError, OSError) as err:
        device.close()
        raise DeviceError(f"{info.model} ({info.ids}): cannot read it: {err}") from err
    return HidSource(device, info, parser)


def _descriptor(device: Any, info: HidPadInfo) -> ReportDescriptor | None:
    getter = getattr(device, "get_report_descriptor", None)  # hidapi >= 0.14
    if getter is None:
        return None
    try:
        raw = getter()
    except (OSError, ValueError) as err:
        log.info("%s: no report descriptor (%s)", info.ids, err)
        return None
    try:
        return parse_report_descriptor(bytes(raw))
    except ProtocolError as err:
        log.warning("%s: unreadable report descriptor (%s)", info.ids, err)
        return None
