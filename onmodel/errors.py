"""One error hierarchy for onmodel. Each kind also inherits the built-in it refines, so callers may catch either."""

from __future__ import annotations

from pathlib import Path


class OnmodelError(Exception):
    """Base of every error onmodel raises on purpose; the CLI prints these as one line, without a traceback."""


class InputFormatError(OnmodelError, ValueError):
    """A file the user gave us is malformed. The message names the place: file, line, field."""

    def __init__(self, reason: str, *, path: str | Path | None = None, line: int | None = None,
                 field: str | None = None) -> None:
        self.reason, self.path, self.line, self.field = reason, path, line, field
        where = ":".join(str(p) for p in (path, line) if p is not None)
        if field is not None:
            where = f"{where} [{field}]" if where else f"[{field}]"
        super().__init__(f"{where}: {reason}" if where else reason)


class ConfigError(OnmodelError, ValueError):
    """A configuration file or flag is invalid."""


class BundleError(OnmodelError, ValueError):
    """A model or rig bundle is missing, corrupt or does not match what the caller needs."""


class ProtocolError(OnmodelError, ValueError):
    """A wire message cannot be decoded (wrong size, unknown version, bad values); ``reason`` is a tag for stats."""

    def __init__(self, message: str, *, reason: str = "malformed") -> None:
        self.reason = reason
        super().__init__(message)


class DeviceError(OnmodelError, OSError):
    """An input device is missing, unplugged, or failed to read."""


class SecurityError(OnmodelError, PermissionError):
    """A request would expose a socket without the protection it needs (e.g. a plaintext non-loopback bind)."""


class RequestError(OnmodelError, ValueError):
    """A request a service refuses (or a client was refused): ``code`` is a protocol error code (docs/protocol.md,
    "Requests and replies"), ``field`` the request field at fault, if one is."""

    def __init__(self, code: str, message: str, field: str | None = None) -> None:
        self.code, self.message, self.field = code, message, field
        super().__init__(message)


class RequestTimeout(OnmodelError, TimeoutError):
    """No reply to a request in time; every onmodel client raises this one (catch it as a TimeoutError too)."""
