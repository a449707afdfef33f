"""The driver plugin API: one base class that owns the shared work, and the frame a driver yields.

Modelled on mido's ports: :class:`Driver` does open/close (close safe twice), blocking and non-blocking reads,
iteration and ``with``; a driver overrides only the hooks ``_open``, ``_read`` and ``_close``. A driver knows nothing
about the bus: the host (:mod:`onmodel.drivers.host`) publishes its frames, rate-limits them and retries the device
when it is unplugged.

Errors by kind, as in mido: misuse (reading a closed driver, a value for a channel the driver does not declare) is
``ValueError``; a device problem is :class:`~onmodel.errors.DeviceError` (an ``OSError``). A ``DeviceError`` raised
from ``_open`` means "absent", from ``_read`` "unplugged": the host closes, logs and retries with backoff, so
hot-plug is never a driver's job. ``_read`` raises ``EOFError`` when the device has no more frames (a take played to
its end): iteration stops and the host exits cleanly.
"""

from __future__ import annotations

import abc
import argparse
import math
import time
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import ClassVar, Literal

from onmodel.errors import DeviceError
from onmodel.pose import Pose
from onmodel.schema import INDEX

__all__ = ["Driver", "DriverFrame", "DeviceError", "Intent"]

#: Who decides a driver's channel values: "set", a person directly (a fader, a gamepad axis: the manifold holds
#: them), or "estimated", a model (a webcam, a captured take: the manifold denoises them).
Intent = Literal["set", "estimated"]


@dataclass(frozen=True)
class DriverFrame:
    """What a driver yields: the channel values it moved, when it captured them, and any control requests.

    ``values`` maps ARKit names to weights in [0, 1]; it may hold only the channels the device moved (a MIDI fader)
    or all it drives (a webcam). ``t_capture_ns`` is ``time.time_ns()`` when the device produced the data.
    ``commands`` are control requests from the device (e.g. ``"mode:toggle"``, ``"preset:next"``) that the host
    forwards to the daemon's control channel; a frame may carry commands and no values. ``pose`` is the head and eye
    pose for a device that tracks one (a webcam, a take with angle columns); None leaves the pose the host last
    published unchanged (a driver without pose never sets it, and its frames carry none); ``Pose()``, the rest
    pose, lets go of the head (a face lost).
    """

    values: Mapping[str, float]
    t_capture_ns: int = field(default_factory=time.time_ns)
    commands: tuple[str, ...] = ()
    pose: Pose | None = None

    def __post_init__(self) -> None:
        # A read-only copy: the driver may reuse its dict for the next frame.
        object.__setattr__(self, "values", MappingProxyType(dict(self.values)))
        object.__setattr__(self, "commands", tuple(self.commands))


class Driver(abc.ABC):
    """A device that yields face channel values. Subclasses override only the hooks ``_open``, ``_read``, ``_close``.

    A subclass sets the class attributes ``name`` (its entry-point name) and ``description`` (one line for
    ``onmodel drive --list``), and ``channels`` / ``rate_hz`` as class or instance attributes. It need not call
    ``super().__init__()``: the base keeps its state in attributes with class defaults.
    """

    name: ClassVar[str] = ""
    description: ClassVar[str] = ""
    #: ARKit names this instance drives (may depend on its mapping or options); the host's RawFrame mask.
    channels: tuple[str, ...] = ()
    #: Natural frame rate in Hz, None when event-driven (MIDI, buttons).
    rate_hz: float | None = None
    #: Whether a person sets this driver's channels or a model estimates them (:data:`Intent`); the host sends it in
    #: every frame's set mask. None: the driver does not say, and the manifold guesses from how sparse the face is.
    intent: Intent | None = None

    _is_open: bool = False
    _ended: bool = False
    _checked: tuple[tuple[str, ...], frozenset[str]] = ((), frozenset())

    # -- configuration -------------------------------------------------------------------------------------------

    @classmethod  # noqa: B027 - an optional hook
    def add_arguments(cls, parser: argparse.ArgumentParser) -> None:
        """Add this driver's own flags to ``onmodel drive NAME``. The default adds none."""

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> Driver:
        """Build the driver from parsed flags (those of :meth:`add_arguments`). The default takes no options."""
        return cls()

    @classmethod
    def run_tool(cls, args: argparse.Namespace) -> int | None:
        """Run an interactive task that the driver's flags ask for instead of publishing (e.g. MIDI learn mode).

        Returns the exit status, or None (the default) to publish as usual.
        """
        return None

    # -- lifecycle -----------------------------------------------------------------------------------------------

    @property
    def closed(self) -> bool:
        return not self._is_open

    def open(self) -> None:
        """Open the device. DeviceError when it is absent. Opening an open driver does nothing."""
        if self._is_open:
            return
        self._validate_channels()
        self._ended = False
        try:
            self._open()
        except DeviceError:
            raise
        except OSError as err:
            raise DeviceError(f"{self.name or type(self).__name__}: cannot open device: {err}") from err
        self._is_open = True

    def close(self) -> None:
        """Release the device. Safe to call twice, and after a failed open."""
        if not self._is_open:
            return
        self._is_open = False
        self._close()

    def __enter__(self) -> Driver:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:
        # Best effort only; close() is the contract.
        if self._is_open:
            try:
                self.close()
            except Exception:  # nothing sensible to do with an error during finalisation
                pass

    # -- reading -------------------------------------------------------------------------------------------------

    def read(self, timeout: float | None = None) -> DriverFrame | None:
        """The next frame: blocks up to ``timeout`` seconds (None: until one comes), None when idle.

        EOFError when the device has no more frames; DeviceError when it was unplugged; ValueError when the
        driver is closed or yields a value for a channel it does not declare, or a non-finite value.
        """
        if not self._is_open:
            raise ValueError(f"read from a closed driver {self.name or type(self).__name__!r}")
        if self._ended:
            raise EOFError(f"{self.name or type(self).__name__}: no more frames")
        if timeout is not None and timeout < 0:
            timeout = 0.0
        try:
            got = self._read(timeout)
        except EOFError:
            self._ended = True
            raise
        except DeviceError:
            raise
        except OSError as err:
            raise DeviceError(f"{self.name or type(self).__name__}: read failed: {err}") from err
        if got is None:
            return None
        frame = got if isinstance(got, DriverFrame) else DriverFrame(values=got)
        self._check_values(frame.values)
        return frame

    def poll(self) -> DriverFrame | None:
        """The next frame if one is ready, else None (``read(timeout=0)``)."""
        return self.read(timeout=0)

    def __iter__(self) -> Iterator[DriverFrame]:
        """Frames until the device ends (EOFError from ``_read``); blocks between them."""
        while True:
            try:
                frame = self.read()
            except EOFError:
                return
            if frame is not None:
                yield frame

    # -- hooks ---------------------------------------------------------------------------------------------------

    def _open(self) -> None:  # noqa: B027 - optional hook
        """Acquire the device; raise DeviceError (or any OSError) when it is absent."""

    @abc.abstractmethod
    def _read(self, timeout: float | None) -> DriverFrame | Mapping[str, float] | None:
        """Wait up to ``timeout`` seconds (None: indefinitely, 0: not at all) for data from the device.

        Return a DriverFrame, or a plain mapping of channel values (stamped with the time of return), or None when
        nothing came. Raise DeviceError when the device went away, EOFError when it has no more frames.
        """

    def _close(self) -> None:  # noqa: B027 - optional hook
        """Release the device. Called once per successful open."""

    # -- validation ----------------------------------------------------------------------------------------------

    def _validate_channels(self) -> None:
        unknown = [c for c in self.channels if c not in INDEX]
        if unknown:
            raise ValueError(f"driver {self.name!r} declares unknown channels {unknown} (expected ARKit names)")
        if self.intent not in (None, "set", "estimated"):
            raise ValueError(f"driver {self.name!r} declares intent {self.intent!r} (expected 'set', 'estimated' or "
                             "None)")

    def _check_values(self, values: Mapping[str, float]) -> None:
        if self._checked[0] is not self.channels:  # channels may be reassigned (e.g. a mapping reload)
            self._checked = (self.channels, frozenset(self.channels))
        allowed = self._checked[1]
        for key, value in values.items():
            if key not in allowed:
                raise ValueError(f"driver {self.name!r} yielded {key!r}, which is not among its channels")
            if not math.isfinite(value):
                raise ValueError(f"driver {self.name!r} yielded a non-finite value {value!r} for {key!r}")
