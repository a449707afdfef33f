"""Every path onmodel uses: the bundled data, and the user's XDG directories (config, data, run-time sockets).

Nothing else reads ``XDG_*`` or ``~``: a new kind of user file gets its function here.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path

from onmodel.errors import SecurityError

PACKAGE_DIR = Path(__file__).resolve().parent
#: The bundled real corpus (Live Link Face range-of-motion takes; MIT, see its LICENSE and SOURCE.md).
CORPUS_DIR = PACKAGE_DIR / "data" / "corpus" / "livelinkface-rom"


def bundled_takes() -> list[Path]:
    """The bundled corpus takes, sorted by name."""
    return sorted(CORPUS_DIR.glob("*.csv"))


def _xdg(variable: str, fallback: str) -> Path:
    """``$variable/onmodel`` (``~/fallback/onmodel`` when unset or empty, as the XDG spec says)."""
    return Path(os.environ.get(variable) or Path.home() / fallback) / "onmodel"


def config_dir() -> Path:
    """``$XDG_CONFIG_HOME/onmodel`` (``~/.config/onmodel``): user settings such as a MIDI layout. Not created."""
    return _xdg("XDG_CONFIG_HOME", ".config")


def data_dir() -> Path:
    """``$XDG_DATA_HOME/onmodel`` (``~/.local/share/onmodel``): what the user made, e.g. bookmarks. Not created."""
    return _xdg("XDG_DATA_HOME", ".local/share")


def keys_dir() -> Path:
    """``keys/`` in :func:`config_dir`: this host's CURVE certificates, ``NAME.key`` and ``NAME.key_secret``
    (:mod:`onmodel.keys`). Not created."""
    return config_dir() / "keys"


def trusted_keys_dir() -> Path:
    """``keys/trusted/`` in :func:`config_dir`: public certificates of the peers this host lets in (a daemon's
    allowed clients) or connects to (a daemon's public key). Not created."""
    return keys_dir() / "trusted"


def bookmarks_db() -> Path:
    """The user's bookmark database: ``bookmarks.sqlite`` in :func:`data_dir`."""
    return data_dir() / "bookmarks.sqlite"


def runtime_dir() -> Path:
    """``$XDG_RUNTIME_DIR/onmodel`` (created, mode 0700), falling back to ``/tmp/onmodel-$UID``.

    The sockets in it are authenticated by its permissions alone, so, as OpenSSH and tmux do for theirs, a directory
    that is not ours, is a symlink, or is group- or world-writable is refused (SecurityError): someone else made it
    and could read, replace or intercept every socket put there.
    """
    base = os.environ.get("XDG_RUNTIME_DIR")
    path = Path(base) / "onmodel" if base else Path(f"/tmp/onmodel-{os.getuid()}")
    path.mkdir(mode=0o700, parents=True, exist_ok=True)
    check_private_dir(path)
    return path


def check_private_dir(path: Path) -> None:
    """SecurityError unless ``path`` is a real directory owned by this user and writable by nobody else."""
    st = path.lstat()
    if not stat.S_ISDIR(st.st_mode):
        raise SecurityError(f"{path}: runtime directory is not a directory (a symlink?): refusing to put sockets "
                            "there; remove it and run again")
    if st.st_uid != os.getuid():
        raise SecurityError(f"{path}: runtime directory belongs to uid {st.st_uid}, not to you ({os.getuid()}): "
                            "refusing to put sockets there; remove it or set XDG_RUNTIME_DIR")
    if st.st_mode & 0o022:
        raise SecurityError(f"{path}: runtime directory is writable by group or others (mode "
                            f"{stat.S_IMODE(st.st_mode):o}): refusing to put sockets there; chmod 700 it")


def local_endpoint(name: str) -> str:
    """The ipc endpoint of the local socket ``name`` (``input``, ``output``, ``control``, ``refine``)."""
    return f"ipc://{runtime_dir() / name}"


def default_input_endpoint() -> str:
    """Where drivers publish raw frames by default: the daemon's local input socket (it binds, drivers connect)."""
    return local_endpoint("input")


def default_output_endpoint() -> str:
    """The daemon's local output socket, where it publishes corrected frames (viewers and clients subscribe)."""
    return local_endpoint("output")


def default_control_endpoint() -> str:
    """The daemon's local control socket (JSON requests), where drivers forward device commands by default."""
    return local_endpoint("control")


#: The daemon's loopback TCP ports, bound beside its ipc paths only with ``--tcp`` / ``endpoints.tcp``.
DEFAULT_INPUT_PORT = 5560
DEFAULT_OUTPUT_PORT = 5561
DEFAULT_CONTROL_PORT = 5562
#: What a client that finds nothing on TCP is told.
TCP_ONLY_WITH_FLAG = (f"the daemon serves TCP only when started with --tcp (tcp://127.0.0.1:{DEFAULT_INPUT_PORT}, "
                      f"{DEFAULT_OUTPUT_PORT} and {DEFAULT_CONTROL_PORT} for input, output and control); "
                      "otherwise ipc paths only")
