"""Are the bookmarks on the manifold now? Their distances under a baseline model and under a retrained one.

``onmodel train --with-bookmarks`` adds the bookmarked faces to the corpus; this tells whether it worked:

    from onmodel.projector.bookmark_eval import bookmark_distances
    result = bookmark_distances("models/mine", db, baseline=None, reference=held_out_frames)
    report_md += result.markdown()

A bookmark counts as on-manifold when its distance is within the 95th percentile of natural frames' own distances
(``reference``: e.g. the held-out corpus frames, measured with the same model).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from onmodel.bookmarks import BookmarkStore, default_db_path
from onmodel.projector.distances import ManifoldLike, distances

#: Percentile of natural frames' distances that bounds "on the manifold".
ON_MANIFOLD_PERCENTILE = 95.0


@dataclass(frozen=True)
class ModelDistances:
    """One model's view of the bookmarks: ``total`` (n,), ``per_region`` (n, n_regions), ``threshold`` or None."""

    version: str
    regions: tuple[str, ...]
    total: np.ndarray
    per_region: np.ndarray
    threshold: float | None

    @property
    def on_manifold(self) -> np.ndarray | None:
        """(n,) bool: within the threshold (None without reference frames)."""
        return None if self.threshold is None else self.total <= self.threshold

    def to_json(self) -> dict[str, Any]:
        on = self.on_manifold
        return {"model_version": self.version, "mean": float(self.total.mean()) if self.total.size else None,
                "distance": [round(float(d), 6) for d in self.total], "threshold": self.threshold,
                "on_manifold": None if on is None else int(on.sum()),
                "per_region_mean": {r: float(self.per_region[:, k].mean()) if self.total.size else None
                                    for k, r in enumerate(self.regions)}}


@dataclass(frozen=True)
class BookmarkDistances:
    """The bookmarks' distances ``before`` (baseline model) and ``after`` (the model under evaluation)."""

    names: list[str]
    before: ModelDistances
    after: ModelDistances

    def to_json(self) -> dict[str, Any]:
        return {"bookmarks": self.names, "before": self.before.to_json(), "after": self.after.to_json()}

    def markdown(self) -> str:
        """A section for an eval report: the means, and one row per bookmark."""
        b, a = self.before, self.after
        lines = ["## Bookmarks", ""]
        if not self.names:
            return "\n".join(lines + ["No bookmarks.", ""])
        head = (f"{len(self.names)} bookmarks. Mean distance to the manifold: {b.total.mean():.3f} under the "
                f"baseline ({b.version}), {a.total.mean():.3f} under this model ({a.version}).")
        if b.on_manifold is not None and a.on_manifold is not None:
            head += (f" On the manifold (within the {ON_MANIFOLD_PERCENTILE:g}th percentile of natural frames): "
                     f"{int(b.on_manifold.sum())} before, {int(a.on_manifold.sum())} after.")
        lines += [head, "", "| bookmark | before | after |", "|---|---:|---:|"]
        lines += [f"| {n} | {x:.3f} | {y:.3f} |" for n, x, y in zip(self.names, b.total, a.total, strict=True)]
        return "\n".join(lines + [""])


def _manifold(model: ManifoldLike | str | Path | None) -> ManifoldLike:
    if model is None or isinstance(model, (str, Path)):
        from onmodel.projector.manifold import Manifold

        return Manifold.load(model)
    return model


def measure(manifold: ManifoldLike, faces: np.ndarray, reference: np.ndarray | None = None) -> ModelDistances:
    """``manifold``'s distances of ``faces`` (n, 52); the threshold from ``reference`` (m, 52) natural frames."""
    total, per = distances(manifold, faces) if len(faces) else (np.empty(0), np.empty((0, len(manifold.regions))))
    threshold = None
    if reference is not None and len(reference):
        ref_total, _ = distances(manifold, np.asarray(reference, dtype=np.float32))
        threshold = float(np.percentile(ref_total, ON_MANIFOLD_PERCENTILE))
    return ModelDistances(str(manifold.version), tuple(manifold.regions), total, per, threshold)


def bookmark_distances(model: ManifoldLike | str | Path | None, db: str | Path | None = None, *,
                       baseline: ManifoldLike | str | Path | None = None,
                       reference: np.ndarray | None = None) -> BookmarkDistances:
    """Distances of every bookmark in ``db`` (default: the user's database) under ``baseline`` (default: the
    bundled model) and under ``model`` (a Manifold or a bundle directory; None: the bundled model)."""
    with BookmarkStore(db if db is not None else default_db_path(), create=False) as store:
        marks = store.list()
    faces = np.stack([m.weights for m in marks]) if marks else np.empty((0, 52), np.float32)
    return BookmarkDistances(names=[m.name for m in marks], before=measure(_manifold(baseline), faces, reference),
                             after=measure(_manifold(model), faces, reference))
