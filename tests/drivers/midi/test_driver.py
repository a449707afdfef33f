"""The MIDI driver: the mapping file, the message logic (14-bit, pitch bend, soft takeover), and real MIDI through
JACK (``jackd -d dummy``) from a virtual rtmidi port to the driver, the host and learn mode."""

from __future__ import annotations

import itertools
import json
import os
import queue
import signal
import subprocess
import threading
import time
import tomllib
from typing import Any

import mido
import pytest
import zmq
from hypothesis import given, settings
from hypothesis import strategies as st

from onmodel.drivers.common import COMMAND
from onmodel.drivers.midi.driver import MidiDriver
from onmodel.drivers.midi.mapping import (
    DEFAULT_MAPPING_PATH,
    Button,
    Fader,
    MidiMapping,
    dump_mapping,
    load_mapping,
    parse_mapping,
    save_mapping,
)
from onmodel.drivers.midi.takeover import Takeover
from onmodel.errors import ConfigError, DeviceError
from onmodel.schema import ARKIT_NAMES, INDEX
from tests.drivers.helpers import ONMODEL, JackServer, LogReader, Subscriber, host_env

# -- the mapping file ------------------------------------------------------------------------------------------------


def test_the_default_mapping_loads_and_round_trips():
    m = load_mapping(DEFAULT_MAPPING_PATH)
    assert len(m.faders) == 16 and m.soft_takeover
    assert {"jawOpen", "mouthSmileLeft", "eyeBlinkRight"} <= set(m.channels)
    assert {b.command for b in m.buttons} >= {"mode:toggle"}
    assert parse_mapping(tomllib.loads(dump_mapping(m))) == m


def test_written_mapping_reads_back(tmp_path):
    m = MidiMapping(port='Board "X"', faders=[Fader(("jawOpen",), cc=3, midi_channel=1, bits=14, invert=True),
                                             Fader(("browInnerUp", "cheekPuff"), cc=None, midi_channel=0)],
                    buttons=[Button("mode:off", note=36, midi_channel=9)])
    save_mapping(tmp_path / "m.toml", m)
    assert load_mapping(tmp_path / "m.toml") == m
    assert "midi_channel = 2" in (tmp_path / "m.toml").read_text()  # 1-based in the file


_channel_names = st.lists(st.sampled_from(ARKIT_NAMES), min_size=1, max_size=3, unique=True).map(tuple)
_midi_channel = st.none() | st.integers(0, 15)
_faders = st.one_of(
    st.builds(Fader, _channel_names, cc=st.integers(0, 127), midi_channel=_midi_channel, bits=st.just(7),
              invert=st.booleans()),
    st.builds(Fader, _channel_names, cc=st.integers(0, 31), midi_channel=_midi_channel, bits=st.just(14)),
    st.builds(Fader, _channel_names, cc=st.none(), midi_channel=_midi_channel, invert=st.booleans()))
_commands = st.from_regex(COMMAND, fullmatch=True)
_buttons = st.one_of(
    st.builds(Button, _commands, cc=st.integers(0, 127), midi_channel=_midi_channel),
    st.builds(Button, _commands, note=st.integers(0, 127), midi_channel=_midi_channel))


@settings(max_examples=60, deadline=None)
@given(port=st.text(max_size=20), soft=st.booleans(), controls=st.lists(st.one_of(_faders, _buttons), max_size=8))
def test_any_mapping_round_trips_through_toml(port, soft, controls):
    m = MidiMapping(port=port, soft_takeover=soft)
    for control in controls:  # with_control keeps the mapping free of clashes, as learn mode does
        m = m.with_control(control)
    assert parse_mapping(tomllib.loads(dump_mapping(m))) == m


@pytest.mark.parametrize("text, needle", [
    ("[[fader]]\ncc = 1\nchannels = ['jawOpn']", "did you mean jawOpen"),
    ("[[fader]]\ncc = 1\nchanels = ['jawOpen']", "unknown key(s) chanels"),
    ("[[fader]]\ncc = 40\nbits = 14\nchannels = ['jawOpen']", "cc < 32"),
    ("[[fader]]\ncc = 200\nchannels = ['jawOpen']", "0..127"),
    ("[[fader]]\ncc = true\nchannels = ['jawOpen']", "wrong type"),
    ("[[fader]]\ncc = 1\npitchbend = true\nchannels = ['jawOpen']", "exactly one"),
    ("[[fader]]\ncc = 1\nmidi_channel = 17\nchannels = ['jawOpen']", "1..16"),
    ("[[fader]]\ncc = 1\nbits = 14\nchannels = ['jawOpen']\n[[button]]\ncc = 33\ncommand = 'mode:off'",
     "same MIDI message"),
    ("[[button]]\nnote = 3", "'command' is required"),
    ("[[button]]\nnote = 3\ncommand = 'mode toggle'", "expected a command such as \"mode:toggle\", got 'mode toggle'"),
    ("port = 3", "wrong type"),
    ("fader = 3", "array of tables"),
])
def test_mapping_errors_name_the_entry(tmp_path, text, needle):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_mapping(path)
    assert needle in str(info.value) and "bad.toml" in str(info.value)


def test_unreadable_mapping_is_a_config_error(tmp_path):
    (tmp_path / "broken.toml").write_text("[[fader]\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_mapping(tmp_path / "broken.toml")
    with pytest.raises(ConfigError, match="absent.toml: no such MIDI mapping"):
        load_mapping(tmp_path / "absent.toml")


@pytest.mark.parametrize(("content", "message"), [
    (b"[[fader]]\nname = '\xe9'\n", "not UTF-8 text"),
    (b"x = " + b"[" * 5000 + b"]" * 5000, "nested too deeply to be a MIDI mapping"),
])
def test_non_utf8_and_deeply_nested_mappings_are_config_errors(tmp_path, content, message):
    """Each used to be a traceback: UnicodeDecodeError, RecursionError."""
    path = tmp_path / "bad.toml"
    path.write_bytes(content)
    with pytest.raises(ConfigError, match=message):
        load_mapping(path)


def test_a_learned_control_replaces_the_one_on_the_same_message():
    m = MidiMapping(faders=[Fader(("jawOpen",), cc=1), Fader(("cheekPuff",), cc=2)],
                    buttons=[Button("mode:off", cc=33)])
    m = m.with_control(Fader(("mouthFunnel",), cc=1, midi_channel=0, bits=14))  # claims CC 1 and CC 33
    assert [f.channels for f in m.faders] == [("cheekPuff",), ("mouthFunnel",)] and m.buttons == []


# -- the message logic -----------------------------------------------------------------------------------------------

def cc(control: int, value: int, channel: int = 0) -> mido.Message:
    return mido.Message("control_change", control=control, value=value, channel=channel)


def test_seven_bit_cc_without_takeover():
    takeover = Takeover(MidiMapping(soft_takeover=False, faders=[Fader(("jawOpen",), cc=7)]))
    assert takeover.feed(cc(7, 127)).values == {"jawOpen": 1.0}
    assert takeover.feed(cc(7, 64)).values == {"jawOpen": pytest.approx(64 / 127)}
    assert not takeover.feed(cc(8, 64))  # unmapped


def test_fourteen_bit_cc_msb_then_lsb():
    takeover = Takeover(MidiMapping(soft_takeover=False, faders=[Fader(("jawOpen",), cc=1, bits=14)]))
    assert takeover.feed(cc(1, 64)).values["jawOpen"] == pytest.approx(8192 / 16383)  # LSB reset to 0
    assert takeover.feed(cc(33, 127)).values["jawOpen"] == pytest.approx((64 << 7 | 127) / 16383)
    assert takeover.feed(cc(1, 127)).values["jawOpen"] == pytest.approx((127 << 7) / 16383)
    assert takeover.feed(cc(33, 127)).values["jawOpen"] == 1.0
    # resolution finer than 7 bits: neighbouring LSB steps differ by 1/16383
    a = takeover.feed(cc(33, 10)).values["jawOpen"]
    b = takeover.feed(cc(33, 11)).values["jawOpen"]
    assert b - a == pytest.approx(1 / 16383)


def test_pitch_bend_channel_filter_and_invert():
    takeover = Takeover(MidiMapping(soft_takeover=False, faders=[
        Fader(("browInnerUp",), cc=None, midi_channel=2), Fader(("cheekPuff",), cc=5, invert=True)]))
    assert takeover.feed(mido.Message("pitchwheel", pitch=8191, channel=2)).values == {"browInnerUp": 1.0}
    assert takeover.feed(mido.Message("pitchwheel", pitch=-8192, channel=2)).values == {"browInnerUp": 0.0}
    assert not takeover.feed(mido.Message("pitchwheel", pitch=0, channel=3))  # another MIDI channel
    assert takeover.feed(cc(5, 127, channel=9)).values == {"cheekPuff": 0.0}


def test_soft_takeover_ignores_a_fader_until_it_crosses_the_face():
    takeover = Takeover(MidiMapping(faders=[Fader(("jawOpen",), cc=0)]))
    assert takeover.face["jawOpen"] == 0.0
    # the fader sits at the top: moving it down does nothing until it reaches the face (0)
    for v in (127, 100, 50, 10):
        assert not takeover.feed(cc(0, v))
    assert takeover.feed(cc(0, 1)).values == {"jawOpen": pytest.approx(1 / 127)}  # within the tolerance: picked up
    assert takeover.feed(cc(0, 90)).values == {"jawOpen": pytest.approx(90 / 127)}
    takeover.release()  # e.g. the board was replugged
    assert not takeover.feed(cc(0, 20))
    assert takeover.feed(cc(0, 100)).values["jawOpen"] == pytest.approx(100 / 127)  # 20 -> 100 crossed 90/127


def test_two_faders_on_one_channel_each_take_over_from_the_other():
    takeover = Takeover(MidiMapping(faders=[Fader(("jawOpen",), cc=0), Fader(("jawOpen",), cc=1)]))
    assert takeover.feed(cc(0, 0)).values  # fader A picks up at 0
    assert takeover.feed(cc(0, 100)).values["jawOpen"] == pytest.approx(100 / 127)
    assert not takeover.feed(cc(1, 0))  # fader B at 0 would jump the face
    assert takeover.feed(cc(1, 110)).values  # B crossed A's 100: it has the channel now
    assert not takeover.feed(cc(0, 50))  # and A must take over again


def test_buttons_send_commands_on_press():
    takeover = Takeover(MidiMapping(buttons=[Button("mode:toggle", cc=46), Button("smoothing:toggle", note=36)]))
    assert takeover.feed(cc(46, 127)).commands == ["mode:toggle"]
    assert not takeover.feed(cc(46, 0))  # release
    assert takeover.feed(mido.Message("note_on", note=36, velocity=100)).commands == ["smoothing:toggle"]
    assert not takeover.feed(mido.Message("note_on", note=36, velocity=0))  # a note-off in disguise


# -- real MIDI through JACK ------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def jack_server():
    """A private ``jackd -d dummy``; the tests and their subprocesses find it through JACK_DEFAULT_SERVER."""
    server = JackServer()
    reason = server.missing() or server.start()
    if reason:
        pytest.skip(f"real MIDI tests need JACK: {reason}")
    previous = os.environ.get("JACK_DEFAULT_SERVER")
    os.environ["JACK_DEFAULT_SERVER"] = server.name
    yield server
    if previous is None:
        del os.environ["JACK_DEFAULT_SERVER"]
    else:
        os.environ["JACK_DEFAULT_SERVER"] = previous
    server.stop()


@pytest.fixture(scope="module")
def jack(jack_server):
    """mido on the private JACK server."""
    return mido.Backend("mido.backends.rtmidi/UNIX_JACK")


_names = itertools.count()


@pytest.fixture
def board(jack):
    """A virtual MIDI output port (a "board") with a unique name; ``board.reopen()`` replugs it."""
    name = f"test-board-{os.getpid()}-{next(_names)}"

    class Board:
        def __init__(self) -> None:
            self.name = name
            self.port = jack.open_output(name, virtual=True, client_name=f"client-{name}")

        def send(self, *msgs: mido.Message, gap: float = 0.0) -> None:
            for msg in msgs:
                self.port.send(msg)
                time.sleep(gap)

        def unplug(self) -> None:
            self.port.close()

        def reopen(self) -> None:
            self.port = jack.open_output(name, virtual=True, client_name=f"client-{name}")

        def wait_routed(self, timeout_s: float = 30.0) -> None:
            """Wait until JACK has connected the board to a reader: a message sent before that is lost."""
            wait_jack_connected(f"client-{name}:{name}", timeout_s)

    b = Board()
    yield b
    b.port.close()


def _mapping(tmp_path, text: str):
    path = tmp_path / "board.toml"
    path.write_text(text)
    return path


JAW = "[[fader]]\ncc = 0\nchannels = ['jawOpen']\n"


def wait_jack_connected(port: str, timeout_s: float) -> None:
    """Wait until ``jack_lsp -c`` lists a connection of ``port`` (the server is the tests' JACK_DEFAULT_SERVER)."""
    deadline = time.monotonic() + timeout_s
    while True:
        listed = subprocess.run(["jack_lsp", "-c"], capture_output=True, text=True, timeout=timeout_s)
        lines = listed.stdout.splitlines()
        if port in lines and (i := lines.index(port)) + 1 < len(lines) and lines[i + 1].startswith(" "):
            return
        assert time.monotonic() < deadline, f"JACK never connected {port}: {lines}"
        time.sleep(0.02)


def _connected(driver: MidiDriver, board: Any) -> MidiDriver:
    """Open ``driver`` and wait until JACK routes the board to it (else the first message sent can be lost)."""
    driver.open()
    board.wait_routed()
    return driver


def _frames_until(driver: MidiDriver, n_values: int, timeout: float = 5.0) -> list:
    frames, deadline = [], time.monotonic() + timeout
    while sum(len(f.values) for f in frames) < n_values and time.monotonic() < deadline:
        frame = driver.read(timeout=0.1)
        if frame is not None:
            frames.append(frame)
    return frames


def test_real_messages_reach_the_driver(board, tmp_path):
    mapping = load_mapping(_mapping(tmp_path, "soft_takeover = false\n" + JAW
                                    + "[[fader]]\ncc = 2\nbits = 14\nchannels = ['cheekPuff']\n"))
    with _connected(MidiDriver(mapping, port=board.name, api="jack"), board) as driver:
        board.send(cc(0, 127), cc(2, 100), cc(34, 5), gap=0.02)
        frames = _frames_until(driver, 3)
    values: dict[str, float] = {}
    for f in frames:
        values.update(f.values)
    assert values == {"jawOpen": 1.0, "cheekPuff": pytest.approx((100 << 7 | 5) / 16383)}
    assert all(f.t_capture_ns > 0 for f in frames)


def test_a_burst_becomes_one_frame(board, tmp_path):
    mapping = load_mapping(_mapping(tmp_path, "soft_takeover = false\n" + JAW))
    with _connected(MidiDriver(mapping, port=board.name, api="jack"), board) as driver:
        board.send(*(cc(0, v) for v in range(0, 128, 8)))
        time.sleep(0.3)  # all queued before the first read
        frame = driver.read(timeout=2)
        assert frame is not None and frame.values == {"jawOpen": 120 / 127}
        assert driver.poll() is None


def test_an_absent_port_and_an_unplugged_one_are_device_errors(board, tmp_path):
    mapping = load_mapping(_mapping(tmp_path, JAW))
    with pytest.raises(DeviceError, match="no MIDI input port matching 'nosuch-board'.*" + board.name):
        MidiDriver(mapping, port="nosuch-board", api="jack").open()
    driver = MidiDriver(mapping, port=board.name, api="jack")
    driver.open()
    board.unplug()
    with pytest.raises(DeviceError, match="went away"):
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline:
            driver.read(timeout=0.1)
    driver.close()
    board.reopen()
    with _connected(driver, board):  # replugged: it opens again
        board.send(cc(0, 0), gap=0.05)
        assert _frames_until(driver, 1)


def test_host_publishes_midi_and_survives_replugging(board, jack_server, tmp_path):
    path = _mapping(tmp_path, JAW + "[[button]]\ncc = 46\ncommand = 'mode:toggle'\n")
    ctx = zmq.Context.instance()
    rep = ctx.socket(zmq.REP)
    control = f"tcp://127.0.0.1:{rep.bind_to_random_port('tcp://127.0.0.1')}"
    commands: list[object] = []

    def serve() -> None:
        while not commands and rep.poll(20_000):
            commands.append(json.loads(rep.recv()))
            rep.send_json({"ok": True, "mode": "off"})

    server = threading.Thread(target=serve)
    server.start()
    sub = Subscriber()
    proc = subprocess.Popen([ONMODEL, "drive", "midi", "--api", "jack", "--port", board.name, "--mapping", str(path),
                             "--input", sub.endpoint, "--control", control, "--source-id", "board", "-v"],
                            stderr=subprocess.PIPE, text=True, env=host_env())
    log = LogReader(proc)
    jaw = INDEX["jawOpen"]
    try:
        at = log.wait_for("device open", timeout=30)
        board.wait_routed()
        board.send(cc(0, 127), cc(0, 64), cc(0, 0), cc(0, 32), cc(0, 96), gap=0.05)  # picked up on the way down
        frames = sub.wait_for(lambda fs: fs and abs(fs[-1].weights[jaw] - 96 / 127) < 1e-6)
        assert frames[0].weights[jaw] < 0.05  # nothing was published before the fader reached the face
        board.send(cc(46, 127), cc(46, 0))
        server.join(timeout=20)
        assert commands == [{"op": "mode:toggle"}]
        mark = jack_server.log_size()
        board.unplug()
        at = log.wait_for("device lost", after=at)
        board.reopen()
        at = log.wait_for("device back", after=at, timeout=20)
        board.wait_routed()
        # after replugging the fader must take over again, once it crosses the face's 96/127: a sweep from below,
        # again until it does (the first messages after a reconnection can be lost while a loaded machine finishes
        # wiring the new port: the take-over then misses its crossing and waits for the next)
        before = len(sub.snapshot())
        deadline = time.monotonic() + 60
        while True:
            board.send(cc(0, 20), cc(0, 40), cc(0, 60), cc(0, 80), cc(0, 100), cc(0, 110), gap=0.05)
            try:
                frames = sub.wait_for(lambda fs: abs(fs[-1].weights[jaw] - 110 / 127) < 1e-6, timeout=5)
                break
            except AssertionError:
                if time.monotonic() < deadline:
                    continue
                if jack_server.graph_failed_since(mark):  # seen here: a client opened then received nothing either
                    pytest.skip("jackd's process graph failed after the replug: no MIDI reached any client")
                raise AssertionError("the fader never took over again after replugging") from None
        assert all(f.weights[jaw] >= 96 / 127 - 1e-6 for f in frames[before:])  # nothing below the face published
        assert {f.source for f in frames} == {"board"}
    finally:
        proc.send_signal(signal.SIGTERM)
        rc = proc.wait(timeout=15)
        sub.close()
        rep.close(linger=0)
    assert rc == 0, log.text()


def test_learn_mode_writes_the_mapping(board, tmp_path):
    path = tmp_path / "learned.toml"
    proc = subprocess.Popen([ONMODEL, "drive", "midi", "--learn", "--api", "jack", "--port", board.name,
                             "--mapping", str(path)], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=host_env())
    assert proc.stdin is not None and proc.stdout is not None
    out: list[str] = []
    chars: queue.Queue[str] = queue.Queue()
    # A reader thread, so a prompt that never comes (a MIDI message JACK lost) fails the test instead of hanging it.
    threading.Thread(target=lambda: [chars.put(ch) for ch in iter(lambda: proc.stdout.read(1), "")] + [chars.put("")],
                     daemon=True).start()

    def expect(text: str, timeout_s: float = 30.0) -> None:
        buf, deadline = "", time.monotonic() + timeout_s
        while text not in buf:
            try:
                ch = chars.get(timeout=max(0.0, deadline - time.monotonic()))
            except queue.Empty:
                raise AssertionError(f"no {text!r} within {timeout_s:g} s: {''.join(out) + buf}") from None
            assert ch, f"learn mode ended before {text!r}: {''.join(out) + buf}"
            buf += ch
        out.append(buf)

    try:
        expect("Move a fader")
        board.wait_routed()
        board.send(*(m for v in range(0, 128, 16) for m in (cc(3, v, channel=4), cc(35, v, channel=4))), gap=0.01)
        expect("CC 3/35 (14-bit) on MIDI channel 5")
        expect("> ")
        proc.stdin.write("jawOpn\n")  # a typo: refused with a suggestion, asked again
        proc.stdin.flush()
        expect("did you mean jawOpen")
        proc.stdin.write("jawOpen\n")
        proc.stdin.flush()
        expect("saved")
        expect("Move a fader")
        board.send(mido.Message("note_on", note=40, velocity=90))
        expect("note 40")
        proc.stdin.write("mode:toggle\n")
        proc.stdin.flush()
        expect("saved")
        proc.stdin.close()  # Ctrl-D
        assert proc.wait(timeout=15) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    learned = load_mapping(path)
    assert learned.faders == [Fader(("jawOpen",), cc=3, midi_channel=4, bits=14)]
    assert learned.buttons == [Button("mode:toggle", note=40, midi_channel=0)]


def test_list_ports_shows_the_board(board):
    out = subprocess.run([ONMODEL, "drive", "midi", "--api", "jack", "--list-ports"], capture_output=True,
                         text=True, timeout=60, env=host_env())
    assert out.returncode == 0 and board.name in out.stdout
