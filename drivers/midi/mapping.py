"""The MIDI mapping: which fader, knob or button drives which face channel or command, read from and written to TOML.

A mapping file::

    port = "nanoKONTROL2"          # substring of the MIDI input port's name; "" = the first port found
    soft_takeover = true           # a fader is ignored until it crosses the face's current value
    takeover_tolerance = 0.02      # "crossing" includes coming this close (weight units)

    [[fader]]                      # a control-change fader or knob
    cc = 0                         # 0..127
    channels = ["jawOpen"]         # ARKit names it drives (all get the same value)
    midi_channel = 1               # optional: 1..16; omitted = any
    bits = 14                      # optional: 7 (default) or 14 = MSB on CC n, LSB on CC n+32 (n < 32)
    invert = false                 # optional

    [[fader]]                      # a motorised fader reporting by pitch bend (Mackie-style)
    pitchbend = true
    midi_channel = 1
    channels = ["browInnerUp"]

    [[button]]                     # a CC or note button: pressing it sends a command to the daemon
    cc = 46                        # or: note = 36
    command = "mode:toggle"

MIDI channels are 1..16 in the file (as printed on devices) and 0..15 in code (as mido has them).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from onmodel.drivers.common import channel_problem, command_problem
from onmodel.errors import ConfigError
from onmodel.files import read_toml
from onmodel.schema import ARKIT_NAMES

#: The mapping shipped with onmodel: a Korg nanoKONTROL2 in its factory CC mode (8 faders, 8 knobs, transport).
DEFAULT_MAPPING_PATH = Path(__file__).with_name("default.toml")


@dataclass(frozen=True)
class Fader:
    """A continuous control. ``cc`` None means pitch bend. ``midi_channel`` 0..15 or None (any)."""

    channels: tuple[str, ...]
    cc: int | None = None
    midi_channel: int | None = None
    bits: int = 7
    invert: bool = False

    @property
    def pitchbend(self) -> bool:
        return self.cc is None

    def describe(self) -> str:
        where = f" on MIDI channel {self.midi_channel + 1}" if self.midi_channel is not None else ""
        if self.cc is None:
            return "pitch bend" + where
        return f"CC {self.cc}" + (f"/{self.cc + 32} (14-bit)" if self.bits == 14 else "") + where


@dataclass(frozen=True)
class Button:
    """A momentary control that sends ``command`` when pressed: a CC (value ≥ 64) or a note-on."""

    command: str
    cc: int | None = None
    note: int | None = None
    midi_channel: int | None = None

    def describe(self) -> str:
        where = f" on MIDI channel {self.midi_channel + 1}" if self.midi_channel is not None else ""
        return (f"CC {self.cc}" if self.cc is not None else f"note {self.note}") + where


@dataclass
class MidiMapping:
    """Faders and buttons of one board."""

    port: str = ""
    soft_takeover: bool = True
    takeover_tolerance: float = 0.02
    faders: list[Fader] = field(default_factory=list)
    buttons: list[Button] = field(default_factory=list)

    @property
    def channels(self) -> tuple[str, ...]:
        """The ARKit names the faders drive, in canonical order."""
        driven = {c for f in self.faders for c in f.channels}
        return tuple(n for n in ARKIT_NAMES if n in driven)

    def with_control(self, control: Fader | Button) -> MidiMapping:
        """A copy where ``control`` replaces whatever listened to the same MIDI message."""
        def free(other: Fader | Button) -> bool:
            return not any(_overlap(a, b) for a in _claims(other) for b in _claims(control))

        faders = [f for f in self.faders if free(f)] + ([control] if isinstance(control, Fader) else [])
        buttons = [b for b in self.buttons if free(b)] + ([control] if isinstance(control, Button) else [])
        return replace(self, faders=faders, buttons=buttons)


def _claims(control: Fader | Button) -> set[tuple[str, int | None, int | None]]:
    """The (message kind, number, MIDI channel) keys a control listens to; None channel = any."""
    ch = control.midi_channel
    if isinstance(control, Button):
        return {("cc", control.cc, ch)} if control.cc is not None else {("note", control.note, ch)}
    if control.cc is None:
        return {("pitchbend", None, ch)}
    keys: set[tuple[str, int | None, int | None]] = {("cc", control.cc, ch)}
    if control.bits == 14:
        keys.add(("cc", control.cc + 32, ch))
    return keys


def _overlap(a: tuple[str, int | None, int | None], b: tuple[str, int | None, int | None]) -> bool:
    return a[:2] == b[:2] and (a[2] is None or b[2] is None or a[2] == b[2])


# -- reading ---------------------------------------------------------------------------------------------------------

_TOP_KEYS = {"port", "soft_takeover", "takeover_tolerance", "fader", "button"}
_FADER_KEYS = {"cc", "pitchbend", "channels", "midi_channel", "bits", "invert"}
_BUTTON_KEYS = {"cc", "note", "command", "midi_channel"}


def load_mapping(path: str | Path) -> MidiMapping:
    """Read a mapping file; ConfigError naming the file and the entry on anything wrong."""
    return parse_mapping(read_toml(path, ConfigError, what="MIDI mapping"), str(path))


def parse_mapping(data: dict[str, Any], where: str = "<mapping>") -> MidiMapping:
    """Validate a decoded TOML mapping (see the module docstring)."""
    _no_unknown(data, _TOP_KEYS, where)
    port = _typed(data, "port", str, "", where)
    soft = _typed(data, "soft_takeover", bool, True, where)
    tol = float(_typed(data, "takeover_tolerance", (int, float), 0.02, where))
    if not 0 <= tol < 1:
        raise ConfigError(f"{where}: takeover_tolerance must be in [0, 1), got {tol}")
    mapping = MidiMapping(port=port, soft_takeover=soft, takeover_tolerance=tol)
    seen: list[tuple[tuple[str, int | None, int | None], str]] = []
    for kind in ("fader", "button"):
        entries = data.get(kind, [])
        if not isinstance(entries, list) or not all(isinstance(e, dict) for e in entries):
            raise ConfigError(f"{where}: '{kind}' must be an array of tables ([[{kind}]])")
        for i, entry in enumerate(entries, 1):
            at = f"{where}: {kind} #{i}"
            control = _parse_fader(entry, at) if kind == "fader" else _parse_button(entry, at)
            for key in _claims(control):
                for other, other_at in seen:
                    if _overlap(key, other):
                        raise ConfigError(f"{at} listens to the same MIDI message as {other_at.split(': ', 1)[1]}")
                seen.append((key, at))
            if isinstance(control, Fader):
                mapping.faders.append(control)
            else:
                mapping.buttons.append(control)
    return mapping


def _parse_fader(entry: dict[str, Any], at: str) -> Fader:
    _no_unknown(entry, _FADER_KEYS, at)
    pitchbend = _typed(entry, "pitchbend", bool, False, at)
    cc = _typed(entry, "cc", int, None, at)
    if pitchbend == (cc is not None):
        raise ConfigError(f"{at}: give exactly one of 'cc = N' or 'pitchbend = true'")
    if cc is not None:
        _check_range(cc, 0, 127, "cc", at)
    bits = _typed(entry, "bits", int, 7, at)
    if bits not in (7, 14):
        raise ConfigError(f"{at}: bits must be 7 or 14, got {bits}")
    if bits == 14 and (cc is None or cc >= 32):
        raise ConfigError(f"{at}: a 14-bit CC needs cc < 32 (MSB on CC n, LSB on CC n+32); pitch bend is 14-bit "
                          "already")
    channels = entry.get("channels")
    if isinstance(channels, str):
        channels = [channels]
    if not isinstance(channels, list) or not channels or not all(isinstance(c, str) for c in channels):
        raise ConfigError(f"{at}: 'channels' must be a non-empty list of ARKit names")
    for name in channels:
        check_channel_name(name, at)
    return Fader(channels=tuple(channels), cc=cc, midi_channel=_midi_channel(entry, at), bits=bits,
                 invert=_typed(entry, "invert", bool, False, at))


def _parse_button(entry: dict[str, Any], at: str) -> Button:
    _no_unknown(entry, _BUTTON_KEYS, at)
    cc, note = _typed(entry, "cc", int, None, at), _typed(entry, "note", int, None, at)
    if (cc is None) == (note is None):
        raise ConfigError(f"{at}: give exactly one of 'cc = N' or 'note = N'")
    _check_range(cc if cc is not None else note, 0, 127, "cc" if cc is not None else "note", at)
    command = _typed(entry, "command", str, None, at)
    if not command:
        raise ConfigError(f"{at}: 'command' is required (e.g. \"mode:toggle\")")
    check_command(command, at)
    return Button(command=command, cc=cc, note=note, midi_channel=_midi_channel(entry, at))


def check_channel_name(name: str, at: str) -> None:
    """ConfigError at ``at``, suggesting the closest ARKit names, unless ``name`` is one."""
    if problem := channel_problem(name):
        raise ConfigError(f"{at}: {problem}")


def check_command(command: str, at: str) -> None:
    """ConfigError at ``at`` unless ``command`` is a device command."""
    if problem := command_problem(command):
        raise ConfigError(f"{at}: {problem}")


def _midi_channel(entry: dict[str, Any], at: str) -> int | None:
    ch = _typed(entry, "midi_channel", int, None, at)
    if ch is None:
        return None
    _check_range(ch, 1, 16, "midi_channel", at)
    return ch - 1


def _typed(entry: dict[str, Any], key: str, kind: type | tuple[type, ...], default: Any, at: str) -> Any:
    value = entry.get(key, default)
    # bool is an int in Python, but `cc = true` is a mistake, not CC 1
    if value is not default and (not isinstance(value, kind) or (isinstance(value, bool) and kind is not bool)):
        raise ConfigError(f"{at}: '{key}' has the wrong type ({type(value).__name__}: {value!r})")
    return value


def _check_range(value: int, lo: int, hi: int, key: str, at: str) -> None:
    if not lo <= value <= hi:
        raise ConfigError(f"{at}: '{key}' must be in {lo}..{hi}, got {value}")


def _no_unknown(entry: dict[str, Any], allowed: set[str], at: str) -> None:
    unknown = sorted(set(entry) - allowed)
    if unknown:
        raise ConfigError(f"{at}: unknown key(s) {', '.join(unknown)} (allowed: {', '.join(sorted(allowed))})")


# -- writing ---------------------------------------------------------------------------------------------------------

def dump_mapping(mapping: MidiMapping) -> str:
    """The TOML text of ``mapping``; ``parse_mapping(tomllib.loads(dump_mapping(m)))`` gives ``m`` back."""
    lines = ["# onmodel MIDI mapping (see `onmodel drive midi --help`; written by `--learn`, edit freely)",
             f"port = {_toml(mapping.port)}",
             f"soft_takeover = {_toml(mapping.soft_takeover)}",
             f"takeover_tolerance = {_toml(mapping.takeover_tolerance)}"]
    for f in mapping.faders:
        lines += ["", "[[fader]]", f"cc = {f.cc}" if f.cc is not None else "pitchbend = true",
                  f"channels = {_toml(list(f.channels))}"]
        if f.midi_channel is not None:
            lines.append(f"midi_channel = {f.midi_channel + 1}")
        if f.bits != 7:
            lines.append(f"bits = {f.bits}")
        if f.invert:
            lines.append("invert = true")
    for b in mapping.buttons:
        lines += ["", "[[button]]", f"cc = {b.cc}" if b.cc is not None else f"note = {b.note}",
                  f"command = {_toml(b.command)}"]
        if b.midi_channel is not None:
            lines.append(f"midi_channel = {b.midi_channel + 1}")
    return "\n".join(lines) + "\n"


def save_mapping(path: str | Path, mapping: MidiMapping) -> None:
    """Write ``mapping`` to ``path`` atomically (a crash mid-write leaves the old file)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(dump_mapping(mapping), encoding="utf-8")
    tmp.replace(path)


def _toml(value: object) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, str):
        # TOML basic strings share JSON's escapes; JSON leaves DEL bare, which TOML forbids
        return json.dumps(value, ensure_ascii=False).replace("\x7f", "\\u007f")
    if isinstance(value, list):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    raise TypeError(f"cannot write {type(value).__name__} to a mapping file")
