"""CURVE keys by name: this host's certificates and the peers it trusts, in the config directory.

A host makes its key pair once (``onmodel keys new NAME``: ``NAME.key`` to hand out, ``NAME.key_secret`` kept at mode
0600) and trusts its peers' public certificates (``onmodel keys trust FILE``: copied into ``keys/trusted/``). The
files are ZeroMQ's own (``zmq.auth.create_certificates`` writes them, ``zmq.auth.load_certificate`` reads them), so
certificates made with pyzmq or czmq elsewhere work as they are.

Who uses what: a daemon serving remote clients takes its own key (``--curve-key NAME``) and lets in every
certificate in the trusted directory; a driver, ``onmodel ctl`` or an engine's subscriber takes its own key and the
daemon's public key by name (``--curve-key NAME --curve-server NAME``). Anywhere a name is taken, a path to a
certificate file works too.
"""

from __future__ import annotations

import os
import re
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import zmq
import zmq.auth

from onmodel.errors import ConfigError
from onmodel.paths import keys_dir, trusted_keys_dir

__all__ = ["ClientKeys", "KeyInfo", "list_keys", "load_certificate", "new_key", "public_file", "secret_file",
           "trust"]

#: Key names become file names: letters, digits, ``.``, ``_``, ``-``; not starting with a dot.
_NAME = re.compile(r"[A-Za-z0-9_-][A-Za-z0-9_.-]{0,63}")
PUBLIC_SUFFIX = ".key"
SECRET_SUFFIX = ".key_secret"


@dataclass(frozen=True)
class KeyInfo:
    """One certificate the config directory holds: ``own`` (this host's, with its secret) or trusted."""

    name: str
    own: bool
    public_key: str  # Z85, as the certificate file spells it
    path: Path


def check_name(name: str) -> str:
    """``name`` when it can name a key file; ConfigError saying what a name may hold otherwise."""
    if not _NAME.fullmatch(name):
        raise ConfigError(f"key name {name!r}: use up to 64 letters, digits, '.', '_' or '-' (not starting with '.')")
    return name


def load_certificate(path: str | Path) -> tuple[bytes, bytes | None]:
    """(public, secret or None) of a ZeroMQ certificate file; ConfigError naming the file when it cannot be read."""
    try:
        return zmq.auth.load_certificate(path)
    except (OSError, ValueError) as err:
        raise ConfigError(f"{path}: cannot load CURVE certificate: {err}") from err


def new_key(name: str) -> tuple[Path, Path]:
    """Make this host's key pair ``name``: (public file, secret file). The secret is mode 0600 from the start.

    ConfigError when a key of that name exists (a key is never overwritten: peers trust the old one).
    """
    home = keys_dir()
    public, secret = home / f"{check_name(name)}{PUBLIC_SUFFIX}", home / f"{name}{SECRET_SUFFIX}"
    if public.exists() or secret.exists():
        raise ConfigError(f"{secret}: a key named {name!r} exists already; pick another name or remove it first")
    home.mkdir(mode=0o700, parents=True, exist_ok=True)
    # made in a private directory, then moved in: the secret is never readable by others, not even for a moment
    with tempfile.TemporaryDirectory(dir=home) as tmp:
        made_public, made_secret = zmq.auth.create_certificates(tmp, name)
        os.chmod(made_secret, 0o600)
        os.chmod(made_public, 0o644)
        os.replace(made_secret, secret)
        os.replace(made_public, public)
    return public, secret


def trust(path: str | Path, name: str | None = None) -> Path:
    """Copy the public certificate at ``path`` into the trusted directory as ``NAME.key`` (default: the file's own
    name). ConfigError when it is no certificate, holds a secret key, or another key has that name already."""
    source = Path(path)
    public, secret = load_certificate(source)
    if secret:
        raise ConfigError(f"{source}: holds a secret key; trust the public certificate (the .key file) instead, and "
                          "keep the .key_secret file on the host it belongs to")
    name = check_name(name or source.name.removesuffix(PUBLIC_SUFFIX))
    home = trusted_keys_dir()
    target = home / f"{name}{PUBLIC_SUFFIX}"
    if target.exists():
        if load_certificate(target)[0] == public:
            return target  # trusting the same key twice changes nothing
        raise ConfigError(f"{target}: another key is trusted as {name!r}; remove it or trust this one under "
                          "another name (--as NAME)")
    home.mkdir(mode=0o700, parents=True, exist_ok=True)
    shutil.copyfile(source, target)
    return target


def _by_name_or_path(value: str, candidates: list[Path], what: str, hint: str) -> Path:
    if os.sep in value or Path(value).is_file():
        if not Path(value).is_file():
            raise ConfigError(f"{value}: no such {what} file")
        return Path(value)
    check_name(value)
    for path in candidates:
        if path.is_file():
            return path
    raise ConfigError(f"no {what} named {value!r} (looked for {', '.join(map(str, candidates))}); {hint}")


def secret_file(name: str) -> Path:
    """This host's certificate with its secret key: the file ``name``, or ``NAME.key_secret`` in the keys
    directory. ConfigError saying how to make it when there is none."""
    return _by_name_or_path(name, [keys_dir() / f"{name}{SECRET_SUFFIX}"], "CURVE secret key",
                            f"make it with `onmodel keys new {name}`")


def public_file(name: str) -> Path:
    """A peer's public certificate: the file ``name``, else ``NAME.key`` among the trusted keys, else this host's
    own key of that name (a daemon on this very host)."""
    file = f"{name}{PUBLIC_SUFFIX}"
    return _by_name_or_path(name, [trusted_keys_dir() / file, keys_dir() / file], "CURVE public key",
                            f"copy the peer's {file} here and run `onmodel keys trust {file}`")


def list_keys() -> list[KeyInfo]:
    """This host's key pairs, then the trusted certificates, each sorted by name."""
    found = []
    for own, home, pattern in ((True, keys_dir(), f"*{SECRET_SUFFIX}"),
                               (False, trusted_keys_dir(), f"*{PUBLIC_SUFFIX}")):
        for path in sorted(home.glob(pattern)) if home.is_dir() else []:
            public, _ = load_certificate(path)
            name = path.name.removesuffix(SECRET_SUFFIX if own else PUBLIC_SUFFIX)
            found.append(KeyInfo(name=name, own=own, public_key=public.decode("ascii"), path=path))
    return found


@dataclass(frozen=True)
class ClientKeys:
    """What a client of a CURVE daemon needs: the daemon's public key and this host's key pair (whose public half
    the daemon trusts)."""

    server_public: bytes
    public: bytes
    secret: bytes = field(repr=False)

    @classmethod
    def load(cls, server: str | Path, own: str | Path) -> ClientKeys:
        """Keys by name or file: ``server`` the daemon's public certificate, ``own`` this host's secret one.
        ConfigError naming the file or name when one cannot be found or read, or lacks its secret key."""
        server_public, _ = load_certificate(public_file(str(server)))
        own_file = secret_file(str(own))
        public, secret = load_certificate(own_file)
        if not secret:
            raise ConfigError(f"{own_file}: holds no secret key (give this host's .key_secret file or key name)")
        return cls(server_public=server_public, public=public, secret=secret)

    def apply(self, sock: zmq.Socket) -> None:
        """Make ``sock`` a CURVE client of the daemon (call before it connects)."""
        sock.curve_serverkey = self.server_public
        sock.curve_publickey = self.public
        sock.curve_secretkey = self.secret
