"""Cross-take evaluation: retrain a model's recipe on one take alone and measure it on the other take, both ways.

One performer's two takes are the nearest thing the bundled corpus has to a new performer, whom the manifold must
serve too. The retraining uses the model's recorded settings with its chosen widths only and one restart, so a
direction costs one fit per region. torch is imported lazily (training needs it; the run time does not).
"""

from __future__ import annotations

import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from onmodel.projector.manifold import Manifold
from onmodel.takes import Take

if TYPE_CHECKING:
    from onmodel.projector.train import TrainConfig


def recorded_config(manifest: dict[str, Any]) -> TrainConfig:
    """The training settings a model's manifest records, with its chosen widths as the only grid point."""
    from onmodel.projector.split import SplitConfig
    from onmodel.projector.train import TrainConfig, TrustConfig

    t = manifest["training"]
    projection = manifest.get("projection", {})
    calibration, partial = projection.get("calibration", {}), projection.get("partial")
    default = TrustConfig()
    trust = TrustConfig(gate=projection.get("gate", default.gate),
                        band_percentile=calibration.get("band_percentile", default.band_percentile),
                        far_factor=calibration.get("far_factor", default.far_factor),
                        far_passes=projection.get("far_passes", default.far_passes),
                        full=projection.get("full", default.full),
                        complete_passes=projection.get("complete_passes", default.complete_passes),
                        sparse=tuple(partial["sparse"]) if partial else None,
                        active=tuple(partial["active"]) if partial else default.active)
    split = SplitConfig(**{k: t["split"][k] for k in ("block_frames", "holdout_every", "guard_frames")})
    keys = ("epochs", "samples", "clusters", "batch_size", "learning_rate", "noise_std", "dropout", "dropout_at",
            "lambda_l1", "seed")
    return TrainConfig(**{k: t[k] for k in keys if k in t}, neutral_share=t.get("neutral_share", 0.0),
                       corruption=dict(t.get("corruption", {"gaussian": 1.0})),
                       restarts=1, grid={r: (tuple(w),) for r, w in t["chosen"].items()}, split=split, trust=trust)


def retrain(takes: Sequence[Take], config: TrainConfig, folder: Path) -> Manifold:
    """Train ``config`` on ``takes`` into ``folder`` and load the result."""
    from onmodel.projector.train import save_model, train

    return Manifold.load(save_model(train(takes, config, progress=False), folder))


def cross_take(takes: Sequence[Take], config: TrainConfig,
               measure: Any) -> list[dict[str, Any]]:
    """For each ordered pair of the (two) ``takes``: train on one, then ``measure(manifold, train_frames,
    test_frames)`` -> dict; rows carry ``train`` and ``test`` take names."""
    if len(takes) != 2:
        raise ValueError(f"cross-take evaluation needs exactly two takes, got {len(takes)}")
    rows = []
    with tempfile.TemporaryDirectory(prefix="onmodel-cross-take-") as tmp:
        for i, j in ((0, 1), (1, 0)):
            manifold = retrain([takes[i]], config, Path(tmp) / f"train{i}")
            row = measure(manifold, np.asarray(takes[i].weights, np.float32), np.asarray(takes[j].weights, np.float32))
            names = [t.path.name if t.path is not None else f"take{k}" for k, t in enumerate(takes)]
            rows.append({"train": names[i], "test": names[j], **row})
    return rows
