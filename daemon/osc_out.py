"""OSC output over UDP: the VMC protocol's bundles (:mod:`onmodel.daemon.vmc`) and the compact ``/onmodel/face``
message (off by default: a VMC receiver does not expect it; ``face = true`` on a target sends it).

``/onmodel/face`` carries 52 corrected floats, then the distance to the manifold per region of the raw face, then per
region of the corrected face (2 + 2 floats with the default model).

The packets are built once with python-osc; per frame only the float32 slots are overwritten in place (their byte
offsets never change), which costs a few microseconds instead of python-osc's tens per message.
"""

from __future__ import annotations

import logging
import time

import numpy as np
from pythonosc.osc_message_builder import OscMessageBuilder

from onmodel.daemon.config import OscTarget
from onmodel.daemon.response import Responses
from onmodel.daemon.udp_target import UdpTarget
from onmodel.daemon.vmc import VmcEncoder, blendshape_names, bone_positions
from onmodel.pose import Pose
from onmodel.schema import N_CHANNELS

log = logging.getLogger(__name__)

FACE_ADDRESS = "/onmodel/face"


def build_face_message(values: np.ndarray, distance_raw: np.ndarray, distance_corrected: np.ndarray) -> bytes:
    """The ``/onmodel/face`` message: 52 + 2R floats, built with python-osc (the reference encoding)."""
    msg = OscMessageBuilder(FACE_ADDRESS)
    for v in np.concatenate([values, distance_raw, distance_corrected]).tolist():
        msg.add_arg(float(v), "f")
    return msg.build().dgram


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
    """Sends each corrected face to every target, each on its own UDP socket (:class:`UdpTarget`: a target with
    nothing listening is said once), shaped by the target's response (``responses``). Never raises on send."""

    def __init__(self, targets: list[OscTarget], n_regions: int, responses: Responses | None = None) -> None:
        self.targets = [(t, UdpTarget(t.host, t.port, "OSC")) for t in targets]
        self.responses = responses if responses is not None else Responses({})
        # one encoder per naming and set of bone positions, shared by the targets that agree on both
        self._vmc = {self._vmc_key(t): VmcEncoder(blendshape_names(t.names), bone_positions(t.bone_positions))
                     for t in targets if t.vmc}
        self._face = FaceEncoder(n_regions) if any(t.face for t in targets) else None
        self._t0_ns: int | None = None
        self.errors = 0

    @staticmethod
    def _vmc_key(target: OscTarget) -> tuple[str, tuple[tuple[str, tuple[float, ...]], ...]]:
        return target.names, tuple(sorted((b, tuple(p)) for b, p in target.bone_positions.items()))

    def set_regions(self, n_regions: int) -> None:
        """A reloaded model may have another region count: rebuild the face message's layout."""
        if self._face is not None and self._face.n_regions != n_regions:
            self._face = FaceEncoder(n_regions)

    def send(self, values: np.ndarray, distance_raw: np.ndarray, distance_corrected: np.ndarray,
             pose: Pose | None = None, t_ns: int | None = None) -> int:
        """Send one face; returns the number of datagrams that failed (counted in ``errors``, logged by caller).
        A target with nothing listening is not a failure of ours: its refusals are counted and said per target.

        ``t_ns`` (default: now) stamps ``/VMC/Ext/T`` as seconds since the first frame sent.
        """
        if not self.targets:
            return 0
        t_ns = time.time_ns() if t_ns is None else t_ns
        if self._t0_ns is None:
            self._t0_ns = t_ns
        t_s = (t_ns - self._t0_ns) / 1e9
        errors_before = sum(udp.errors for _, udp in self.targets)
        # per response: the face and pose it makes, once per frame
        shaped: dict[str | None, tuple[np.ndarray, Pose | None]] = {}
        for target, udp in self.targets:
            if target.response not in shaped:
                shaped[target.response] = (self.responses.shaped(target.response, values),
                                           self.responses.shaped_pose(target.response, pose))
            face, target_pose = shaped[target.response]
            if target.vmc:
                for datagram in self._vmc[self._vmc_key(target)].encode(face, target_pose, t_s):
                    udp.send(datagram)
            if target.face and self._face is not None:
                udp.send(self._face.encode(face, distance_raw, distance_corrected))
        failed = sum(udp.errors for _, udp in self.targets) - errors_before
        self.errors += failed
        return failed

    def bound(self) -> list[tuple[str, int]]:
        """The local (address, port) of each target's socket."""
        return [b for _, udp in self.targets if (b := udp.bound()) is not None]

    def report(self) -> list[dict[str, object]]:
        """Per target: datagrams sent, refused (nothing listening), failed otherwise, and whether it listens."""
        return [udp.report() for _, udp in self.targets]

    def close(self) -> None:
        for _, udp in self.targets:
            udp.close()
