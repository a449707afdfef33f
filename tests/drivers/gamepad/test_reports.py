"""Report parsers against reports built byte by byte from each controller's documented layout."""

from __future__ import annotations

import pytest

from onmodel.drivers.gamepad.descriptor import parse_report_descriptor
from onmodel.drivers.gamepad.reports import (
    Ds4Parser,
    DualSenseParser,
    GamepadState,
    GenericHidParser,
    XboxHidParser,
    hat_to_dpad,
)
from onmodel.errors import ProtocolError
from tests.drivers.gamepad.fakes import (
    GENERIC_DESCRIPTOR,
    XBOX_SERIES_DESCRIPTOR,
    ds4_bt,
    ds4_usb,
    dualsense_bt,
    dualsense_usb,
    generic_report,
    xbox_bt,
)

CLOCKWISE_FROM_NORTH = [(0, 1), (1, 1), (1, 0), (1, -1), (0, -1), (-1, -1), (-1, 0), (-1, 1)]


def test_ds4_left_stick_down_and_r2_half_pressed() -> None:
    state = Ds4Parser().parse(ds4_usb(ly=0xFF, r2=0x80))
    assert state is not None
    assert state.left_y == -1.0  # HID y grows downwards; the state's +y is up
    assert state.left_x == 0.0 and state.right_x == 0.0 and state.right_y == 0.0
    assert state.right_trigger == pytest.approx(0.5, abs=0.01)
    assert state.left_trigger == 0.0
    assert not any(state.buttons.values())
    assert state.dpad == (0, 0)


def test_ds4_stick_extremes_and_centre() -> None:
    state = Ds4Parser().parse(ds4_usb(lx=0x00, ly=0x00, rx=0xFF, ry=0x80))
    assert state is not None
    assert (state.left_x, state.left_y, state.right_x, state.right_y) == (-1.0, 1.0, 1.0, 0.0)


def test_ds4_buttons_by_canonical_and_playstation_names() -> None:
    state = Ds4Parser().parse(ds4_usb(face=0x20 | 0x80, shoulders=0x01 | 0x20 | 0x80, system=0x01 | 0x02, hat=2))
    assert state is not None
    pressed = {name for name, down in state.buttons.items() if down}
    assert pressed == {"a", "y", "lb", "start", "rs", "guide", "touchpad"}
    assert state.pressed("cross") and state.pressed("triangle") and state.pressed("options") and state.pressed("ps")
    assert not state.pressed("square") and not state.pressed("circle")
    assert state.dpad == (1, 0) and state.pressed("dpad_right") and not state.pressed("dpad_up")


@pytest.mark.parametrize("hat", range(8))
def test_ds4_hat_positions(hat: int) -> None:
    state = Ds4Parser().parse(ds4_usb(hat=hat))
    assert state is not None and state.dpad == CLOCKWISE_FROM_NORTH[hat]


def test_ds4_bluetooth_report_0x11_reads_like_usb() -> None:
    fields = dict(lx=0x10, ly=0xF0, rx=0x90, ry=0x20, l2=0x40, r2=0xC0, face=0x40, shoulders=0x02, hat=5)
    parser = Ds4Parser()
    assert parser.parse(ds4_bt(**fields)) == parser.parse(ds4_usb(**fields))


def test_ds4_bluetooth_without_enable_hid_carries_no_state() -> None:
    report = bytearray(ds4_bt(ly=0xFF))
    report[1] = 0x40  # EnableHID (bit 7) clear: audio only
    assert Ds4Parser().parse(bytes(report)) is None


def test_ds4_reduced_bluetooth_report_0x01() -> None:
    reduced = ds4_usb(rx=0xFF, l2=0xFF, face=0x10)[:10]
    state = Ds4Parser().parse(reduced)
    assert state is not None and state.right_x == 1.0 and state.left_trigger == 1.0 and state.buttons["x"]


def test_ds4_short_report_is_a_protocol_error() -> None:
    with pytest.raises(ProtocolError) as info:
        Ds4Parser().parse(ds4_usb()[:6])
    assert info.value.reason == "short_report"


def test_ds4_other_reports_are_ignored() -> None:
    assert Ds4Parser().parse(bytes([0x05, 0, 0])) is None
    assert Ds4Parser().parse(b"") is None


def test_dualsense_usb_layout() -> None:
    state = DualSenseParser().parse(dualsense_usb(ly=0xFF, l2=0xFF, r2=0x80, face=0x20, system=0x04, hat=6))
    assert state is not None
    assert state.left_y == -1.0 and state.left_trigger == 1.0
    assert state.right_trigger == pytest.approx(0.5, abs=0.01)
    assert state.buttons["a"] and state.buttons["mute"] and state.dpad == (-1, 0)


def test_dualsense_bluetooth_0x31_reads_like_usb() -> None:
    fields = dict(lx=0x00, ry=0xFF, l2=0x33, r2=0x99, face=0x80, shoulders=0x10 | 0x40, system=0x02, hat=7)
    parser = DualSenseParser()
    assert parser.parse(dualsense_bt(**fields)) == parser.parse(dualsense_usb(**fields))


def test_dualsense_simple_bluetooth_report_is_ds4_like() -> None:
    simple = ds4_usb(ly=0x00, r2=0xFF, face=0x40)[:10]  # before the full mode is enabled
    state = DualSenseParser().parse(simple)
    assert state is not None and state.left_y == 1.0 and state.right_trigger == 1.0 and state.buttons["b"]


def test_xbox_bluetooth_report() -> None:
    report = xbox_bt(lx=0xFFFF, ly=0x0000, rx=0x0000, ry=0xFFFF, lt=1023, rt=512, hat=3,
                     buttons=(1 << 0) | (1 << 4) | (1 << 11) | (1 << 12), share=1)
    state = XboxHidParser().parse(report)
    assert state is not None
    assert (state.left_x, state.left_y, state.right_x, state.right_y) == (1.0, 1.0, -1.0, -1.0)
    assert state.left_trigger == 1.0 and state.right_trigger == pytest.approx(0.5, abs=0.001)
    assert state.dpad == (1, 0)  # 3 = east on a 1-based hat
    pressed = {name for name, down in state.buttons.items() if down}
    assert pressed == {"a", "y", "start", "guide", "capture"}


def test_xbox_centre_is_zero_and_null_hat_is_centred() -> None:
    state = XboxHidParser().parse(xbox_bt())
    assert state is not None
    assert state == GamepadState(buttons=dict.fromkeys(state.buttons, False))


def test_xbox_dense_numbering_and_guide_report() -> None:
    parser = XboxHidParser(dense_buttons=True)
    state = parser.parse(xbox_bt(buttons=(1 << 2) | (1 << 6)))
    assert state is not None and state.buttons["x"] and state.buttons["back"] and not state.buttons["guide"]
    guided = parser.parse(bytes([0x02, 0x01]))  # the Windows-mode guide button, a report of its own
    assert guided is not None and guided.buttons["guide"] and guided.buttons["x"]


def test_xbox_battery_report_is_ignored() -> None:
    assert XboxHidParser().parse(bytes([0x04, 0x5F])) is None


def test_generic_pad_through_its_descriptor() -> None:
    parser = GenericHidParser(parse_report_descriptor(GENERIC_DESCRIPTOR))
    state = parser.parse(generic_report(x=0x00, y=0xFF, z=0xFF, rz=0x00, hat=2, buttons=1 | (1 << 11)))
    assert state is not None
    assert (state.left_x, state.left_y, state.right_x, state.right_y) == (-1.0, -1.0, 1.0, 1.0)
    assert state.dpad == (1, 0)
    assert parser.button_names == tuple(f"button{i}" for i in range(1, 13))
    assert list(state.buttons) == list(parser.button_names)
    assert {n for n, d in state.buttons.items() if d} == {"button1", "button12"}
    assert parser.parse(generic_report(hat=0x0F)).dpad == (0, 0)  # outside 0..7: the null state


def test_descriptor_reading_agrees_with_the_fixed_xbox_layout() -> None:
    report = xbox_bt(lx=0x1234, ly=0xF00D, rx=0x8000, ry=0x0042, lt=300, rt=1000, hat=6, buttons=1 << 13)
    fixed = XboxHidParser().parse(report)
    generic = GenericHidParser(parse_report_descriptor(XBOX_SERIES_DESCRIPTOR)).parse(report)
    assert fixed is not None and generic is not None
    for axis in ("left_x", "left_y", "right_x", "right_y", "left_trigger", "right_trigger"):
        assert getattr(generic, axis) == pytest.approx(getattr(fixed, axis)), axis
    assert generic.dpad == fixed.dpad == (-1, -1)
    assert generic.buttons["button14"] and fixed.buttons["ls"]


def test_hat_to_dpad() -> None:
    assert [hat_to_dpad(i) for i in range(8)] == CLOCKWISE_FROM_NORTH
    assert hat_to_dpad(8) == hat_to_dpad(-1) == (0, 0)
