"""CURVE keys by name: made with pyzmq's helpers into the config directory, secrets private, peers trusted."""

from __future__ import annotations

import stat
import subprocess
import sys
from pathlib import Path

import pytest
import zmq
import zmq.auth

from onmodel import keys
from onmodel.errors import ConfigError


@pytest.fixture(autouse=True)
def config_home(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "config"))
    return tmp_path / "config" / "onmodel" / "keys"


def test_a_new_key_is_a_zmq_certificate_pair_with_a_private_secret(config_home: Path) -> None:
    public, secret = keys.new_key("alice")
    assert (public, secret) == (config_home / "alice.key", config_home / "alice.key_secret")
    assert stat.S_IMODE(secret.stat().st_mode) == 0o600 and stat.S_IMODE(config_home.stat().st_mode) == 0o700
    pub, sec = zmq.auth.load_certificate(secret)
    assert zmq.auth.load_certificate(public) == (pub, None) and sec and zmq.curve_public(sec) == pub
    assert [p.name for p in config_home.iterdir()] and not list(config_home.glob("tmp*"))  # nothing left over


def test_a_key_is_never_overwritten_and_names_are_file_names(config_home: Path) -> None:
    public, _ = keys.new_key("alice")
    before = public.read_bytes()
    with pytest.raises(ConfigError, match="exists already"):
        keys.new_key("alice")
    assert public.read_bytes() == before
    for bad in ("../x", ".hidden", "a b", ""):
        with pytest.raises(ConfigError, match="key name"):
            keys.new_key(bad)


def test_trust_copies_a_public_certificate_and_refuses_secrets_and_clashes(tmp_path: Path, config_home: Path) -> None:
    elsewhere = tmp_path / "other-host"
    elsewhere.mkdir()
    bob_public, bob_secret = zmq.auth.create_certificates(elsewhere, "bob")
    trusted = keys.trust(bob_public)
    assert trusted == config_home / "trusted" / "bob.key"
    assert keys.trust(bob_public) == trusted  # the same key again: nothing changes
    with pytest.raises(ConfigError, match="holds a secret key"):
        keys.trust(bob_secret, "bob2")
    other_public, _ = zmq.auth.create_certificates(elsewhere, "other")
    with pytest.raises(ConfigError, match="another key is trusted as 'bob'"):
        keys.trust(other_public, "bob")
    assert keys.trust(other_public, "carol").name == "carol.key"
    (tmp_path / "junk.key").write_text("not a certificate\n")
    with pytest.raises(ConfigError, match="junk.key"):
        keys.trust(tmp_path / "junk.key")


def test_names_resolve_to_files_and_missing_ones_say_how_to_make_them(tmp_path: Path, config_home: Path) -> None:
    public, secret = keys.new_key("stage")
    assert keys.secret_file("stage") == secret and keys.public_file("stage") == public  # own key: same host
    elsewhere = tmp_path / "h"
    elsewhere.mkdir()
    remote_public, _ = zmq.auth.create_certificates(elsewhere, "stage")
    keys.trust(remote_public, "stage")
    assert keys.public_file("stage") == config_home / "trusted" / "stage.key"  # a trusted peer wins
    assert keys.secret_file(str(secret)) == secret  # a path works too
    with pytest.raises(ConfigError, match="onmodel keys new nobody"):
        keys.secret_file("nobody")
    with pytest.raises(ConfigError, match="onmodel keys trust nobody.key"):
        keys.public_file("nobody")
    with pytest.raises(ConfigError, match="no such CURVE public key file"):
        keys.public_file(str(tmp_path / "missing.key"))


def test_client_keys_load_by_name(config_home: Path) -> None:
    keys.new_key("stage")
    keys.new_key("alice")
    loaded = keys.ClientKeys.load("stage", "alice")
    assert loaded.server_public == zmq.auth.load_certificate(config_home / "stage.key")[0]
    assert (loaded.public, loaded.secret) == zmq.auth.load_certificate(config_home / "alice.key_secret")
    with pytest.raises(ConfigError, match="holds no secret key"):
        keys.ClientKeys.load("stage", str(config_home / "alice.key"))
    assert "secret" not in repr(loaded)  # a log line never shows it


def test_keys_command_makes_trusts_and_lists(tmp_path: Path, config_home: Path) -> None:
    def run(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run([sys.executable, "-m", "onmodel.cli", "keys", *args], capture_output=True, text=True,
                              timeout=60)

    made = run("new", "alice")
    assert made.returncode == 0 and "alice.key" in made.stdout
    again = run("new", "alice")
    assert again.returncode == 2 and "exists already" in again.stderr and "Traceback" not in again.stderr
    elsewhere = tmp_path / "h"
    elsewhere.mkdir()
    bob, _ = zmq.auth.create_certificates(elsewhere, "bob")
    assert run("trust", bob, "--as", "bobby").returncode == 0
    listing = run("list").stdout.splitlines()
    bob_key = zmq.auth.load_certificate(bob)[0].decode()
    assert listing[0].split()[:2] == ["own", "alice"] and listing[1].split()[:3] == ["trusted", "bobby", bob_key]
