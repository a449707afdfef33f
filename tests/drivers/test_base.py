"""The Driver base: lifecycle, the read styles, iteration, and the errors by kind."""

from __future__ import annotations

import math
import queue
import threading
import time

import pytest

from onmodel.drivers.base import Driver, DriverFrame
from onmodel.errors import DeviceError


class QueueDriver(Driver):
    """A device fed from a queue by another thread (the shape of a callback-driven device); None ends it."""

    name = "queue"
    channels = ("jawOpen", "eyeBlinkLeft")

    def __init__(self) -> None:
        self.feed: queue.Queue[object] = queue.Queue()
        self.opened = self.closed_count = 0

    def _open(self) -> None:
        self.opened += 1

    def _close(self) -> None:
        self.closed_count += 1

    def _read(self, timeout: float | None) -> object:
        try:
            item = self.feed.get(timeout=timeout) if timeout != 0 else self.feed.get_nowait()
        except queue.Empty:
            return None
        if item is None:
            raise EOFError
        if isinstance(item, Exception):
            raise item
        return item


def test_open_close_are_idempotent_and_with_closes():
    d = QueueDriver()
    assert d.closed
    with d as same:
        assert same is d and not d.closed
        d.open()
        assert d.opened == 1
    assert d.closed and d.closed_count == 1
    d.close()
    assert d.closed_count == 1


def test_reading_a_closed_driver_is_misuse():
    with pytest.raises(ValueError, match="closed"):
        QueueDriver().read(0)


def test_poll_is_none_when_idle_and_read_blocks_up_to_timeout():
    with QueueDriver() as d:
        assert d.poll() is None
        t0 = time.monotonic()
        assert d.read(timeout=0.05) is None
        assert time.monotonic() - t0 >= 0.045


def test_read_waits_for_a_frame_from_another_thread():
    with QueueDriver() as d:
        threading.Timer(0.05, d.feed.put, [{"jawOpen": 0.5}]).start()
        frame = d.read(timeout=5)
        assert frame is not None and dict(frame.values) == {"jawOpen": 0.5}


def test_a_mapping_becomes_a_stamped_frame():
    with QueueDriver() as d:
        before = time.time_ns()
        d.feed.put({"jawOpen": 0.25})
        frame = d.poll()
        assert isinstance(frame, DriverFrame)
        assert before <= frame.t_capture_ns <= time.time_ns()
        assert frame.commands == ()


def test_iteration_yields_frames_until_the_device_ends_then_read_keeps_raising_eof():
    with QueueDriver() as d:
        for v in (0.1, 0.2, 0.3):
            d.feed.put({"jawOpen": v})
        d.feed.put(None)
        assert [f.values["jawOpen"] for f in d] == [0.1, 0.2, 0.3]
        with pytest.raises(EOFError):
            d.read(0)
    with d:  # reopening starts afresh
        d.feed.put({"jawOpen": 1.0})
        assert d.poll() is not None


def test_a_channel_the_driver_does_not_declare_is_refused():
    with QueueDriver() as d:
        d.feed.put({"mouthSmileLeft": 0.5})
        with pytest.raises(ValueError, match="mouthSmileLeft"):
            d.poll()


def test_non_finite_values_are_refused():
    with QueueDriver() as d:
        d.feed.put({"jawOpen": math.nan})
        with pytest.raises(ValueError, match="non-finite"):
            d.poll()


def test_unknown_declared_channels_fail_at_open():
    d = QueueDriver()
    d.channels = ("jawOpen", "jawOpenn")
    with pytest.raises(ValueError, match="jawOpenn"):
        d.open()


class Absent(QueueDriver):
    """A device that is not there: opening raises ``error``."""

    def __init__(self, error: OSError) -> None:
        super().__init__()
        self.error = error

    def _open(self) -> None:
        raise self.error


def test_os_errors_become_device_errors_with_their_cause():
    with pytest.raises(DeviceError) as info:
        Absent(FileNotFoundError("/dev/hidraw9")).open()
    assert isinstance(info.value.__cause__, FileNotFoundError)
    assert isinstance(info.value, OSError)

    with QueueDriver() as d:
        d.feed.put(BrokenPipeError("gone"))
        with pytest.raises(DeviceError, match="gone"):
            d.poll()
        d.feed.put(DeviceError("unplugged"))
        with pytest.raises(DeviceError, match="unplugged"):
            d.poll()


def test_a_failed_open_leaves_the_driver_closed_and_close_safe():
    d = Absent(DeviceError("absent"))
    with pytest.raises(DeviceError, match="absent"):
        d.open()
    assert d.closed
    d.close()
    assert d.closed_count == 0


def test_frame_values_are_a_read_only_copy():
    values = {"jawOpen": 0.5}
    frame = DriverFrame(values=values, commands=["mode:toggle"])  # type: ignore[arg-type]
    values["jawOpen"] = 0.9
    assert frame.values["jawOpen"] == 0.5
    with pytest.raises(TypeError):
        frame.values["jawOpen"] = 0.1  # type: ignore[index]
    assert frame.commands == ("mode:toggle",)


def test_default_configuration_hooks():
    import argparse

    parser = argparse.ArgumentParser()
    QueueDriver.add_arguments(parser)
    args = parser.parse_args([])
    assert isinstance(QueueDriver.from_args(args), QueueDriver)
    assert QueueDriver.run_tool(args) is None
