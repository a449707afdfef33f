"""The systemd user units: well-formed, restart on failure, and they run the commands the CLI really has."""

from __future__ import annotations

import configparser
import shlex
from pathlib import Path

from onmodel.cli import build_parser

UNITS = Path(__file__).resolve().parents[2] / "systemd"


def _unit(name: str) -> configparser.ConfigParser:
    parser = configparser.ConfigParser(strict=False, interpolation=None)
    parser.optionxform = str  # type: ignore[assignment,method-assign]
    parser.read_string((UNITS / name).read_text())
    return parser


def test_daemon_unit() -> None:
    u = _unit("onmodel-daemon.service")
    s = u["Service"]
    assert s["Restart"] == "on-failure" and s["Type"] == "simple" and "HUP" in s["ExecReload"]
    argv = shlex.split(s["ExecStart"])
    assert argv[0].endswith("/onmodel") and argv[1] == "daemon"
    args = build_parser().parse_args(argv[1:])  # the flags exist
    assert args.config == "%E/onmodel/daemon.toml"
    assert u["Install"]["WantedBy"] == "default.target" and "After" not in u["Unit"]  # no ordering cycle


def test_driver_template_runs_one_driver_per_instance() -> None:
    u = _unit("onmodel-driver@.service")
    s = u["Service"]
    assert s["Restart"] == "on-failure" and "onmodel drive %i" in s["ExecStart"]
    assert u["Unit"]["After"] == "onmodel-daemon.service"
    readme = (UNITS / "README.md").read_text()
    assert "systemctl --user enable --now onmodel-daemon" in readme and "onmodel-driver@webcam" in readme
