"""What the gamepad driver reads from: a *pad source* yields normalised states, whatever the transport.

hidapi reports and libusb interrupt transfers are both packets that a :class:`~.reports.ReportParser`
turns into states, so they share :class:`PacketSource`; evdev delivers events instead and has its own source
(:mod:`.linux.evdev`). A source raises :class:`~onmodel.errors.DeviceError` when the pad goes away; the host
then reopens the driver, which finds the pad again.
"""

from __future__ import annotations

import logging
from typing import Protocol

from onmodel.drivers.common import Deadline
from onmodel.drivers.gamepad.reports import GamepadState, ReportParser
from onmodel.errors import ProtocolError

log = logging.getLogger(__name__)

#: Longest single wait on the device when the caller will wait for ever, so a close from another thread is noticed.
WAIT_CHUNK_MS = 100
#: Report sizes: 64 bytes covers every pad here but the Bluetooth DualShock 4 / DualSense (78 bytes).
MAX_REPORT = 128


class PadSource(Protocol):
    """An open pad. ``description`` names it for logs, e.g. ``"DualShock 4 (054c:09cc) via hidapi"``."""

    description: str

    def read_state(self, timeout: float | None) -> GamepadState | None:
        """The next state within ``timeout`` seconds (None: wait for one), else None. DeviceError when unplugged."""
        ...

    def close(self) -> None: ...


class PacketSource:
    """A pad whose transport hands over whole packets: reads them, parses them, drops the malformed ones.

    Subclasses implement :meth:`_read_packet` (and :meth:`_close`); :meth:`_on_packet` lets a protocol answer
    a packet (the GIP guide-button acknowledgement).
    """

    def __init__(self, parser: ReportParser, description: str) -> None:
        self.parser = parser
        self.description = description
        self.packets = 0
        self.malformed = 0
        self.ignored = 0  # packets that carry no controller state (battery, audio, heartbeats)

    def _read_packet(self, timeout_ms: int) -> bytes | None:
        """One packet within ``timeout_ms`` (0: only if one is waiting), else None. DeviceError when unplugged."""
        raise NotImplementedError

    def _on_packet(self, packet: bytes) -> None:
        """Called with every packet before it is parsed; the default does nothing."""
        return None

    def _close(self) -> None:
        """Release the transport; the default has none to release."""
        return None

    def read_state(self, timeout: float | None) -> GamepadState | None:
        deadline = Deadline(timeout)
        while True:
            packet = self._read_packet(round(deadline.cap(WAIT_CHUNK_MS / 1000) * 1000))
            if packet:
                state = self._parse(packet)
                if state is not None:
                    return state
            if deadline.passed():
                return None

    def _parse(self, packet: bytes) -> GamepadState | None:
        self.packets += 1
        self._on_packet(packet)
        try:
            state = self.parser.parse(packet)
        except ProtocolError as err:
            self.malformed += 1
            # The first one says what is wrong; after that a running count, so a broken pad cannot flood the log.
            if self.malformed == 1 or self.malformed % 1000 == 0:
                log.warning("%s: dropped malformed report (%d so far): %s", self.description, self.malformed, err)
            return None
        if state is None:
            self.ignored += 1
        return state

    def close(self) -> None:
        self._close()
