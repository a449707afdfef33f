"""Gamepad: microseconds per report to parse it into a GamepadState and map that to face channels and commands.

For each layout (DualShock 4 USB, DualSense Bluetooth, Xbox Bluetooth, a generic pad through its report
descriptor, wired Xbox 360 XInput, Xbox One GIP) it times, on the same recorded report:

- baseline: a bare ``struct.unpack_from`` of the report's fields (the floor for reading those bytes in Python);
- parse: the layout's parser (bytes -> normalised state);
- parse+map: parse, then the default mapping (state -> channel weights, press edges -> commands).

CPU time of this process (so time spent descheduled on a shared machine does not count), best of 7 runs of N
calls each, single thread.
The reports are the tests' byte-by-byte builds.

    python benchmarks/gamepad_parse.py [--calls 20000]
"""

from __future__ import annotations

import argparse
import struct
import sys
import time
import timeit
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the tests package, for its report fakes

from onmodel.drivers.gamepad.descriptor import parse_report_descriptor  # noqa: E402
from onmodel.drivers.gamepad.mapping import load_mapping  # noqa: E402
from onmodel.drivers.gamepad.reports import (  # noqa: E402
    Ds4Parser,
    DualSenseParser,
    GenericHidParser,
    GipParser,
    XboxHidParser,
    XInputParser,
)
from tests.drivers.gamepad.fakes import (  # noqa: E402
    GENERIC_DESCRIPTOR,
    ds4_usb,
    dualsense_bt,
    generic_report,
    gip_input,
    xbox_bt,
    xinput,
)

# (name, parser, report, struct format of the fields a reader needs)
CASES = [
    ("dualshock4 usb 0x01", Ds4Parser(), ds4_usb(ly=0xFF, r2=0x80, face=0x20), "<10B"),
    ("dualsense bt 0x31", DualSenseParser(), dualsense_bt(ly=0xFF, r2=0x80), "<12B"),
    ("xbox bt 0x01", XboxHidParser(), xbox_bt(ly=0xFFFF, rt=512, buttons=1), "<B4H2HBH"),
    ("generic hid (descriptor)", GenericHidParser(parse_report_descriptor(GENERIC_DESCRIPTOR)),
     generic_report(y=0xFF, buttons=1), "<7B"),
    ("xbox 360 xinput", XInputParser(), xinput(ly=-32768, rt=128, hi=0x10), "<BBBBBB4h"),
    ("xbox one gip 0x20", GipParser(), gip_input(ly=-32768, rt=512, lo=0x10), "<BBBBBB2H4h"),
]


def per_call_us(stmt, calls: int) -> float:
    return min(timeit.repeat(stmt, number=calls, repeat=7, timer=time.process_time)) / calls * 1e6


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=20000, help="calls per timing run (default: %(default)s)")
    calls = ap.parse_args().calls
    mapping = load_mapping()
    print(f"gamepad parse+map, µs per report (process CPU time, best of 7 x {calls} calls); default mapping, "
          f"{len(mapping.channels)} channels")
    print(f"{'layout':<26} {'baseline':>9} {'parse':>8} {'parse+map':>10} {'ratio':>7}")
    for name, parser, report, fmt in CASES:
        unpack = struct.Struct(fmt).unpack_from
        previous = parser.parse(report)

        def parse_and_map(parser=parser, report=report, previous=previous) -> None:
            state = parser.parse(report)
            mapping.apply(state)
            mapping.commands(previous, state)

        base = per_call_us(lambda unpack=unpack, report=report: unpack(report), calls)
        parse = per_call_us(lambda parser=parser, report=report: parser.parse(report), calls)
        full = per_call_us(parse_and_map, calls)
        print(f"{name:<26} {base:>9.2f} {parse:>8.2f} {full:>10.2f} {full / base:>6.1f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
