"""Training wall time: both regions, 150 epochs on 10,000 balanced samples each (target: <= 60 s on 2 cores).

Measured in one run, on the bundled corpus, with the default model's chosen widths (or --grid for the whole grid):

- balance: k-means + SMOTE + undersampling of both regions' training frames to 10,000 samples each;
- ours: ``onmodel.projector.train.fit_region`` per region (fresh corruption and order every epoch,
  validation loss every epoch, progress bar off);
- baseline: a bare torch loop over the same balanced tensors with the same model, optimizer and batch size, one fixed
  corruption, no shuffling, no validation: the floor for this model on this machine. The ratio is our overhead.

Each loop runs --repeats times, ours and the baseline interleaved so other load hits both alike; the best counts.

    python benchmarks/training.py [--epochs 150] [--repeats 2] [--grid]
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402
import torch  # noqa: E402

from onmodel.paths import bundled_takes  # noqa: E402
from onmodel.projector.balance import balance  # noqa: E402
from onmodel.projector.bundle import DEFAULT_MODEL_DIR, load_bundle  # noqa: E402
from onmodel.projector.split import holdout_blocks, split_frames  # noqa: E402
from onmodel.projector.train import (  # noqa: E402
    RegionDAE,
    TrainConfig,
    corrupt,
    fit_region,
    objective,
    projected_regions,
    train,
)
from onmodel.schema import INDEX  # noqa: E402
from onmodel.takes import read_takes  # noqa: E402


def bare_loop(x: torch.Tensor, hidden: tuple[int, ...], config: TrainConfig) -> float:
    """Seconds for the same model and optimizer over the same tensor, with nothing else in the loop."""
    torch.manual_seed(config.seed)
    model = RegionDAE(x.shape[1], hidden, config.dropout, config.dropout_at)
    opt = torch.optim.Adam(model.parameters(), lr=config.learning_rate)
    noisy = corrupt(x, config, torch.Generator().manual_seed(config.seed))
    bs = config.batch_size
    start = time.perf_counter()
    for _ in range(config.epochs):
        for i in range(0, len(x), bs):
            loss = objective(model(noisy[i:i + bs]), x[i:i + bs], config.lambda_l1)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--epochs", type=int, default=150)
    parser.add_argument("--repeats", type=int, default=2, help="best of this many runs of each loop (default: 2)")
    parser.add_argument("--grid", action="store_true", help="also time the whole default width grid via train()")
    args = parser.parse_args()

    manifest, _ = load_bundle(DEFAULT_MODEL_DIR)
    chosen = {r["name"]: tuple(r["hidden"]) for r in manifest["regions"]}
    config = dataclasses.replace(TrainConfig(), epochs=args.epochs, grid={k: (v,) for k, v in chosen.items()})
    torch.set_num_threads(config.threads)
    torch.use_deterministic_algorithms(True)
    takes = read_takes(bundled_takes())
    frames = [t.weights for t in takes]
    blocks = holdout_blocks([len(x) for x in frames], [t.path.name for t in takes], config.split)
    x_train, x_val = split_frames(frames, blocks, config.split.guard_frames)
    balance(x_train[:50, :3], n_samples=20, n_clusters=2)  # import scikit-learn / imbalanced-learn outside the timing

    print(f"torch {torch.__version__}, {torch.get_num_threads()} thread(s), {os.cpu_count()} CPUs; "
          f"{config.epochs} epochs, {config.samples} samples, batch {config.batch_size}")
    t_balance = t_ours = t_bare = 0.0
    for name, channels in projected_regions().items():
        idx = [INDEX[n] for n in channels]
        start = time.perf_counter()
        xb = torch.from_numpy(balance(x_train[:, idx], config.samples, config.clusters, config.seed).x)
        tb = time.perf_counter() - start
        val = torch.from_numpy(np.ascontiguousarray(x_val[:, idx]))
        val_noisy = corrupt(val, config, torch.Generator().manual_seed(1))
        ours, bare = [], []
        for _ in range(args.repeats):  # interleaved, so load from other processes hits both alike
            ours.append(fit_region(xb, val_noisy, val, chosen[name], config).seconds)
            bare.append(bare_loop(xb, chosen[name], config))
        print(f"{name:7s} {'-'.join(map(str, chosen[name])):9s} balance {tb:6.2f} s   train {min(ours):6.2f} s   "
              f"bare loop {min(bare):6.2f} s   ratio {min(ours) / min(bare):.2f}")
        t_balance += tb
        t_ours += min(ours)
        t_bare += min(bare)
    print(f"both regions: balance {t_balance:.2f} s, train {t_ours:.2f} s (bare loop {t_bare:.2f} s, "
          f"ratio {t_ours / t_bare:.2f}); balance + train {t_balance + t_ours:.2f} s (target <= 60 s)")
    if args.grid:
        start = time.perf_counter()
        result = train(takes, dataclasses.replace(config, grid=TrainConfig().grid), progress=False)
        points = sum(len(r.fits) for r in result.regions)
        print(f"whole grid via train(): {points} candidates, {time.perf_counter() - start:.2f} s "
              "(split + balancing + every candidate)")


if __name__ == "__main__":
    main()
