"""``onmodel up``: the daemon on the bundled model, a driver, VMC output, the studio, and a live one-line status.

The driver is the webcam when a camera is present (``/dev/video*``), else a looped replay of a bundled take with
device-like noise and faults (conflicting channels, dropouts, spikes, which the correction visibly repairs); when
the webcam yields no frame within a few seconds (a video node that is no camera, a driver that cannot load), ``up``
falls back to the replay. Both run as child processes in their own sessions, so Ctrl-C
reaches ``up`` alone and it stops them in order (driver, then daemon) with SIGTERM. Should ``up`` die without that
chance (kill -9, a crash), Linux sends each child SIGTERM itself (``PR_SET_PDEATHSIG``), so none is left serving.
The status line comes from subscribing to the daemon's output. The studio (``onmodel studio``, the browser page;
``--no-studio`` skips it) starts once the daemon is up, and prints its URL.

Endpoints: by default the daemon binds its defaults (an ipc path under the private runtime dir per socket; ``--tcp``
adds a loopback TCP port each); ``--config`` and ``--input/--output/--control`` choose others. ``up`` works out the bind
lists itself (:func:`plan_endpoints`), hands them to the daemon, and connects its driver and status subscriber to
what the daemon reports it bound (ipc preferred), so ephemeral ports (``tcp://127.0.0.1:*``) work too.
"""

from __future__ import annotations

import argparse
import glob
import logging
import subprocess
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from onmodel.children import spawn, wait_until_up
from onmodel.children import stop as stop_child
from onmodel.daemon.cli import add_engine_flags, engine_flag_args
from onmodel.daemon.client import ControlClient
from onmodel.daemon.config import DEFAULT_CONTROL_PORT, DEFAULT_INPUT_PORT, DEFAULT_OUTPUT_PORT
from onmodel.daemon.endpoints import default_endpoints
from onmodel.errors import ConfigError, DeviceError, RequestTimeout
from onmodel.paths import bundled_takes
from onmodel.subscriber import FrameSubscriber

log = logging.getLogger(__name__)

#: Standard deviation of the noise added to the replayed take: about what a phone's face tracker jitters.
REPLAY_NOISE = 0.02
#: How often a tracker's fault (conflicting channels, a dropout, a spike) starts in the replayed take: jitter alone
#: stays inside the natural band, so without faults the status line would show no correction happen.
REPLAY_FAULTS = 0.05
STATUS_INTERVAL_S = 0.5
#: How long ``up`` waits for the first webcam frame before it falls back to a replay.
WEBCAM_GRACE_S = 8.0
#: The daemon's socket roles, in the order of its flags.
ROLES = ("input", "output", "control")


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "up", help="start everything: daemon + a driver (webcam, else a take replay) + VMC output, with live status",
        description="Start the projection daemon on the bundled model with a driver — the webcam when a camera is "
                    "present, else a looped replay of a bundled take with device-like noise and faults — and VMC "
                    "output to 127.0.0.1:39539, then show a live status line. Ctrl-C stops everything.")
    p.add_argument("--model", metavar="DIR", help="model bundle (default: the bundled model)")
    p.add_argument("--driver", choices=("auto", "webcam", "replay"), default="auto",
                   help="which driver (default: webcam if /dev/video* exists, else replay)")
    p.add_argument("--take", metavar="FILE.csv", help="take to replay (default: the first bundled take)")
    p.add_argument("--osc", action="append", metavar="HOST:PORT", help="OSC/VMC target (default 127.0.0.1:39539)")
    p.add_argument("--no-osc", action="store_true", help="no OSC output")
    add_engine_flags(p.add_argument_group("engine protocols (passed to the daemon)"), allow_remote=True)
    p.add_argument("--duration", type=float, metavar="SECONDS", help="stop after this long (default: until Ctrl-C)")
    p.add_argument("--no-studio", action="store_true", help="do not start the studio (the browser page)")
    p.add_argument("--studio-port", type=int, metavar="N",
                   help="the studio's port (default: the studio's own, 8770; 0: any free port)")
    p.add_argument("--start-timeout", type=float, default=20.0, metavar="S", help="how long the daemon may take to "
                   "come up (default: %(default)s)")
    g = p.add_argument_group(
        "endpoints", "Where the daemon binds (default: per socket an ipc path under $XDG_RUNTIME_DIR/onmodel/; --tcp "
        f"adds tcp://127.0.0.1:{DEFAULT_INPUT_PORT}/{DEFAULT_OUTPUT_PORT}/{DEFAULT_CONTROL_PORT} for input/output/"
        "control). The driver and the status line connect to what "
        "the daemon bound, preferring ipc; ephemeral ports (tcp://127.0.0.1:*) work for input and output, while "
        "control needs an ipc path or a fixed port, since up must reach it before the daemon can say.")
    g.add_argument("--config", metavar="FILE", help="daemon TOML config, passed to the daemon (its [endpoints] "
                   "section is used; the flags below override it)")
    for role in ROLES:
        g.add_argument(f"--{role}-endpoint", dest=role, action="append", metavar="ENDPOINT",
                       help=f"bind the daemon's {role} socket here (repeatable; replaces the config's and defaults)")
    g.add_argument("--tcp", action="store_true", help="sockets that neither a flag nor the config sets also bind "
                   "their loopback TCP port (for clients that cannot use ipc; any local user can reach those ports)")
    p.set_defaults(func=_up)


def plan_endpoints(config_file: str | None, given: dict[str, list[str] | None],
                   tcp: bool = False) -> dict[str, list[str]]:
    """What the daemon will bind, per role: ``given`` (flags), else the config file's, else the defaults.

    ``tcp`` (or the config's ``endpoints.tcp``) adds the loopback TCP port to the defaults. Reads the config, binds
    nothing.
    """
    from onmodel.daemon.config import load_config

    configured = load_config(config_file).endpoints
    return {role: list(given.get(role) or getattr(configured, role))
            or default_endpoints(role, tcp or configured.tcp) for role in ROLES}


def connect_to(endpoints: list[str]) -> str | None:
    """The endpoint a local client reaches a socket bound at ``endpoints`` by: the first ipc path, else the first
    TCP endpoint with a fixed port; None when there is neither (an ephemeral port not yet bound, another transport).
    """
    ipc = [ep for ep in endpoints if ep.startswith("ipc://")]
    fixed = [ep for ep in endpoints if ep.startswith("tcp://") and ep.rpartition(":")[2] not in ("*", "0", "")]
    return (ipc + fixed)[0] if ipc or fixed else None


def choose_driver(choice: str, take: str | None) -> list[str]:
    """The ``onmodel drive ...`` arguments for the chosen driver."""
    if choice == "webcam" or (choice == "auto" and glob.glob("/dev/video*")):
        return ["webcam"]
    if take is None:
        takes = bundled_takes()
        if not takes:
            raise ConfigError("no bundled take to replay (the package data is missing); pass --take FILE.csv")
        take = str(takes[0])
    return ["replay", take, "--loop", "--noise", str(REPLAY_NOISE), "--faults", str(REPLAY_FAULTS)]


@dataclass
class StatusWindow:
    """What the subscriber saw: frame count, summed distances (over regions, Euclidean), recent latencies."""

    frames: int = 0
    d_raw: float = 0.0
    d_corr: float = 0.0
    latency_us: deque[float] = field(default_factory=lambda: deque(maxlen=100_000))

    def add(self, frame: Any, t_recv_ns: int) -> None:
        self.frames += 1
        n = frame.n_regions
        self.d_raw += float(np.sqrt(np.sum(frame.distance_raw[:n] ** 2)))
        self.d_corr += float(np.sqrt(np.sum(frame.distance_corrected[:n] ** 2)))
        if frame.t_capture_ns:
            self.latency_us.append((t_recv_ns - frame.t_capture_ns) / 1e3)

    def distances(self) -> str:
        return f"distance {self.d_raw / self.frames:.3f} -> {self.d_corr / self.frames:.3f}"

    def latency(self) -> str:
        if not self.latency_us:
            return "latency n/a"
        p50, p99 = np.percentile(np.fromiter(self.latency_us, float), [50, 99])
        return f"latency median {p50:.0f} us p99 {p99:.0f} us"

    def line(self, seconds: float, rate_in: float) -> str:
        rate_out = self.frames / seconds if seconds > 0 else 0.0
        if not self.frames:
            return f"in {rate_in:6.1f}/s  out {rate_out:6.1f}/s  (waiting for frames)"
        return f"in {rate_in:6.1f}/s  out {rate_out:6.1f}/s  {self.distances()}  {self.latency()}"


def daemon_argv(args: argparse.Namespace, plan: dict[str, list[str]]) -> list[str]:
    """The ``onmodel daemon`` arguments for ``up``'s flags, binding exactly the endpoints of ``plan``."""
    argv = ["daemon", "-q"]
    if args.config:
        argv += ["--config", args.config]
    for role in ROLES:  # always explicit, so the daemon binds exactly what up planned
        for ep in plan[role]:
            argv += [f"--{role}-endpoint", ep]
    if args.model:
        argv += ["--model", args.model]
    for target in args.osc or []:
        argv += ["--osc", target]
    if args.no_osc:
        argv.append("--no-osc")
    return argv + engine_flag_args(args)


def _control_endpoint(plan: dict[str, list[str]]) -> str:
    """Where up reaches the daemon it is about to start; ConfigError when it cannot, or a daemon already answers."""
    control = connect_to(plan["control"])
    if control is None:
        raise ConfigError(f"control endpoint(s) {', '.join(plan['control'])}: up cannot reach them before the daemon "
                          "starts; give --control-endpoint an ipc:// path or a tcp:// address with a fixed port")
    with ControlClient(control, timeout_s=0.3) as probe:
        try:
            probe.request("ping")
        except RequestTimeout:
            return control
    raise ConfigError(f"a daemon is already running at {control}: stop it first (systemctl --user stop "
                      "onmodel-daemon), or run a driver against it with `onmodel drive ...`")


def _up(args: argparse.Namespace) -> int:
    from onmodel.signals import signals_to

    plan = plan_endpoints(args.config, {role: getattr(args, role) for role in ROLES}, args.tcp)
    control = _control_endpoint(plan)
    driver_args = choose_driver(args.driver, args.take)
    daemon_args = daemon_argv(args, plan)
    stop = threading.Event()
    with signals_to(stop):
        daemon = spawn(daemon_args)
        driver: subprocess.Popen[bytes] | None = None
        studio: subprocess.Popen[bytes] | None = None
        client = ControlClient(control, timeout_s=2.0)
        try:
            pong = wait_until_up(control, "ping", daemon, "daemon", args.start_timeout)
            reach = _reach(client.request("get", timeout_s=2.0).get("endpoints") or {})
            driver_args += ["--input", reach["input"], "--control", control]
            print(f"onmodel up: daemon ready (model {pong['model']}), driver: {' '.join(driver_args[:2])}; "
                  f"VMC to {', '.join(args.osc or ['127.0.0.1:39539']) if not args.no_osc else 'off'}; "
                  f"{'Live Link to ' + ', '.join(args.livelink) + '; ' if args.livelink else ''}Ctrl-C stops",
                  flush=True)
            driver = spawn(["drive", *driver_args])
            if not args.no_studio:
                studio = _start_studio(args.studio_port, args.model, control, reach)
            if args.driver == "auto" and driver_args[0] == "webcam" and not _frames_arrive(client, driver, stop):
                print("onmodel up: no frames from the webcam; falling back to a take replay", flush=True)
                stop_child(driver, "webcam driver")
                driver = spawn(["drive", *choose_driver("replay", args.take), "--input", reach["input"],
                                 "--control", control])
            summary = _status_loop(client, stop, daemon, driver, args.duration, reach["output"])
        finally:
            if studio is not None:  # the studio is a convenience: how it ends does not count in up's status
                stop_child(studio, "studio")
            codes = [stop_child(driver, "driver")] if driver is not None else []
            try:
                final = client.request("stats", timeout_s=1.0) if daemon.poll() is None else None
            except RequestTimeout:
                final = None
            client.close()
            codes.append(stop_child(daemon, "daemon"))
    print(_summary(summary, final, codes), flush=True)
    return 0 if all(c in (0, -15) for c in codes) else 1


def _start_studio(port: int | None, model: str | None, control: str, reach: dict[str, str]
                  ) -> subprocess.Popen[bytes]:
    """``onmodel studio`` on this daemon; its lines (the URL among them) are printed as they come, each on its own."""
    studio = spawn(["studio", "--control", control, "--input", reach["input"], "--output", reach["output"],
                    *(["--port", str(port)] if port is not None else []), *(["--model", model] if model else [])],
                   stdout=subprocess.PIPE)

    def relay() -> None:  # a thread: the studio takes a few seconds to start the refinement service
        tty = sys.stdout.isatty()
        for line in studio.stdout or ():
            print(f"\r\x1b[K{line.decode().rstrip()}" if tty else line.decode().rstrip(), flush=True)

    threading.Thread(target=relay, daemon=True, name="studio-output").start()
    return studio


def _reach(bound: dict[str, list[str]]) -> dict[str, str]:
    """Where to connect to the daemon's input and output, from what it reports it bound (``get``'s endpoints)."""
    reach = {}
    for role in ("input", "output"):
        ep = connect_to(bound.get(role, []))
        if ep is None:
            raise DeviceError(f"the daemon bound no {role} endpoint up can connect to: {bound.get(role)}")
        reach[role] = ep
    return reach


def _frames_arrive(client: ControlClient, driver: subprocess.Popen[bytes], stop: threading.Event) -> bool:
    """Whether the daemon hears from the driver within WEBCAM_GRACE_S (a /dev/video* node may be no camera)."""
    deadline = time.monotonic() + WEBCAM_GRACE_S
    while time.monotonic() < deadline and driver.poll() is None and not stop.is_set():
        try:
            if client.request("stats", timeout_s=0.5)["frames_in"] > 0:
                return True
        except RequestTimeout:
            return False
        time.sleep(0.2)
    return stop.is_set()


def _status_loop(client: ControlClient, stop: threading.Event, daemon: subprocess.Popen[bytes],
                 driver: subprocess.Popen[bytes], duration: float | None, output: str) -> StatusWindow:
    """Show the status line until stopped, the duration is up, or a child dies. Returns the whole run's window."""
    tty = sys.stdout.isatty()
    started = last = time.monotonic()
    window, total = StatusWindow(), StatusWindow()
    with FrameSubscriber(output) as sub:
        while not stop.is_set():
            now = time.monotonic()
            if duration is not None and now - started >= duration:
                break
            if daemon.poll() is not None or driver.poll() is not None:
                which = "daemon" if daemon.poll() is not None else "driver"
                print(f"\nonmodel up: the {which} exited unexpectedly", file=sys.stderr)
                break
            frame = sub.next(timeout_s=0.05)
            if frame is not None:
                t = time.time_ns()
                window.add(frame, t)
                total.add(frame, t)
            if now - last >= (STATUS_INTERVAL_S if tty else 1.0):
                try:
                    stats = client.request("stats", timeout_s=0.5)
                    rate_in, natural = float(stats["rate_in_hz"]), natural_text(stats.get("natural"))
                except RequestTimeout:
                    rate_in, natural = float("nan"), ""
                text = window.line(now - last, rate_in) + natural
                print(f"\r{text}\x1b[K" if tty else text, end="" if tty else "\n", flush=True)
                window, last = StatusWindow(), now
    if tty:
        print()
    return total


def natural_text(share: dict[str, Any] | None) -> str:
    """The share of recent frames within the model's natural band, raw -> corrected ("" for a model without one)."""
    if not share:
        return ""
    return f"  natural {share['raw']:.0%} -> {share['corrected']:.0%}"


def _summary(total: StatusWindow, stats: dict[str, Any] | None, codes: list[int]) -> str:
    parts = ["onmodel up: stopped"]
    if stats is not None:
        parts.append(f"{stats['frames_in']} frames in, {stats['frames_out']} out in {stats['uptime_s']:.1f} s")
        drops = ", ".join(f"{k} {v}" for k, v in sorted(stats["drops"].items())) or "none"
        parts.append(f"drops: {drops}")
        if stats.get("natural"):
            parts.append(natural_text(stats["natural"]).strip() + f" of the last {stats['natural']['frames']} frames")
    if total.frames:
        seen = total.distances().replace("distance", "distance to the manifold")
        parts.append(f"{total.frames} frames seen, {seen}, {total.latency()}")
    parts.append(f"exit codes {codes}")
    return "; ".join(parts)
