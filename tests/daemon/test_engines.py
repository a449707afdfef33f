"""The engines' protocols, read by decoders that are not ours: pylivelinkface (Live Link Face packets), vmcp on
osc4py3 (VMC semantics), oscpy and liblo's oscdump (OSC); from the encoders up to the daemon as a real process."""

from __future__ import annotations

import logging
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from oscpy.parser import read_packet
from pylivelinkface.pylivelinkface import FaceBlendShape, PyLiveLinkFace
from vmcp.events import (
    BlendShapeApplyEvent,
    BlendShapeEvent,
    BoneTransformEvent,
    RelativeTimeEvent,
    RootTransformEvent,
    StateEvent,
)
from vmcp.facades import on_receive
from vmcp.osc import OSC
from vmcp.osc.backend.osc4py3 import as_eventloop
from vmcp.typing import Bone, Quaternion

from onmodel.daemon import udp_target
from onmodel.daemon.config import LiveLinkTarget, OscTarget, load_config
from onmodel.daemon.livelink import LiveLinkEncoder, LiveLinkSender, device_id, frame_time
from onmodel.daemon.osc_out import OscSender
from onmodel.daemon.udp_target import UdpTarget
from onmodel.daemon.vmc import DEFAULT_BONE_POSITIONS, MAX_DATAGRAM_BYTES, POSE_BONES, VmcEncoder, blendshape_names
from onmodel.errors import ConfigError, SecurityError
from onmodel.livelink_pose import livelink_angles
from onmodel.paths import bundled_takes
from onmodel.pose import Pose
from onmodel.schema import ARKIT_NAMES, LIVELINK_NAMES
from onmodel.takes import read_take
from tests.daemon.daemon_helpers import Daemon, wait_for

X = np.linspace(0, 1, 52, dtype=np.float32)
POSE = Pose.from_euler((0.3, 0.2, 0.1), (0.25, -0.1, 0.0), (0.2, -0.1, 0.0))
T_NS = 1_700_000_123_456_789_012


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _receiver() -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(5.0)
    return sock


# --- Live Link

def _decoded(data: bytes) -> PyLiveLinkFace:
    found, face = PyLiveLinkFace.decode(data)
    assert found
    return face


def test_pylivelinkface_decodes_our_packet_as_a_live_link_face_frame() -> None:
    data = LiveLinkEncoder("MyFace").encode(X, POSE, T_NS)
    face = _decoded(data)
    assert face.name == "MyFace" and face.fps == 60 and face._denominator == 1
    assert face.uuid == "$" + device_id("MyFace")  # its "$" is our big-endian length byte 36 (see the module doc)
    frame, sub = frame_time(T_NS)
    assert face._frames == frame and face._sub_frame == pytest.approx(sub, abs=1e-6)
    values = np.array([face.get_blendshape(FaceBlendShape(i)) for i in range(61)])
    np.testing.assert_allclose(values[:52], X, atol=1e-7)
    assert [FaceBlendShape(i).name for i in range(52)] == [LIVELINK_NAMES[n] for n in ARKIT_NAMES]
    np.testing.assert_allclose(values[52:], livelink_angles(POSE), atol=1e-6)
    assert FaceBlendShape(52).name == "HeadYaw" and FaceBlendShape(60).name == "RightEyeRoll"
    assert not _decoded(LiveLinkEncoder("x").encode(X, None, T_NS)).get_blendshape(FaceBlendShape.HeadYaw)


def test_the_sender_reaches_a_udp_listener_per_target_with_its_subject() -> None:
    a, b = _receiver(), _receiver()
    sender = LiveLinkSender([LiveLinkTarget("127.0.0.1", a.getsockname()[1], "left"),
                             LiveLinkTarget("127.0.0.1", b.getsockname()[1], "right")])
    try:
        assert sender.send(X, POSE, T_NS) == 0
        assert _decoded(a.recv(4096)).name == "left" and _decoded(b.recv(4096)).name == "right"
        assert [r["subject"] for r in sender.report()] == ["left", "right"]
    finally:
        sender.close()
        a.close()
        b.close()


# --- VMC

def _vmc_events(datagrams: bytes | list[bytes]) -> list[object]:
    """oscpy parses each bundle; vmcp's events check each message against the VMC specification."""
    if isinstance(datagrams, list):
        return [e for d in datagrams for e in _vmc_events(d)]
    data = datagrams
    kinds = {"/VMC/Ext/OK": StateEvent, "/VMC/Ext/T": RelativeTimeEvent, "/VMC/Ext/Root/Pos": RootTransformEvent,
             "/VMC/Ext/Bone/Pos": BoneTransformEvent, "/VMC/Ext/Blend/Val": BlendShapeEvent,
             "/VMC/Ext/Blend/Apply": BlendShapeApplyEvent}
    events = []
    for address, _, values, _ in read_packet(data):
        args = tuple(v.decode() if isinstance(v, bytes) else v for v in values)
        events.append(kinds[address.decode()].from_message_data("test", address.decode(), args))
    return events


@pytest.mark.parametrize("spec", ["arkit", "perfectsync"])
def test_oscpy_and_vmcp_read_a_complete_vmc_frame(spec: str) -> None:
    events = _vmc_events(VmcEncoder(blendshape_names(spec)).encode(X, POSE, 12.5))
    state, t, root, *bones = events[:6]
    assert isinstance(state, StateEvent) and state.model_state.value == 1 and state.tracking_state.value == 1
    assert isinstance(t, RelativeTimeEvent) and t.delta == pytest.approx(12.5)
    assert isinstance(root, RootTransformEvent) and (root.rotation.w, root.position.x) == (1.0, 0.0)
    assert [b.joint for b in bones] == [Bone.HEAD, Bone.LEFT_EYE, Bone.RIGHT_EYE]
    # a typical humanoid's local positions, not 0 (which pulls the head onto the neck in EVMC4U)
    for b, name in zip(bones, POSE_BONES, strict=True):
        assert (b.position.x, b.position.y, b.position.z) == pytest.approx(DEFAULT_BONE_POSITIONS[name])
    assert bones[0].position.y > 0.05 and bones[1].position.x < 0 < bones[2].position.x and bones[1].position.z > 0
    blends = [e for e in events if isinstance(e, BlendShapeEvent)]
    expected = ARKIT_NAMES if spec == "arkit" else tuple(LIVELINK_NAMES[n] for n in ARKIT_NAMES)
    assert [e.key for e in blends] == list(expected)
    np.testing.assert_allclose([e.value for e in blends], X, atol=1e-7)
    assert isinstance(events[-1], BlendShapeApplyEvent) and len(events) == 6 + 52 + 1
    assert len(_vmc_events(VmcEncoder().encode(X))) == 3 + 52 + 1  # without a pose: no bones


@pytest.mark.parametrize(("euler", "axis", "sign"), [
    ((0.3, 0, 0), 1, -1),   # onmodel yaw > 0 turns to the subject's left = Unity's -x side: Unity y angle < 0
    ((0, 0.3, 0), 0, 1),    # pitch down: Unity's positive x rotation (forward goes down)
    ((0, 0, 0.3), 2, -1),   # tilt towards the right shoulder: the head's top moves to Unity's +x, z angle < 0
])
def test_bone_rotations_are_in_unitys_left_handed_frame(euler: tuple[float, float, float], axis: int,
                                                        sign: int) -> None:
    events = _vmc_events(VmcEncoder().encode(X, Pose.from_euler(euler, euler, euler)))
    for bone in events[3:6]:
        assert isinstance(bone, BoneTransformEvent)
        r = bone.rotation
        angles = Quaternion(r.x, r.y, r.z, r.w).to_euler()  # vmcp's own conversion: (about x, about y, about z)
        assert np.sign(angles[axis]) == sign and abs(angles[axis]) == pytest.approx(0.3, abs=1e-6)
        assert max(abs(a) for i, a in enumerate(angles) if i != axis) < 1e-6


def test_vmcp_receives_the_daemons_osc_sender_over_udp() -> None:
    port = _free_udp_port()
    got: list[object] = []
    with OSC(as_eventloop) as osc:
        receiver = osc.create_receiver("127.0.0.1", port, "onmodel").open()
        for event in (StateEvent, RelativeTimeEvent, RootTransformEvent, BoneTransformEvent, BlendShapeEvent,
                      BlendShapeApplyEvent):
            on_receive(receiver, event, got.append)
        sender = OscSender([OscTarget("127.0.0.1", port, face=False, names="perfectsync")], n_regions=2)
        try:
            deadline = time.monotonic() + 5
            while len(got) < 59 and time.monotonic() < deadline:
                sender.send(X, np.zeros(2), np.zeros(2), POSE)
                osc.run()
                time.sleep(0.02)
        finally:
            sender.close()
    assert isinstance(got[0], StateEvent) and isinstance(got[58], BlendShapeApplyEvent)
    assert [e.key for e in got[6:58] if isinstance(e, BlendShapeEvent)][:2] == ["EyeBlinkLeft", "EyeLookDownLeft"]
    frames = _frames_of(got)
    assert len(frames) >= 1 and all(len(f) == 59 for f in frames)  # every frame whole, split or not
    assert all(isinstance(f[0], StateEvent) and isinstance(f[-1], BlendShapeApplyEvent) for f in frames)
    assert all([e.key for e in f if isinstance(e, BlendShapeEvent)] == [LIVELINK_NAMES[n] for n in ARKIT_NAMES]
               for f in frames)


def _frames_of(events: list[object]) -> list[list[object]]:
    """The events of each frame: from a StateEvent (a frame's first message) to its Apply."""
    frames: list[list[object]] = []
    current: list[object] | None = None
    for e in events:
        if isinstance(e, StateEvent):
            current = [e]
        elif current is not None:
            current.append(e)
            if isinstance(e, BlendShapeApplyEvent):
                frames.append(current)
                current = None
    return frames


def test_liblo_oscdump_receives_every_frame_whole_in_datagrams_under_the_mtu() -> None:
    port = _free_udp_port()
    dump = subprocess.Popen(["oscdump", "-L", str(port)], stdout=subprocess.PIPE, text=True)
    sizes: list[int] = []
    try:
        sender = OscSender([OscTarget("127.0.0.1", port, names="perfectsync", face=True)], n_regions=2)
        time.sleep(0.5)  # oscdump binds its port
        for k in range(5):
            sizes += [len(d) for d in VmcEncoder(blendshape_names("perfectsync")).encode(X * (k / 4), POSE)]
            sender.send(X * (k / 4), np.array([0.5, 0.25]), np.array([0.1, 0.05]), POSE)
            time.sleep(0.05)
        time.sleep(0.5)
        sender.close()
    finally:
        dump.terminate()
        out = dump.communicate(timeout=10)[0]
    assert max(sizes) <= MAX_DATAGRAM_BYTES and len(sizes) >= 10
    lines = [line.split(" ", 1)[1] for line in out.splitlines()]  # drop the time tag
    frames, current = [], []
    for line in lines:
        current.append(line)
        if line.startswith("/onmodel/face "):  # each frame: the VMC bundles, then /onmodel/face
            frames.append(current)
            current = []
    assert len(frames) == 5 and not current, out
    for k, frame in enumerate(frames):
        assert frame[0] == "/VMC/Ext/OK iiii 1 3 0 1"
        assert frame[3].startswith('/VMC/Ext/Bone/Pos sfffffff "Head" 0.000000 0.090000 0.010000')
        vals = [line.split() for line in frame if line.startswith("/VMC/Ext/Blend/Val")]
        assert [v[2].strip('"') for v in vals] == [LIVELINK_NAMES[n] for n in ARKIT_NAMES]
        np.testing.assert_allclose([float(v[3]) for v in vals], X * (k / 4), atol=1e-6)
        assert frame[-2] == "/VMC/Ext/Blend/Apply " and frame[-1].startswith("/onmodel/face " + "f" * 56)
        assert len(frame) == 6 + 52 + 2


# --- naming files

def test_a_mapping_file_names_the_channels_it_lists_and_sends_only_those(tmp_path: Path) -> None:
    path = tmp_path / "names.txt"
    path.write_text("# my avatar\njawOpen = A\n\neyeBlinkLeft = Blink_L   # the left eye\n")
    names = blendshape_names(str(path))
    assert names == ((0, "Blink_L"), (17, "A"))
    blends = [e for e in _vmc_events(VmcEncoder(names).encode(X)) if isinstance(e, BlendShapeEvent)]
    assert [(e.key, e.value) for e in blends] == [("Blink_L", 0.0), ("A", pytest.approx(X[17]))]


@pytest.mark.parametrize(("text", "message"), [
    ("jawOpen A\n", "names.txt:1: expected 'arkitName = avatarName'"),
    ("jawOpen = A\njawOpn = B\n", "names.txt:2: 'jawOpn' is not an ARKit blendshape name"),
    ("jawOpen = A\n\njawOpen = B\n", "names.txt:3: jawOpen is already mapped on line 1"),
    ("jawOpen = A\nmouthClose = A\n", "names.txt:2: 'A' is already the name of another channel on line 1"),
    ("# nothing\n", "names.txt: maps no channel"),
])
def test_bad_mapping_files_are_errors_naming_file_and_line(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "names.txt"
    path.write_text(text)
    with pytest.raises(ConfigError, match=message.replace(".", r"\.")):
        blendshape_names(str(path))
    with pytest.raises(ConfigError, match="neither 'arkit', 'perfectsync' nor an existing mapping file"):
        blendshape_names(str(tmp_path / "missing.txt"))


def test_a_name_longer_than_a_vmc_name_may_be_names_file_and_line(tmp_path: Path) -> None:
    """A 100 KB name used to start a daemon whose every VMC bundle was too large to send."""
    from onmodel.daemon.vmc import MAX_NAME_BYTES

    path = tmp_path / "names.txt"
    path.write_text("jawOpen = A\n# a long one\nmouthClose = " + "m" * (MAX_NAME_BYTES + 1) + "\n")
    with pytest.raises(ConfigError, match=f"names.txt:3: the name for mouthClose is {MAX_NAME_BYTES + 1} bytes"):
        blendshape_names(str(path))
    path.write_text("jawOpen = " + "m" * MAX_NAME_BYTES + "\n")
    assert blendshape_names(str(path)) == ((17, "m" * MAX_NAME_BYTES),)


def test_huge_and_endless_mapping_files_are_refused_unread(tmp_path: Path) -> None:
    """/dev/zero and a 3 GB file used to be read whole (past 4 GiB of memory)."""
    from onmodel.daemon.vmc import MAX_NAMES_FILE_BYTES

    with pytest.raises(ConfigError, match="/dev/zero: not a regular file"):
        blendshape_names("/dev/zero")
    huge = tmp_path / "huge.txt"
    with huge.open("wb") as fh:
        fh.truncate(3_000_000_000)  # sparse: no disk is written
    with pytest.raises(ConfigError, match=f"huge.txt: 3000000000 bytes, more than the {MAX_NAMES_FILE_BYTES}"):
        blendshape_names(str(huge))


def test_a_fifo_as_vmc_names_is_refused_and_the_daemon_exits_with_the_reason(tmp_path: Path) -> None:
    """A FIFO used to block the daemon's start for ever, waiting for a writer."""
    import os

    fifo = tmp_path / "names.fifo"
    os.mkfifo(fifo)
    done = subprocess.run([sys.executable, "-m", "onmodel.cli", "daemon", "--vmc-names", str(fifo),
                           "--control-endpoint", f"ipc://{tmp_path}/c", "--input-endpoint", f"ipc://{tmp_path}/i",
                           "--output-endpoint", f"ipc://{tmp_path}/o"],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 2, done.stderr
    assert f"{fifo}: not a regular file" in done.stderr and "Traceback" not in done.stderr


def test_toml_sets_names_per_osc_target_and_livelink_targets(tmp_path: Path) -> None:
    (tmp_path / "names.txt").write_text("jawOpen = A\n")
    config = tmp_path / "d.toml"
    targets = (f'[[osc]]\nport = 39540\nnames = "perfectsync"\n\n[[osc]]\nport = 39541\n'
               f'names = "{tmp_path / "names.txt"}"\n\n[[livelink]]\nhost = "10.0.0.2"\nsubject = "Face"\n')
    config.write_text(targets)
    with pytest.raises(SecurityError, match="refusing Live Link target 10.0.0.2:11111: not a loopback address"):
        load_config(config)  # plaintext UDP off the machine only when asked for
    config.write_text("[endpoints]\nallow_remote = true\n\n" + targets)
    c = load_config(config)
    assert [t.names for t in c.osc] == ["perfectsync", str(tmp_path / "names.txt")]
    assert [(t.host, t.port, t.subject) for t in c.livelink] == [("10.0.0.2", 11111, "Face")]
    config.write_text('[[osc]]\nnames = "nope.txt"\n')
    with pytest.raises(ConfigError, match="d.toml: VMC names 'nope.txt'"):
        load_config(config)
    config.write_text('[[livelink]]\nsubject = ""\n')
    with pytest.raises(ConfigError, match="subject must be"):
        load_config(config)


def test_bone_positions_are_overridden_per_target_and_checked(tmp_path: Path) -> None:
    config = tmp_path / "d.toml"
    config.write_text('[[osc]]\nport = 39540\nbone_positions = { Head = [0.0, 0.12, 0.0], LeftEye = [-0.03, 0.07, '
                      '0.09] }\n')
    target = load_config(config).osc[0]
    receiver = _receiver()
    sender = OscSender([OscTarget("127.0.0.1", receiver.getsockname()[1], bone_positions=target.bone_positions)],
                       n_regions=2)
    try:
        sender.send(X, np.zeros(2), np.zeros(2), POSE)
        events = []
        while not events or not isinstance(events[-1], BlendShapeApplyEvent):
            events += _vmc_events(receiver.recv(8192))
    finally:
        sender.close()
        receiver.close()
    bones = {e.joint: e.position for e in events if isinstance(e, BoneTransformEvent)}
    assert (bones[Bone.HEAD].y, bones[Bone.LEFT_EYE].z) == (pytest.approx(0.12), pytest.approx(0.09))
    assert bones[Bone.RIGHT_EYE].x == pytest.approx(DEFAULT_BONE_POSITIONS["RightEye"][0])  # not named: typical
    for text, message in (('bone_positions = { Neck = [0, 0, 0] }', "'Neck' is not a bone onmodel sends"),
                          ('bone_positions = { Head = [0, 1] }', r"Head must be \[x, y, z\]")):
        config.write_text(f"[[osc]]\n{text}\n")
        with pytest.raises(ConfigError, match=message):
            load_config(config)


def test_cli_flags_set_livelink_targets_subject_and_vmc_names() -> None:
    from onmodel.cli import build_parser
    from onmodel.daemon.cli import config_from_args

    args = build_parser().parse_args(["daemon", "--livelink", "11112", "--livelink", "192.168.1.20:11111",
                                      "--livelink-subject", "Desk", "--vmc-names", "perfectsync", "--allow-remote"])
    c = config_from_args(args)
    assert [(t.host, t.port, t.subject) for t in c.livelink] == [("127.0.0.1", 11112, "Desk"),
                                                                 ("192.168.1.20", 11111, "Desk")]
    assert [t.names for t in c.osc] == ["perfectsync"]
    with pytest.raises(ConfigError, match="expected \\[HOST:\\]PORT"):
        config_from_args(build_parser().parse_args(["daemon", "--livelink", "host:"]))


# --- nothing listening

def test_a_target_with_nothing_listening_is_said_once_then_its_return(caplog: pytest.LogCaptureFixture,
                                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(udp_target, "RECOVERY_S", 0.2)
    port = _free_udp_port()
    target = UdpTarget("127.0.0.1", port, "Live Link")
    with caplog.at_level(logging.INFO, logger="onmodel.daemon.udp_target"):
        for _ in range(20):
            target.send(b"x")
            time.sleep(0.005)
        assert not target.listening and target.refused >= 5 and target.report()["listening"] is False
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as listener:
            listener.bind(("127.0.0.1", port))
            deadline = time.monotonic() + 5
            while not target.listening and time.monotonic() < deadline:
                target.send(b"x")
                time.sleep(0.02)
    target.close()
    refused = [r for r in caplog.records if "nothing is listening" in r.getMessage()]
    back = [r for r in caplog.records if "listening again" in r.getMessage()]
    assert len(refused) == 1 and f"127.0.0.1:{port}" in refused[0].getMessage() and len(back) == 1


# --- the daemon as a process

def _refused_somewhere(stats: dict) -> dict | None:
    return stats if any(t["refused"] for t in stats["udp_targets"]) else None


def test_replayed_take_reaches_unreal_and_vmc_receivers_through_the_daemon(bundle: Path, tmp_path: Path) -> None:
    """The real replay driver plays a bundled take (eye angles, zero head) into the daemon; pylivelinkface and
    oscpy + vmcp read what it sends; the recording keeps the take's angles; stats name a target nobody listens to."""
    take = read_take(bundled_takes()[0])
    assert take.angles is not None
    livelink, vmc = _receiver(), _receiver()
    ports = (livelink.getsockname()[1], vmc.getsockname()[1])
    deaf = _free_udp_port()
    recording = tmp_path / "rec.csv"
    with Daemon(bundle, "--livelink", str(ports[0]), "--livelink", f"127.0.0.1:{deaf}",
                "--livelink-subject", "onmodel-test", "--vmc-names", "perfectsync", "--record", str(recording),
                osc=f"127.0.0.1:{ports[1]}") as d:
        driver = subprocess.Popen([sys.executable, "-m", "onmodel.cli", "drive", "replay", str(bundled_takes()[0]),
                                   "--rate", "2", "--input", d.input, "--control", d.control, "--source-id", "take"],
                                  env=d.env, stderr=subprocess.DEVNULL)
        try:
            packets = [_decoded(livelink.recv(4096)) for _ in range(30)]
            datagrams = [vmc.recv(8192) for _ in range(120)]  # each frame: several VMC bundles
            bundles = _frames_of(_vmc_events(datagrams))
            stats = wait_for(lambda: _refused_somewhere(d.ctl("stats")))
        finally:
            driver.terminate()
            driver.wait(10)
    livelink.close()
    vmc.close()
    assert {p.name for p in packets} == {"onmodel-test"}
    angles = np.array([[p.get_blendshape(FaceBlendShape(i)) for i in range(52, 61)] for p in packets])
    assert not angles[:, :3].any()  # zero head angles in, no head rotation out
    # each packet's eye angles are a frame of the take's (float32 on the wire)
    for row in angles:
        assert np.abs(take.angles - row).max(axis=1).min() < 1e-5
    posed = [b for b in bundles if any(isinstance(e, BoneTransformEvent) for e in b)]
    assert posed, "no VMC bundle carried the eye bones"
    head = next(e for e in posed[-1] if isinstance(e, BoneTransformEvent) and e.joint == Bone.HEAD)
    assert (head.rotation.x, head.rotation.y, head.rotation.z) == (0.0, 0.0, 0.0)
    udp = {t["target"]: t for t in stats["udp_targets"]}
    assert udp[f"127.0.0.1:{deaf}"]["listening"] is False and udp[f"127.0.0.1:{deaf}"]["kind"] == "Live Link"
    assert udp[f"127.0.0.1:{ports[0]}"]["listening"] is True and udp[f"127.0.0.1:{ports[0]}"]["sent"] >= 30
    assert d.log_text().count(f"127.0.0.1:{deaf}: nothing is listening there") == 1
    recorded = read_take(recording)
    assert recorded.angles is not None and not recorded.angles[:, :3].any()
    for row in recorded.angles[:20]:  # the first rows: the take playing (later ones may be easing out)
        assert np.abs(take.angles - row).max(axis=1).min() < 1e-5


def test_every_onmodel_command_in_the_engines_guide_parses() -> None:
    import re
    import shlex

    from onmodel.cli import build_parser

    text = (Path(__file__).resolve().parents[2] / "docs" / "engines.md").read_text()
    commands = re.findall(r"`(onmodel (?:up|daemon) [^`]+)`", text)
    for block in re.findall(r"```sh\n(.*?)```", text, re.S):
        commands += [line.split("#")[0] for line in block.splitlines() if line.startswith("onmodel ")]
    assert len(commands) >= 8
    for command in commands:
        build_parser().parse_args(shlex.split(command)[1:])  # argparse exits (SystemExit) on an unknown flag


def test_up_passes_the_engine_flags_on_to_the_daemon() -> None:
    from onmodel.cli import build_parser
    from onmodel.daemon.cli import engine_flag_args

    flags = ["--allow-remote", "--livelink", "11111", "--livelink", "10.0.0.2:11111", "--livelink-subject", "Face",
             "--vmc-names", "perfectsync"]
    up = build_parser().parse_args(["up", *flags])
    assert engine_flag_args(up) == flags
    assert build_parser().parse_args(["daemon", *engine_flag_args(up)]).livelink == ["11111", "10.0.0.2:11111"]
    assert engine_flag_args(build_parser().parse_args(["up"])) == []
