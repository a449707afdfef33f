"""Subcommands of onmodel.projector (filled in by the projector work)."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(sub: "argparse._SubParsersAction[argparse.ArgumentParser]") -> None:
    """Add this package's subcommands to the onmodel parser."""
    _register_train(sub)
    _register_eval(sub)


def _register_train(sub: "argparse._SubParsersAction[argparse.ArgumentParser]") -> None:
    p = sub.add_parser(
        "train", help="train the face manifold (one denoising autoencoder per region) on takes",
        description="Train the manifold of natural faces: split the takes by time blocks, balance each region "
                    "(k-means + SMOTE + undersampling), fit a denoising autoencoder per region for each candidate "
                    "hidden width, keep the best on the held-out blocks, write a model bundle and a training-curve "
                    "PNG. Reproducible: the same takes and flags give the same weights.")
    p.add_argument("corpus", nargs="*", type=Path, metavar="CORPUS",
                   help="take CSVs (Live Link Face or ARKit) or folders of them (default: the bundled corpus)")
    p.add_argument("-o", "--output", required=True, type=Path, metavar="MODEL_DIR", help="bundle directory to write")
    p.add_argument("--epochs", type=int, default=150, help="epochs per candidate (default: 150)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default: 0)")
    p.add_argument("--samples", type=int, default=10_000, help="balanced samples per region (default: 10000)")
    p.add_argument("--grid", action="append", default=[], metavar="REGION=W-W-W[,W-W-W...]",
                   help="hidden-width candidates of a region, e.g. top=7-4-7,10-5-10 (repeatable; default: "
                        "top 7-4-7,10-5-10,12-6-12 and bottom 12-7-12,16-8-16,20-10-20)")
    p.add_argument("--with-bookmarks", nargs="?", const="", default=None, metavar="DB",
                   help="add the refine bookmarks (default database when DB is omitted) to the training set")
    p.add_argument("--bookmark-share", type=float, default=0.1,
                   help="share of each region's balanced samples given to bookmarks (default: 0.1)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_train)


def _train(args: argparse.Namespace) -> int:
    from onmodel.projector import train_cli

    return train_cli.run_train(args)


def _register_eval(sub: "argparse._SubParsersAction[argparse.ArgumentParser]") -> None:
    p = sub.add_parser(
        "eval", help="evaluate a model on its held-out corpus blocks: markdown report and figures",
        description="Evaluate a manifold on the corpus blocks its training held out: reconstruction of natural "
                    "faces, denoising (Gaussian noise, conflicting activations) against a PCA baseline of the same "
                    "latent size, random faces, sparsity. Writes report.md and PNG figures.")
    p.add_argument("--model", type=Path, default=None, metavar="DIR", help="model bundle (default: the bundled one)")
    p.add_argument("--out", type=Path, default=Path("onmodel-eval"), metavar="DIR",
                   help="report directory (default: ./onmodel-eval)")
    p.add_argument("--corpus", nargs="+", type=Path, default=None, metavar="PATH",
                   help="where the model's training takes are, files or folders (default: the bundled corpus)")
    p.add_argument("--seed", type=int, default=0, help="seed of the corruptions and random faces (default: 0)")
    p.set_defaults(func=_eval)


def _eval(args: argparse.Namespace) -> int:
    from onmodel.projector import train_cli

    return train_cli.run_eval(args)
