"""OSC output: the VMC protocol's blendshape bundle and the compact ``/onmodel/face`` message, over UDP.

VMC ("perfect sync" names, i.e. ARKit camelCase): one bundle holding ``/VMC/Ext/Blend/Val (s name)(f value)`` for each
of the 52 shapes followed by ``/VMC/Ext/Blend/Apply``, so a receiver applies a whole face at once and a lost datagram
loses a whole face, never half of one. ``/onmodel/face`` carries 52 corrected floats, then the distance to the manifold
per region of the raw face, then per region of the corrected face (2 + 2 floats with the default model).

The packets are built once with python-osc; per frame only the float32 slots are overwritten in place (their byte
offsets never change), which costs a few microseconds instead of python-osc's tens per message.
"""

from __future__ import annotations

import logging
import socket
from typing import Any

import numpy as np
from pythonosc.osc_bundle_builder import IMMEDIATELY, OscBundleBuilder
from pythonosc.osc_message_builder import OscMessageBuilder

from onmodel.daemon.config import OscTarget
from onmodel.net import is_loopback_host
from onmodel.schema import ARKIT_NAMES, N_CHANNELS

log = logging.getLogger(__name__)

VMC_VAL = "/VMC/Ext/Blend/Val"
VMC_APPLY = "/VMC/Ext/Blend/Apply"
FACE_ADDRESS = "/onmodel/face"
#: Bytes before the first element of an OSC bundle: "#bundle\0" and the 8-byte time tag.
_BUNDLE_HEAD = 16


def build_vmc_bundle(values: np.ndarray) -> bytes:
    """The VMC bundle for ``values`` (52,), built message by message with python-osc (the reference encoding)."""
    bundle = OscBundleBuilder(IMMEDIATELY)
    for name, value in zip(ARKIT_NAMES, values.tolist(), strict=True):
        msg = OscMessageBuilder(VMC_VAL)
        msg.add_arg(name, "s")
        msg.add_arg(float(value), "f")
        bundle.add_content(msg.build())
    bundle.add_content(OscMessageBuilder(VMC_APPLY).build())
    return bundle.build().dgram


def build_face_message(values: np.ndarray, distance_raw: np.ndarray, distance_corrected: np.ndarray) -> bytes:
    """The ``/onmodel/face`` message: 52 + 2R floats, built with python-osc (the reference encoding)."""
    msg = OscMessageBuilder(FACE_ADDRESS)
    for v in np.concatenate([values, distance_raw, distance_corrected]).tolist():
        msg.add_arg(float(v), "f")
    return msg.build().dgram


class VmcEncoder:
    """The VMC bundle with its 52 float slots patched in place. ``encode(values (52,)) -> bytes``."""

    def __init__(self) -> None:
        template = build_vmc_bundle(np.zeros(N_CHANNELS, np.float32))
        offsets, pos = [], _BUNDLE_HEAD
        for name in ARKIT_NAMES:  # each element: int32 size, then the message, whose last 4 bytes are the float
            msg = OscMessageBuilder(VMC_VAL)
            msg.add_arg(name, "s")
            msg.add_arg(0.0, "f")
            size = len(msg.build().dgram)
            pos += 4 + size
            offsets.append(pos - 4)
        self._buf = np.frombuffer(bytearray(template), np.uint8).copy()
        self._slots = (np.asarray(offsets)[:, None] + np.arange(4)).ravel()

    def encode(self, values: np.ndarray) -> bytes:
        self._buf[self._slots] = np.asarray(values, ">f4").view(np.uint8)
        return self._buf.tobytes()


class FaceEncoder:
    """The ``/onmodel/face`` message with its floats patched in place (they sit contiguously at the end)."""

    def __init__(self, n_regions: int) -> None:
        self.n_regions = n_regions
        n = N_CHANNELS + 2 * n_regions
        self._buf = np.frombuffer(bytearray(build_face_message(np.zeros(n, np.float32), np.zeros(0), np.zeros(0))),
                                  np.uint8).copy()
        self._floats = self._buf[-4 * n:].view(">f4")

    def encode(self, values: np.ndarray, distance_raw: np.ndarray, distance_corrected: np.ndarray) -> bytes:
        r = self.n_regions
        self._floats[:N_CHANNELS] = values
        self._floats[N_CHANNELS:N_CHANNELS + r] = distance_raw[:r]
        self._floats[N_CHANNELS + r:] = distance_corrected[:r]
        return self._buf.tobytes()


class OscSender:
    """Sends each corrected face to every target over non-blocking UDP sockets. Never raises on send.

    One socket per address family the targets use. A socket whose targets are all loopback is bound to the loopback
    address (127.0.0.1 or ::1), never to every interface, so nothing off the machine can reach it. A target whose
    host does not resolve counts an error on each send.
    """

    def __init__(self, targets: list[OscTarget], n_regions: int) -> None:
        self.targets = [(t, _resolve(t)) for t in targets]
        self._vmc = VmcEncoder() if any(t.vmc for t in targets) else None
        self._face = FaceEncoder(n_regions) if any(t.face for t in targets) else None
        self._socks: dict[int, socket.socket] = {}
        for family in {addr[0] for _, addr in self.targets if addr is not None}:
            sock = socket.socket(family, socket.SOCK_DGRAM)
            sock.setblocking(False)
            if all(is_loopback_host(str(addr[1][0])) for _, addr in self.targets if addr and addr[0] == family):
                sock.bind(("::1" if family == socket.AF_INET6 else "127.0.0.1", 0))
            self._socks[family] = sock
        self.errors = 0

    def set_regions(self, n_regions: int) -> None:
        """A reloaded model may have another region count: rebuild the face message's layout."""
        if self._face is not None and self._face.n_regions != n_regions:
            self._face = FaceEncoder(n_regions)

    def send(self, values: np.ndarray, distance_raw: np.ndarray, distance_corrected: np.ndarray) -> int:
        """Send one face; returns the number of datagrams that failed (counted in ``errors``, logged by caller)."""
        if not self.targets:
            return 0
        vmc = self._vmc.encode(values) if self._vmc is not None else b""
        face = self._face.encode(values, distance_raw, distance_corrected) if self._face is not None else b""
        failed = 0
        for target, addr in self.targets:
            for wanted, packet in ((target.vmc, vmc), (target.face, face)):
                if not wanted:
                    continue
                if addr is None:
                    failed += 1
                    continue
                try:
                    self._socks[addr[0]].sendto(packet, addr[1])
                except OSError:  # no listener (ICMP refused), full buffer, unresolvable host: a frame lost, not us
                    failed += 1
        self.errors += failed
        return failed

    def bound(self) -> list[tuple[str, int]]:
        """The local (address, port) of each socket."""
        return [sock.getsockname()[:2] for sock in self._socks.values()]

    def close(self) -> None:
        for sock in self._socks.values():
            sock.close()
        self._socks.clear()


def _resolve(target: OscTarget) -> tuple[int, tuple[Any, ...]] | None:
    """(address family, socket address) of ``target``; None when its host does not resolve."""
    try:
        family, _, _, _, sockaddr = socket.getaddrinfo(target.host, target.port, type=socket.SOCK_DGRAM)[0]
    except (OSError, UnicodeError):
        log.warning("OSC target %s:%d does not resolve: its packets are counted as errors", target.host, target.port)
        return None
    return family, sockaddr
