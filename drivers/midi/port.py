"""One MIDI input port through python-rtmidi, handing mido messages to the reader through a thread-safe queue.

rtmidi calls back on its own thread; the callback only parses and queues (mido's pattern), the driver reads. The
API is ALSA when the sequencer exists (``/dev/snd/seq``), JACK otherwise (a machine without sound hardware runs
``jackd -d dummy``); both see virtual ports other programs open.
"""

from __future__ import annotations

import logging
import queue
import time
from pathlib import Path

import mido
import rtmidi

from onmodel.errors import DeviceError

log = logging.getLogger(__name__)

APIS = {"alsa": rtmidi.API_LINUX_ALSA, "jack": rtmidi.API_UNIX_JACK}


def choose_api(name: str) -> int:
    """The rtmidi API for ``auto``, ``alsa`` or ``jack``."""
    if name == "auto":
        return APIS["alsa"] if Path("/dev/snd/seq").exists() else APIS["jack"]
    try:
        return APIS[name]
    except KeyError:
        raise ValueError(f"unknown MIDI API {name!r} (choose auto, alsa or jack)") from None


def input_names(api: int, client_name: str = "onmodel") -> list[str]:
    """Names of the MIDI input ports (sources) visible through ``api``. DeviceError when the API is unusable."""
    try:
        probe = rtmidi.MidiIn(api, name=client_name)
    except rtmidi.RtMidiError as err:  # an OSError: no ALSA sequencer, ...
        raise DeviceError(f"MIDI API {rtmidi.get_api_name(api)} unavailable: {err}") from err
    try:
        return list(probe.get_ports())
    finally:
        probe.delete()


class MidiInput:
    """An open input port. ``get`` returns ``(t_ns, message)`` pairs; ``alive`` tells whether the port still exists."""

    def __init__(self, api: int, port: str = "", client_name: str = "onmodel") -> None:
        self.api = api
        self.malformed = 0
        self._queue: queue.Queue[tuple[int, mido.Message]] = queue.Queue()
        try:
            self._midi = rtmidi.MidiIn(api, name=client_name)
        except rtmidi.RtMidiError as err:
            raise DeviceError(f"MIDI API {rtmidi.get_api_name(api)} unavailable: {err}") from err
        try:
            names = list(self._midi.get_ports())
            matches = [i for i, n in enumerate(names) if port in n]
            if not matches:
                seen = ", ".join(repr(n) for n in names) or "none"
                want = f"matching {port!r}" if port else "at all"
                raise DeviceError(f"no MIDI input port {want} ({rtmidi.get_api_name(api)} API; ports: {seen})")
            self.name = names[matches[0]]
            if len(matches) > 1:
                log.info("%d MIDI ports match %r; using %r", len(matches), port, self.name)
            self._midi.set_callback(self._on_message)
            self._midi.open_port(matches[0], name="input")
        except rtmidi.RtMidiError as err:
            self.close()
            raise DeviceError(f"cannot open MIDI port: {err}") from err
        except DeviceError:
            self.close()
            raise
        log.info("MIDI input %r open (%s)", self.name, rtmidi.get_api_name(api))

    def _on_message(self, event: tuple[list[int], float], _data: object = None) -> None:
        t_ns = time.time_ns()
        try:
            msg = mido.Message.from_bytes(event[0])
        except (ValueError, TypeError):  # a malformed message is counted and dropped, never fatal
            self.malformed += 1
            log.debug("malformed MIDI bytes %s dropped", event[0])
            return
        self._queue.put((t_ns, msg))

    def get(self, timeout: float | None) -> tuple[int, mido.Message] | None:
        """The next message, waiting up to ``timeout`` seconds (0: only if one is queued); None when none came."""
        try:
            if timeout == 0:
                return self._queue.get_nowait()
            return self._queue.get(timeout=timeout)
        except queue.Empty:
            return None

    def alive(self) -> bool:
        """False once the port has gone (the board was unplugged, the program that made it quit)."""
        return self.name in self._midi.get_ports()

    def close(self) -> None:
        midi, self._midi = getattr(self, "_midi", None), None
        if midi is not None:
            midi.cancel_callback()
            midi.close_port()
            midi.delete()
