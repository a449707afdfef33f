"""Config: TOML sections onto typed dataclasses, flags over file over defaults, errors that name the key."""

from __future__ import annotations

import os
import re
from pathlib import Path

import pytest

from onmodel.cli import build_parser
from onmodel.daemon.cli import config_from_args
from onmodel.daemon.config import DaemonConfig, load_config
from onmodel.errors import ConfigError, SecurityError
from tests.daemon.daemon_helpers import assert_bad_config

TOML = """
model = "/models/alice"
stream = "alice"
prewarm = false

[endpoints]
input = ["tcp://127.0.0.1:7000"]

[merge]
stale_timeout_s = 1
stale_policy = "hold"
priorities = { pad = 3 }

[filter]
mode = "blend"
alpha = 0.5

[smoothing]
enabled = true
min_cutoff = 2

[[osc]]
host = "127.0.0.1"
port = 9000
face = true

[[osc]]
port = 39540
"""


def test_file_over_defaults(tmp_path: Path) -> None:
    path = tmp_path / "d.toml"
    path.write_text(TOML)
    c = load_config(path)
    assert c.model == "/models/alice" and c.stream == "alice" and c.prewarm is False and DaemonConfig().prewarm
    assert c.endpoints.input == ["tcp://127.0.0.1:7000"] and c.endpoints.output == []
    assert c.merge.stale_timeout_s == 1.0 and isinstance(c.merge.stale_timeout_s, float)
    assert c.merge.stale_policy == "hold" and c.merge.priorities == {"pad": 3}
    assert c.filter.mode == "blend" and c.filter.alpha == 0.5
    assert c.smoothing.enabled and c.smoothing.min_cutoff == 2.0 and c.smoothing.beta == DaemonConfig().smoothing.beta
    assert [(t.host, t.port, t.vmc, t.face) for t in c.osc] == [("127.0.0.1", 9000, True, True),
                                                               ("127.0.0.1", 39540, True, False)]


def test_flags_over_file(tmp_path: Path) -> None:
    path = tmp_path / "d.toml"
    path.write_text(TOML)
    args = build_parser().parse_args(["daemon", "--config", str(path), "--mode", "pinned", "--pin", "jawOpen=0.3",
                                      "--osc", "10.0.0.5:39539", "--allow-remote", "--priority", "cam=1",
                                      "--no-smooth", "--prewarm",
                                      "--input-endpoint", "ipc:///tmp/x"])
    c = config_from_args(args)
    assert c.filter.mode == "pinned" and c.filter.pins == {"jawOpen": 0.3} and c.filter.alpha == 0.5
    assert [(t.host, t.port) for t in c.osc] == [("10.0.0.5", 39539)]
    assert c.merge.priorities == {"pad": 3, "cam": 1} and not c.smoothing.enabled
    assert c.endpoints.input == ["ipc:///tmp/x"] and c.model == "/models/alice" and c.prewarm


@pytest.mark.parametrize(("text", "message"), [
    ("bogus = 1", "unknown setting 'bogus'"),
    ("[merge]\nstale_timeout_s = 'soon'", "merge.stale_timeout_s must be a number"),
    ("[merge]\nstale_policy = 'forget'", "merge.stale_policy must be one of"),
    ("[filter]\nmode = 'sideways'", "mode must be one of"),
    ("[filter]\nalpha = 2.0", "alpha must be a number in [0, 1]"),
    ("[filter]\npins = { notAShape = 0.1 }", "not an ARKit blendshape name"),
    ("[smoothing]\nbeta = -1", "smoothing.beta must be >= 0"),
    ("[smoothing]\nenabled = 1", "smoothing.enabled must be true or false"),
    ("prewarm = 'yes'", "prewarm must be true or false"),
    ("[[osc]]\nport = 70000", "osc[0].port (127.0.0.1) must be an integer in [1, 65535]"),
    ("[endpoints]\ninput = 'tcp://x'", "endpoints.input must be a list of strings"),
    ("osc = 3", "osc must be an array of tables"),
    ("[merge\n", "not valid TOML"),
])
def test_bad_config_names_file_and_key(tmp_path: Path, text: str, message: str) -> None:
    assert_bad_config(tmp_path, text, message)


def test_missing_file_and_bad_flags_are_config_errors(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="no such config file"):
        load_config(tmp_path / "none.toml")
    for argv in (["daemon", "--pin", "jawOpen"], ["daemon", "--osc", "nohost"], ["daemon", "--pin", "jawOpen=x"]):
        with pytest.raises(ConfigError):
            config_from_args(build_parser().parse_args(argv))


@pytest.mark.parametrize(("text", "message"), [
    # non-finite numbers: each used to pass, then kill the daemon or turn its output into NaN
    ("[smoothing]\nbeta = inf", "smoothing.beta must be a finite number"),
    ("[smoothing]\nmin_cutoff = inf", "smoothing.min_cutoff must be a finite number"),
    ("[smoothing]\nd_cutoff = nan", "smoothing.d_cutoff must be a finite number"),
    ("[merge]\nstale_timeout_s = inf", "merge.stale_timeout_s must be a finite number > 0"),
    ("[merge]\nease_s = inf", "merge.ease_s must be a finite number >= 0"),
    ("[[presets]]\nname = 'x'\nsmoothing = { beta = inf }", "presets[0] (x): smoothing.beta must be a finite"),
    # types the dataclass defaults do not carry
    ("[merge]\npriorities = { drv = 'high' }", "merge.priorities.drv must be an integer"),
    ("[merge]\npriorities = { drv = true }", "merge.priorities.drv must be an integer"),
    ("[merge]\npriorities = { drv = 1.5 }", "merge.priorities.drv must be an integer"),
    ("[filter]\npins = { jawOpen = true }", "pin jawOpen: value must be a number"),
    ("[endpoints]\ninput_hwm = 3000000000", "endpoints.input_hwm must be an integer in [1, 2147483647]"),
    ("[endpoints]\noutput_hwm = 0", "endpoints.output_hwm must be an integer in [1, 2147483647]"),
    ("[merge]\nmax_sources = 0", "merge.max_sources must be an integer in [1, 65536]"),
    # files tomllib cannot take
    ("x = " + "[" * 5000 + "]" * 5000, "nested too deeply"),
])
def test_every_value_is_checked_at_load(tmp_path: Path, text: str, message: str) -> None:
    assert_bad_config(tmp_path, text, message)


def test_non_utf8_and_non_regular_config_files_are_clear_errors(tmp_path: Path) -> None:
    path = tmp_path / "latin1.toml"
    path.write_bytes(b"stream = '\xe9t\xe9'\n")
    with pytest.raises(ConfigError, match=r"latin1.toml: not UTF-8 text \(byte 10\)"):
        load_config(path)
    fifo = tmp_path / "fifo.toml"
    os.mkfifo(fifo)
    with pytest.raises(ConfigError, match="fifo.toml: not a regular file"):
        load_config(fifo)
    big = tmp_path / "big.toml"
    big.write_text("# " + "x" * (2 << 20))
    with pytest.raises(ConfigError, match="big.toml: .* more than the"):
        load_config(big)


@pytest.mark.parametrize("flag", ["--beta", "--min-cutoff", "--d-cutoff", "--alpha", "--stale-timeout", "--ease"])
@pytest.mark.parametrize("value", ["inf", "-inf", "nan", "1e999"])
def test_non_finite_flags_are_refused_with_the_field_named(flag: str, value: str) -> None:
    field = {"--beta": "smoothing.beta", "--min-cutoff": "smoothing.min_cutoff", "--d-cutoff": "smoothing.d_cutoff",
             "--alpha": "alpha", "--stale-timeout": "merge.stale_timeout_s", "--ease": "merge.ease_s"}[flag]
    with pytest.raises(ConfigError, match=re.escape(field)):
        config_from_args(build_parser().parse_args(["daemon", f"{flag}={value}"]))


@pytest.mark.parametrize("target", ["10.0.0.5:39539", "0.0.0.0:39539", "192.168.1.20:9000", "[2001:db8::1]:9000"])
def test_a_non_loopback_osc_target_needs_the_explicit_opt_in(target: str) -> None:
    """A config test used to accept ``--osc 10.0.0.5``: faces sent in plaintext off the machine without a word."""
    with pytest.raises(SecurityError, match="refusing OSC target .* not a loopback address.*--allow-remote"):
        config_from_args(build_parser().parse_args(["daemon", "--osc", target]))
    c = config_from_args(build_parser().parse_args(["daemon", "--osc", target, "--allow-remote"]))
    assert c.osc[0].port in (39539, 9000)
    assert config_from_args(build_parser().parse_args(["daemon", "--osc", "localhost:39539"])).osc[0].host == \
        "localhost"
