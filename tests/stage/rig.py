"""The stage of the namespace tests: a stage host running ``onmodel stage`` (a daemon per performer), performer
hosts running replay drivers, an engine host recording what Unreal and a VMC app would get, and a stranger.

Every host has its own config directory, so keys are made and exchanged as docs/stage.md tells a person to:
``onmodel keys new`` on each host, the public halves trusted across (the stage trusts everyone, the others trust
the stage). Every TCP hop is CURVE.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from onmodel.paths import bundled_takes
from onmodel.takes import Take, read_take, write_take
from tests.stage.netns import STAGE, Hosts

HERE = Path(__file__).resolve().parent
PY = sys.executable
PERFORMERS = ("alice", "bob", "carol")
PORT_BASE = 5600
VMC_BASE = 39540
LIVELINK_PORT = 11111
FPS = 60.0
#: The daemons' stale timeout and ease (the link-cut test reasons with them). A second, not the default half: on a
#: machine this loaded a driver is sometimes starved for half a second, which would ease a live performer out.
STALE_S = 1.0
EASE_S = 0.5
#: How long a performer back after an outage ramps in from neutral.
EASE_IN_S = 0.25


def wait_until(predicate: Callable[[], Any], timeout_s: float, what: str, log: Callable[[], str] = str) -> Any:
    """``predicate()``'s first truthy value within ``timeout_s``; fails naming ``what`` (and the log) otherwise."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}\n{log()}")


def make_take(path: Path, performer: int, frames: int) -> np.ndarray:
    """A take of ``frames`` rows from a bundled take, each row made unique to this performer and frame (through
    tongueOut), so any frame seen at the engine says whose it is and which it was. The rows, as read back."""
    source = read_take(bundled_takes()[0]).weights
    start = 400 * performer
    rows = source[start:start + frames].copy()
    rows[:, -1] = 0.05 + 0.3 * performer + np.arange(frames) * 1e-4  # tongueOut: the last ARKit channel
    write_take(path, Take(weights=rows, format="arkit"))
    return read_take(path).weights


@dataclass
class Rig:
    """The running stage. ``loopback``: the same processes all on the stage host over 127.0.0.1 (no CURVE: nothing
    leaves the machine), the baseline the benchmark measures the network hops against."""

    hosts: Hosts
    stage_proc: subprocess.Popen[str]
    loopback: bool = False
    _ask: subprocess.Popen[str] | None = None

    @property
    def stage_address(self) -> str:
        return "127.0.0.1" if self.loopback else self.hosts.address(STAGE)

    def host(self, role: str) -> str:
        """The namespace a role runs in: its own host, or the stage host when all is on loopback."""
        return STAGE if self.loopback else role

    def curve(self, key: str) -> list[str]:
        return [] if self.loopback else ["--curve-server", "stage", "--curve-key", key]

    def port(self, performer: str, role: str) -> int:
        return PORT_BASE + 10 * PERFORMERS.index(performer) + ("input", "output", "control").index(role)

    def endpoint(self, performer: str, role: str) -> str:
        return f"tcp://{self.stage_address}:{self.port(performer, role)}"

    def stats(self, performer: str) -> dict[str, Any]:
        """The performer's daemon's stats, asked on the stage host with the stage's own key."""
        if self._ask is None:
            self._ask = self.hosts.start(STAGE, [PY, str(HERE / "ask.py"), "-" if self.loopback else "stage",
                                                 *(self.endpoint(p, "control") for p in PERFORMERS)],
                                         stdout=subprocess.PIPE, stdin=subprocess.PIPE)
        assert self._ask.stdin is not None and self._ask.stdout is not None
        self._ask.stdin.write(f"{PERFORMERS.index(performer)} stats\n")
        self._ask.stdin.flush()
        reply = json.loads(self._ask.stdout.readline())
        assert reply.get("ok"), reply
        return dict(reply)

    def driver(self, performer: str, take: Path, source: str, *extra: str) -> subprocess.Popen[str]:
        """The replay driver on the performer's host, at 60 Hz, into its daemon over CURVE."""
        return self.hosts.start(self.host(performer), [
            PY, "-m", "onmodel.cli", "drive", "replay", str(take), "--fps", str(FPS),
            "--input", self.endpoint(performer, "input"), "--control", "", "--source-id", source,
            *self.curve(performer), *extra],
            log=f"driver-{source}.log")

    def probe(self, name: str, idle_s: float = 2.0) -> tuple[subprocess.Popen[str], Path]:
        """The engine host's recorder, ready (every subscription keyed and accepted) when this returns."""
        out = self.hosts.workdir / f"{name}.json"
        engine = "127.0.0.1" if self.loopback else self.hosts.address("engine")
        argv = [PY, str(HERE / "engine_probe.py"), str(out), "--livelink", f"{engine}:{LIVELINK_PORT}",
                *self.curve("engine"), "--idle", str(idle_s), "--max-seconds", "150"]
        for i, p in enumerate(PERFORMERS):
            argv += ["--sub", f"{p}={self.endpoint(p, 'output')}", "--vmc", f"{p}={engine}:{VMC_BASE + i}"]
        proc = self.hosts.start(self.host("engine"), argv, log=f"{name}.log")
        wait_until(lambda: "ready" in self.hosts.log(f"{name}.log") or proc.poll() is not None, 60,
                   "the engine's subscriptions", lambda: self.hosts.log(f"{name}.log"))
        assert proc.poll() is None, self.hosts.log(f"{name}.log")
        return proc, out

    def pull_cable(self, performer: str, source: str, seconds: float) -> tuple[int, int]:
        """Once ``source`` has sent two seconds of frames, ``performer``'s cable out for ``seconds``, then back.
        (when it was pulled, when it was back), ``time.time_ns()``."""
        wait_until(lambda: self.stats(performer)["sources"].get(source, {}).get("frames_in", 0) >= 2 * FPS, 60,
                   f"{source}'s frames")
        self.hosts.cable(performer, connected=False)
        t_cut = time.time_ns()
        time.sleep(seconds)  # the outage itself
        self.hosts.cable(performer, connected=True)
        return t_cut, time.time_ns()

    def capture(self, host: str, name: str) -> tuple[subprocess.Popen[str], Path]:
        out = self.hosts.workdir / f"{name}.json"
        proc = self.hosts.start(host, [PY, str(HERE / "capture.py"), "eth0", str(out)], log=f"{name}.log")
        wait_until(lambda: "capturing" in self.hosts.log(f"{name}.log") or proc.poll() is not None, 30,
                   f"the capture on {host}", lambda: self.hosts.log(f"{name}.log"))
        assert proc.poll() is None, self.hosts.log(f"{name}.log")
        return proc, out


def make_keys(hosts: Hosts) -> None:
    """Each host makes its key; the stage trusts every other host's public key, and every host trusts the stage's."""
    def keys(host: str, *args: str) -> None:
        done = subprocess.run([PY, "-m", "onmodel.cli", "keys", *args], env=hosts.env(host), capture_output=True,
                              text=True, timeout=60)
        assert done.returncode == 0, done.stderr

    others = ("engine", *PERFORMERS)
    for host in (STAGE, *others):
        keys(host, "new", host)
    for host in others:
        keys(STAGE, "trust", str(hosts.home(host) / "config/onmodel/keys" / f"{host}.key"))
        keys(host, "trust", str(hosts.home(STAGE) / "config/onmodel/keys/stage.key"))


def stage_file(hosts: Hosts, loopback: bool = False) -> Path:
    path = hosts.home(STAGE) / "stage.toml"
    performers = "".join(f'[[performer]]\nname = "{p}"\n' for p in PERFORMERS)
    where = 'bind = "127.0.0.1"\nengine = "127.0.0.1"\n' if loopback else \
        f'bind = "{hosts.address(STAGE)}"\nkey = "stage"\nengine = "{hosts.address("engine")}"\n'
    path.write_text(f"{where}"
                    f"port_base = {PORT_BASE}\nvmc_port_base = {VMC_BASE}\nlivelink_port = {LIVELINK_PORT}\n"
                    f'daemon_args = ["--stale-timeout", "{STALE_S}", "--ease", "{EASE_S}",'
                    f' "--ease-in", "{EASE_IN_S}"]\n{performers}')
    return path


def start_stage(workdir: Path, loopback: bool = False) -> Rig:
    hosts = Hosts(workdir)
    try:
        for host in ("engine", *PERFORMERS, "stranger"):
            hosts.add(host)
        make_keys(hosts)
        proc = hosts.start(STAGE, [PY, "-m", "onmodel.cli", "stage", str(stage_file(hosts, loopback)),
                                   "--status-interval", "2"], log="stage.log")
        wait_until(lambda: "performers up" in hosts.log("stage.log") or proc.poll() is not None, 120,
                   "the stage's daemons", lambda: hosts.log("stage.log"))
        assert proc.poll() is None, hosts.log("stage.log")
        return Rig(hosts, proc, loopback)
    except BaseException:
        hosts.close()
        raise


def takes(rig: Rig, name: str, frames: int) -> dict[str, tuple[Path, np.ndarray]]:
    """A take of ``frames`` rows per performer for the run ``name``: (its file, its rows as read back)."""
    out = {}
    for i, performer in enumerate(PERFORMERS):
        path = rig.hosts.workdir / f"{name}-{performer}.csv"
        out[performer] = (path, make_take(path, i, frames))
    return out


def source_counts(stats: dict[str, Any], source: str, before: dict[str, Any]) -> dict[str, Any]:
    """``source``'s counts in a daemon's ``stats``: its entry while tracked, else what the daemon forgot since
    ``before`` (a source that went quiet eases out and is forgotten; its counts move to ``forgotten_sources``)."""
    if source in stats["sources"]:
        return dict(stats["sources"][source])
    after, earlier = stats["forgotten_sources"], before["forgotten_sources"]
    return {k: after[k] - earlier.get(k, 0) for k in after}


def engine_frames(record: dict[str, Any], performer: str) -> list[list[Any]]:
    """The ZeroMQ frames of ``performer`` the engine got: [t_recv, seq, source, t_capture, t_in, t_out, mask, raw,
    corrected] each."""
    return list(record["zmq"].get(performer, []))


def matched_rows(frames: list[list[Any]], take: np.ndarray) -> list[int]:
    """The take row each frame's raw input is (exactly, as float32), in order of arrival; -1 for frames that are no
    row (easing to neutral)."""
    index = {row.tobytes(): i for i, row in enumerate(take.astype(np.float32))}
    return [index.get(np.asarray(f[7], np.float32).tobytes(), -1) for f in frames]
