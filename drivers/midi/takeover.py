"""MIDI messages to face channel values: 7- and 14-bit control change, pitch bend, buttons, soft takeover.

Pure logic, no ports: :class:`Takeover` takes mido messages one at a time and returns what they changed.

* 7-bit CC: value / 127. 14-bit CC: MSB on CC n, LSB on CC n+32, ``(MSB << 7 | LSB) / 16383``; as the MIDI spec asks,
  a new MSB resets the LSB to 0, so a board that sends only the MSB still works (at 7-bit resolution).
* Pitch bend (motorised faders): ``(pitch + 8192) / 16383``.
* Soft takeover: a fader that has not been "picked up" is ignored until its value crosses the face's current value
  for its channel (or comes within the tolerance), so grabbing a fader that sits elsewhere does not jump the face.
  When one fader moves a channel, every other fader on that channel must pick it up again.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import mido

from onmodel.drivers.midi.mapping import Button, Fader, MidiMapping

log = logging.getLogger(__name__)

_Key = tuple[str, int | None, int]  # (kind, number, MIDI channel 0..15)


@dataclass
class _FaderState:
    fader: Fader
    msb: int = 0
    picked_up: bool = False
    last: float | None = None  # the last value the hardware reported, taken over or not


@dataclass
class Update:
    """What one message changed: channel values (taken-over faders only) and commands (button presses)."""

    values: dict[str, float] = field(default_factory=dict)
    commands: list[str] = field(default_factory=list)

    def __bool__(self) -> bool:
        return bool(self.values or self.commands)


class Takeover:
    """Turns mido messages into channel values following ``mapping``; ``face`` holds each channel's current value."""

    def __init__(self, mapping: MidiMapping) -> None:
        self.mapping = mapping
        self.face: dict[str, float] = {c: 0.0 for c in mapping.channels}  # the neutral face until a fader moves
        self._faders = [_FaderState(f, picked_up=not mapping.soft_takeover) for f in mapping.faders]

    def release(self) -> None:
        """Forget where the hardware is (a reconnected board): every fader must take over again."""
        for state in self._faders:
            state.picked_up = not self.mapping.soft_takeover
            state.last = None

    def feed(self, msg: mido.Message) -> Update:
        """The update ``msg`` causes (empty for messages the mapping does not use)."""
        update = Update()
        if msg.type == "control_change":
            self._control_change(msg.channel, msg.control, msg.value, update)
        elif msg.type == "pitchwheel":
            for state in self._matching("pitchbend", None, msg.channel):
                self._move(state, (msg.pitch + 8192) / 16383, update)
        elif msg.type == "note_on" and msg.velocity > 0:
            self._press("note", msg.note, msg.channel, update)
        return update

    def _control_change(self, channel: int, control: int, value: int, update: Update) -> None:
        for state in self._matching("cc", control, channel):
            if state.fader.bits == 14:
                state.msb = value  # a new MSB resets the LSB (MIDI 1.0 spec)
                self._move(state, (value << 7) / 16383, update)
            else:
                self._move(state, value / 127, update)
        if control >= 32:
            for state in self._matching("cc", control - 32, channel):
                if state.fader.bits == 14:
                    self._move(state, (state.msb << 7 | value) / 16383, update)
        if value >= 64:
            self._press("cc", control, channel, update)

    def _matching(self, kind: str, number: int | None, channel: int) -> list[_FaderState]:
        return [s for s in self._faders if _listens(s.fader, kind, number, channel)]

    def _press(self, kind: str, number: int, channel: int, update: Update) -> None:
        for button in self.mapping.buttons:
            if _listens(button, kind, number, channel):
                update.commands.append(button.command)

    def _move(self, state: _FaderState, raw: float, update: Update) -> None:
        value = 1.0 - raw if state.fader.invert else raw
        previous, state.last = state.last, value
        if not state.picked_up:
            target = self.face[state.fader.channels[0]]
            crossed = previous is not None and (previous - target) * (value - target) < 0
            if not (crossed or abs(value - target) <= self.mapping.takeover_tolerance):
                log.debug("%s at %.3f waits for %.3f (soft takeover)", state.fader.describe(), value, target)
                return
            state.picked_up = True
            log.debug("%s picked up %s at %.3f", state.fader.describe(), ", ".join(state.fader.channels), value)
        for name in state.fader.channels:
            self.face[name] = value
            update.values[name] = value
        if self.mapping.soft_takeover:
            tol = self.mapping.takeover_tolerance
            for other in self._faders:
                shares = other is not state and set(other.fader.channels) & set(state.fader.channels)
                if shares and not (other.last is not None and abs(other.last - value) <= tol):
                    other.picked_up = False


def _listens(control: Fader | Button, kind: str, number: int | None, channel: int) -> bool:
    if control.midi_channel is not None and control.midi_channel != channel:
        return False
    if isinstance(control, Button):
        return (control.cc if kind == "cc" else control.note if kind == "note" else -1) == number
    if kind == "pitchbend":
        return control.cc is None
    return kind == "cc" and control.cc == number
