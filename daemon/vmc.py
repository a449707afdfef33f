"""The VMC protocol's performer side (protocol.vmc.info, the Marionette receiving spec), as one OSC bundle per frame.

Each bundle, time tag "immediately", holds in order:

* ``/VMC/Ext/OK (i)1 (i)3 (i)0 (i)1``: model loaded, calibrated, normal calibration mode, tracking OK (v2.7 form);
* ``/VMC/Ext/T (f)seconds``: the sender's time, seconds since it started;
* ``/VMC/Ext/Root/Pos (s)"root" (f)px py pz qx qy qz qw``: the avatar's root (the spec fixes the name "root"),
  at the origin, unrotated (a face tracker does not move the body);
* with a pose, ``/VMC/Ext/Bone/Pos (s)bone (f)px py pz qx qy qz qw`` for ``Head``, ``LeftEye`` and ``RightEye``: local
  rotations in Unity's frame, which the VMC spec prescribes (left-handed: +x the avatar's right, +y up, +z its
  forward). onmodel's frame (:mod:`onmodel.pose`) has +x to the subject's left, so a rotation ``(x, y, z, w)`` is sent
  as ``(x, -y, -z, w)``: the mirror of the x axis. Bone positions are 0: a face tracker knows no bone lengths
  (receivers that apply bone positions need that off; docs/engines.md says where);
* ``/VMC/Ext/Blend/Val (s)name (f)value`` for each blendshape under the target's names, then ``/VMC/Ext/Blend/Apply``.

One datagram, so a receiver applies a whole frame or none of it. Names (``names`` per OSC target): ``arkit``
(camelCase, ``eyeBlinkLeft``), ``perfectsync`` (PascalCase, ``EyeBlinkLeft``: the clip names VMagicMirror's perfect
sync and VRM perfect-sync avatars use; receivers look them up case-sensitively), or a mapping file::

    # ARKit name = the avatar's blendshape name; channels not listed are not sent
    eyeBlinkLeft = Blink_L
    jawOpen = A

The bundle is built once with python-osc; per frame only its float32 slots are overwritten in place.
"""

from __future__ import annotations

from collections.abc import Sequence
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
#: A mapping file names at most 52 channels: larger files are refused before they are read.
MAX_NAMES_FILE_BYTES = 64 << 10
#: Longest name sent (UTF-8 bytes): 52 names of this length keep a frame's bundle well inside one UDP datagram.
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


def vmc_messages(names: Names, values: Sequence[float], pose: Pose | None, t_s: float) -> list[OscMessageBuilder]:
    """The bundle's messages, python-osc builders; float arguments come after the others (PatchedBundle's rule)."""
    def message(address: str, *args: tuple[str, str | int | float]) -> OscMessageBuilder:
        msg = OscMessageBuilder(address)
        for kind, value in args:
            msg.add_arg(value, kind)
        return msg

    def transform(address: str, name: str, rotation: Sequence[float]) -> OscMessageBuilder:
        return message(address, ("s", name), *(("f", float(v)) for v in (0.0, 0.0, 0.0, *rotation)))

    msgs = [message(VMC_OK, *(("i", v) for v in OK_STATE)), message(VMC_TIME, ("f", float(t_s))),
            transform(VMC_ROOT, "root", (0.0, 0.0, 0.0, 1.0))]
    if pose is not None:
        for bone, q in zip(POSE_BONES, (pose.head_rotation, pose.left_eye, pose.right_eye), strict=True):
            msgs.append(transform(VMC_BONE, bone, unity_rotation(q)))
    msgs += [message(VMC_VAL, ("s", name), ("f", float(values[i]))) for i, name in names]
    msgs.append(message(VMC_APPLY))
    return msgs


def build_vmc_bundle(values: np.ndarray, names: Names | None = None, pose: Pose | None = None,
                     t_s: float = 0.0) -> bytes:
    """The VMC bundle of one frame, built message by message with python-osc (the reference encoding)."""
    bundle = OscBundleBuilder(IMMEDIATELY)
    for msg in vmc_messages(names if names is not None else blendshape_names("arkit"), values.tolist(), pose, t_s):
        bundle.add_content(msg.build())
    return bundle.build().dgram


class PatchedBundle:
    """An OSC bundle of ``msgs`` built once; :attr:`floats` (every float argument, in message order) is written into
    its bytes by :meth:`encode`. Each message's float arguments must come after its others."""

    def __init__(self, msgs: list[OscMessageBuilder]) -> None:
        bundle = OscBundleBuilder(IMMEDIATELY)
        slots, pos = [], _BUNDLE_HEAD
        for msg in msgs:
            dgram = msg.build().dgram
            n_floats = sum(1 for kind, _ in msg.args if kind == "f")
            first = pos + 4 + len(dgram) - 4 * n_floats  # after the element's int32 size, the trailing floats
            slots.append((first + 4 * np.arange(n_floats)[:, None] + np.arange(4)).ravel())
            pos += 4 + len(dgram)
            bundle.add_content(msg.build())
        self._buf = np.frombuffer(bytearray(bundle.build().dgram), np.uint8).copy()
        self._slots = np.concatenate(slots)
        self.floats = np.zeros(len(self._slots) // 4, ">f4")
        self.floats[:] = np.frombuffer(self._buf[self._slots].tobytes(), ">f4")  # the values it was built with

    def encode(self) -> bytes:
        self._buf[self._slots] = self.floats.view(np.uint8)
        return self._buf.tobytes()


class VmcEncoder:
    """The VMC bundle with its float slots patched in place. ``encode(values (52,), pose, t_s) -> bytes``."""

    def __init__(self, names: Names | None = None) -> None:
        self.names = names if names is not None else blendshape_names("arkit")
        self._channels = np.array([i for i, _ in self.names], np.intp)
        zeros = [0.0] * len(ARKIT_NAMES)
        # float layout: T, root (7), [3 bones x 7], values; the root and the bones' positions stay as built
        self._plain = PatchedBundle(vmc_messages(self.names, zeros, None, 0.0))
        self._posed = PatchedBundle(vmc_messages(self.names, zeros, Pose(), 0.0))

    def encode(self, values: np.ndarray, pose: Pose | None = None, t_s: float = 0.0) -> bytes:
        bundle = self._plain if pose is None else self._posed
        f = bundle.floats
        f[0] = t_s
        if pose is not None:
            for k, q in enumerate((pose.head_rotation, pose.left_eye, pose.right_eye)):
                at = 8 + 7 * k
                f[at + 3:at + 7] = unity_rotation(q)
        f[-len(self._channels):] = values[self._channels]
        return bundle.encode()
