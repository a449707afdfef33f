"""The report descriptor parser on a real pad's descriptor and on small hand-written ones."""

from __future__ import annotations

import pytest

from onmodel.drivers.gamepad.descriptor import (
    PAGE_BUTTON,
    PAGE_CONSUMER,
    PAGE_GENERIC_DESKTOP,
    PAGE_SIMULATION,
    USAGE_HAT,
    USAGE_X,
    InputField,
    parse_report_descriptor,
)
from onmodel.errors import ProtocolError
from tests.drivers.gamepad.fakes import GENERIC_DESCRIPTOR, XBOX_SERIES_DESCRIPTOR


def test_xbox_series_descriptor() -> None:
    d = parse_report_descriptor(XBOX_SERIES_DESCRIPTOR)
    assert d.uses_report_ids and d.is_gamepad() and d.applications == [(PAGE_GENERIC_DESKTOP, 0x05)]
    by_report = d.input_fields_by_report()
    assert list(by_report) == [1]  # report 3 is output only (rumble)
    fields = {(f.usage_page, f.usage): f for f in by_report[1]}
    assert fields[(PAGE_GENERIC_DESKTOP, USAGE_X)] == InputField(1, 1, 0x30, 0, 16, 0, 65535)
    assert fields[(PAGE_GENERIC_DESKTOP, 0x35)].bit_offset == 48  # Rz: the right stick's y
    assert fields[(PAGE_SIMULATION, 0xC5)] == InputField(1, 2, 0xC5, 64, 10, 0, 1023)  # brake = left trigger
    assert fields[(PAGE_SIMULATION, 0xC4)].bit_offset == 80  # after 6 bits of padding
    hat = fields[(PAGE_GENERIC_DESKTOP, USAGE_HAT)]
    assert (hat.bit_offset, hat.bit_size, hat.logical_min, hat.logical_max) == (96, 4, 1, 8)
    assert d.count(PAGE_BUTTON) == 15
    assert [f.bit_offset for f in by_report[1] if f.usage_page == PAGE_BUTTON] == list(range(104, 119))
    assert fields[(PAGE_CONSUMER, 0xB2)].bit_offset == 120  # Record: the share button, in byte 16 with the ID
    assert fields[(PAGE_CONSUMER, 0xB2)].end_byte(True) == 17


def test_generic_descriptor_without_report_ids() -> None:
    d = parse_report_descriptor(GENERIC_DESCRIPTOR)
    assert not d.uses_report_ids and d.is_gamepad()
    fields = d.input_fields_by_report()[0]
    assert [(f.usage, f.bit_offset, f.bit_size) for f in fields[:5]] == [
        (0x30, 0, 8), (0x31, 8, 8), (0x32, 16, 8), (0x35, 24, 8), (0x39, 32, 4)]
    buttons = [f for f in fields if f.usage_page == PAGE_BUTTON]
    assert [f.usage for f in buttons] == list(range(1, 13)) and buttons[0].bit_offset == 36
    assert len(fields) == 17  # the 4 padding bits are not a field


def test_extract_reads_bits_little_endian_and_sign_extends() -> None:
    f = InputField(report_id=1, usage_page=1, usage=0x30, bit_offset=4, bit_size=10, logical_min=-512,
                   logical_max=511)
    # value -3 (10-bit two's complement 0x3FD) starting at bit 4 of the first data byte, after the ID byte
    raw = (0x3FD << 4).to_bytes(2, "little")
    assert f.extract(b"\x01" + raw, prefix=1) == -3
    unsigned = InputField(1, 1, 0x30, 4, 10, 0, 1023)
    assert unsigned.extract(b"\x01" + raw, prefix=1) == 0x3FD


def test_logical_maximum_without_room_for_its_sign_bit_reads_unsigned() -> None:
    d = parse_report_descriptor(bytes([
        0x05, 0x01, 0x09, 0x05, 0xA1, 0x01,
        0x15, 0x00, 0x25, 0xFF,  # Logical Min 0, Logical Max 0xFF (signed: -1; meant: 255)
        0x75, 0x08, 0x95, 0x01, 0x09, 0x30, 0x81, 0x02, 0xC0]))
    assert d.fields[0].logical_max == 255


def test_four_byte_usage_carries_its_own_page_and_push_pop_restore_globals() -> None:
    d = parse_report_descriptor(bytes([
        0x05, 0x01, 0x09, 0x04, 0xA1, 0x01,
        0x15, 0x00, 0x26, 0xFF, 0x03, 0x75, 0x10, 0x95, 0x01,
        0xA4,                                     # Push
        0x05, 0x09, 0x15, 0x00, 0x25, 0x01, 0x75, 0x01,
        0x0B, 0x03, 0x00, 0x09, 0x00,             # Usage (Button page, button 3), 4-byte form
        0x81, 0x02,
        0xB4,                                     # Pop: Generic Desktop, 0..1023, 16 bits again
        0x09, 0x31, 0x81, 0x02,
        0xC0]))
    button, y = d.fields
    assert (button.usage_page, button.usage, button.bit_size, button.logical_max) == (PAGE_BUTTON, 3, 1, 1)
    assert (y.usage_page, y.usage, y.bit_offset, y.bit_size, y.logical_max) == (1, 0x31, 1, 16, 1023)


def test_a_usage_page_given_after_its_usages_applies_to_them() -> None:
    d = parse_report_descriptor(bytes([
        0x09, 0x05, 0x05, 0x01, 0xA1, 0x01,      # Usage (Gamepad) before Usage Page (Generic Desktop)
        0x09, 0x30, 0x05, 0x01,                  # Usage (X), then the page again
        0x15, 0x00, 0x26, 0xFF, 0x00, 0x75, 0x08, 0x95, 0x01, 0x81, 0x02, 0xC0]))
    assert d.is_gamepad() and (d.fields[0].usage_page, d.fields[0].usage) == (PAGE_GENERIC_DESKTOP, USAGE_X)


def test_long_items_are_skipped() -> None:
    d = parse_report_descriptor(bytes([0xFE, 0x02, 0x10, 0xAA, 0xBB]) + GENERIC_DESCRIPTOR)
    assert len(d.fields) == 17


def test_not_a_gamepad() -> None:
    keyboard = bytes([0x05, 0x01, 0x09, 0x06, 0xA1, 0x01, 0xC0])
    assert not parse_report_descriptor(keyboard).is_gamepad()


@pytest.mark.parametrize("data", [
    bytes([0x05, 0x01, 0x09, 0x05, 0xA1, 0x01, 0x26, 0xFF]),  # Logical Max cut short
    bytes([0x05, 0x01, 0xC0]),  # End Collection without Collection
    bytes([0x05, 0x01, 0xA1, 0x01]),  # a Collection never closed
    bytes([0xB4]),  # Pop without Push
], ids=["truncated", "unbalanced-end", "unclosed", "pop"])
def test_broken_descriptors(data: bytes) -> None:
    with pytest.raises(ProtocolError) as info:
        parse_report_descriptor(data)
    assert info.value.reason == "bad_descriptor"
