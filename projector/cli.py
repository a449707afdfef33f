"""Subcommands of onmodel.projector (filled in by the projector work)."""

from __future__ import annotations

import argparse


def register(sub: "argparse._SubParsersAction[argparse.ArgumentParser]") -> None:
    """Add this package's subcommands to the onmodel parser."""
