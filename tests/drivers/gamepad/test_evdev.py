"""The evdev fallback: real evdev InputEvent objects through a stand-in node, into the same normalised state."""

from __future__ import annotations

import errno

import pytest
from evdev import InputEvent
from evdev import ecodes as e

from onmodel.drivers.gamepad.driver import GamepadDriver
from onmodel.drivers.gamepad.linux.evdev import EvdevSource, is_gamepad
from onmodel.errors import DeviceError
from tests.drivers.gamepad.fakes import FakeAbsInfo, FakeEvdev, FakeEvdevDevice

XPAD_KEYS = [e.BTN_SOUTH, e.BTN_EAST, e.BTN_NORTH, e.BTN_WEST, e.BTN_TL, e.BTN_TR, e.BTN_SELECT, e.BTN_START,
             e.BTN_MODE, e.BTN_THUMBL, e.BTN_THUMBR]


def xpad_axes() -> dict[int, FakeAbsInfo]:
    stick = dict(value=0, min=-32768, max=32767)
    return {e.ABS_X: FakeAbsInfo(**stick), e.ABS_Y: FakeAbsInfo(**stick), e.ABS_RX: FakeAbsInfo(**stick),
            e.ABS_RY: FakeAbsInfo(**stick), e.ABS_Z: FakeAbsInfo(0, 0, 255), e.ABS_RZ: FakeAbsInfo(0, 0, 255),
            e.ABS_HAT0X: FakeAbsInfo(0, -1, 1), e.ABS_HAT0Y: FakeAbsInfo(0, -1, 1)}


def ev(type_: int, code: int, value: int) -> InputEvent:
    return InputEvent(1, 0, type_, code, value)


SYN = (e.EV_SYN, e.SYN_REPORT, 0)


def test_xpad_events_into_state() -> None:
    events = [ev(e.EV_ABS, e.ABS_Y, 32767), ev(e.EV_ABS, e.ABS_RZ, 128), ev(e.EV_KEY, e.BTN_NORTH, 1),
              ev(e.EV_ABS, e.ABS_HAT0X, -1), ev(*SYN)]
    source = EvdevSource(FakeEvdevDevice("Microsoft X-Box 360 pad", 0x045E, 0x028E, xpad_axes(), XPAD_KEYS, events))
    state = source.read_state(0.1)
    assert state is not None
    assert state.left_y == -1.0  # evdev y grows downwards: the stick is pushed down
    assert state.right_trigger == pytest.approx(0.5, abs=0.01)
    assert state.buttons["x"] and not state.buttons["y"]  # xpad reports X on BTN_X (= BTN_NORTH)
    assert state.dpad == (-1, 0)
    assert source.read_state(0.05) is None  # nothing more


def test_sony_face_buttons_by_position() -> None:
    events = [ev(e.EV_KEY, e.BTN_NORTH, 1), ev(*SYN)]
    source = EvdevSource(FakeEvdevDevice("Sony Interactive Entertainment Wireless Controller", 0x054C, 0x09CC,
                                         xpad_axes(), XPAD_KEYS, events))
    state = source.read_state(0.1)
    assert state is not None and state.buttons["y"] and state.pressed("triangle") and not state.buttons["x"]


def test_generic_joystick_right_stick_on_z_rz_and_numbered_buttons() -> None:
    axes = {c: FakeAbsInfo(128, 0, 255) for c in (e.ABS_X, e.ABS_Y, e.ABS_Z, e.ABS_RZ)}
    keys = [e.BTN_TRIGGER, e.BTN_THUMB, e.BTN_THUMB2]
    events = [ev(e.EV_ABS, e.ABS_Z, 255), ev(e.EV_KEY, e.BTN_THUMB, 1), ev(*SYN)]
    source = EvdevSource(FakeEvdevDevice("USB Gamepad", 0x0079, 0x0006, axes, keys, events))
    state = source.read_state(0.1)
    assert state is not None and state.right_x == 1.0 and state.left_x == 0.0
    assert state.buttons == {"button1": False, "button2": True, "button3": False}


def test_dropped_events_resync_from_the_device() -> None:
    axes = xpad_axes()
    events = [ev(e.EV_SYN, e.SYN_DROPPED, 0), ev(e.EV_ABS, e.ABS_X, 5), ev(*SYN)]
    dev = FakeEvdevDevice("pad", 0x045E, 0x028E, axes, XPAD_KEYS, events)
    axes[e.ABS_X].value = -32768  # what the kernel says the axis is now
    state = EvdevSource(dev).read_state(0.1)
    assert state is not None and state.left_x == -1.0


def test_unplug_is_a_device_error() -> None:
    events = [OSError(errno.ENODEV, "No such device")]
    source = EvdevSource(FakeEvdevDevice("pad", 0x045E, 0x028E, xpad_axes(), XPAD_KEYS, events))
    with pytest.raises(DeviceError, match="unplugged"):
        source.read_state(0.1)


def test_is_gamepad() -> None:
    pad = FakeEvdevDevice("pad", 0x045E, 0x028E, xpad_axes(), XPAD_KEYS, [])
    assert is_gamepad(pad.capabilities())
    mouse = {e.EV_KEY: [e.BTN_LEFT], e.EV_REL: [e.REL_X, e.REL_Y]}
    assert not is_gamepad(mouse)
    pad.close()


def test_the_driver_finds_the_pad_among_evdev_nodes_and_closes_the_rest() -> None:
    def mouse() -> FakeEvdevDevice:
        return FakeEvdevDevice("mouse", 0x046D, 0xC077, {}, [e.BTN_LEFT], [])

    def xpad() -> FakeEvdevDevice:
        events = [ev(e.EV_ABS, e.ABS_Y, 32767), ev(e.EV_KEY, e.BTN_SOUTH, 1), ev(*SYN)]
        return FakeEvdevDevice("Microsoft X-Box 360 pad", 0x045E, 0x028E, xpad_axes(), XPAD_KEYS, events)

    api = FakeEvdev({"/dev/input/event3": mouse, "/dev/input/event7": xpad})
    driver = GamepadDriver(backend="evdev", evdev_api=api, keepalive_s=0)
    assert [(c.ids, c.where) for c in driver.candidates()] == [("045e:028e", "/dev/input/event7")]
    with driver:
        frame = driver.read(1.0)
        assert "via evdev /dev/input/event7" in driver.source.description
    assert frame is not None and frame.values["jawOpen"] == 1.0 and frame.commands == ("mode:toggle",)
    assert all(dev.closed for dev in api.opened)  # discovery closes what it looked at; close() the pad
