"""A daemon serving a remote bind takes its CURVE key by name and lets in the keys this host trusts; `onmodel ctl`
reaches it with keys by name too, and a client whose key is not trusted gets no answer."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import zmq

from tests.daemon.daemon_helpers import Daemon, wait_for


def _free_port() -> int:
    sock = zmq.Context.instance().socket(zmq.REP)
    sock.bind("tcp://127.0.0.1:*")
    port = int(sock.getsockopt_string(zmq.LAST_ENDPOINT).rsplit(":", 1)[1])
    sock.close()
    return port


def test_daemon_and_ctl_find_keys_by_name(bundle: Path, tmp_path: Path) -> None:
    stage_home, client_home, stranger_home = (tmp_path / n for n in ("stage", "client", "stranger"))

    def onmodel(home: Path, *args: str, timeout: float = 60) -> subprocess.CompletedProcess[str]:
        env = dict(os.environ, XDG_CONFIG_HOME=str(home))
        return subprocess.run([sys.executable, "-m", "onmodel.cli", *args], env=env, capture_output=True, text=True,
                              timeout=timeout)

    for home, name in ((stage_home, "stage"), (client_home, "laptop"), (stranger_home, "laptop")):
        assert onmodel(home, "keys", "new", name).returncode == 0
    # the exchange of public keys a person does by hand: the stage trusts the laptop, the laptop the stage
    assert onmodel(stage_home, "keys", "trust", str(client_home / "onmodel/keys/laptop.key")).returncode == 0
    assert onmodel(client_home, "keys", "trust", str(stage_home / "onmodel/keys/stage.key")).returncode == 0
    assert onmodel(stranger_home, "keys", "trust", str(stage_home / "onmodel/keys/stage.key")).returncode == 0
    port = _free_port()
    d = Daemon(bundle, "--control-endpoint", f"tcp://0.0.0.0:{port}", "--allow-remote", "--curve-key", "stage")
    d.env["XDG_CONFIG_HOME"] = str(stage_home)
    proc = subprocess.Popen(d.cmd, env=d.env, stderr=subprocess.DEVNULL)
    ctl = ("ctl", "--control", f"tcp://127.0.0.1:{port}", "--timeout", "1", "--curve-server", "stage",
           "--curve-key", "laptop", "ping")
    try:
        wait_for(lambda: onmodel(client_home, *ctl).returncode == 0, timeout_s=60)
        refused = onmodel(stranger_home, *ctl)  # same key name, but a key the stage never trusted
        assert refused.returncode == 2 and "no reply" in refused.stderr and "trusted" in refused.stderr
        missing = onmodel(tmp_path / "nobody", *ctl)
        assert missing.returncode == 2 and "onmodel keys" in missing.stderr and "Traceback" not in missing.stderr
    finally:
        proc.terminate()
        assert proc.wait(15) == 0


def test_a_remote_bind_without_a_key_says_how_to_make_one(bundle: Path, tmp_path: Path) -> None:
    d = Daemon(bundle, "--control-endpoint", "tcp://0.0.0.0:0", "--allow-remote")
    result = subprocess.run(d.cmd, env=d.env, capture_output=True, text=True, timeout=60)
    assert result.returncode == 2 and "onmodel keys new" in result.stderr and "Traceback" not in result.stderr
    d = Daemon(bundle, "--control-endpoint", "tcp://0.0.0.0:0", "--allow-remote", "--curve-key", "nosuch")
    d.env["XDG_CONFIG_HOME"] = str(tmp_path / "empty")
    result = subprocess.run(d.cmd, env=d.env, capture_output=True, text=True, timeout=60)
    assert result.returncode == 2 and "onmodel keys new nosuch" in result.stderr, result.stderr
