"""Handlers of ``onmodel train`` and ``onmodel eval`` (parsers in projector/cli.py). Their heavy imports (torch for
training, scikit-learn and matplotlib for evaluation) happen inside the handlers, so importing this is light."""

from __future__ import annotations

import argparse
import dataclasses
import logging
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from onmodel.errors import ConfigError, InputFormatError
from onmodel.paths import bundled_takes

log = logging.getLogger(__name__)


def expand_corpus(paths: Sequence[Path]) -> list[Path]:
    """Take files from CSV paths and folders (their ``*.csv``, sorted); the bundled corpus when none are given."""
    if not paths:
        return bundled_takes()
    files: list[Path] = []
    for p in paths:
        if p.is_dir():
            found = sorted(p.glob("*.csv"))
            if not found:
                raise InputFormatError("folder holds no .csv takes", path=p)
            files.extend(found)
        elif p.is_file():
            files.append(p)
        else:
            raise InputFormatError("no such file or folder", path=p)
    return files


def parse_grid(specs: Sequence[str], base: dict[str, tuple[tuple[int, ...], ...]]) -> dict:
    """``["top=7-4-7,10-5-10", ...]`` over the default grid ``base`` -> {region: ((7, 4, 7), (10, 5, 10)), ...}."""
    grid = dict(base)
    for spec in specs:
        region, sep, widths = spec.partition("=")
        if not sep or region not in base:
            raise ConfigError(f"--grid {spec!r}: expected REGION=W-W-W[,W-W-W...] with REGION one of {sorted(base)}")
        try:
            cands = tuple(tuple(int(w) for w in c.split("-")) for c in widths.split(","))
        except ValueError:
            raise ConfigError(f"--grid {spec!r}: widths must be integers like 7-4-7") from None
        if any(len(c) != 3 or min(c) < 1 for c in cands):
            raise ConfigError(f"--grid {spec!r}: each candidate is 3 positive hidden widths, e.g. 7-4-7")
        grid[region] = cands
    return grid


def load_extra(db: str | None) -> tuple[np.ndarray, Path] | None:
    """Bookmarked faces (m, 52) from the refine bookmark store and the store's absolute path, or None without
    ``--with-bookmarks``."""
    if db is None:
        return None
    from onmodel.bookmarks import DEFAULT_DB, load_bookmark_frames
    path = (Path(db) if db else DEFAULT_DB).resolve()
    frames = np.asarray(load_bookmark_frames(path), dtype=np.float32)
    if len(frames) == 0:
        raise ConfigError(f"--with-bookmarks: no bookmarks in {path}")
    return frames, path


def run_train(args: argparse.Namespace) -> int:
    from onmodel.projector.train import DEFAULT_GRID, TrainConfig, save_model, train
    from onmodel.takes import read_takes

    if args.epochs < 1 or args.samples < 2 or args.restarts < 1:
        raise ConfigError("--epochs and --restarts must be >= 1, --samples >= 2")
    if not 0.0 < args.bookmark_share < 1.0:
        raise ConfigError("--bookmark-share must be in (0, 1)")
    config = TrainConfig(epochs=args.epochs, seed=args.seed, samples=args.samples, restarts=args.restarts,
                         grid=parse_grid(args.grid, dict(DEFAULT_GRID)), extra_share=args.bookmark_share)
    takes = read_takes(expand_corpus(args.corpus))
    bookmarks = load_extra(args.with_bookmarks)
    start = time.perf_counter()
    result = train(takes, config, extra=None if bookmarks is None else bookmarks[0], progress=not args.quiet)
    if bookmarks is not None:
        result = dataclasses.replace(result, extra_source=str(bookmarks[1]))
    path = save_model(result, args.output)
    seconds = time.perf_counter() - start
    section = result.training_section()
    print(f"trained on {sum(t.n_frames for t in takes)} frames of {len(takes)} takes "
          f"({result.train_frames} training, {result.val_frames} held out"
          + (f", {result.extra_frames} bookmarks" if result.extra_frames else "") + f") in {seconds:.1f} s")
    for r in result.regions:
        losses = ", ".join(f"{k} {v:.5f}" for k, v in section["validation_loss"][r.name].items())
        print(f"  {r.name}: chose {r.best.label}  (validation loss: {losses})")
    print(f"wrote {path}")
    return 0


def run_eval(args: argparse.Namespace) -> int:
    from onmodel.projector.evaluate import EvalConfig, evaluate, write_report

    report = evaluate(args.model, expand_corpus(args.corpus or []), dataclasses.replace(EvalConfig(), seed=args.seed),
                      bookmarks=args.bookmarks, baseline=args.baseline, cross_take=args.cross_take)
    path = write_report(report, args.output)
    print(report.summary())
    print(f"wrote {path}")
    return 0
