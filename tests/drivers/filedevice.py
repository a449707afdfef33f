"""A test driver whose "device" is a file: present = plugged in, its text = the jawOpen value.

Deleting the file is unplugging the device; writing it again is plugging it back. Registered through an entry point
by the host tests, it runs in a real host subprocess.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from onmodel.drivers.base import Driver, DriverFrame
from onmodel.errors import DeviceError


class FileDeviceDriver(Driver):
    name = "filedevice"
    description = "test device backed by a file"
    channels = ("jawOpen",)
    rate_hz = 50.0

    def __init__(self, path: Path) -> None:
        self.path = path

    @classmethod
    def add_arguments(cls, parser: argparse.ArgumentParser) -> None:
        parser.add_argument("device", type=Path)

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> FileDeviceDriver:
        return cls(args.device)

    def _value(self) -> float:
        try:
            return float(self.path.read_text() or 0)
        except FileNotFoundError as err:
            raise DeviceError(f"{self.path}: unplugged") from err

    def _open(self) -> None:
        self._value()

    def _read(self, timeout: float | None) -> DriverFrame:
        time.sleep(min(1 / self.rate_hz, timeout if timeout is not None else 1.0))
        return DriverFrame(values={"jawOpen": self._value()})
