"""Subcommands of onmodel.refine (filled in by the refine work)."""

from __future__ import annotations

import argparse


def register(sub: "argparse._SubParsersAction[argparse.ArgumentParser]") -> None:
    """Add this package's subcommands to the onmodel parser."""
