"""Child ``onmodel`` processes of a launcher (``onmodel up``, ``onmodel studio``) that die with it.

Each child runs in its own session, so Ctrl-C reaches the launcher alone and it stops them in order. Should the
launcher die without that chance (kill -9, a crash), Linux sends each child SIGTERM itself (``PR_SET_PDEATHSIG``),
so none is left serving.
"""

from __future__ import annotations

import ctypes
import logging
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from typing import Any

import zmq

from onmodel import rpc
from onmodel.errors import DeviceError, RequestError, RequestTimeout
from onmodel.net import JsonRequester

log = logging.getLogger(__name__)

#: prctl(2) option: the signal the kernel sends a process when the thread that forked it exits.
PR_SET_PDEATHSIG = 1


def spawn(args: list[str], **popen: Any) -> subprocess.Popen[bytes]:
    """``onmodel ARGS`` in its own session, dying with the caller (call from the main thread: see
    _die_with_parent). ``popen`` goes to :class:`subprocess.Popen` (``stdout=...``)."""
    return subprocess.Popen([sys.executable, "-m", "onmodel.cli", *args], start_new_session=True,
                            preexec_fn=_die_with_parent(), **popen)


def answers(endpoint: str, op: str, timeout_s: float,
            configure: Callable[[zmq.Socket], None] | None = None) -> dict[str, Any] | None:
    """The reply to ``op`` at ``endpoint``, or None when nothing there answers it. ``configure`` sets up the
    socket before it connects (CURVE keys, for a service on a remote bind)."""
    with JsonRequester(endpoint, timeout_s, configure=configure) as req:
        try:
            return rpc.check_reply(req.request(rpc.request(op)))
        except (RequestTimeout, RequestError):
            return None


def wait_until_up(endpoint: str, op: str, proc: subprocess.Popen[bytes], what: str,
                  timeout_s: float, configure: Callable[[zmq.Socket], None] | None = None) -> dict[str, Any]:
    """The first reply to ``op`` from the service ``proc`` starts at ``endpoint``; DeviceError if ``proc`` exits
    first or nothing answers within ``timeout_s``. ``configure`` as for :func:`answers`."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise DeviceError(f"the {what} exited with status {proc.returncode} while starting (see above)")
        reply = answers(endpoint, op, 0.5, configure)
        if reply is not None:
            return reply
    raise DeviceError(f"the {what} did not answer at {endpoint} within {timeout_s:g} s")


def stop(proc: subprocess.Popen[Any], name: str, timeout_s: float = 5.0) -> int:
    """SIGTERM ``proc``, SIGKILL it if it has not gone within ``timeout_s``; its exit status."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            log.warning("%s did not stop within %g s of SIGTERM: killing it", name, timeout_s)
            proc.kill()
            proc.wait()
    return int(proc.returncode)


def _die_with_parent() -> Callable[[], None] | None:
    """A ``preexec_fn`` that has Linux SIGTERM the child when the caller dies; None where prctl is not to be had.

    The kernel ties the death signal to the thread that forked, so children are spawned from the launcher's main
    thread, which lives as long as it does. prctl is looked up here, before the fork, so the child only makes the call.
    """
    if not sys.platform.startswith("linux"):
        return None
    try:
        prctl = ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        log.warning("prctl is unavailable: children will outlive their launcher if it is killed")
        return None
    parent, sig = os.getpid(), int(signal.SIGTERM)

    def preexec() -> None:
        # Until the exec the child still has the launcher's SIGTERM handler, which would swallow the death signal.
        signal.signal(sig, signal.SIG_DFL)
        prctl(PR_SET_PDEATHSIG, sig)
        if os.getppid() != parent:  # the launcher died between the fork and the prctl: the signal would never come
            os._exit(1)

    return preexec
