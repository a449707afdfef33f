"""Subcommands of onmodel.drivers (filled in by the drivers work)."""

from __future__ import annotations

import argparse


def register(sub: "argparse._SubParsersAction[argparse.ArgumentParser]") -> None:
    """Add this package's subcommands to the onmodel parser."""
