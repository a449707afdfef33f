"""The ``onmodel`` command. Each folder contributes its subcommands through ``<package>.cli.register(subparsers)``.

A subcommand's ``register`` only builds its parser and sets ``func``; heavy imports (torch, GPy, pyrender) happen
inside ``func`` so that ``onmodel --help`` and the run-time commands stay light.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys
from collections.abc import Iterator, Sequence

from onmodel import __version__, keys_cli, logs
from onmodel.errors import OnmodelError

#: Packages whose ``cli`` module adds subcommands, in the order ``--help`` lists them.
SUBCOMMAND_PACKAGES = ("projector", "daemon", "drivers", "viewer", "refine")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="onmodel",
        description="Keep facial expressions on-model: learn a manifold of natural faces, project device input "
                    "onto it in real time, stream the result to viewers and engines, refine faces by hand.",
    )
    parser.add_argument("--version", action="version", version=f"onmodel {__version__}")
    logs.add_verbosity(parser, defaults=True)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for package in SUBCOMMAND_PACKAGES:
        importlib.import_module(f"onmodel.{package}.cli").register(sub)
    keys_cli.register(sub)
    for leaf in _leaves(parser):  # -v/-q after any subcommand's name too
        if leaf is not parser:
            logs.add_verbosity(leaf)
    return parser


def _leaves(parser: argparse.ArgumentParser) -> Iterator[argparse.ArgumentParser]:
    """The parsers of the commands that run (those without subcommands of their own)."""
    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    if not subs:
        yield parser
    for action in subs:
        for child in dict.fromkeys(action.choices.values()):  # aliases map to the same parser
            yield from _leaves(child)


def main(argv: Sequence[str] | None = None) -> int:
    # Three BLAS/OpenMP runtimes (numpy, torch, GPy's scipy) fight over 2 cores otherwise; one thread each is faster.
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    logs.configure(args.verbose, args.quiet, getattr(args, "log_default", logging.WARNING))
    try:
        return int(args.func(args) or 0)
    except OnmodelError as err:
        print(f"onmodel {args.command}: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
