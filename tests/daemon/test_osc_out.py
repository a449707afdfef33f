"""OSC output: the patched packets equal python-osc's own encoding, and a real python-osc server decodes them."""

from __future__ import annotations

import socket
import threading
import time

import numpy as np
from pythonosc.dispatcher import Dispatcher
from pythonosc.osc_server import BlockingOSCUDPServer

from onmodel.daemon.config import OscTarget
from onmodel.daemon.osc_out import FaceEncoder, OscSender, build_face_message
from onmodel.daemon.vmc import MAX_DATAGRAM_BYTES, VmcEncoder, blendshape_names, build_vmc_bundles
from onmodel.pose import Pose
from onmodel.schema import ARKIT_NAMES


def test_patched_packets_equal_python_osc_encoding() -> None:
    rng = np.random.default_rng(0)
    encoders = {spec: VmcEncoder(blendshape_names(spec)) for spec in ("arkit", "perfectsync")}
    face = FaceEncoder(2)
    for i in range(20):
        x = rng.random(52).astype(np.float32)
        d1, d2 = rng.random(2).astype(np.float32), rng.random(2).astype(np.float32)
        pose = None if i % 2 else Pose.from_euler(tuple(rng.uniform(-0.5, 0.5, 3)), tuple(rng.uniform(-0.3, 0.3, 3)),
                                                   tuple(rng.uniform(-0.3, 0.3, 3)))
        t_s = float(rng.uniform(0, 1000))
        for spec, vmc in encoders.items():
            assert vmc.encode(x, pose, t_s) == build_vmc_bundles(x, blendshape_names(spec), pose, t_s)
        assert face.encode(x, d1, d2) == build_face_message(x, d1, d2)


def test_a_real_osc_server_receives_vmc_names_values_then_apply() -> None:
    got: list[tuple] = []
    d = Dispatcher()
    d.set_default_handler(lambda addr, *args: got.append((addr, *args)))
    server = BlockingOSCUDPServer(("127.0.0.1", 0), d)
    port = server.server_address[1]
    x = np.linspace(0, 1, 52, dtype=np.float32)
    n_datagrams = len(VmcEncoder().encode(x)) + 1  # the VMC bundles and /onmodel/face
    thread = threading.Thread(target=lambda: [server.handle_request() for _ in range(n_datagrams)], daemon=True)
    thread.start()
    sender = OscSender([OscTarget("127.0.0.1", port, face=True)], n_regions=2)
    assert sender.send(x, np.array([0.1, 0.2], np.float32), np.array([0.01, 0.02], np.float32)) == 0
    thread.join(5)
    sender.close()
    server.server_close()
    vals = [m for m in got if m[0] == "/VMC/Ext/Blend/Val"]
    assert [m[1] for m in vals] == list(ARKIT_NAMES)
    np.testing.assert_allclose([m[2] for m in vals], x, atol=1e-7)
    assert got[-2] == ("/VMC/Ext/Blend/Apply",)  # Apply closes the bundle, after every value (the face follows)
    face = next(m for m in got if m[0] == "/onmodel/face")
    np.testing.assert_allclose(face[1:], np.concatenate([x, [0.1, 0.2, 0.01, 0.02]]), atol=1e-7)


def test_every_vmc_datagram_fits_an_ethernet_mtu_and_apply_comes_last(tmp_path) -> None:
    x = np.linspace(0, 1, 52, dtype=np.float32)
    pose = Pose.from_euler((0.3, 0.2, 0.1), (0.1, 0, 0), (0.1, 0, 0))
    long_names = tmp_path / "names.txt"  # long avatar names: more bundles, each still under the limit
    long_names.write_text("".join(f"{n} = Face_Blendshape_{n}_Perfect_Sync_Clip\n" for n in ARKIT_NAMES))
    for spec in ("arkit", "perfectsync", str(long_names)):
        for p in (None, pose):
            datagrams = VmcEncoder(blendshape_names(spec)).encode(x, p, 1.0)
            assert sum(map(len, datagrams)) > MAX_DATAGRAM_BYTES  # a frame needs more than one datagram
            assert all(len(d) <= MAX_DATAGRAM_BYTES for d in datagrams), [len(d) for d in datagrams]
            assert all(d.startswith(b"#bundle\0") for d in datagrams)
            assert datagrams[-1].endswith(b"/VMC/Ext/Blend/Apply\0\0\0\0,\0\0\0")
            assert sum(d.count(b"/VMC/Ext/Blend/Apply") for d in datagrams) == 1


def test_send_to_nobody_counts_errors_and_never_raises() -> None:
    sender = OscSender([OscTarget("127.0.0.1", 9, vmc=True, face=False), OscTarget("256.0.0.1", 9, face=True)],
                       n_regions=2)
    per_frame = len(VmcEncoder().encode(np.zeros(52, np.float32))) + 1  # the VMC bundles and /onmodel/face
    for _ in range(3):
        sender.send(np.zeros(52, np.float32), np.zeros(2, np.float32), np.zeros(2, np.float32))
        time.sleep(0.01)
    assert sender.errors == 3 * per_frame  # the bad address fails every datagram each time
    nobody, bad = sender.report()
    # a port with nothing listening is no error of ours: its refusals are counted on the target
    assert nobody["refused"] >= 1 and nobody["errors"] == 0 and nobody["listening"] is False
    assert bad["errors"] == 3 * per_frame and bad["sent"] == 0
    sender.set_regions(3)
    sender.send(np.zeros(52, np.float32), np.zeros(3, np.float32), np.zeros(3, np.float32))
    sender.close()


def test_a_loopback_target_is_sent_from_a_loopback_socket() -> None:
    """The sender used to bind UDP on 0.0.0.0 (every interface) even for a loopback target."""
    got: list[bytes] = []
    for family, host in ((socket.AF_INET, "127.0.0.1"), (socket.AF_INET6, "::1")):
        server = socket.socket(family, socket.SOCK_DGRAM)
        server.bind((host, 0))
        server.settimeout(5)
        sender = OscSender([OscTarget(host, server.getsockname()[1], vmc=False, face=True)], n_regions=2)
        assert sender.send(np.zeros(52, np.float32), np.zeros(2, np.float32), np.zeros(2, np.float32)) == 0
        got.append(server.recvfrom(4096)[1][0])
        assert [addr for addr, _ in sender.bound()] == [host]
        sender.close()
        server.close()
    assert got == ["127.0.0.1", "::1"]
