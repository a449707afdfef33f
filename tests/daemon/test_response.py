"""Per-shape response: the arithmetic, the config and control checks, and two targets of one daemon shaped
differently as read by receivers that are not ours (pylivelinkface for Live Link, liblo's oscdump for VMC)."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest
from pylivelinkface.pylivelinkface import FaceBlendShape, PyLiveLinkFace

from onmodel.daemon.config import LiveLinkTarget, load_config
from onmodel.daemon.livelink import LiveLinkSender
from onmodel.daemon.response import Responses, ResponseSpec, ShapeResponse, mirror_order
from onmodel.errors import ConfigError
from onmodel.pose import Pose
from onmodel.schema import ARKIT_NAMES, INDEX
from onmodel.subscriber import FrameSubscriber
from tests.daemon.daemon_helpers import Daemon, Publisher, wait_for

J, BL, BR = INDEX["jawOpen"], INDEX["eyeBlinkLeft"], INDEX["eyeBlinkRight"]


def _shape(table: dict, x: np.ndarray) -> np.ndarray:
    return ShapeResponse(ResponseSpec.parse(table, "r")).apply(x)


def test_each_setting_does_what_the_docs_say() -> None:
    x = np.linspace(0, 1, 52, dtype=np.float32)
    np.testing.assert_allclose(_shape({"gain": 2.0}, x), np.clip(2 * x, 0, 1), atol=1e-6)
    np.testing.assert_allclose(_shape({"offset": -0.1}, x), np.clip(x - 0.1, 0, 1), atol=1e-6)
    np.testing.assert_allclose(_shape({"gamma": 0.5}, x), np.sqrt(x), atol=1e-6)
    np.testing.assert_allclose(_shape({"dead_zone": 0.2}, x), np.maximum(x - 0.2, 0) / 0.8, atol=1e-6)
    curve = [[0, 0], [0.5, 0.2], [1, 1]]
    np.testing.assert_allclose(_shape({"curve": curve}, x), np.interp(x, [0, 0.5, 1], [0, 0.2, 1]), atol=1e-6)
    # the order: dead zone, curve, then gain and offset
    np.testing.assert_allclose(_shape({"dead_zone": 0.2, "gamma": 2.0, "gain": 1.5, "offset": 0.05}, x),
                               np.clip(1.5 * (np.maximum(x - 0.2, 0) / 0.8) ** 2 + 0.05, 0, 1), atol=1e-6)
    mirrored = _shape({"mirror": True}, x)
    assert mirrored[BL] == x[BR] and mirrored[BR] == x[BL] and mirrored[J] == x[J]
    assert mirrored[INDEX["mouthLeft"]] == x[INDEX["mouthRight"]]
    assert sorted(mirror_order().tolist()) == list(range(52))  # a permutation: nothing lost, nothing doubled
    assert sum(int(i != j) for i, j in enumerate(mirror_order())) == 2 * sum(n.endswith("Left") for n in ARKIT_NAMES)


def test_a_shape_replaces_what_it_names_and_the_identity_costs_nothing() -> None:
    x = np.full(52, 0.5, np.float32)
    y = _shape({"gain": 1.5, "gamma": 2.0, "shapes": {"jawOpen": {"gain": 1.0}, "eyeBlinkLeft": {"curve": [
        [0, 0], [1, 0.5]]}}}, x)
    assert y[J] == pytest.approx(0.25) and y[BR] == pytest.approx(0.375)  # jawOpen keeps the gamma, drops the gain
    assert y[BL] == pytest.approx(0.375)  # its curve replaces the gamma; the gain still applies
    identity = ShapeResponse(ResponseSpec.parse({"gain": 1.0, "shapes": {"jawOpen": {}}}, "r"))
    assert identity.identity and identity.apply(x) is x


@pytest.mark.parametrize(("table", "message"), [
    ({"gain": "2"}, "r.gain must be a finite number"),
    ({"gamma": 0}, r"r.gamma must be in \[0.05, 20\]"),
    ({"dead_zone": 1}, r"r.dead_zone must be in \[0, 1\)"),
    ({"shapes": {"jawOpn": {"gain": 2}}}, "r.shapes: 'jawOpn' is not an ARKit blendshape name"),
    ({"shapes": {"jawOpen": {"gian": 2}}}, "unknown setting 'r.shapes.jawOpen.gian'"),
    ({"curve": [[0, 0], [0.5, 1], [0.4, 1], [1, 1]]}, "x must rise strictly from 0 to 1"),
    ({"curve": [[0, 0], [1, 1]], "gamma": 2}, "gamma and curve both shape the response"),
    ({"mirror": 1}, "r.mirror must be true or false"),
])
def test_bad_settings_name_the_key(table: dict, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        ResponseSpec.parse(table, "r")


def test_toml_responses_and_the_targets_that_use_them(tmp_path: Path) -> None:
    path = tmp_path / "d.toml"
    path.write_text('[[osc]]\nresponse = "vsf"\n\n[responses.vsf]\nmirror = true\n'
                    '[responses.vsf.shapes]\njawOpen = { gain = 1.2, curve = [[0, 0], [0.5, 0.3], [1, 1]] }\n')
    c = load_config(path)
    assert c.osc[0].response == "vsf" and c.responses["vsf"].mirror
    assert c.responses["vsf"].as_table()["shapes"]["jawOpen"]["curve"] == [[0, 0], [0.5, 0.3], [1, 1]]
    path.write_text('[[livelink]]\nresponse = "nope"\n')
    with pytest.raises(ConfigError, match=r"d.toml: livelink\[0\].response 'nope': no \[responses.nope\] table"):
        load_config(path)
    path.write_text('[responses.a]\ngain = 1e9\n')
    with pytest.raises(ConfigError, match=r"d.toml: responses.a.gain must be in \[-100, 100\]"):
        load_config(path)


def test_a_live_change_keeps_what_it_does_not_name_and_a_bad_one_changes_nothing() -> None:
    r = Responses({"u": ResponseSpec.parse({"gain": 1.5, "shapes": {"jawOpen": {"gamma": 0.5}}}, "u")})
    assert r.set("u", {"shapes": {"jawOpen": {"gain": 0.5}}}) == {
        "mirror": False, "gain": 1.5, "shapes": {"jawOpen": {"gamma": 0.5, "gain": 0.5}}}
    with pytest.raises(ConfigError, match="responses.u.shapes.jawOpen.gamma must be in"):
        r.set("u", {"shapes": {"jawOpen": {"gamma": -1}}})
    assert r.report()["u"]["shapes"]["jawOpen"] == {"gamma": 0.5, "gain": 0.5}
    assert r.set("u", {"offset": 0.1}, replace=True) == {"mirror": False, "offset": 0.1, "shapes": {}}
    assert r.set("new", {"gain": 2.0})["gain"] == 2.0 and "new" in r


# --- the daemon, two targets, two receivers that are not ours

class OscDump:
    """liblo's oscdump on a free UDP port; collects whole VMC frames (the values between two Applies)."""

    def __init__(self) -> None:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", 0))
            self.port = s.getsockname()[1]
        self.proc = subprocess.Popen(["oscdump", "-L", str(self.port)], stdout=subprocess.PIPE, text=True)
        self.frames: list[dict[str, float]] = []
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        current: dict[str, float] = {}
        for line in self.proc.stdout:
            parts = line.split()
            if len(parts) >= 5 and parts[1] == "/VMC/Ext/Blend/Val":
                current[parts[3].strip('"')] = float(parts[4])
            elif len(parts) >= 2 and parts[1] == "/VMC/Ext/Blend/Apply":
                self.frames.append(current)
                current = {}

    def close(self) -> None:
        self.proc.terminate()
        self.proc.wait(10)


def _livelink_values(sock: socket.socket, all_values: bool = False) -> np.ndarray:
    """The 52 blendshapes of the next packet (all 61 values, the nine angles after them, with ``all_values``)."""
    found, face = PyLiveLinkFace.decode(sock.recv(4096))
    assert found
    return np.array([face.get_blendshape(FaceBlendShape(i)) for i in range(61 if all_values else 52)], np.float32)


def test_vmc_and_live_link_get_each_its_response_live(bundle: Path, tmp_path: Path) -> None:
    config = tmp_path / "d.toml"
    config.write_text("[responses.vseeface]\nmirror = true\n[responses.vseeface.shapes]\njawOpen = { gain = 1.5 }\n\n"
                      "[responses.unreal]\n[responses.unreal.shapes]\njawOpen = { gamma = 0.5 }\n"
                      "eyeBlinkLeft = { dead_zone = 0.2 }\n")
    vmc = OscDump()
    livelink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    livelink.bind(("127.0.0.1", 0))
    livelink.settimeout(10)
    try:
        with Daemon(bundle, "--config", str(config), "--mode", "off", "--osc-response", "vseeface",
                    "--livelink", str(livelink.getsockname()[1]), "--livelink-response", "unreal",
                    osc=f"127.0.0.1:{vmc.port}") as d, FrameSubscriber(d.output) as sub:
            pub = Publisher(d.input, "pad", "--pattern", "const", "--value", "0.5", "--channels",
                            "jawOpen,eyeBlinkLeft,mouthSmileLeft", env=d.env)
            try:
                frame = wait_for(lambda: (f := sub.next(timeout_s=1)) is not None and f.raw[J] == 0.5 and f, 30)
                corrected = frame.corrected  # the stream keeps the manifold's face; the targets shape theirs
                assert corrected[J] == 0.5 and corrected[BR] == 0.0
                frames = wait_for(lambda: len(vmc.frames) >= 3 and vmc.frames, 30)
                got_vmc = frames[-1]
                got_ll = _livelink_values(livelink)
                expected_vmc = ShapeResponse(load_config(config).responses["vseeface"]).apply(corrected)
                assert got_vmc == pytest.approx(dict(zip(ARKIT_NAMES, expected_vmc.tolist(), strict=True)), abs=1e-6)
                assert (got_vmc["jawOpen"], got_vmc["eyeBlinkRight"], got_vmc["eyeBlinkLeft"],
                        got_vmc["mouthSmileRight"]) == (0.75, 0.5, 0.0, 0.5)
                np.testing.assert_allclose(got_ll[[J, BL, BR]], [np.sqrt(0.5), 0.375, 0.0], atol=1e-6)
                assert got_ll[INDEX["mouthSmileLeft"]] == pytest.approx(0.5)  # unreal does not mirror

                # live, through `onmodel ctl`: the Live Link target's jaw gains a gain, keeping its gamma
                out = subprocess.run([sys.executable, "-m", "onmodel.cli", "ctl", "--control", d.control, "response",
                                      "unreal", "jawOpen.gain=0.5"], capture_output=True, text=True, env=d.env,
                                     timeout=60)
                assert out.returncode == 0, out.stderr
                assert json.loads(out.stdout)["responses"]["unreal"]["shapes"]["jawOpen"] == {"gamma": 0.5,
                                                                                            "gain": 0.5}
                wait_for(lambda: abs(_livelink_values(livelink)[J] - 0.5 * np.sqrt(0.5)) < 1e-6, 30)
                n = len(vmc.frames)
                wait_for(lambda: len(vmc.frames) > n + 2, 30)
                assert vmc.frames[-1]["jawOpen"] == 0.75  # the other target's response is its own
                got = d.ctl("get")
                assert got["target_responses"] == {f"osc 127.0.0.1:{vmc.port}": "vseeface",
                                                   f"livelink 127.0.0.1:{livelink.getsockname()[1]}": "unreal"}
                assert got["responses"]["vseeface"] == {"mirror": True, "shapes": {"jawOpen": {"gain": 1.5}}}
                bad = d.ctl("set_response", name="unreal", response={"shapes": {"jawOpen": {"gamma": 99}}})
                assert not bad["ok"] and "responses.unreal.shapes.jawOpen.gamma must be in" in bad["error"]["message"]
            finally:
                pub.stop()
    finally:
        vmc.close()
        livelink.close()


def test_a_mirroring_response_mirrors_the_pose_it_sends_too() -> None:
    """A mirrored avatar turning its face the other way from its blendshapes would look broken: with ``mirror``
    the head's yaw and roll change sign and the eyes trade places, as pylivelinkface reads the packets."""
    receivers = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2)]
    for r in receivers:
        r.bind(("127.0.0.1", 0))
        r.settimeout(10)
    responses = Responses({"selfie": ResponseSpec.parse({"mirror": True}, "responses.selfie")})
    sender = LiveLinkSender([LiveLinkTarget(port=receivers[0].getsockname()[1]),
                             LiveLinkTarget(port=receivers[1].getsockname()[1], response="selfie")], responses)
    pose = Pose.from_euler((0.3, 0.2, -0.1), left_eye=(0.25, 0.1, 0.0), right_eye=(-0.05, 0.15, 0.0))
    face = np.zeros(52, np.float32)
    face[BL] = 0.8
    try:
        assert sender.send(face, pose, 1_000_000_000) == 0
        plain, mirrored = (_livelink_values(r, all_values=True) for r in receivers)
    finally:
        for r in receivers:
            r.close()
    assert (plain[BL], plain[BR], mirrored[BL], mirrored[BR]) == pytest.approx((0.8, 0.0, 0.0, 0.8))
    head, left_eye, right_eye = slice(52, 55), slice(55, 58), slice(58, 61)  # yaw, pitch, roll each
    np.testing.assert_allclose(mirrored[head], plain[head] * [-1, 1, -1], atol=1e-6)
    np.testing.assert_allclose(mirrored[left_eye], plain[right_eye] * [-1, 1, -1], atol=1e-6)
    np.testing.assert_allclose(mirrored[right_eye], plain[left_eye] * [-1, 1, -1], atol=1e-6)
    assert abs(plain[52]) > 0.2 and abs(plain[55]) > 0.2  # the angles are really there to compare
