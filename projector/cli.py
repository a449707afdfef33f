"""Subcommands of onmodel.projector: ``onmodel train``, ``eval``, ``project`` and ``export``."""

from __future__ import annotations

import argparse
from pathlib import Path

from onmodel.extras import require


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add this package's subcommands to the onmodel parser."""
    _register_train(sub)
    _register_eval(sub)
    _register_project(sub)
    _register_export(sub)


def _register_train(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "train", help="train the face manifold (one denoising autoencoder per region) on takes",
        description="Train the manifold of natural faces: split the takes by time blocks, balance each region "
                    "(k-means + SMOTE + undersampling), fit a denoising autoencoder per region for each candidate "
                    "hidden width and seed, keep the best on the held-out blocks, write a model bundle and a "
                    "training-curve PNG. Reproducible: the same takes and flags give the same weights.")
    p.add_argument("corpus", nargs="*", type=Path, metavar="CORPUS",
                   help="take CSVs (Live Link Face or ARKit) or folders of them (default: the bundled corpus)")
    p.add_argument("-o", "--output", required=True, type=Path, metavar="MODEL_DIR", help="bundle directory to write")
    p.add_argument("--epochs", type=int, default=150, help="epochs per candidate (default: 150)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default: 0)")
    p.add_argument("--samples", type=int, default=10_000, help="balanced samples per region (default: 10000)")
    p.add_argument("--restarts", type=int, default=1,
                   help="fits per hidden width from different seeds, the best kept (default: 1)")
    p.add_argument("--grid", action="append", default=[], metavar="REGION=W-W-W[,W-W-W...]",
                   help="hidden-width candidates of a region, e.g. top=7-4-7,10-5-10 (repeatable; default: "
                        "top 32-6-32 and bottom 48-10-48)")
    p.add_argument("--with-bookmarks", nargs="?", const="", default=None, metavar="DB",
                   help="add the refine bookmarks (default database when DB is omitted) to the training set")
    p.add_argument("--bookmark-share", type=float, default=0.1,
                   help="share of each region's balanced samples given to bookmarks (default: 0.1)")
    p.set_defaults(func=_train)


def _train(args: argparse.Namespace) -> int:
    require("train", "onmodel train")
    from onmodel.projector import train_cli

    return train_cli.run_train(args)


def _register_eval(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "eval", help="evaluate a model on its held-out corpus blocks: markdown report and figures",
        description="Evaluate a manifold on the corpus blocks its training held out: reconstruction of natural "
                    "faces, denoising (Gaussian noise, conflicting activations) against a PCA baseline of the same "
                    "latent size, random faces, sparsity, intent (lone channels, named extreme faces) and the "
                    "operator's variants side by side; with bookmarks, whether they are on the manifold. Writes "
                    "report.md, metrics.json and PNG figures.")
    p.add_argument("--model", type=Path, default=None, metavar="DIR", help="model bundle (default: the bundled one)")
    p.add_argument("-o", "--output", type=Path, default=Path("onmodel-eval"), metavar="DIR",
                   help="report directory (default: ./onmodel-eval)")
    p.add_argument("--out", type=Path, dest="output", default=argparse.SUPPRESS, help=argparse.SUPPRESS)  # former
    p.add_argument("--corpus", nargs="+", type=Path, default=None, metavar="PATH",
                   help="where the model's training takes are, files or folders (default: the bundled corpus)")
    p.add_argument("--seed", type=int, default=0, help="seed of the corruptions and random faces (default: 0)")
    p.add_argument("--bookmarks", nargs="?", const="", default=None, metavar="DB",
                   help="add a Bookmarks section: each refine bookmark's distance to the manifold under --baseline "
                        "and under this model (the default bookmark database when DB is omitted; without the flag, "
                        "the database a model trained --with-bookmarks recorded, if it still exists)")
    p.add_argument("--baseline", type=Path, default=None, metavar="DIR",
                   help="model the bookmarks are compared against (default: the bundled one)")
    p.add_argument("--cross-take", action="store_true",
                   help="also retrain the model's recipe on each take and evaluate it on the other (minutes)")
    p.set_defaults(func=_eval)


def _eval(args: argparse.Namespace) -> int:
    require("train", "onmodel eval", ("sklearn", "matplotlib"))
    from onmodel.projector import train_cli

    return train_cli.run_eval(args)


def _register_project(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "project", help="clean up a recorded take: project every frame onto the manifold",
        description="Batch clean-up of a recorded take (the paper's post-projective step for capture data). Reads a "
                    "Live Link Face CSV or an ARKit-named CSV, writes the same format with its timecodes and the "
                    "columns it does not touch, and prints the frame count and the mean distance to the manifold "
                    "before and after.")
    p.add_argument("input", type=Path, metavar="IN.csv", help="take to clean up")
    p.add_argument("-o", "--output", required=True, type=Path, metavar="OUT.csv", help="where to write the result")
    p.add_argument("--mode", choices=("project", "off", "blend"), default="project",
                   help="project onto the manifold (default), off (raw, clipped), or blend with --alpha")
    p.add_argument("--alpha", type=float, default=None, metavar="A",
                   help="blend weight in [0, 1]: 0 = raw, 1 = projected (with --mode blend; default 0.5)")
    p.add_argument("--pin", action="append", default=[], metavar="NAME=VALUE[@FIRST-LAST]",
                   help="hold a channel at a value in [0, 1] in every frame, or over frames FIRST..LAST (counted "
                        "from 0, both included; @FRAME for one); the rest of its region follows the closest natural "
                        "face (repeatable, the later of overlapping pins holds; ARKit or Live Link names, e.g. "
                        "jawOpen=0.3 or jawOpen=0.3@120-180)")
    p.add_argument("--set", action="append", default=None, dest="set_channels", metavar="CH,...",
                   help="channels a person set (keyed by hand, from a fader or a rig control): they hold their own "
                        "values frame by frame and the rest of their region is completed around them; every other "
                        "channel is denoised as an estimate (repeatable; ARKit or Live Link names). Without it, a "
                        "sparse frame's active channels count as set")
    p.add_argument("--model", type=Path, default=None, metavar="DIR", help="model bundle (default: the bundled one)")
    p.set_defaults(func=_project)


def _project(args: argparse.Namespace) -> int:
    import numpy as np

    from onmodel.errors import ConfigError
    from onmodel.pins import parse_set_channels, parse_take_pins
    from onmodel.projector.cleanup import project_take
    from onmodel.projector.manifold import Manifold
    from onmodel.takes import read_take, write_take

    pins = parse_take_pins(args.pin)
    set_channels = None if args.set_channels is None else parse_set_channels(args.set_channels)
    if args.alpha is not None and args.mode != "blend":
        raise ConfigError("--alpha only applies with --mode blend")
    alpha = 0.5 if args.alpha is None else args.alpha
    if not 0.0 <= alpha <= 1.0:
        raise ConfigError(f"--alpha must be in [0, 1], got {args.alpha}")
    if args.output.resolve() == args.input.resolve():
        raise ConfigError(f"refusing to overwrite the input {args.input}: choose another -o")
    take = read_take(args.input)
    manifold = Manifold.load(args.model)
    corrected, before, after = project_take(manifold, take.weights, pins, args.mode, alpha, set_channels)
    try:
        write_take(args.output, take, corrected)
    except OSError as err:
        raise ConfigError(f"cannot write {args.output}: {err.strerror}") from err
    per_region = ", ".join(f"{r} {b:.3f} -> {a:.3f}" for r, b, a in
                           zip(manifold.regions, before.mean(axis=0), after.mean(axis=0), strict=True))
    print(f"{args.input.name}: {take.n_frames} frames ({take.format}), mode {args.mode}"
          f"{f' alpha {alpha:g}' if args.mode == 'blend' else ''}{f', {len(pins)} pinned' if pins else ''}"
          f"{f', {len(set_channels)} set' if set_channels is not None else ''}, "
          f"model {manifold.version}; mean distance to the manifold {np.mean(before):.3f} -> {np.mean(after):.3f} "
          f"({per_region}); wrote {args.output}")
    return 0


def _register_export(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "export", help="export the projection for engines (ONNX)",
        description="Export the projection as an ONNX graph for engines that run ONNX in-process (Unity Sentis, "
                    "Unreal NNE, onnxruntime). Input 'weights' float32 (N, 52) in ARKit order; outputs 'corrected' "
                    "(N, 52) and 'distance' (N, regions).")
    p.add_argument("-o", "--output", type=Path, metavar="OUT.onnx", help="ONNX file to write")
    p.add_argument("--onnx", type=Path, dest="onnx_output", help=argparse.SUPPRESS)  # the former spelling
    p.add_argument("--model", type=Path, default=None, metavar="DIR", help="model bundle (default: the bundled one)")
    p.set_defaults(func=_export)


def _export(args: argparse.Namespace) -> int:
    from onmodel.errors import ConfigError

    output = args.output or args.onnx_output
    if output is None:
        raise ConfigError("say where to write the graph: -o OUT.onnx")
    require("onnx", "onmodel export")
    from onmodel.projector.manifold import Manifold
    from onmodel.projector.onnx_export import export_onnx

    manifold = Manifold.load(args.model)
    path = export_onnx(manifold, output)
    print(f"wrote {path}: projection of model {manifold.version} ({', '.join(manifold.regions)} projected), "
          f"input 'weights' (N, 52), outputs 'corrected' (N, 52) and 'distance' (N, {len(manifold.regions)})")
    return 0
