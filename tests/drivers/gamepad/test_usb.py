"""Wired Xbox 360 (XInput) and Xbox One (GIP) bytes, the GIP start-up and acknowledgement, and USB discovery."""

from __future__ import annotations

import pytest

from onmodel.drivers.gamepad.reports import GipParser, XInputParser
from onmodel.drivers.gamepad.usb import UsbPadInfo, UsbSource, find_usb_pads, gip_ack, gip_power_on
from onmodel.errors import DeviceError, ProtocolError
from tests.drivers.gamepad.fakes import FakeUsbTransport, gip_guide, gip_input, xinput

XINPUT_PAD = UsbPadInfo(0x045E, 0x028E, "xinput", bus=1, address=4, interface=0)
GIP_PAD = UsbPadInfo(0x045E, 0x0B12, "gip", bus=1, address=5, interface=0)


def test_xinput_sticks_up_positive_triggers_and_buttons() -> None:
    state = XInputParser().parse(xinput(lx=-32768, ly=32767, rx=16384, ry=-32768, lt=255, rt=128,
                                        lo=0x01 | 0x04 | 0x10, hi=0x10 | 0x80 | 0x02))
    assert state is not None
    assert (state.left_x, state.left_y, state.right_y) == (-1.0, 1.0, -1.0)
    assert state.right_x == pytest.approx(0.5, abs=1e-4)
    assert state.left_trigger == 1.0 and state.right_trigger == pytest.approx(0.5, abs=0.01)
    assert state.dpad == (-1, 1)
    assert {n for n, d in state.buttons.items() if d} == {"start", "a", "y", "rb"}


def test_xinput_left_stick_down_is_negative_y() -> None:
    state = XInputParser().parse(xinput(ly=-32768))
    assert state is not None and state.left_y == -1.0 and state.left_x == 0.0


def test_xinput_other_messages_and_short_ones() -> None:
    assert XInputParser().parse(bytes([0x01, 0x03, 0x06])) is None  # LED status
    with pytest.raises(ProtocolError):
        XInputParser().parse(xinput()[:10])


def test_gip_input() -> None:
    state = GipParser().parse(gip_input(lx=32767, ly=-32768, lt=1023, rt=0, lo=0x10 | 0x04, hi=0x02 | 0x20))
    assert state is not None
    assert (state.left_x, state.left_y, state.left_trigger) == (1.0, -1.0, 1.0)
    assert state.dpad == (0, -1)
    assert {n for n, d in state.buttons.items() if d} == {"a", "start", "rb"}


def test_gip_guide_button_comes_in_its_own_message() -> None:
    parser = GipParser()
    assert parser.parse(gip_guide(True)) is None  # no input yet to attach it to
    state = parser.parse(gip_input(lo=0x20))
    assert state is not None and state.buttons["guide"] and state.buttons["b"]
    released = parser.parse(gip_guide(False))
    assert released is not None and not released.buttons["guide"] and released.buttons["b"]


def test_gip_ignores_heartbeats_and_rejects_short_input() -> None:
    assert GipParser().parse(bytes([0x03, 0x20, 0x01, 0x04, 0x80, 0, 0, 0])) is None
    with pytest.raises(ProtocolError):
        GipParser().parse(gip_input()[:12])


def test_gip_source_powers_the_pad_on_and_acknowledges_the_guide_button() -> None:
    transport = FakeUsbTransport([gip_guide(True, seq=9), gip_input(seq=2, ly=-32768)])
    source = UsbSource(transport, GIP_PAD)
    assert transport.written == [gip_power_on(0)] == [bytes([0x05, 0x20, 0x00, 0x01, 0x00])]
    state = source.read_state(0.1)
    assert state is not None and state.left_y == -1.0 and state.buttons["guide"]
    assert transport.written[1] == gip_ack(gip_guide(True, seq=9))
    assert transport.written[1][:3] == bytes([0x01, 0x20, 9]) and transport.written[1][5] == 0x07
    assert "libusb" in source.description and "gip" in source.description
    source.close()
    assert transport.closed


def test_xinput_source_sends_nothing_and_counts_malformed() -> None:
    transport = FakeUsbTransport([xinput()[:8], xinput(lt=255)])
    source = UsbSource(transport, XINPUT_PAD)
    state = source.read_state(0.1)
    assert state is not None and state.left_trigger == 1.0
    assert transport.written == [] and source.malformed == 1
    assert source.read_state(0.0) is None  # nothing waiting


def test_unplug_propagates_as_device_error() -> None:
    source = UsbSource(FakeUsbTransport([DeviceError("USB read failed (unplugged?)")]), XINPUT_PAD)
    with pytest.raises(DeviceError):
        source.read_state(0.1)


class _Intf:
    def __init__(self, number: int, triple: tuple[int, int, int]) -> None:
        self.bInterfaceNumber, self.bAlternateSetting = number, 0
        self.bInterfaceClass, self.bInterfaceSubClass, self.bInterfaceProtocol = triple


class _Dev:
    def __init__(self, vid: int, pid: int, address: int, interfaces: list[_Intf]) -> None:
        self.idVendor, self.idProduct, self.bus, self.address = vid, pid, 1, address
        self._cfgs = [interfaces]

    def __iter__(self):
        return iter(self._cfgs)


class _UsbCore:
    def __init__(self, devices: list[_Dev]) -> None:
        self.devices = devices

    def find(self, find_all: bool = False):
        return iter(self.devices)


def test_find_usb_pads_by_interface_class() -> None:
    core = _UsbCore([
        _Dev(0x046D, 0xC52B, 2, [_Intf(0, (0x03, 0x01, 0x02))]),  # a HID mouse receiver
        _Dev(0x24C6, 0x5300, 3, [_Intf(0, (0xFF, 0x5D, 0x01)), _Intf(1, (0xFF, 0x5D, 0x03))]),  # a 360-style pad
        _Dev(0x045E, 0x0B12, 4, [_Intf(0, (0xFF, 0x47, 0xD0))]),  # Xbox Series pad, wired
    ])
    pads = find_usb_pads(core)
    assert [(p.ids, p.protocol, p.address, p.interface) for p in pads] == [
        ("24c6:5300", "xinput", 3, 0), ("045e:0b12", "gip", 4, 0)]


def test_find_usb_pads_without_a_backend() -> None:
    class NoBackend:
        def find(self, find_all: bool = False):
            raise ValueError("No backend available")  # what usb.core.NoBackendError is

    assert find_usb_pads(NoBackend()) == []
