"""Presets: named filter settings from the config, applied by preset:next/prev/NAME over control and `onmodel ctl`."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from onmodel.daemon.config import FilterConfig, PresetConfig, SmoothingConfig, default_presets, load_config
from onmodel.daemon.control import ControlHandler
from onmodel.daemon.filter import FrameFilter
from onmodel.projector.manifold import Manifold
from tests.daemon.daemon_helpers import Daemon, assert_bad_config, short_dir


class Target:
    """What the control handler drives: a real frame filter; stats and info as the service's, minus the sockets."""

    def __init__(self, manifold: Manifold, config: FilterConfig | None = None,
                 smoothing: SmoothingConfig | None = None) -> None:
        self.filter = FrameFilter(manifold, config or FilterConfig(), smoothing or SmoothingConfig())

    def stats(self) -> dict[str, Any]:
        return {"frames_in": 0}

    def info(self) -> dict[str, Any]:
        return {"pid": 1}

    def request_reload(self, model: str | None) -> None:
        raise AssertionError("no reload in these tests")

    def start_recording(self, path: str) -> dict[str, Any]:
        raise AssertionError("no recording in these tests")

    def stop_recording(self) -> dict[str, Any]:
        raise AssertionError("no recording in these tests")


@pytest.fixture(scope="module")
def manifold(bundle: Path) -> Manifold:
    return Manifold.load(bundle)


def _ok(handler: ControlHandler, cmd: str) -> dict[str, Any]:
    reply = handler.handle({"op": cmd})
    assert reply is not None and reply["ok"], (cmd, reply)
    return reply


def test_built_in_presets_cycle_both_ways(manifold: Manifold) -> None:
    h = ControlHandler(Target(manifold))
    assert _ok(h, "get")["preset"] == "natural" and _ok(h, "get")["presets"] == ["natural", "raw", "half", "smooth"]
    raw = _ok(h, "preset:next")
    assert (raw["preset"], raw["mode"], raw["smoothing"]["enabled"]) == ("raw", "off", False)
    half = _ok(h, "preset:next")
    assert (half["preset"], half["mode"], half["alpha"]) == ("half", "blend", 0.5)
    smooth = _ok(h, "preset:next")
    assert (smooth["preset"], smooth["mode"], smooth["smoothing"]["enabled"]) == ("smooth", "project", True)
    natural = _ok(h, "preset:next")  # wraps round, and turns the smoothing back off
    assert (natural["preset"], natural["mode"], natural["smoothing"]["enabled"]) == ("natural", "project", False)
    assert _ok(h, "preset:prev")["preset"] == "smooth"
    assert _ok(h, "preset:half")["mode"] == "blend"
    assert _ok(h, "stats")["preset"] == "half" and _ok(h, "stats")["frames_in"] == 0


def test_a_preset_changes_what_the_filter_outputs(manifold: Manifold) -> None:
    target = Target(manifold)
    h = ControlHandler(target)
    x = np.random.default_rng(3).random(52).astype(np.float32)
    projected = target.filter(x, 0.0).corrected
    _ok(h, "preset:raw")
    np.testing.assert_array_equal(target.filter(x, 0.1).corrected, x)
    _ok(h, "preset:half")
    np.testing.assert_allclose(target.filter(x, 0.2).corrected, 0.5 * x + 0.5 * projected, atol=1e-5)


def test_changing_a_setting_leaves_the_preset_and_next_steps_on(manifold: Manifold) -> None:
    h = ControlHandler(Target(manifold))
    _ok(h, "preset:half")
    assert _ok(h, "mode:toggle")["preset"] is None  # off is no longer "half"
    assert _ok(h, "get")["mode"] == "off"
    assert _ok(h, "preset:next")["preset"] == "smooth"  # next steps from the last preset applied
    assert _ok(h, "mode:toggle")["mode"] == "off" and _ok(h, "mode:toggle")["mode"] == "project"
    assert _ok(h, "get")["preset"] == "smooth"  # back to the preset's own settings


def test_starting_off_any_preset_next_takes_the_first_and_prev_the_last(manifold: Manifold) -> None:
    start = FilterConfig(mode="pinned", pins={"jawOpen": 0.3})
    assert _ok(ControlHandler(Target(manifold, start)), "get")["preset"] is None
    assert _ok(ControlHandler(Target(manifold, start)), "preset:next")["preset"] == "natural"
    assert _ok(ControlHandler(Target(manifold, start)), "preset:prev")["preset"] == "smooth"


def test_preset_smoothing_keeps_the_parameters_it_does_not_name(manifold: Manifold) -> None:
    presets = [PresetConfig("calm", smoothing={"enabled": True, "beta": 0.3}), PresetConfig("plain")]
    target = Target(manifold, smoothing=SmoothingConfig(min_cutoff=2.5, stage="before"))
    h = ControlHandler(target, presets)
    calm = _ok(h, "preset:calm")["smoothing"]
    assert calm == {"enabled": True, "stage": "before", "min_cutoff": 2.5, "beta": 0.3, "d_cutoff": 1.0}
    plain = _ok(h, "preset:plain")["smoothing"]
    assert plain["enabled"] is False and plain["min_cutoff"] == 2.5


def test_unknown_and_missing_presets_are_refused(manifold: Manifold) -> None:
    h = ControlHandler(Target(manifold))
    reply = h.handle({"op": "preset:sideways"})
    assert reply is not None and not reply["ok"] and reply["error"]["code"] == "unknown_preset"
    assert "unknown preset 'sideways'" in reply["error"]["message"] and "natural" in reply["error"]["message"]
    empty = ControlHandler(Target(manifold), [])
    reply = empty.handle({"op": "preset:next"})
    assert reply is not None and not reply["ok"] and "no presets configured" in reply["error"]["message"]
    assert _ok(empty, "get")["preset"] is None and _ok(empty, "get")["presets"] == []


def test_presets_from_the_config_file(tmp_path: Path) -> None:
    path = tmp_path / "daemon.toml"
    path.write_text('[[presets]]\nname = "live"\n\n[[presets]]\nname = "mouth"\nmode = "pinned"\n'
                    'pins = { jawOpen = 0.4 }\nsmoothing = { enabled = true, beta = 1 }\n')
    presets = load_config(path).presets
    assert [p.name for p in presets] == ["live", "mouth"]
    assert presets[1].pins == {"jawOpen": 0.4} and presets[1].smoothing == {"enabled": True, "beta": 1.0}
    assert presets[0].mode == "project" and presets[0].smoothing_changes() == {"enabled": False}
    assert [p.name for p in load_config(None).presets] == [p.name for p in default_presets()]


@pytest.mark.parametrize(("text", "message"), [
    ("presets = 3", "presets must be an array of tables"),
    ('[[presets]]\nmode = "off"', "presets[0].name is missing"),
    ('[[presets]]\nname = "a"\n[[presets]]\nname = "a"', "presets[1].name 'a' is used by an earlier preset"),
    ('[[presets]]\nname = "next"', "presets[0].name 'next' is reserved"),
    ('[[presets]]\nname = "two words"', "presets[0].name must be a non-empty name without spaces"),
    ('[[presets]]\nname = "a"\nmode = "sideways"', "presets[0] (a): mode must be one of"),
    ('[[presets]]\nname = "a"\nalpha = 1.5', "presets[0] (a): alpha must be a number in [0, 1]"),
    ('[[presets]]\nname = "a"\npins = { noShape = 0.1 }', "presets[0] (a): pin 'noShape' is not an ARKit"),
    ('[[presets]]\nname = "a"\ncolour = "red"', "unknown setting 'presets[0].colour'"),
    ('[[presets]]\nname = "a"\nsmoothing = { speed = 2 }', "unknown setting 'presets[0].smoothing.speed'"),
    ('[[presets]]\nname = "a"\nsmoothing = { beta = "x" }', "presets[0].smoothing.beta must be a number"),
    ('[[presets]]\nname = "a"\nsmoothing = { min_cutoff = 0 }', "presets[0] (a): smoothing.min_cutoff must be > 0"),
    ('[[presets]]\nname = "a"\nsmoothing = true', "presets[0].smoothing must be a table"),
])
def test_bad_presets_name_file_and_key(tmp_path: Path, text: str, message: str) -> None:
    assert_bad_config(tmp_path, text, message)


def test_ctl_preset_against_a_real_daemon(bundle: Path) -> None:
    config = short_dir() / "presets.toml"
    config.write_text('[[presets]]\nname = "live"\n\n[[presets]]\nname = "soft"\nmode = "blend"\nalpha = 0.25\n'
                      'smoothing = { enabled = true }\n')
    with Daemon(bundle, "--config", str(config)) as d:
        def ctl(*args: str) -> subprocess.CompletedProcess[str]:
            return subprocess.run([sys.executable, "-m", "onmodel.cli", "ctl", "--control", d.control, *args],
                                  env=d.env, capture_output=True, text=True, timeout=60)

        got = json.loads(ctl("--json", "get").stdout)
        assert got["preset"] == "live" and got["presets"] == ["live", "soft"]
        soft = json.loads(ctl("preset", "next").stdout)
        assert (soft["preset"], soft["mode"], soft["alpha"], soft["smoothing"]["enabled"]) == ("soft", "blend", 0.25,
                                                                                               True)
        assert json.loads(ctl("preset", "prev").stdout)["preset"] == "live"
        assert json.loads(ctl("preset", "soft").stdout)["mode"] == "blend"
        stats = ctl("stats")
        assert stats.returncode == 0 and "preset soft" in stats.stdout
        bad = ctl("preset", "natural")  # the config's list replaced the built-in one
        assert bad.returncode == 1 and "unknown preset 'natural' (known: next, prev, live, soft)" in bad.stderr
        assert d.ctl("ping")["ok"]
