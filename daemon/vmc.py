"""The VMC protocol's performer side (protocol.vmc.info, the Marionette receiving spec), as one OSC bundle per frame.

Each bundle, time tag "immediately", holds in order:

* ``/VMC/Ext/OK (i)1 (i)3 (i)0 (i)1``: model loaded, calibrated, normal calibration mode, tracking OK (v2.7 form);
* ``/VMC/Ext/T (f)seconds``: the sender's time, seconds since it started;
* ``/VMC/Ext/Root/Pos (s)"root" (f)px py pz qx qy qz qw``: the avatar's root (the spec fixes the name "root"),
  at the origin, unrotated (a face tracker does not move the body);
* with a pose, ``/VMC/Ext/Bone/Pos (s)bone (f)px py pz qx qy qz qw`` for ``Head``, ``LeftEye`` and ``RightEye``: local
  rotations in Unity's frame, which the VMC spec prescribes (left-handed: +x the avatar's right, +y up, +z its
  forward). onmodel's frame (:mod:`onmodel.pose`) has +x to the subject's left, so a rotation ``(x, y, z, w)`` is sent
  as ``(x, -y, -z, w)``: the mirror of the x axis. A face tracker knows no bone lengths, but receivers that apply bone
  positions (EVMC4U's default) would pull a head sent at 0 onto its neck: so the positions are those of a typical
  adult humanoid (:data:`DEFAULT_BONE_POSITIONS`, metres in the parent bone's frame), which an OSC target's
  ``bone_positions`` overrides with its avatar's own;
* ``/VMC/Ext/Blend/Val (s)name (f)value`` for each blendshape under the target's names, then ``/VMC/Ext/Blend/Apply``.

A frame is 2.7-2.9 kB, over an Ethernet MTU: one datagram that size travels as IP fragments, and one lost fragment
loses the whole frame. So it is split into bundles of at most :data:`MAX_DATAGRAM_BYTES` each, sent in order, the
messages in the order above: receivers collect the values and apply them on ``/VMC/Ext/Blend/Apply``, which comes
last, so a frame still takes effect whole (or a lost bundle's values wait for the next frame's). Names (``names``
per OSC target): ``arkit``
(camelCase, ``eyeBlinkLeft``), ``perfectsync`` (PascalCase, ``EyeBlinkLeft``: the clip names VMagicMirror's perfect
sync and VRM perfect-sync avatars use; receivers look them up case-sensitively), or a mapping file::

    # ARKit name = the avatar's blendshape name; channels not listed are not sent
    eyeBlinkLeft = Blink_L
    jawOpen = A

The bundles are built once with python-osc; per frame only their float32 slots are overwritten in place.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from pythonosc.osc_bundle_builder import IMMEDIATELY, OscBundleBuilder
from pythonosc.osc_message_builder import OscMessageBuilder

from onmodel.errors import ConfigError
from onmodel.files import read_regular
from onmodel.pose import Pose
from onmodel.schema import ARKIT_NAMES, INDEX, LIVELINK_NAMES

VMC_OK = "/VMC/Ext/OK"
VMC_TIME = "/VMC/Ext/T"
VMC_ROOT = "/VMC/Ext/Root/Pos"
VMC_BONE = "/VMC/Ext/Bone/Pos"
VMC_VAL = "/VMC/Ext/Blend/Val"
VMC_APPLY = "/VMC/Ext/Blend/Apply"
#: /VMC/Ext/OK arguments: loaded, calibration state (3 = calibrated), calibration mode (0 = normal), tracking (1 = ok).
OK_STATE = (1, 3, 0, 1)
#: The bones a pose drives, Unity HumanBodyBones names, in the order of their messages.
POSE_BONES = ("Head", "LeftEye", "RightEye")
NAMINGS = ("arkit", "perfectsync")
#: Bytes before the first element of an OSC bundle: "#bundle\0" and the 8-byte time tag.
_BUNDLE_HEAD = 16
#: Largest datagram sent: under a 1,500-byte Ethernet MTU less the IPv6 and UDP headers (48 bytes) and tunnel
#: overheads (VPNs, PPPoE), so no frame travels as IP fragments.
MAX_DATAGRAM_BYTES = 1400
#: Local bone positions (metres, the parent bone's frame, Unity's axes) of a typical adult humanoid: Head above the
#: Neck; each eye above and in front of the Head bone, on its side. An OSC target's ``bone_positions`` overrides them.
DEFAULT_BONE_POSITIONS: dict[str, tuple[float, float, float]] = {
    "Head": (0.0, 0.09, 0.01),
    "LeftEye": (-0.031, 0.065, 0.075),
    "RightEye": (0.031, 0.065, 0.075),
}
#: (x, y, z) per bone of :data:`POSE_BONES`.
BonePositions = Mapping[str, tuple[float, float, float]]
#: A mapping file names at most 52 channels: larger files are refused before they are read.
MAX_NAMES_FILE_BYTES = 64 << 10
#: Longest name sent (UTF-8 bytes): its message fits one datagram of MAX_DATAGRAM_BYTES with room to spare.
MAX_NAME_BYTES = 255

#: (channel index, name sent) pairs, in the order the bundle carries them.
Names = tuple[tuple[int, str], ...]


def blendshape_names(spec: str) -> Names:
    """The (channel, name) pairs of ``arkit``, ``perfectsync`` or a mapping file; ConfigError naming file and line."""
    if spec == "arkit":
        return tuple(enumerate(ARKIT_NAMES))
    if spec == "perfectsync":
        return tuple((i, LIVELINK_NAMES[n]) for i, n in enumerate(ARKIT_NAMES))
    return _read_mapping(Path(spec))


def _read_mapping(path: Path) -> Names:
    """The pairs of a mapping file: a regular file (a FIFO or ``/dev/zero`` is refused unread) of at most
    :data:`MAX_NAMES_FILE_BYTES`, names of at most :data:`MAX_NAME_BYTES`."""
    if not path.exists():
        raise ConfigError(f"VMC names {str(path)!r}: neither 'arkit', 'perfectsync' nor an existing mapping file")
    raw = read_regular(path, lambda problem: ConfigError(f"{path}: {problem}"), MAX_NAMES_FILE_BYTES)
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as err:
        raise ConfigError(f"{path}: not UTF-8 text (byte {err.start})") from None
    seen: dict[int, int] = {}  # channel -> line
    sent: dict[str, int] = {}  # name sent -> line
    pairs: list[tuple[int, str]] = []
    for number, line in enumerate(text.splitlines(), 1):
        content = line.split("#", 1)[0].strip()
        if not content:
            continue
        arkit, sep, name = (part.strip() for part in content.partition("="))
        where = f"{path}:{number}"
        if not sep or not arkit or not name:
            raise ConfigError(f"{where}: expected 'arkitName = avatarName', got {line.strip()!r}")
        if arkit not in INDEX:
            raise ConfigError(f"{where}: {arkit!r} is not an ARKit blendshape name (e.g. 'eyeBlinkLeft')")
        if "\x00" in name:
            raise ConfigError(f"{where}: the name for {arkit} holds a NUL byte")
        if len(name.encode()) > MAX_NAME_BYTES:
            raise ConfigError(f"{where}: the name for {arkit} is {len(name.encode())} bytes, more than the "
                              f"{MAX_NAME_BYTES} a VMC name may have")
        channel = INDEX[arkit]
        if channel in seen:
            raise ConfigError(f"{where}: {arkit} is already mapped on line {seen[channel]}")
        if name in sent:
            raise ConfigError(f"{where}: {name!r} is already the name of another channel on line {sent[name]}")
        seen[channel], sent[name] = number, number
        pairs.append((channel, name))
    if not pairs:
        raise ConfigError(f"{path}: maps no channel (lines are 'arkitName = avatarName')")
    return tuple(sorted(pairs))


def unity_rotation(q: Sequence[float]) -> tuple[float, float, float, float]:
    """A rotation of onmodel's frame as Unity's left-handed frame writes it (the x axis mirrored)."""
    x, y, z, w = q
    return (x, -y, -z, w)


def bone_positions(overrides: Mapping[str, Sequence[float]] | None = None) -> dict[str, tuple[float, float, float]]:
    """:data:`DEFAULT_BONE_POSITIONS` with ``overrides`` (bone name -> (x, y, z)) in place of the bones it names."""
    positions = dict(DEFAULT_BONE_POSITIONS)
    for bone, xyz in (overrides or {}).items():
        x, y, z = (float(v) for v in xyz)
        positions[bone] = (x, y, z)
    return positions


def vmc_messages(names: Names, values: Sequence[float], pose: Pose | None, t_s: float,
                 positions: BonePositions | None = None) -> list[OscMessageBuilder]:
    """A frame's messages, python-osc builders; float arguments come after the others (PatchedBundle's rule)."""
    def message(address: str, *args: tuple[str, str | int | float]) -> OscMessageBuilder:
        msg = OscMessageBuilder(address)
        for kind, value in args:
            msg.add_arg(value, kind)
        return msg

    def transform(address: str, name: str, position: Sequence[float], rotation: Sequence[float]) -> OscMessageBuilder:
        return message(address, ("s", name), *(("f", float(v)) for v in (*position, *rotation)))

    positions = positions if positions is not None else DEFAULT_BONE_POSITIONS
    msgs = [message(VMC_OK, *(("i", v) for v in OK_STATE)), message(VMC_TIME, ("f", float(t_s))),
            transform(VMC_ROOT, "root", (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))]
    if pose is not None:
        for bone, q in zip(POSE_BONES, (pose.head_rotation, pose.left_eye, pose.right_eye), strict=True):
            msgs.append(transform(VMC_BONE, bone, positions[bone], unity_rotation(q)))
    msgs += [message(VMC_VAL, ("s", name), ("f", float(values[i]))) for i, name in names]
    msgs.append(message(VMC_APPLY))
    return msgs


def split_bundles(sizes: Sequence[int], limit: int = MAX_DATAGRAM_BYTES) -> list[range]:
    """Consecutive runs of messages (by their encoded sizes), each run a bundle of at most ``limit`` bytes, filled in
    order. A message too big for any bundle (a mapping file's very long name) travels alone in one over the limit."""
    runs: list[range] = []
    start, size = 0, _BUNDLE_HEAD
    for i, n in enumerate(sizes):
        if i > start and size + 4 + n > limit:
            runs.append(range(start, i))
            start, size = i, _BUNDLE_HEAD
        size += 4 + n
    runs.append(range(start, len(sizes)))
    return runs


def build_vmc_bundles(values: np.ndarray, names: Names | None = None, pose: Pose | None = None, t_s: float = 0.0,
                      positions: BonePositions | None = None, limit: int = MAX_DATAGRAM_BYTES) -> list[bytes]:
    """The VMC datagrams of one frame, built message by message with python-osc (the reference encoding)."""
    built = [m.build() for m in vmc_messages(names if names is not None else blendshape_names("arkit"),
                                             values.tolist(), pose, t_s, positions)]
    out = []
    for run in split_bundles([len(m.dgram) for m in built], limit):
        bundle = OscBundleBuilder(IMMEDIATELY)
        for i in run:
            bundle.add_content(built[i])
        out.append(bundle.build().dgram)
    return out


class PatchedBundle:
    """OSC bundles of ``msgs`` built once (split at ``limit`` bytes; None: one bundle); :attr:`floats` (every float
    argument, in message order) is written into their bytes by :meth:`encode_all`. Each message's float arguments
    must come after its others."""

    def __init__(self, msgs: list[OscMessageBuilder], limit: int | None = None) -> None:
        built = [msg.build() for msg in msgs]
        n_floats = [sum(1 for kind, _ in msg.args if kind == "f") for msg in msgs]
        runs = split_bundles([len(b.dgram) for b in built], limit) if limit else [range(len(msgs))]
        #: per datagram: its bytes, the byte offsets of its float slots, and its floats' range in :attr:`floats`
        self._parts: list[tuple[np.ndarray, np.ndarray, int, int]] = []
        first_float = 0
        for run in runs:
            bundle = OscBundleBuilder(IMMEDIATELY)
            offsets: list[np.ndarray] = []
            pos = _BUNDLE_HEAD
            for i in run:
                dgram = built[i].dgram
                first = pos + 4 + len(dgram) - 4 * n_floats[i]  # after the element's int32 size, the trailing floats
                offsets.append((first + 4 * np.arange(n_floats[i])[:, None] + np.arange(4)).ravel())
                pos += 4 + len(dgram)
                bundle.add_content(built[i])
            buf = np.frombuffer(bytearray(bundle.build().dgram), np.uint8).copy()
            count = sum(n_floats[i] for i in run)
            self._parts.append((buf, np.concatenate(offsets), first_float, first_float + count))
            first_float += count
        self.floats = np.zeros(first_float, ">f4")
        for buf, slots, lo, hi in self._parts:  # the values it was built with
            self.floats[lo:hi] = np.frombuffer(buf[slots].tobytes(), ">f4")

    def encode_all(self) -> list[bytes]:
        """Every datagram, in order."""
        out = []
        for buf, slots, lo, hi in self._parts:
            buf[slots] = self.floats[lo:hi].view(np.uint8)
            out.append(buf.tobytes())
        return out

    def encode(self) -> bytes:
        """The one datagram of a bundle built without a limit."""
        (data,) = self.encode_all()
        return data


class VmcEncoder:
    """A frame's VMC datagrams with their float slots patched in place.
    ``encode(values (52,), pose, t_s) -> [bytes, ...]``, each at most :data:`MAX_DATAGRAM_BYTES`."""

    def __init__(self, names: Names | None = None, positions: BonePositions | None = None,
                 limit: int = MAX_DATAGRAM_BYTES) -> None:
        self.names = names if names is not None else blendshape_names("arkit")
        self.positions = dict(positions) if positions is not None else dict(DEFAULT_BONE_POSITIONS)
        self._channels = np.array([i for i, _ in self.names], np.intp)
        zeros = [0.0] * len(ARKIT_NAMES)
        # float layout: T, root (7), [3 bones x 7], values; the root and the bones' positions stay as built
        self._plain = PatchedBundle(vmc_messages(self.names, zeros, None, 0.0, self.positions), limit)
        self._posed = PatchedBundle(vmc_messages(self.names, zeros, Pose(), 0.0, self.positions), limit)

    def encode(self, values: np.ndarray, pose: Pose | None = None, t_s: float = 0.0) -> list[bytes]:
        bundle = self._plain if pose is None else self._posed
        f = bundle.floats
        f[0] = t_s
        if pose is not None:
            for k, q in enumerate((pose.head_rotation, pose.left_eye, pose.right_eye)):
                at = 8 + 7 * k
                f[at + 3:at + 7] = unity_rotation(q)
        f[len(f) - len(self._channels):] = values[self._channels]
        return bundle.encode_all()
