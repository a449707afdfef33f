"""MIDI and slider boards: faders and knobs drive face channels, buttons send commands to the daemon.

``onmodel drive midi [--mapping FILE] [--port NAME] [--api auto|alsa|jack]`` publishes; ``--learn`` maps a board
interactively (move a fader, type the channel name; the mapping file is rewritten after each answer);
``--list-ports`` shows the MIDI inputs. The mapping (TOML, :mod:`onmodel.drivers.midi.mapping`) defaults to
``$XDG_CONFIG_HOME/onmodel/midi.toml`` when it exists, else the shipped nanoKONTROL2 layout.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import mido

from onmodel.drivers.base import Driver, DriverFrame
from onmodel.drivers.common import Deadline
from onmodel.drivers.midi.mapping import DEFAULT_MAPPING_PATH, MidiMapping, load_mapping
from onmodel.drivers.midi.port import MidiInput, choose_api, input_names
from onmodel.drivers.midi.takeover import Takeover
from onmodel.errors import ConfigError, DeviceError
from onmodel.paths import config_dir

#: How often a silent port is checked for having gone away (unplugged board), in seconds.
ALIVE_CHECK_S = 0.5


def user_mapping_path() -> Path:
    """``$XDG_CONFIG_HOME/onmodel/midi.toml`` (``~/.config`` when unset): where ``--learn`` writes by default."""
    return config_dir() / "midi.toml"


def default_mapping_path() -> Path:
    """The user's mapping when there is one, else the shipped default."""
    user = user_mapping_path()
    return user if user.exists() else DEFAULT_MAPPING_PATH


class MidiDriver(Driver):
    """Reads one MIDI input port; each burst of messages becomes one frame of the faders that moved."""

    name = "midi"
    description = "MIDI faders, knobs and buttons (7/14-bit CC, pitch bend) with soft takeover and a learn mode"
    rate_hz = None
    intent = "set"  # a fader stays where a person put it

    def __init__(self, mapping: MidiMapping, *, port: str | None = None, api: str = "auto",
                 client_name: str = "onmodel") -> None:
        if not mapping.faders and not mapping.buttons:
            raise ConfigError("the MIDI mapping maps no controls (run `onmodel drive midi --learn`)")
        self.mapping = mapping
        self.channels = mapping.channels
        self.port = mapping.port if port is None else port
        self.api = choose_api(api)
        self.client_name = client_name
        self.takeover = Takeover(mapping)
        self._input: MidiInput | None = None

    @classmethod
    def add_arguments(cls, parser: argparse.ArgumentParser) -> None:
        g = parser.add_argument_group("midi")
        g.add_argument("--mapping", type=Path, default=None, metavar="FILE",
                       help=f"TOML mapping of controls to channels (default: {user_mapping_path()} if it exists, "
                            f"else the shipped {DEFAULT_MAPPING_PATH.name})")
        g.add_argument("--port", default=None, metavar="NAME",
                       help="substring of the MIDI input port's name (default: the mapping's, else the first port)")
        g.add_argument("--api", choices=("auto", "alsa", "jack"), default="auto",
                       help="MIDI system: ALSA when /dev/snd/seq exists, else JACK (default: auto)")
        g.add_argument("--learn", action="store_true",
                       help="map controls interactively: move one, type its channel name(s) or a command; written to "
                            f"--mapping (default: {user_mapping_path()})")
        g.add_argument("--list-ports", action="store_true", help="list the MIDI input ports and exit")

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> MidiDriver:
        try:
            return cls(load_mapping(args.mapping or default_mapping_path()), port=args.port, api=args.api)
        except ValueError as err:
            if isinstance(err, ConfigError):
                raise
            raise ConfigError(f"midi: {err}") from err

    @classmethod
    def run_tool(cls, args: argparse.Namespace) -> int | None:
        if args.list_ports:
            names = input_names(choose_api(args.api))
            print("\n".join(names) if names else "no MIDI input ports")
            return 0
        if args.learn:
            from onmodel.drivers.midi.learn import learn_interactively

            target = args.mapping or user_mapping_path()
            start = load_mapping(target) if target.exists() else MidiMapping(port=args.port or "")
            port = args.port if args.port is not None else start.port
            inp = MidiInput(choose_api(args.api), port, client_name="onmodel-learn")
            try:
                learn_interactively(inp, start, target, stdin=sys.stdin, stdout=sys.stdout)
            finally:
                inp.close()
            return 0
        return None

    # -- hooks ---------------------------------------------------------------------------------------------------

    def _open(self) -> None:
        self._input = MidiInput(self.api, self.port, client_name=self.client_name)
        self._next_check = time.monotonic() + ALIVE_CHECK_S
        self.takeover.release()  # faders may have moved while the board was away: take over afresh

    def _close(self) -> None:
        if self._input is not None:
            self._input.close()
            self._input = None

    def _read(self, timeout: float | None) -> DriverFrame | None:
        inp = self._input
        assert inp is not None
        deadline = Deadline(timeout)
        while True:
            now = time.monotonic()
            if now >= self._next_check:
                if not inp.alive():
                    raise DeviceError(f"MIDI port {inp.name!r} went away")
                self._next_check = now + ALIVE_CHECK_S
            got = inp.get(max(0.0, deadline.cap(self._next_check - now)))
            if got is not None:
                frame = self._frame(*got)
                if frame is not None:
                    return frame
            if deadline.passed():
                return None

    def _frame(self, t_ns: int, msg: mido.Message) -> DriverFrame | None:
        """The frame of ``msg`` and of any messages already queued behind it (one burst, one frame)."""
        assert self._input is not None
        values: dict[str, float] = {}
        commands: list[str] = []
        got: tuple[int, mido.Message] | None = (t_ns, msg)
        while got is not None:
            update = self.takeover.feed(got[1])
            values.update(update.values)
            commands += update.commands
            t_ns = got[0]
            got = self._input.get(0)
        if not values and not commands:
            return None
        return DriverFrame(values=values, t_capture_ns=t_ns, commands=tuple(commands))
