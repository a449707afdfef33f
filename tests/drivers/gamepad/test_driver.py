"""The gamepad driver through the hidapi boundary: recorded reports in, face frames and commands out, unplugging
survived, and the real host publishing them on a real ZeroMQ socket."""

from __future__ import annotations

import json
import logging
import subprocess
import sys
import threading

import pytest
import zmq

from onmodel.drivers import registry
from onmodel.drivers.gamepad.driver import GamepadDriver
from onmodel.drivers.gamepad.mapping import load_mapping, mapping_from_dict
from onmodel.drivers.host import Host, HostConfig
from onmodel.errors import ConfigError, DeviceError
from onmodel.schema import INDEX, mask_of
from tests.drivers.gamepad.fakes import (
    GENERIC_DESCRIPTOR,
    XBOX_SERIES_DESCRIPTOR,
    FakeHid,
    FakeHidDevice,
    ds4_usb,
    generic_report,
    hid_entry,
    xbox_bt,
)
from tests.drivers.helpers import ONMODEL, Subscriber

DS4 = hid_entry(0x054C, 0x09CC, path=b"/dev/hidraw3")
CROSS = 0x20


def driver_for(*sessions: FakeHidDevice, entry: dict = DS4, absent_polls: int = 0, **kw: object) -> GamepadDriver:
    kw.setdefault("keepalive_s", 0.0)
    return GamepadDriver(backend="hid", hid_api=FakeHid([entry], list(sessions), absent_polls), **kw)  # type: ignore


def test_registered_as_the_gamepad_entry_point() -> None:
    assert registry.load("gamepad") is GamepadDriver


def test_ds4_left_stick_down_opens_the_jaw_and_r2_closes_the_right_eye() -> None:
    device = FakeHidDevice([ds4_usb(ly=0xFF, r2=0x80)])
    with driver_for(device) as driver:
        frame = driver.read(1.0)
        assert driver.source is not None and "DualShock 4" in driver.source.description
    assert frame is not None and frame.commands == ()
    assert set(frame.values) == set(driver.channels)
    assert frame.values["jawOpen"] == 1.0
    assert frame.values["eyeBlinkRight"] == pytest.approx((0x80 / 255 - 0.04) / 0.96)
    assert sum(frame.values.values()) == pytest.approx(frame.values["jawOpen"] + frame.values["eyeBlinkRight"])
    assert device.opened_path == b"/dev/hidraw3" and device.nonblocking and device.closed


def test_unchanged_reports_publish_nothing_until_the_keepalive() -> None:
    report = ds4_usb(lx=0x00)
    with driver_for(FakeHidDevice([report, report, report])) as driver:
        first = driver.read(1.0)
        assert first is not None and first.values["jawLeft"] == 1.0
        assert driver.read(0.1) is None  # the same face again: nothing to send
    with driver_for(FakeHidDevice([report]), keepalive_s=0.05) as driver:
        first = driver.read(1.0)
        again = driver.read(1.0)  # the pad is quiet; the current face is re-sent
        assert again is not None and dict(again.values) == dict(first.values) and again.commands == ()


def test_a_press_sends_its_command_once() -> None:
    idle, cross = ds4_usb(), ds4_usb(face=CROSS)
    script = [idle, cross, cross, idle, cross, ds4_usb(face=CROSS | 0x80)]
    with driver_for(FakeHidDevice(script)) as driver:
        commands = []
        while (frame := driver.read(0.2)) is not None:
            commands.append(frame.commands)
    assert [c for c in commands if c] == [("mode:toggle",), ("mode:toggle",), ("preset:next",)]


def test_enumeration_keeps_gamepads_and_the_selector_picks_one() -> None:
    keyboard = hid_entry(0x046D, 0xC31C, path=b"/dev/hidraw0", usage=0x06)
    generic = hid_entry(0x0079, 0x0006, path=b"/dev/hidraw1", usage=0x04, product="USB Gamepad")
    hid = FakeHid([keyboard, generic, DS4], [FakeHidDevice([ds4_usb(ly=0xFF)])])
    driver = GamepadDriver(backend="hid", hid_api=hid, device="054c:09cc")
    assert [(c.ids, c.where) for c in driver.candidates()] == [
        ("0079:0006", "/dev/hidraw1"), ("054c:09cc", "/dev/hidraw3")]
    with driver:
        frame = driver.read(1.0)
    assert hid.handed_out[0].opened_path == b"/dev/hidraw3" and frame is not None and frame.values["jawOpen"] == 1.0
    with pytest.raises(DeviceError, match="no gamepad matching 'beef:cafe'"):
        GamepadDriver(backend="hid", hid_api=hid, device="beef:cafe").open()


def test_xbox_bluetooth_layout_confirmed_by_its_descriptor() -> None:
    entry = hid_entry(0x045E, 0x0B13, product="Xbox Wireless Controller")
    device = FakeHidDevice([xbox_bt(ly=0xFFFF, buttons=1 << 4)], descriptor=XBOX_SERIES_DESCRIPTOR)
    with driver_for(device, entry=entry) as driver:
        frame = driver.read(1.0)
        assert "xbox-bt layout" in driver.source.description
    assert frame is not None and frame.values["jawOpen"] == 1.0 and frame.commands == ("preset:next",)  # Y


def test_generic_pad_read_through_its_descriptor() -> None:
    entry = hid_entry(0x0079, 0x0006, usage=0x04, product="USB Gamepad")
    mapping = mapping_from_dict({"axes": {"left_stick.down": {"channels": ["jawOpen"], "dead_zone": 0.0}},
                                 "buttons": {"button2": {"command": "mode:toggle"}}})
    device = FakeHidDevice([generic_report(y=0xFF, buttons=0b10)], descriptor=GENERIC_DESCRIPTOR)
    with driver_for(device, entry=entry, mapping=mapping) as driver:
        frame = driver.read(1.0)
        assert "hid-descriptor layout" in driver.source.description
    assert frame is not None and frame.values == {"jawOpen": 1.0} and frame.commands == ("mode:toggle",)


def test_unknown_pad_without_a_descriptor_cannot_be_read() -> None:
    entry = hid_entry(0x0079, 0x0006, usage=0x04)
    with pytest.raises(DeviceError, match="no report descriptor"):
        driver_for(FakeHidDevice([], descriptor=None), entry=entry).open()


def test_malformed_reports_are_counted_and_dropped() -> None:
    with driver_for(FakeHidDevice([ds4_usb()[:5], b"", ds4_usb(ry=0x00)])) as driver:
        frame = driver.read(1.0)
        assert driver.source.malformed == 1
    assert frame is not None and frame.values["mouthSmileLeft"] == 1.0


def test_no_pad_is_a_device_error() -> None:
    with pytest.raises(DeviceError, match="no gamepad found"):
        GamepadDriver(backend="hid", hid_api=FakeHid([], [])).open()


def test_unplug_mid_stream_then_replug() -> None:
    first = FakeHidDevice([ds4_usb(ly=0xFF), OSError("read error")])
    second = FakeHidDevice([ds4_usb(lx=0xFF)])
    driver = driver_for(first, second, absent_polls=2)
    driver.open()
    assert driver.read(1.0).values["jawOpen"] == 1.0
    with pytest.raises(DeviceError, match="unplugged"):
        driver.read(1.0)
    driver.close()
    assert first.closed
    for _ in range(2):  # the pad is gone for a while
        with pytest.raises(DeviceError, match="no gamepad found"):
            driver.open()
    driver.open()
    frame = driver.read(1.0)
    assert frame.values["jawRight"] == 1.0 and frame.values["jawOpen"] == 0.0
    driver.close()


def test_host_publishes_on_zeromq_forwards_commands_and_survives_replug(caplog) -> None:
    caplog.set_level(logging.INFO, logger="onmodel.drivers")
    quiet = 0.3  # seconds without reports, during which the driver's keep-alives repeat the face
    first = FakeHidDevice([ds4_usb(ly=0xFF), quiet, ds4_usb(ly=0xFF, face=CROSS), quiet, OSError("read error")])
    second = FakeHidDevice([ds4_usb(ry=0x00)])
    driver = GamepadDriver(backend="hid", hid_api=FakeHid([DS4], [first, second], absent_polls=1),
                           keepalive_s=0.03)

    ctx = zmq.Context.instance()
    rep = ctx.socket(zmq.REP)
    control_port = rep.bind_to_random_port("tcp://127.0.0.1")
    commands: list[object] = []

    def serve() -> None:
        if rep.poll(10_000):
            commands.append(json.loads(rep.recv()))
            rep.send_json({"ok": True})

    server = threading.Thread(target=serve)
    server.start()
    sub = Subscriber()
    stop = threading.Event()
    host = Host(driver, HostConfig(input_endpoint=sub.endpoint, control_endpoint=f"tcp://127.0.0.1:{control_port}",
                                   source_id="pad-test", retry_initial_s=0.02, retry_max_s=0.05))
    runner = threading.Thread(target=host.run, args=(stop,))
    runner.start()
    try:
        frames = sub.wait_for(lambda fs: any(f.weights[INDEX["mouthSmileLeft"]] == 1.0 for f in fs))
    finally:
        stop.set()
        runner.join(timeout=10)
        server.join(timeout=10)
        sub.close()
        rep.close(linger=0)
    assert not runner.is_alive()
    jaw = [f for f in frames if f.weights[INDEX["jawOpen"]] == 1.0]
    assert jaw and all(f.source == "pad-test" and f.mask == mask_of(driver.channels) for f in frames)
    smile = next(f for f in frames if f.weights[INDEX["mouthSmileLeft"]] == 1.0)
    assert smile.weights[INDEX["jawOpen"]] == 0.0  # the replugged pad's state, not a stale one
    assert [f.seq for f in frames] == sorted(f.seq for f in frames)
    assert commands == [{"op": "mode:toggle"}]
    assert host.stats.device_losses == 1
    messages = [r.getMessage() for r in caplog.records]
    assert any("device lost" in m and "unplugged" in m for m in messages)
    assert any(m.startswith("device back") for m in messages)


def test_cli_lists_devices_and_rejects_a_bad_mapping(tmp_path) -> None:
    listed = subprocess.run([ONMODEL, "drive", "gamepad", "--backend", "hid", "--list-devices"],
                            capture_output=True, text=True, timeout=60)
    assert listed.returncode == 0 and "no gamepads found" in listed.stdout  # this machine has no USB devices
    bad = tmp_path / "pad.toml"
    bad.write_text('[axes]\nleft_trigger = { channels = ["jawOpn"] }\n')
    run = subprocess.run([ONMODEL, "drive", "gamepad", "--mapping", str(bad)], capture_output=True, text=True,
                         timeout=60)
    assert run.returncode == 2
    assert f"{bad}: axes.left_trigger.channels: unknown ARKit channel 'jawOpn'" in run.stderr
    assert "Traceback" not in run.stderr


def test_default_mapping_is_the_driver_default() -> None:
    assert GamepadDriver(hid_api=FakeHid([], [])).channels == load_mapping().channels


def _without(monkeypatch: pytest.MonkeyPatch, *modules: str) -> None:
    """Make ``modules`` unimportable, as in an install without the drivers extra."""
    for module in modules:
        monkeypatch.setitem(sys.modules, module, None)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="evdev is a backend on Linux only")
def test_no_backend_library_is_a_config_error_naming_the_packages(monkeypatch) -> None:
    _without(monkeypatch, "hid", "usb", "usb.core", "evdev")
    with pytest.raises(ConfigError) as info:
        GamepadDriver(load_mapping()).check_libraries()
    assert str(info.value) == ("gamepad: no backend library for --backend auto: hidapi, pyusb, evdev are not "
                               "installed: pip install 'onmodel[drivers]'")
    with pytest.raises(ConfigError, match=r"--backend usb: pyusb is not installed: pip install 'onmodel\[drivers\]'"):
        GamepadDriver(load_mapping(), backend="usb").check_libraries()


def test_a_missing_backend_library_is_named_and_the_others_still_run(monkeypatch, caplog) -> None:
    _without(monkeypatch, "usb", "usb.core")
    driver = GamepadDriver(load_mapping(), hid_api=FakeHid([], []), evdev_api=object())
    with caplog.at_level(logging.WARNING, logger="onmodel.drivers.gamepad.driver"):
        driver.check_libraries()
    assert caplog.messages == [
        "gamepad: pyusb is not installed: pip install 'onmodel[drivers]'; the other backends still look for pads"]
