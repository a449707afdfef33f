"""Where the daemon's sockets live, and the rule that keeps them local unless the user asks otherwise.

Defaults: each socket binds an ``ipc://`` path under :func:`onmodel.paths.runtime_dir`, a directory only this user
can enter, so its permissions are the authentication. ``endpoints.tcp`` (``--tcp``) adds a ``tcp://127.0.0.1`` port
per socket, which any local user can reach (there is no authentication on loopback TCP). A non-loopback bind
(``tcp://0.0.0.0``, ``tcp://*``, a LAN address, any other transport) is refused with
:class:`~onmodel.errors.SecurityError` unless ``allow_remote`` is set *and* CURVE keys are configured: a plaintext
face stream on the network is never the default, and never an accident.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path

import zmq
import zmq.auth
from zmq.auth.thread import ThreadAuthenticator

from onmodel import keys
from onmodel.daemon.config import (
    DEFAULT_CONTROL_PORT,
    DEFAULT_INPUT_PORT,
    DEFAULT_OUTPUT_PORT,
    EndpointsConfig,
)
from onmodel.errors import ConfigError, SecurityError
from onmodel.net import is_local
from onmodel.paths import local_endpoint, trusted_keys_dir

log = logging.getLogger(__name__)

_PORTS = {"input": DEFAULT_INPUT_PORT, "output": DEFAULT_OUTPUT_PORT, "control": DEFAULT_CONTROL_PORT}


def default_endpoints(role: str, tcp: bool = False) -> list[str]:
    """The default bind list of one socket role (``input``, ``output``, ``control``): its ipc path, and with ``tcp``
    its loopback port too."""
    return [local_endpoint(role)] + ([f"tcp://127.0.0.1:{_PORTS[role]}"] if tcp else [])


def resolved(config: EndpointsConfig, role: str) -> list[str]:
    """The configured endpoints of ``role``, or its defaults when none are configured."""
    return list(getattr(config, role)) or default_endpoints(role, config.tcp)


class TrustedClients:
    """The ZAP check of client keys: the certificates in the clients directory, and the daemon's own key (whoever
    holds its secret is this host: ``onmodel stage`` and ``onmodel ctl`` on the stage host use it). Counts each
    refusal (``curve_refused`` in stats) and logs it at most once a second."""

    def __init__(self, allowed: set[bytes], where: Path) -> None:
        self._allowed, self._where = allowed, where
        self.refused = 0
        self._last_log = 0.0

    def callback(self, domain: str, key: bytes) -> bool:
        """Called on the authenticator's thread with the client's Z85 public key."""
        if key in self._allowed:
            return True
        self.refused += 1
        if time.monotonic() - self._last_log >= 1.0:
            self._last_log = time.monotonic()
            log.warning("refused a client whose CURVE key %s is not trusted (%d refused so far; trusted keys are in "
                        "%s: `onmodel keys trust CLIENT.key`)", key.decode("ascii", "replace"), self.refused,
                        self._where)
        return False


@dataclass
class Curve:
    """The server's CURVE keys and the authenticator thread that checks client keys."""

    public: bytes
    secret: bytes
    auth: ThreadAuthenticator
    clients: TrustedClients

    def apply(self, sock: zmq.Socket) -> None:
        sock.curve_secretkey = self.secret
        sock.curve_publickey = self.public
        sock.curve_server = True

    def stop(self) -> None:
        self.auth.stop()


def check_binds(config: EndpointsConfig) -> bool:
    """SecurityError unless every bind is local or remote binds are allowed *and* keyed. True when CURVE is needed."""
    remote = [ep for role in _PORTS for ep in resolved(config, role) if not is_local(ep)]
    if not remote:
        if config.curve_secret_key or config.curve_clients_dir:
            log.warning("CURVE keys given, but every bind is local (ipc or loopback): the keys are not used and "
                        "local clients connect without them. CURVE protects non-loopback binds (--allow-remote).")
        return False
    if not config.allow_remote:
        raise SecurityError(
            f"refusing to bind {', '.join(remote)}: not a loopback address. The face stream would be readable and "
            "writable by anyone on the network. Bind 127.0.0.1 or ipc://, or pass --allow-remote together with "
            "a CURVE key (--curve-key NAME, made with `onmodel keys new NAME`).")
    if not config.curve_secret_key:
        raise SecurityError(
            f"refusing plaintext remote bind of {', '.join(remote)}: --allow-remote needs CURVE keys "
            "(--curve-key NAME: this host's key, made with `onmodel keys new NAME`; clients are let in when their "
            "public keys are trusted with `onmodel keys trust FILE`, or are in --curve-clients DIR).")
    return True


def start_curve(ctx: zmq.Context, config: EndpointsConfig) -> Curve:
    """Load the server keys (a key name or a certificate file) and start a ZAP authenticator allowing the client
    keys in ``curve_clients_dir`` (default: the keys this host trusts, :func:`onmodel.paths.trusted_keys_dir`)."""
    assert config.curve_secret_key
    secret_file = keys.secret_file(config.curve_secret_key)
    clients = Path(config.curve_clients_dir) if config.curve_clients_dir else trusted_keys_dir()
    if not clients.is_dir():
        raise ConfigError(f"{clients}: CURVE clients directory does not exist (no client is trusted yet: "
                          "`onmodel keys trust CLIENT.key` for each)")
    public, secret = keys.load_certificate(secret_file)
    if not secret:
        raise ConfigError(f"{secret_file}: holds no secret key (use the .key_secret file)")
    allowed = set(zmq.auth.load_certificates(clients)) | {public}
    trusted = TrustedClients(allowed, clients)
    auth = ThreadAuthenticator(ctx)
    auth.start()
    auth.configure_curve_callback(domain="*", credentials_provider=trusted)
    log.info("CURVE on: %d client keys allowed from %s", len(allowed) - 1, clients)
    return Curve(public=public, secret=secret, auth=auth, clients=trusted)
