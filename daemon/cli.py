"""Subcommands of onmodel.daemon (filled in by the daemon work)."""

from __future__ import annotations

import argparse


def register(sub: "argparse._SubParsersAction[argparse.ArgumentParser]") -> None:
    """Add this package's subcommands to the onmodel parser."""
