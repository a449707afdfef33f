"""MIDI learn mode: move a control, name what it drives, and the mapping file is rewritten at once.

The control is recognised from the messages it sends while it moves: pitch bend → a pitch-bend fader, a note → a
button, CC n together with CC n+32 → a 14-bit fader, CC n alone → a 7-bit fader or a CC button. The answer decides
between fader and button: ARKit channel names (comma-separated) make a fader, anything with a colon (``mode:toggle``)
a button command.
"""

from __future__ import annotations

import logging
import select
import time
from collections import Counter
from pathlib import Path
from typing import TextIO

from onmodel.drivers.midi.mapping import Button, Fader, MidiMapping, check_channel_name, check_command, save_mapping
from onmodel.drivers.midi.port import MidiInput
from onmodel.errors import ConfigError

log = logging.getLogger(__name__)

#: A movement is over once the control has been quiet this long.
SETTLE_S = 0.4
#: ...or after this long, for a knob someone keeps turning.
MAX_GESTURE_S = 3.0

_Seen = tuple[str, int | None, int]  # (kind, number, MIDI channel 0..15)


def detect_control(inp: MidiInput, settle_s: float = SETTLE_S) -> tuple[str, int | None, int, int] | None:
    """Wait for one moved control: ``(kind, number, midi_channel, bits)`` with kind cc, pitchbend or note.

    Returns None when the port delivered nothing usable within a poll (so the caller can check for interruption).
    """
    got = inp.get(0.2)
    counts: Counter[_Seen] = Counter()
    start = time.monotonic()
    while got is not None:
        msg = got[1]
        if msg.type == "control_change":
            counts[("cc", msg.control, msg.channel)] += 1
        elif msg.type == "pitchwheel":
            counts[("pitchbend", None, msg.channel)] += 1
        elif msg.type == "note_on" and msg.velocity > 0:
            counts[("note", msg.note, msg.channel)] += 1
        if time.monotonic() - start > MAX_GESTURE_S:
            break
        got = inp.get(settle_s) if counts else inp.get(0.2)
    if not counts:
        return None
    kind, number, channel = counts.most_common(1)[0][0]
    if kind == "cc":
        assert number is not None
        msb = number - 32 if 32 <= number < 64 and ("cc", number - 32, channel) in counts else number
        if msb < 32 and ("cc", msb + 32, channel) in counts:
            return ("cc", msb, channel, 14)
    return (kind, number, channel, 7)


def control_from_answer(found: tuple[str, int | None, int, int], answer: str) -> Fader | Button:
    """The mapping entry for a detected control and the user's answer; ConfigError when the answer does not fit."""
    kind, number, channel, bits = found
    if ":" in answer:
        if kind == "pitchbend":
            raise ConfigError("pitch bend is a fader: name channels, not a command")
        check_command(answer, "answer")
        return (Button(command=answer, cc=number, midi_channel=channel) if kind == "cc"
                else Button(command=answer, note=number, midi_channel=channel))
    names = [n.strip() for n in answer.replace(" ", ",").split(",") if n.strip()]
    for name in names:
        check_channel_name(name, "answer")
    if kind == "note":
        raise ConfigError("a note is a button: give a command such as mode:toggle")
    return Fader(channels=tuple(names), cc=number if kind == "cc" else None, midi_channel=channel, bits=bits)


def _describe(found: tuple[str, int | None, int, int]) -> str:
    kind, number, channel, bits = found
    what = {"cc": f"CC {number}" + (f"/{number + 32} (14-bit)" if bits == 14 and number is not None else ""),
            "pitchbend": "pitch bend", "note": f"note {number}"}[kind]
    return f"{what} on MIDI channel {channel + 1}"


def _ended(stdin: TextIO) -> bool:
    """True at end of input (Ctrl-D) while waiting for a control; lines typed meanwhile are ignored."""
    try:
        ready, _, _ = select.select([stdin], [], [], 0)
    except (ValueError, OSError, TypeError):  # not a selectable stream: end of input shows at the next answer
        return False
    return bool(ready) and not stdin.readline()


def learn_interactively(inp: MidiInput, mapping: MidiMapping, path: Path, *, stdin: TextIO,
                        stdout: TextIO) -> MidiMapping:
    """Ask for one control after another until end of input (Ctrl-D); saves ``path`` after every answer.

    ``stdin`` should be selectable (a terminal or a pipe) so that Ctrl-D is noticed while waiting for a control.
    """
    def say(text: str) -> None:
        stdout.write(text + "\n")
        stdout.flush()

    say(f"Learning MIDI controls from {inp.name!r} into {path}.")
    while True:
        say("Move a fader or knob, or press a button (Ctrl-D to finish)...")
        found = None
        while found is None:
            if _ended(stdin):
                say(f"done: {len(mapping.faders)} faders, {len(mapping.buttons)} buttons in {path}")
                return mapping
            found = detect_control(inp)
        while True:
            stdout.write(f"{_describe(found)}: ARKit channel(s), comma-separated, or a command like mode:toggle "
                         "(empty: skip)> ")
            stdout.flush()
            line = stdin.readline()
            if not line:
                say("")
                say(f"done: {len(mapping.faders)} faders, {len(mapping.buttons)} buttons in {path}")
                return mapping
            answer = line.strip()
            if not answer:
                break
            try:
                control = control_from_answer(found, answer)
            except ConfigError as err:
                say(f"  {err}")
                continue
            mapping = mapping.with_control(control)
            save_mapping(path, mapping)
            target = control.command if isinstance(control, Button) else ", ".join(control.channels)
            say(f"  saved: {_describe(found)} -> {target}")
            break
        while inp.get(0) is not None:  # what the control sent while we waited for the answer
            pass
