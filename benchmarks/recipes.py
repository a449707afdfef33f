"""The training recipes and operators weighed against each other: every row `onmodel eval` reports, per recipe.

    python benchmarks/recipes.py [--out DIR] [--only NAME ...]

Each recipe is the default TrainConfig with a few fields changed (one fit per region, seed 0), trained on the bundled
corpus into DIR/NAME (an existing bundle there is reused: the training is deterministic) and measured on its held-out
blocks twice: the autoencoders alone (P, set channels ignored) and under the default operator (the trust region,
recalibrated for those weights, with the completion around set channels). The PCA and kNN-5 baselines come last.
The columns in brackets after the denoising errors are the margin below the better of PCA and kNN; the baselines'
rows are measured once, on the first recipe's probes (its natural band judges them). Slow: a few minutes of
training per recipe on 2 cores.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from onmodel.paths import bundled_takes  # noqa: E402
from onmodel.projector import evaluate as ev  # noqa: E402
from onmodel.projector.intent import intent_levels  # noqa: E402
from onmodel.projector.manifold import Manifold  # noqa: E402
from onmodel.projector.train import TrainConfig, save_model, train  # noqa: E402
from onmodel.schema import INDEX, N_CHANNELS  # noqa: E402
from onmodel.takes import read_takes  # noqa: E402

PAPER_WIDTHS = {"top": ((12, 6, 12),), "bottom": ((20, 10, 20),)}
#: name -> changes to the default TrainConfig.
RECIPES: dict[str, dict] = {
    "paper (Gaussian only, L1 0.1, dropout 0.2)": {"corruption": {"gaussian": 1.0}, "noise_std": 0.2,
                                                   "lambda_l1": 0.1, "dropout": 0.2, "grid": PAPER_WIDTHS},
    "mixed, L1 0.01, paper widths": {"corruption": {"clean": 0.1, "gaussian": 0.3, "mask": 0.4, "conflict": 0.2},
                                     "noise_std": 0.2, "lambda_l1": 0.01, "grid": PAPER_WIDTHS},
    "mixed, no L1, paper widths": {"corruption": {"clean": 0.1, "gaussian": 0.3, "mask": 0.4, "conflict": 0.2},
                                   "noise_std": 0.2, "grid": PAPER_WIDTHS},
    "mixed, no L1, wider bottleneck 16-8-16 / 24-12-24": {
        "corruption": {"clean": 0.1, "gaussian": 0.3, "mask": 0.4, "conflict": 0.2}, "noise_std": 0.2,
        "grid": {"top": ((16, 8, 16),), "bottom": ((24, 12, 24),)}},
    "mixed, no L1, wide outer layers": {"corruption": {"clean": 0.1, "gaussian": 0.3, "mask": 0.4, "conflict": 0.2},
                                        "noise_std": 0.2},
    "Gaussian-heavy, sigma 0.25, paper widths": {"noise_std": 0.25, "grid": PAPER_WIDTHS},
    "Gaussian-heavy, sigma 0.3, wide outer layers, no neutral block": {"neutral_share": 0.0},
    "Gaussian-heavy, sigma 0.3, wide outer layers, neutral block 0.02": {"neutral_share": 0.02},
    "default (Gaussian-heavy, sigma 0.3, wide outer layers, neutral block)": {},
}
COLUMNS = (("natural_move", "natural move", "{:.3f}"), ("idempotence", "idempotence", "{:.3f}"),
           ("gaussian", "Gaussian", "{:.3f}"), ("conflicting", "conflicting", "{:.3f}"),
           ("random_natural", "random natural", "{:.0%}"), ("random_natural_band", "random natural (band)", "{:.0%}"),
           ("intent_kept", "intent kept", "{:.2f}"), ("intent_losing_half", "losing half", "{:.0%}"),
           ("completion", "completion ratio", "{:.2f}"), ("intent_natural_band", "completed natural (band)", "{:.0%}"),
           ("tongue_frames", "corpus tongue", "{:.2f}"))
CASES = (("both blinks", "blinks"), ("wink", "wink L/R"), ("wink, intent unknown", "wink L/R, unknown"),
         ("jawOpen 0.4", "jaw 0.4"), ("jawOpen 1.0", "jaw 1.0"), ("jawForward 0.5", "jawForward 0.5 / jawOpen"),
         ("brow down", "brow down"), ("tongue out", "tongue 1.0"), ("smile with squints", "smile + squints"),
         ("astronaut smile", "astronaut smile"))


def probe(manifold: Manifold) -> ev.Probe:
    """The eval's probes (seed 0) on ``manifold``'s held-out blocks, judged by its natural band."""
    config = ev.EvalConfig()
    h = ev.held_out(manifold.manifest, bundled_takes())
    proj = np.concatenate([manifold.region_indices(r) for r in manifold.regions])
    rng = np.random.default_rng(config.seed)
    corrupted = {"gaussian": ev.gaussian_noise(h.frames, proj, config.noise_std, rng),
                 "conflicting": ev.conflicting(h.frames, proj, config, rng)}
    faces = rng.uniform(0.0, 1.0, (config.random_faces, N_CHANNELS)).astype(np.float32)
    threshold = float(np.percentile(ev.own_nearest_distance(h, proj, config.exclude_frames), config.percentile))
    every = np.concatenate([h.train, h.frames])
    return ev.Probe(h.frames, corrupted, faces, proj, threshold, intent_levels(every, proj, config.active),
                    every[every[:, INDEX["tongueOut"]] > config.tongue_level], every,
                    [manifold.region_indices(r) for r in manifold.regions], ev.band_judge(manifold))


def default_operator(manifold: Manifold) -> Manifold:
    """``manifold``'s weights and calibrated band under the default operator's settings (TrustConfig)."""
    t = TrainConfig().trust
    section = dict(manifold.manifest["projection"])
    section.update(gate=t.gate, far_passes=t.far_passes, full=t.full, complete_passes=t.complete_passes,
                   far={r: t.far_factor * b for r, b in section["natural_band"].items()})
    section.pop("partial", None)
    if t.sparse is not None:
        section["partial"] = {"sparse": list(t.sparse), "active": list(t.active)}
    return manifold.with_projection(section)


def line(name: str, row: dict, pca: dict, knn: dict) -> str:
    cells = [f.format(row[k]) for k, _, f in COLUMNS]
    for case in ("gaussian", "conflicting"):
        cells[[k for k, _, _ in COLUMNS].index(case)] += f" ({1 - row[case] / min(pca[case], knn[case]):.0%})"
    cells += ["/".join(f"{v:.2f}" for v in row["extremes"][c].values()) for c, _ in CASES]
    return f"| {name} | " + " | ".join(cells) + " |"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=Path("recipes"), help="where the recipes' bundles go")
    parser.add_argument("--only", nargs="*", default=None, help="recipe names (substrings) to run")
    args = parser.parse_args()
    takes = read_takes(bundled_takes())
    rows, pca_row, knn_row = [], None, None
    for i, (name, changes) in enumerate(RECIPES.items()):
        if args.only and not any(o in name for o in args.only):
            continue
        folder = args.out / f"recipe{i}"
        start = time.perf_counter()
        if not (folder / "manifest.json").exists():
            config = dataclasses.replace(TrainConfig(), **changes)
            save_model(train(takes, config, progress=False), folder)
        manifold = Manifold.load(folder)
        p = probe(manifold)
        if pca_row is None:
            train_frames = ev.held_out(manifold.manifest, bundled_takes()).train
            pca = ev.PCABaseline(manifold, train_frames, manifold.manifest["training"])
            pca_row = ev.operator_row(pca.project, p)
            knn_row = ev.operator_row(ev.KNNBaseline(manifold, train_frames, ev.EvalConfig().neighbours).project, p)
        rows.append((f"{name}: P alone", ev.operator_row(lambda x, set_channels=None, m=manifold: m.project_raw(x), p)))
        rows.append((f"{name}: operator", ev.operator_row(ev.manifold_operator(default_operator(manifold)), p)))
        print(f"{name}: {time.perf_counter() - start:.0f} s", flush=True)
    assert pca_row is not None and knn_row is not None
    header = [h for _, h, _ in COLUMNS] + [h for _, h in CASES]
    print("\n| recipe | " + " | ".join(header) + " |\n" + "|---" * (len(header) + 1) + "|")
    for name, row in rows:
        print(line(name, row, pca_row, knn_row))
    print(line("PCA baseline", pca_row, pca_row, knn_row))
    print(line("kNN-5 baseline", knn_row, pca_row, knn_row))


if __name__ == "__main__":
    main()
