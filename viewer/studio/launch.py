"""``onmodel studio``: start what the studio needs (the daemon, the refinement service) unless it runs, then serve.

The URL, token included, is printed on a line of its own once the server listens. Services the studio started are
its children (:mod:`onmodel.children`): they stop with it, and die with it if it is killed; services it found
running are left alone.
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import signal
import socket
import subprocess
import time
from pathlib import Path
from typing import Any

from aiohttp import web

from onmodel.children import answers, spawn, stop, wait_until_up
from onmodel.errors import ConfigError, DeviceError, SecurityError
from onmodel.paths import local_endpoint

log = logging.getLogger(__name__)

def ensure_services(args: argparse.Namespace) -> tuple[dict[str, Any], list[tuple[str, subprocess.Popen[bytes]]]]:
    """The daemon's ``get`` reply, after starting the daemon and the refinement service where none answers; and
    the children started, to stop at the end."""
    children: list[tuple[str, subprocess.Popen[bytes]]] = []
    got = answers(args.control, "get", 0.5)
    try:
        if got is None:
            if args.no_start:
                raise DeviceError(f"no daemon answers at {args.control} (start one, or drop --no-start)")
            cmd = ["daemon", "--log-level", "warning"]
            if args.endpoints_given:
                cmd += ["--control", args.control, "--input", args.input, "--output", args.output]
            if args.model:
                cmd += ["--model", str(args.model)]
            children.append(("daemon", spawn(cmd)))
            wait_until_up(args.control, "ping", children[-1][1], "daemon", args.start_timeout)
            got = answers(args.control, "get", 2.0)
            if got is None:
                raise DeviceError(f"the daemon at {args.control} answers ping but not get")
            print(f"onmodel studio: started the daemon (model {got.get('model')})", flush=True)
        if answers(args.refine, "ping", 0.5) is None:
            if args.no_start:
                raise DeviceError(f"no refinement service answers at {args.refine} (start `onmodel refine serve`, "
                                  "or drop --no-start)")
            cmd = ["refine", "serve", "--endpoint", args.refine]
            if args.model:
                cmd += ["--model", str(args.model)]
            if args.db:
                cmd += ["--db", str(args.db)]
            children.append(("refinement service", spawn(cmd, stdout=subprocess.DEVNULL)))
            wait_until_up(args.refine, "ping", children[-1][1], "refinement service", args.start_timeout)
            print("onmodel studio: started the refinement service", flush=True)
    except BaseException:
        stop_all(children)
        raise
    return got, children


def stop_all(children: list[tuple[str, subprocess.Popen[bytes]]]) -> None:
    for name, proc in reversed(children):
        stop(proc, name)


def run(args: argparse.Namespace) -> int:
    """``onmodel studio``: see the module docstring."""
    from onmodel.net import is_local

    if not is_local(f"tcp://{args.host}:{args.port}") and not args.allow_remote:
        raise SecurityError(f"refusing to serve on {args.host}: the studio listens on loopback only unless "
                            "--allow-remote is given (the token is then all that guards it: use it on a network you "
                            "trust)")
    args.endpoints_given = any(getattr(args, r) for r in ("control", "input", "output"))
    args.control = args.control or local_endpoint("control")
    args.input = args.input or local_endpoint("input")
    args.output = args.output or local_endpoint("output")
    args.refine = args.refine or local_endpoint("refine")
    got, children = ensure_services(args)
    try:
        asyncio.run(_serve(args, got))
    finally:
        stop_all(children)
    return 0


def start_child(args: list[str], env: dict[str, str] | None = None, timeout_s: float = 180.0,
                lines: list[str] | None = None) -> tuple[subprocess.Popen[str], str]:
    """``onmodel studio ARGS`` as a child process (for tools and tests) and the URL it printed once serving.

    Its output keeps being read (into ``lines`` when given), so the pipe never fills. DeviceError, with that output,
    if it exits or prints no URL within ``timeout_s``.
    """
    import queue
    import sys
    import threading

    proc = subprocess.Popen([sys.executable, "-m", "onmodel.cli", "studio", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, env=env)
    seen: queue.Queue[str] = queue.Queue()
    kept = lines if lines is not None else []

    def read() -> None:
        for line in proc.stdout or ():
            kept.append(line)
            seen.put(line)

    threading.Thread(target=read, daemon=True, name="studio-output").start()
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and proc.poll() is None:
        try:
            line = seen.get(timeout=0.5)
        except queue.Empty:
            continue
        if line.startswith("http://"):
            return proc, line.strip()
    stop(proc, "studio")
    raise DeviceError("the studio did not start:\n" + "".join(kept))


def face_glb(rig: Path | None) -> bytes:
    """The rig (default: the bundled ICT head) as the GLB ``onmodel rig export`` writes, for the page's face."""
    from onmodel.viewer.gltf_export import build_glb
    from onmodel.viewer.rig import Rig

    started = time.perf_counter()
    data = build_glb(Rig.load(rig))
    log.info("face: %.1f MB of GLB built in %.2f s", len(data) / 1e6, time.perf_counter() - started)
    return data


def _listen(host: str, port: int) -> socket.socket:
    sock = socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind((host, port))
    except OSError as err:
        sock.close()
        raise ConfigError(f"cannot listen on {host}:{port}: {err.strerror or err} (another studio? --port N, or "
                          "--port 0 for any free port)") from err
    sock.listen(128)
    return sock


async def _serve(args: argparse.Namespace, daemon_state: dict[str, Any]) -> None:
    from onmodel.viewer.studio.access import Access, host_names, new_token
    from onmodel.viewer.studio.app import build_app
    from onmodel.viewer.studio.http_server import runner_options
    from onmodel.viewer.studio.links import DaemonLink, RefineLink
    from onmodel.viewer.studio.server import Studio, natural_threshold

    daemon = DaemonLink(args.control, args.input, args.output)
    refine = RefineLink(args.refine)
    studio = Studio(daemon, refine, natural_threshold(daemon_state), None)
    runner: web.AppRunner | None = None
    tasks = [asyncio.create_task(loop()) for loop in (studio.frames_loop, studio.keepalive_loop,
                                                      studio.status_loop)]
    try:
        sock = _listen(args.host, args.port)  # bound first: Access needs the port, and 0 picks a free one
        port = int(sock.getsockname()[1])
        access = Access(new_token(), port, host_names(args.host, port), check_host=not args.allow_remote)
        face = asyncio.ensure_future(asyncio.to_thread(face_glb, args.rig))
        runner = web.AppRunner(build_app(studio, access, face), access_log=None, **runner_options())
        await runner.setup()
        await web.SockSite(runner, sock).start()
        token = access.token
        shown = "127.0.0.1" if args.host in ("127.0.0.1", "localhost", "0.0.0.0") else args.host
        print(f"http://{shown}:{port}/?token={token}", flush=True)
        stopping = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGTERM, signal.SIGINT):
            loop.add_signal_handler(sig, stopping.set)
        await stopping.wait()
    finally:
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        for page in list(studio.pages):
            await page.ws.close()
        if runner is not None:
            await runner.cleanup()
        daemon.close()
        refine.close()
