"""One verbosity story: -v/-q before or after any command's name move the onmodel logger from its default."""

from __future__ import annotations

import logging
import subprocess
import sys

from onmodel import logs
from onmodel.cli import build_parser


def test_levels_step_from_the_default_and_stay_in_range() -> None:
    assert logs.level() == logging.WARNING
    assert logs.level(verbose=1) == logging.INFO and logs.level(verbose=5) == logging.DEBUG
    assert logs.level(quiet=1) == logging.ERROR and logs.level(quiet=9) == logging.CRITICAL
    assert logs.level(quiet=1, default=logging.INFO) == logging.WARNING


def test_flags_work_before_and_after_the_command_name() -> None:
    parser = build_parser()
    for argv, verbose, quiet in ((["-v", "daemon"], 1, 0), (["daemon", "-vv"], 2, 0), (["-q", "ctl", "ping"], 0, 1),
                                 (["ctl", "stats", "-q"], 0, 1), (["refine", "serve", "-v"], 1, 0),
                                 (["train", "-o", "m", "-q"], 0, 1)):
        args = parser.parse_args(argv)
        assert (args.verbose, args.quiet) == (verbose, quiet), argv
    assert parser.parse_args(["daemon"]).log_default == logging.INFO


def test_the_onmodel_logger_gets_the_level_and_other_libraries_stay_at_warning() -> None:
    code = ("import logging\nfrom onmodel import logs\nlogs.configure(verbose=2)\n"
            "print(logging.getLogger('onmodel').level, logging.getLogger().level)")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout.split() == [str(logging.DEBUG), str(logging.WARNING)]
