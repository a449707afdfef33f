"""What several drivers share: the rules of a mapping file's names and commands, a read's deadline, and what to
install when a device library is missing.

A mapping (gamepad or MIDI) names face channels by their ARKit names and sends device commands that the daemon's
control channel dispatches (``mode:toggle``, ``preset:next``, ...). Each mapping reports a bad name in its own error
form (file, table, key); the checks here say only what is wrong with the name.
"""

from __future__ import annotations

import difflib
import re
import time

from onmodel.schema import ARKIT_NAMES, INDEX

#: The pip package behind each optional module a built-in driver imports (all in the ``drivers`` extra).
PACKAGES = {"hid": "hidapi", "usb": "pyusb", "usb.core": "pyusb", "evdev": "evdev", "mido": "mido",
            "rtmidi": "python-rtmidi", "cv2": "opencv-contrib-python-headless", "ai_edge_litert": "ai-edge-litert"}
INSTALL = "pip install 'onmodel[drivers]'"


def missing_message(packages: list[str]) -> str:
    """One line naming the missing pip packages and the command that installs them."""
    return f"{', '.join(packages)} {'is' if len(packages) == 1 else 'are'} not installed: {INSTALL}"


#: A device command: a word, then ``:``-separated arguments (``mode:toggle``, ``preset:next``, ``preset:my-look``).
COMMAND = re.compile(r"^[A-Za-z_][\w-]*(:[\w.+-]+)*$")


def channel_problem(name: object) -> str | None:
    """Why ``name`` is not an ARKit channel name, suggesting the closest ones; None when it is one."""
    if isinstance(name, str) and name in INDEX:
        return None
    close = difflib.get_close_matches(str(name), ARKIT_NAMES, n=3, cutoff=0.5)
    hint = f" (did you mean {', '.join(close)}?)" if close else " (expected an ARKit name such as 'jawOpen')"
    return f"unknown ARKit channel {name!r}{hint}"


def command_problem(command: object) -> str | None:
    """Why ``command`` is not a device command; None when it is one."""
    if isinstance(command, str) and COMMAND.match(command):
        return None
    return f'expected a command such as "mode:toggle", got {command!r}'


class Deadline:
    """The end of a blocking read's ``timeout`` (None: no end), on the monotonic clock."""

    def __init__(self, timeout: float | None) -> None:
        self.at = None if timeout is None else time.monotonic() + timeout

    def left(self) -> float | None:
        """Seconds until the deadline (0 once it passed), None when there is none."""
        return None if self.at is None else max(0.0, self.at - time.monotonic())

    def cap(self, wait: float) -> float:
        """``wait``, shortened so that it ends by the deadline."""
        left = self.left()
        return wait if left is None else min(wait, left)

    def before(self, when: float) -> bool:
        """True when the deadline comes before the monotonic time ``when``."""
        return self.at is not None and self.at < when

    def passed(self) -> bool:
        return self.at is not None and time.monotonic() >= self.at
