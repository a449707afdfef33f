"""The stage file: one daemon per performer, numbered ports, its own subject and VMC port; errors name the field."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import zmq

from onmodel.daemon.client import ControlClient
from onmodel.daemon.stage import daemon_args, load_stage
from onmodel.errors import ConfigError
from tests.daemon.daemon_helpers import child_env, short_dir, wait_for


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "stage.toml"
    path.write_text(text)
    return path


def test_each_performer_gets_its_own_ports_subject_and_vmc_port(tmp_path: Path) -> None:
    stage = load_stage(_write(tmp_path, '''
bind = "10.0.0.5"
key = "stage"
engine = "10.0.0.9"
port_base = 7000
daemon_args = ["--stale-timeout", "0.25"]
[[performer]]
name = "alice"
[[performer]]
name = "bob"
vmc_port = 40000
subject = "Bob"
'''))
    alice, bob = stage.performers
    assert (alice.input_port, alice.output_port, alice.control_port, alice.vmc_port) == (7000, 7001, 7002, 39540)
    assert (bob.input_port, bob.control_port, bob.vmc_port, bob.subject) == (7010, 7012, 40000, "Bob")
    args = daemon_args(stage, bob)
    assert args[:7] == ["daemon", "--input-endpoint", "tcp://10.0.0.5:7010", "--output-endpoint",
                        "tcp://10.0.0.5:7011", "--control-endpoint", "tcp://10.0.0.5:7012"]
    joined = " ".join(args)
    assert "--stream-name bob" in joined and "--allow-remote --curve-key stage" in joined
    assert "--osc 10.0.0.9:40000" in joined and "--livelink 10.0.0.9:11111 --livelink-subject Bob" in joined
    assert args[-2:] == ["--stale-timeout", "0.25"]


@pytest.mark.parametrize("text, message", [
    ('[[performer]]\nname = "a b"', "performer[0] name must be"),
    ('bind = "10.0.0.5"\n[[performer]]\nname = "a"', "set key"),
    ('[[performer]]\nname = "a"\n[[performer]]\nname = "b"\ninput_port = 5600', "'a' and 'b' share port 5600"),
    ('[[performer]]\nname = "a"\nsubject = "x"\n[[performer]]\nname = "b"\nsubject = "x"', "share subject x"),
    ('port_base = 70000\n[[performer]]\nname = "a"', "port_base must be a port number"),
    ('[[performer]]\nname = "a"\ncolour = 1', "unknown setting(s) colour"),
    ('bind = "127.0.0.1"', "no [[performer]] tables"),
    ('daemon_args = "--smooth"\n[[performer]]\nname = "a"', "daemon_args must be a list"),
])
def test_a_bad_stage_file_names_the_field(tmp_path: Path, text: str, message: str) -> None:
    path = _write(tmp_path, text)
    with pytest.raises(ConfigError) as err:
        load_stage(path)
    assert str(path) in str(err.value) and message in str(err.value)


def _free_base() -> int:
    """A port base whose three ports per performer (two performers) are free now."""
    ctx = zmq.Context.instance()
    for _ in range(50):
        sock = ctx.socket(zmq.REP)
        sock.bind("tcp://127.0.0.1:*")
        base = int(sock.getsockopt_string(zmq.LAST_ENDPOINT).rsplit(":", 1)[1])
        sock.close()
        if base + 13 > 65535:
            continue
        probes = []
        try:
            for port in (base, base + 1, base + 2, base + 10, base + 11, base + 12):
                probe = ctx.socket(zmq.REP)
                probes.append(probe)
                probe.bind(f"tcp://127.0.0.1:{port}")
            return base
        except zmq.ZMQError:
            continue
        finally:
            for probe in probes:
                probe.close(linger=0)
    raise RuntimeError("no free port range")


def test_stage_runs_a_daemon_per_performer_and_stops_them_together(bundle: Path, tmp_path: Path) -> None:
    base = _free_base()
    path = _write(tmp_path, f'model = "{bundle}"\nport_base = {base}\n'
                  '[[performer]]\nname = "alice"\n[[performer]]\nname = "bob"\n')
    env = child_env(short_dir())
    proc = subprocess.Popen([sys.executable, "-m", "onmodel.cli", "stage", str(path), "--duration", "60",
                             "--status-interval", "0.5"], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        assert proc.stdout is not None
        first = proc.stdout.readline()
        assert first.startswith("onmodel stage: 2 performers up"), first + proc.stderr.read() if proc.stderr else ""
        for name, control in (("alice", base + 2), ("bob", base + 12)):
            with ControlClient(f"tcp://127.0.0.1:{control}", timeout_s=5) as client:
                assert client.call("get")["stream"] == name
        status = wait_for(lambda: (line := proc.stdout.readline()) and "alice:" in line and line, timeout_s=30)
        assert "bob: in 0" in status and "refused 0" in status
    finally:
        proc.terminate()
        out, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err
    assert out.strip().splitlines()[-1] == "onmodel stage: stopped"
    for port in (base + 2, base + 12):  # both daemons are gone: their ports are free again
        sock = zmq.Context.instance().socket(zmq.REP)
        sock.bind(f"tcp://127.0.0.1:{port}")
        sock.close(linger=0)
