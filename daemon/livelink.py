"""Unreal Live Link output: the Live Link Face app's UDP packets, so Unreal takes onmodel for an iPhone.

The packet is the one Unreal's AppleARKitFaceSupport plugin reads (``FAppleARKitLiveLinkRemoteListener``, packet
version 6), serialised in network byte order (big-endian) as ``FNboSerializeToBuffer`` writes it::

    u8      6                     packet version
    i32, …  device id             length, then the UTF-8 bytes (no terminator): a UUID, 36 characters
    i32, …  subject name          length, then the UTF-8 bytes: the subject Live Link lists
    i32     frame number          FQualifiedFrameTime: the frame of the capture time of day (UTC) at 60 fps,
    f32     sub-frame             the fraction of that frame,
    i32 i32 60, 1                 and the frame rate, numerator and denominator
    u8      61                    value count
    f32[61] values                the 52 ARKit weights in Apple's order, then HeadYaw, HeadPitch, HeadRoll,
                                  LeftEyeYaw, LeftEyePitch, LeftEyeRoll, RightEyeYaw, RightEyePitch, RightEyeRoll
                                  (radians, the app's signs: :mod:`onmodel.livelink_pose`; 0 without a pose)

The device id is derived from the subject name (a UUID-5), so a restarted daemon is the same device to Unreal.
"""

from __future__ import annotations

import struct
import uuid

import numpy as np

from onmodel.daemon.config import LiveLinkTarget
from onmodel.daemon.response import Responses
from onmodel.daemon.udp_target import UdpTarget
from onmodel.livelink_pose import livelink_angles
from onmodel.pose import Pose
from onmodel.schema import N_CHANNELS

PACKET_VERSION = 6
FRAME_RATE = 60
N_VALUES = N_CHANNELS + 9
_DEVICE_NAMESPACE = uuid.UUID("6f6e6d6f-6465-4c2d-8c69-76656c696e6b")
_TIME = struct.Struct(">ifii")
_DAY_NS = 86400 * 10**9


def device_id(subject: str) -> str:
    """The 36-character device id Unreal sees for ``subject``: stable across restarts, distinct per subject."""
    return str(uuid.uuid5(_DEVICE_NAMESPACE, subject))


def frame_time(t_ns: int) -> tuple[int, float]:
    """(frame number, sub-frame) of a Unix time: the frame of its time of day (UTC) at 60 fps."""
    frames, rest = divmod(t_ns % _DAY_NS * FRAME_RATE, 10**9)
    return int(frames), rest / 1e9


class LiveLinkEncoder:
    """Live Link Face packets for one subject. ``encode(values (52,), pose, t_ns) -> bytes``."""

    def __init__(self, subject: str) -> None:
        def string(text: str) -> bytes:
            data = text.encode("utf-8")
            return struct.pack(">i", len(data)) + data

        self.subject = subject
        head = bytes([PACKET_VERSION]) + string(device_id(subject)) + string(subject)
        self._time_at = len(head)
        self._buf = bytearray(head + bytes(_TIME.size) + bytes([N_VALUES]) + bytes(4 * N_VALUES))
        self._values = np.frombuffer(self._buf, ">f4", N_VALUES, self._time_at + _TIME.size + 1)

    def encode(self, values: np.ndarray, pose: Pose | None, t_ns: int) -> bytes:
        frame, sub = frame_time(t_ns)
        _TIME.pack_into(self._buf, self._time_at, frame, sub, FRAME_RATE, 1)
        self._values[:N_CHANNELS] = values
        self._values[N_CHANNELS:] = livelink_angles(pose)
        return bytes(self._buf)


class LiveLinkSender:
    """Sends each corrected face to every Live Link target, shaped by the target's response (``responses``).
    Never raises on send."""

    def __init__(self, targets: list[LiveLinkTarget], responses: Responses | None = None) -> None:
        self.targets = [(LiveLinkEncoder(t.subject), UdpTarget(t.host, t.port, "Live Link"), t.response)
                        for t in targets]
        self.responses = responses if responses is not None else Responses({})

    def send(self, values: np.ndarray, pose: Pose | None, t_ns: int) -> int:
        """Send one frame to every target; returns the number of datagrams not sent."""
        return sum(not udp.send(enc.encode(self.responses.shaped(response, values),
                                           self.responses.shaped_pose(response, pose), t_ns))
                   for enc, udp, response in self.targets)

    def report(self) -> list[dict[str, object]]:
        return [{**udp.report(), "subject": enc.subject} for enc, udp, _ in self.targets]

    def close(self) -> None:
        for _, udp, _ in self.targets:
            udp.close()
