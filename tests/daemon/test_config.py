"""Config: TOML sections onto typed dataclasses, flags over file over defaults, errors that name the key."""

from __future__ import annotations

from pathlib import Path

import pytest

from onmodel.cli import build_parser
from onmodel.daemon.cli import config_from_args
from onmodel.daemon.config import DaemonConfig, load_config
from onmodel.errors import ConfigError

TOML = """
model = "/models/alice"
stream = "alice"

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
face = false

[[osc]]
port = 39540
"""


def test_file_over_defaults(tmp_path: Path) -> None:
    path = tmp_path / "d.toml"
    path.write_text(TOML)
    c = load_config(path)
    assert c.model == "/models/alice" and c.stream == "alice"
    assert c.endpoints.input == ["tcp://127.0.0.1:7000"] and c.endpoints.output == []
    assert c.merge.stale_timeout_s == 1.0 and isinstance(c.merge.stale_timeout_s, float)
    assert c.merge.stale_policy == "hold" and c.merge.priorities == {"pad": 3}
    assert c.filter.mode == "blend" and c.filter.alpha == 0.5
    assert c.smoothing.enabled and c.smoothing.min_cutoff == 2.0 and c.smoothing.beta == DaemonConfig().smoothing.beta
    assert [(t.host, t.port, t.vmc, t.face) for t in c.osc] == [("127.0.0.1", 9000, True, False),
                                                               ("127.0.0.1", 39540, True, True)]


def test_flags_over_file(tmp_path: Path) -> None:
    path = tmp_path / "d.toml"
    path.write_text(TOML)
    args = build_parser().parse_args(["daemon", "--config", str(path), "--mode", "pinned", "--pin", "jawOpen=0.3",
                                      "--osc", "10.0.0.5:39539", "--priority", "cam=1", "--no-smooth",
                                      "--input-endpoint", "ipc:///tmp/x"])
    c = config_from_args(args)
    assert c.filter.mode == "pinned" and c.filter.pins == {"jawOpen": 0.3} and c.filter.alpha == 0.5
    assert [(t.host, t.port) for t in c.osc] == [("10.0.0.5", 39539)]
    assert c.merge.priorities == {"pad": 3, "cam": 1} and not c.smoothing.enabled
    assert c.endpoints.input == ["ipc:///tmp/x"] and c.model == "/models/alice"


@pytest.mark.parametrize(("text", "message"), [
    ("bogus = 1", "unknown setting 'bogus'"),
    ("[merge]\nstale_timeout_s = 'soon'", "merge.stale_timeout_s must be a number"),
    ("[merge]\nstale_policy = 'forget'", "merge.stale_policy must be one of"),
    ("[filter]\nmode = 'sideways'", "mode must be one of"),
    ("[filter]\nalpha = 2.0", "alpha must be a number in [0, 1]"),
    ("[filter]\npins = { notAShape = 0.1 }", "not an ARKit blendshape name"),
    ("[smoothing]\nbeta = -1", "smoothing.beta must be >= 0"),
    ("[smoothing]\nenabled = 1", "smoothing.enabled must be true or false"),
    ("[[osc]]\nport = 70000", "port out of range"),
    ("[endpoints]\ninput = 'tcp://x'", "endpoints.input must be a list of strings"),
    ("osc = 3", "osc must be an array of tables"),
    ("[merge\n", "not valid TOML"),
])
def test_bad_config_names_file_and_key(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as err:
        load_config(path)
    assert str(path) in str(err.value) and message in str(err.value)


def test_missing_file_and_bad_flags_are_config_errors(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="no such config file"):
        load_config(tmp_path / "none.toml")
    for argv in (["daemon", "--pin", "jawOpen"], ["daemon", "--osc", "nohost"], ["daemon", "--pin", "jawOpen=x"]):
        with pytest.raises(ConfigError):
            config_from_args(build_parser().parse_args(argv))
