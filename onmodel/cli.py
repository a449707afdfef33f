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
from collections.abc import Sequence

from onmodel import __version__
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
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more logging (-vv for debug)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for package in SUBCOMMAND_PACKAGES:
        importlib.import_module(f"onmodel.{package}.cli").register(sub)
    return parser


def configure_logging(verbosity: int) -> None:
    level = logging.WARNING - 10 * min(verbosity, 2)
    logging.basicConfig(level=level, format="%(asctime)s %(levelname)s %(name)s: %(message)s", stream=sys.stderr)


def main(argv: Sequence[str] | None = None) -> int:
    # Three BLAS/OpenMP runtimes (numpy, torch, GPy's scipy) fight over 2 cores otherwise; one thread each is faster.
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    configure_logging(args.verbose)
    try:
        return int(args.func(args) or 0)
    except OnmodelError as err:
        print(f"onmodel {args.command}: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
