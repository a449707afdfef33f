"""Run a command with every core kept busy by CPU burners: how the test suite is checked on a loaded machine.

    python scripts/under_load.py [--burners N] -- COMMAND [ARG ...]

The burners are plain busy loops, one process per core by default (``os.cpu_count()``), at normal priority so the
command competes with them for every core; they stop when the command ends (or on Ctrl-C). The exit status is the
command's. ``make test-loaded`` runs the suite this way.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import subprocess
import sys


def burn() -> None:
    """Spin forever: one core's worth of load."""
    x = 0
    while True:
        x = (x * 1103515245 + 12345) & 0xFFFFFFFF


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     usage="%(prog)s [--burners N] -- COMMAND [ARG ...]")
    parser.add_argument("--burners", type=int, default=os.cpu_count() or 1,
                        help="busy processes to run beside the command (default: one per core, %(default)s)")
    parser.add_argument("command", nargs=argparse.REMAINDER, help="the command to run under load")
    args = parser.parse_args(argv)
    command = args.command[1:] if args.command[:1] == ["--"] else args.command
    if not command:
        parser.error("no command given (put it after --)")
    if args.burners < 0:
        parser.error("--burners must be 0 or more")
    burners = [mp.Process(target=burn, daemon=True) for _ in range(args.burners)]
    for b in burners:
        b.start()
    print(f"under_load: {len(burners)} CPU burners running beside: {' '.join(command)}", file=sys.stderr, flush=True)
    try:
        return subprocess.call(command)
    except KeyboardInterrupt:
        return 130
    finally:
        for b in burners:
            b.terminate()
        for b in burners:
            b.join()


if __name__ == "__main__":
    sys.exit(main())
