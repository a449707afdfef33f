"""``onmodel stage STAGE.toml``: one daemon per performer on the stage host, started and stopped together.

Each performer gets a daemon of its own — its own sockets, stream name, Live Link subject and VMC port — so one
performer's faults (a cut link, a stalled laptop) never touch another's face, and an engine subscribes to exactly
the performers it renders. A stage file::

    bind = "10.0.0.5"         # the stage host's address the daemons listen on (127.0.0.1: this machine only)
    key = "stage"             # this host's CURVE key (`onmodel keys new stage`); needed for a non-loopback bind
    engine = "10.0.0.9"       # where Live Link and VMC go (omitted: ZeroMQ output only)
    livelink_port = 11111     # Unreal's Live Link port: one port, one subject per performer (0: no Live Link)
    vmc_port_base = 39540     # performer i sends VMC to engine:vmc_port_base + i (0: no VMC)
    port_base = 5600          # performer i binds input/output/control on port_base + 10 i + 0/1/2
    model = "/path/to/bundle" # omitted: the bundled model
    daemon_args = ["--stale-timeout", "0.5"]   # more `onmodel daemon` flags for every performer

    [[performer]]
    name = "alice"            # stream name and Live Link subject; its driver sends as any source id it likes
    # input_port, output_port, control_port, vmc_port, subject: override the numbering above

Drivers on the performers' hosts connect to ``tcp://BIND:INPUT_PORT`` with ``--curve-server stage``; engines
subscribe to ``tcp://BIND:OUTPUT_PORT``. ``onmodel stage`` reaches each daemon's control socket with the stage's own
key (a daemon always lets its own key in) to wait for it and to print a status line.
"""

from __future__ import annotations

import argparse
import re
import subprocess
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from onmodel.children import spawn, wait_until_up
from onmodel.children import stop as stop_child
from onmodel.daemon.client import ControlClient
from onmodel.errors import ConfigError, OnmodelError, RequestTimeout
from onmodel.files import read_toml
from onmodel.keys import ClientKeys
from onmodel.net import is_loopback_host

#: Performer names become stream names (at most 32 bytes on the wire) and Live Link subjects.
_NAME = re.compile(r"[A-Za-z0-9_-][A-Za-z0-9_.-]{0,31}")
_STAGE_KEYS = {"bind", "key", "engine", "livelink_port", "vmc_port_base", "port_base", "model", "daemon_args",
               "performer"}
_PERFORMER_KEYS = {"name", "input_port", "output_port", "control_port", "vmc_port", "subject"}


@dataclass(frozen=True)
class Performer:
    """One performer's daemon: its name (stream name), ports on the stage host, VMC port and Live Link subject."""

    name: str
    input_port: int
    output_port: int
    control_port: int
    vmc_port: int
    subject: str


@dataclass
class Stage:
    bind: str = "127.0.0.1"
    key: str | None = None
    engine: str | None = None
    livelink_port: int = 11111
    vmc_port_base: int = 39540
    port_base: int = 5600
    model: str | None = None
    daemon_args: list[str] = field(default_factory=list)
    performers: list[Performer] = field(default_factory=list)

    def endpoint(self, port: int) -> str:
        host = f"[{self.bind}]" if ":" in self.bind else self.bind
        return f"tcp://{host}:{port}"

    def client_keys(self) -> ClientKeys | None:
        """The stage's own key as a client of its daemons (None on a loopback stage, which has no CURVE)."""
        return ClientKeys.load(self.key, self.key) if self.key and not is_loopback_host(self.bind) else None


def load_stage(path: str | Path) -> Stage:
    """The stage file at ``path``; ConfigError naming the file and field that is wrong."""
    data = read_toml(path, ConfigError, what="stage file")
    fail = f"{path}:"
    unknown = set(data) - _STAGE_KEYS
    if unknown:
        raise ConfigError(f"{fail} unknown setting(s) {', '.join(sorted(unknown))} "
                          f"(known: {', '.join(sorted(_STAGE_KEYS))})")
    stage = Stage()
    for name in ("bind", "key", "engine", "model"):
        if name in data:
            if not isinstance(data[name], str) or not data[name]:
                raise ConfigError(f"{fail} {name} must be a non-empty string, got {data[name]!r}")
            setattr(stage, name, data[name])
    for name in ("livelink_port", "vmc_port_base", "port_base"):
        if name in data:
            setattr(stage, name, _port(data[name], name, fail, zero=name != "port_base"))
    args = data.get("daemon_args", [])
    if not isinstance(args, list) or not all(isinstance(a, str) for a in args):
        raise ConfigError(f"{fail} daemon_args must be a list of strings (flags of `onmodel daemon`)")
    stage.daemon_args = list(args)
    entries = data.get("performer", [])
    if not isinstance(entries, list) or not entries:
        raise ConfigError(f"{fail} no [[performer]] tables: a stage needs at least one performer")
    for i, entry in enumerate(entries):
        stage.performers.append(_performer(stage, i, entry, f"{fail} performer[{i}]"))
    _check_unique(stage, fail)
    if not is_loopback_host(stage.bind) and not stage.key:
        raise ConfigError(f"{fail} bind = {stage.bind!r} is not loopback: set key = \"NAME\" (this host's CURVE key, "
                          "`onmodel keys new NAME`); the faces never cross a network in plaintext")
    return stage


def _port(value: Any, where: str, fail: str, zero: bool = False) -> int:
    if not isinstance(value, int) or isinstance(value, bool) or not (0 if zero else 1) <= value <= 65535:
        raise ConfigError(f"{fail} {where} must be a port number{' (or 0: none)' if zero else ''}, got {value!r}")
    return value


def _performer(stage: Stage, i: int, entry: Any, fail: str) -> Performer:
    if not isinstance(entry, dict):
        raise ConfigError(f"{fail} must be a table")
    unknown = set(entry) - _PERFORMER_KEYS
    if unknown:
        raise ConfigError(f"{fail} unknown setting(s) {', '.join(sorted(unknown))}")
    name = entry.get("name")
    if not isinstance(name, str) or not _NAME.fullmatch(name):
        raise ConfigError(f"{fail} name must be up to 32 letters, digits, '.', '_' or '-', got {name!r}")
    base = stage.port_base + 10 * i
    ports = {key: _port(entry.get(key, default), key, fail) for key, default in
             (("input_port", base), ("output_port", base + 1), ("control_port", base + 2))}
    vmc = _port(entry.get("vmc_port", stage.vmc_port_base + i if stage.vmc_port_base else 0), "vmc_port", fail, True)
    subject = entry.get("subject", name)
    if not isinstance(subject, str) or not subject:
        raise ConfigError(f"{fail} subject must be a non-empty string")
    return Performer(name=name, vmc_port=vmc, subject=subject, **ports)


def _check_unique(stage: Stage, fail: str) -> None:
    seen: dict[object, str] = {}
    for p in stage.performers:
        for what, value in (("name", p.name), ("port", p.input_port), ("port", p.output_port),
                            ("port", p.control_port), ("vmc_port", p.vmc_port or None), ("subject", p.subject)):
            if value is None:
                continue
            if (what, value) in seen:
                raise ConfigError(f"{fail} performers {seen[what, value]!r} and {p.name!r} share {what} {value}")
            seen[what, value] = p.name


def daemon_args(stage: Stage, performer: Performer) -> list[str]:
    """The ``onmodel daemon`` arguments of ``performer``'s daemon."""
    args = ["daemon", "--input-endpoint", stage.endpoint(performer.input_port),
            "--output-endpoint", stage.endpoint(performer.output_port),
            "--control-endpoint", stage.endpoint(performer.control_port), "--stream-name", performer.name]
    if stage.model:
        args += ["--model", stage.model]
    if stage.key and not is_loopback_host(stage.bind):
        args += ["--allow-remote", "--curve-key", stage.key]
    if stage.engine and performer.vmc_port:
        args += ["--osc", f"{stage.engine}:{performer.vmc_port}"]
    else:
        args += ["--no-osc"]
    if stage.engine and stage.livelink_port:
        args += ["--livelink", f"{stage.engine}:{stage.livelink_port}", "--livelink-subject", performer.subject]
    return args + stage.daemon_args


def status_line(name: str, stats: dict[str, Any] | None) -> str:
    """One performer's part of the status line: frames in and out, its sources' clock offsets, refused clients."""
    if stats is None:
        return f"{name}: NOT ANSWERING"
    clocks = ", ".join(f"{s} {v.get('clock_offset_ms', 0):+.1f} ms" for s, v in stats["sources"].items())
    lat = stats["latency_end_to_end"]
    latency = f", latency p99 {lat['p99_us'] / 1000:.1f} ms" if lat.get("n") else ""
    return (f"{name}: in {stats['frames_in']} ({stats['rate_in_hz']:.0f}/s), out {stats['frames_out']}"
            f"{latency}, clocks [{clocks or 'no source'}], refused {stats.get('curve_refused', 0)}")


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("stage", help="run one daemon per performer from a stage file (several hosts, CURVE)",
                       description="Start one projection daemon per [[performer]] of a stage TOML file, each with "
                                   "its own ports, stream name, Live Link subject and VMC port, and print a status "
                                   "line. Ctrl-C (SIGTERM) stops them all. See docs/stage.md.")
    p.add_argument("stage", metavar="STAGE.toml")
    p.add_argument("--duration", type=float, metavar="S", help="stop after this long (default: until Ctrl-C)")
    p.add_argument("--status-interval", type=float, default=5.0, metavar="S",
                   help="seconds between status lines (default: %(default)s)")
    p.add_argument("--start-timeout", type=float, default=30.0, metavar="S",
                   help="how long each daemon may take to come up (default: %(default)s)")
    p.set_defaults(func=_stage)


def _stage(args: argparse.Namespace) -> int:
    from onmodel.signals import signals_to

    stage = load_stage(args.stage)
    keys = stage.client_keys()
    configure = keys.apply if keys is not None else None
    stop = threading.Event()
    daemons: dict[str, subprocess.Popen[bytes]] = {}
    with signals_to(stop):
        try:
            for performer in stage.performers:
                daemons[performer.name] = spawn(daemon_args(stage, performer))
            for performer in stage.performers:
                wait_until_up(stage.endpoint(performer.control_port), "ping", daemons[performer.name],
                              f"daemon of {performer.name}", args.start_timeout, configure)
            print(f"onmodel stage: {len(daemons)} performers up: " + ", ".join(
                f"{p.name} (in {stage.endpoint(p.input_port)}, out {stage.endpoint(p.output_port)})"
                for p in stage.performers), flush=True)
            _serve(stage, keys, daemons, stop, args)
        finally:
            codes = [stop_child(proc, f"daemon of {name}") for name, proc in daemons.items()]
    failed = [name for name, code in zip(daemons, codes, strict=True) if code not in (0, -15)]
    print(f"onmodel stage: stopped{'; failed: ' + ', '.join(failed) if failed else ''}", flush=True)
    return 1 if failed else 0


def _serve(stage: Stage, keys: ClientKeys | None, daemons: dict[str, subprocess.Popen[bytes]],
           stop: threading.Event, args: argparse.Namespace) -> None:
    clients = {p.name: ControlClient(stage.endpoint(p.control_port), timeout_s=1.0, curve=keys)
               for p in stage.performers}
    end = time.monotonic() + args.duration if args.duration else None
    try:
        while not stop.wait(min(args.status_interval, max(0.0, end - time.monotonic()) if end else 1e9)):
            dead = [name for name, proc in daemons.items() if proc.poll() is not None]
            if dead:
                raise OnmodelError(f"the daemon of {', '.join(dead)} exited; stopping the stage")
            if end is not None and time.monotonic() >= end:
                return
            print(" | ".join(status_line(name, _stats(client)) for name, client in clients.items()), flush=True)
    finally:
        for client in clients.values():
            client.close()


def _stats(client: ControlClient) -> dict[str, Any] | None:
    try:
        reply = client.request("stats")
    except RequestTimeout:
        return None
    return reply if reply.get("ok") else None
