"""Every command the shipped default mappings can send is one the daemon's control channel accepts.

The gamepad and MIDI defaults are read through their own mapping loaders and each command goes to the control handler
of a daemon on its default configuration as the driver host would send it, so a mapping that names a command the
daemon does not know (as ``preset:next`` once was) fails here rather than on a user's desk.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from onmodel.daemon.config import DaemonConfig
from onmodel.daemon.service import DaemonService
from onmodel.drivers.gamepad.mapping import load_mapping as load_gamepad_mapping
from onmodel.drivers.host import control_request
from onmodel.drivers.midi.mapping import DEFAULT_MAPPING_PATH
from onmodel.drivers.midi.mapping import load_mapping as load_midi_mapping


def default_commands() -> dict[str, set[str]]:
    """The commands each shipped default mapping can send, by mapping."""
    gamepad = load_gamepad_mapping(None)
    midi = load_midi_mapping(DEFAULT_MAPPING_PATH)
    return {"gamepad": {b.command for b in gamepad.buttons if b.command is not None},
            "midi": {b.command for b in midi.buttons}}


@pytest.fixture
def service(bundle: Path) -> Iterator[DaemonService]:
    s = DaemonService(DaemonConfig(model=str(bundle), osc=[]))  # never opened: the handler needs no sockets
    yield s
    s.close()


def test_the_defaults_send_commands_at_all() -> None:
    commands = default_commands()
    assert {"mode:toggle", "smoothing:toggle", "preset:next", "preset:prev"} <= commands["gamepad"]
    assert {"mode:toggle", "mode:project", "mode:off"} <= commands["midi"]


@pytest.mark.parametrize("mapping", ["gamepad", "midi"])
def test_every_default_command_is_accepted(service: DaemonService, mapping: str) -> None:
    commands = sorted(default_commands()[mapping])
    for _ in range(2):  # toggles and cycles from whatever state the one before left
        for command in commands:
            reply = service.control.handle(control_request(command))
            assert reply is not None and reply.get("ok") is True, (mapping, command, reply)
            assert "mode" in reply, (command, reply)  # a device command replies with the new state
