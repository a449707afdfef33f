"""Driver discovery through real entry points (dist-info directories on sys.path), and `onmodel drive --list`."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

from onmodel.drivers import registry
from onmodel.drivers.replay import ReplayDriver
from onmodel.errors import ConfigError, DeviceError
from tests.drivers.helpers import ONMODEL, host_env, write_plugin


@pytest.fixture
def plugins(tmp_path, monkeypatch):
    """A site directory holding a good plugin, one with a missing dependency, and one that is no driver."""
    (tmp_path / "good_plugin.py").write_text(textwrap.dedent("""
        from onmodel.drivers.base import Driver

        class Good(Driver):
            name = "good"
            description = "a good plugin"
            channels = ("jawOpen",)

            def _read(self, timeout):
                return None
    """))
    (tmp_path / "needs_missing.py").write_text("import onmodel_no_such_dependency\n")
    write_plugin(tmp_path, "test-plugins", {"good": "good_plugin:Good", "needsdep": "needs_missing:Driver",
                                            "notadriver": "json:dumps", "replay": "json:loads"})
    monkeypatch.syspath_prepend(str(tmp_path))
    return tmp_path


def test_the_builtin_drivers_are_registered():
    assert {"replay", "gamepad", "midi", "webcam"} <= set(registry.names())
    assert registry.load("replay") is ReplayDriver


def test_plugins_are_discovered_and_broken_ones_listed_with_the_reason(plugins):
    infos = {i.name: i for i in registry.discover()}
    assert infos["good"].available and infos["good"].description == "a good plugin"
    assert infos["good"].distribution == "test-plugins"
    assert not infos["needsdep"].available
    assert "onmodel_no_such_dependency" in infos["needsdep"].error
    assert not infos["notadriver"].available and "not an onmodel.drivers.base.Driver" in infos["notadriver"].error


def test_a_name_registered_twice_is_listed_once(plugins):
    assert registry.names().count("replay") == 1


def test_load_errors_say_what_is_wrong(plugins):
    with pytest.raises(ConfigError, match="no driver named 'nosuch'.*good"):
        registry.load("nosuch")
    with pytest.raises(DeviceError, match="unavailable.*onmodel_no_such_dependency"):
        registry.load("needsdep")


def test_drive_list_shows_availability(plugins):
    out = subprocess.run([ONMODEL, "drive", "--list"], capture_output=True, text=True, env=host_env(plugins),
                         timeout=60)
    assert out.returncode == 0, out.stderr
    lines = {line.split()[0]: line for line in out.stdout.splitlines() if line and not line.startswith(" ")}
    assert lines["replay"].split(None, 2) == ["replay", "available", ReplayDriver.description]
    assert lines["good"].split(None, 2) == ["good", "available", "a good plugin"]
    assert lines["needsdep"].split(None, 2) == [
        "needsdep", "unavailable",
        "import failed (missing module 'onmodel_no_such_dependency'): No module named 'onmodel_no_such_dependency'"]
    assert "(from test-plugins, good_plugin:Good)" in out.stdout


def test_drive_unknown_name_is_one_line_error(plugins):
    out = subprocess.run([sys.executable, "-m", "onmodel.cli", "drive", "nosuch"], capture_output=True, text=True,
                         env=host_env(plugins), timeout=60)
    assert out.returncode == 2
    assert "no driver named 'nosuch'" in out.stderr and "Traceback" not in out.stderr


def test_a_plugin_cannot_take_a_builtin_name(plugins):
    assert registry.load("replay") is ReplayDriver


@pytest.mark.parametrize("driver, module, package", [
    ("midi", "mido", "mido"),
    ("midi", "rtmidi", "python-rtmidi"),
    ("webcam", "cv2", "opencv-contrib-python-headless"),
])
def test_a_builtin_driver_without_its_library_says_what_to_install(driver, module, package):
    # The library is made unimportable at the import boundary, as in an install without the drivers extra.
    code = (f"import sys; sys.modules[{module!r}] = None\n"
            "from onmodel.cli import main\n"
            f"sys.exit(main(['drive', {driver!r}]))\n")
    missing = f"{package} is not installed: pip install 'onmodel[drivers]'"
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=host_env(), timeout=60)
    assert run.returncode == 2
    assert run.stderr == f"onmodel drive: error: driver {driver!r} is unavailable: {missing}\n"
    listed = subprocess.run([sys.executable, "-c", code.replace(f"'drive', {driver!r}", "'drive', '--list'")],
                            capture_output=True, text=True, env=host_env(), timeout=60)
    line = next(ln for ln in listed.stdout.splitlines() if ln.startswith(driver))
    assert line.split(None, 2) == [driver, "unavailable", missing]


@pytest.mark.parametrize(("name", "intent"), [("gamepad", "set"), ("midi", "set"), ("webcam", "estimated"),
                                              ("replay", "estimated")])
def test_each_builtin_driver_declares_whether_a_person_sets_its_channels(name, intent):
    """A person holds a stick or a fader (set: the manifold keeps it); a webcam or a take is a model's estimate."""
    assert registry.load(name).intent == intent
