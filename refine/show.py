"""``onmodel refine show``: one face's neighbourhood as a picture.

The latent plane coloured by distance to the manifold (dark: on it), the samples (raw ones as crosses, their
projections as dots, bookmarks as stars), the face itself, and arrows to the five previews; beside it a thumbnail of
the face and of each preview (rendered by the viewer when it can render here, else bars of the weights) with the
muscles that change most.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np

from onmodel.errors import InputFormatError
from onmodel.refine.embedding import MIN_CONFIDENCE, Embedding
from onmodel.refine.previews import Preview
from onmodel.refine.sampling import Kind
from onmodel.schema import ARKIT_NAMES
from onmodel.takes import read_take

log = logging.getLogger(__name__)

_PREVIEW_COLOUR = "#ff8c1a"


def face_from_csv(path: str | Path, row: int = 0) -> np.ndarray:
    """Row ``row`` (0-based, negative counts from the end) of a Live Link Face or ARKit CSV: (52,) float32."""
    take = read_take(path)
    if not -take.n_frames <= row < take.n_frames:
        raise InputFormatError(f"--row {row} is out of range: the take has {take.n_frames} frames", path=path,
                               field="row")
    return take.weights[row].copy()


def draw(embedding: Embedding, found: list[Preview], thumbs: np.ndarray, thumb_kind: str, title: str) -> Any:
    """The figure (a matplotlib Figure): map on the left, x0 and previews (thumbnails ``thumbs`` (6, H, W, 3))."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    fig = plt.figure(figsize=(15, 9), dpi=100)
    grid = fig.add_gridspec(len(found) + 1, 3, width_ratios=[3.3, 0.75, 1.45], wspace=0.08, hspace=0.25,
                            left=0.04, right=0.99, top=0.91, bottom=0.05)
    _draw_map(fig, fig.add_subplot(grid[:, 0]), embedding, found)
    _draw_previews(fig, grid, embedding, found, thumbs)
    fig.suptitle(title, fontsize=12)
    fig.text(0.99, 0.005, f"thumbnails: {'rendered face' if thumb_kind == 'render' else 'weights as bars'}",
             ha="right", fontsize=8, color="gray")
    return fig


def _draw_map(fig: Any, ax: Any, embedding: Embedding, found: list[Preview]) -> None:
    """The latent plane coloured by distance, its sampled edge, the samples, x0 and arrows to the previews."""
    hood = embedding.neighbourhood
    u0, u1, v0, v1 = embedding.extent
    image = ax.imshow(embedding.distance_map, origin="lower", extent=(u0, u1, v0, v1), cmap="magma",
                      interpolation="bilinear", aspect="equal")
    bar = fig.colorbar(image, ax=ax, orientation="horizontal", fraction=0.035, pad=0.07, aspect=40)
    bar.set_label("distance to the manifold (L2 over regions)")

    u, v = embedding.axes()
    ax.contour(u, v, embedding.confidence_map, levels=[MIN_CONFIDENCE], colors="white", linestyles="dashed",
               linewidths=1.0, alpha=0.8)
    ax.plot([], [], color="white", ls="--", lw=1.0, label="edge of the sampled region")
    pts = embedding.latent
    sampled = (hood.kind == Kind.S1) | (hood.kind == Kind.S2)
    raw, proj = sampled & hood.raw, sampled & hood.projected
    ax.scatter(pts[raw, 0], pts[raw, 1], marker="x", s=46, c="#7fd8ff", linewidths=1.6,
               label=f"raw samples S1/S2 ({int(raw.sum())})")
    ax.scatter(pts[proj, 0], pts[proj, 1], marker="o", s=40, facecolors="#3cff8f", edgecolors="black",
               linewidths=0.6, label=f"their projections ({int(proj.sum())})")
    s3 = hood.kind == Kind.S3
    if s3.any():
        ax.scatter(pts[s3, 0], pts[s3, 1], marker="*", s=140, c="#ffe14d", edgecolors="black", linewidths=0.6,
                   label=f"bookmarks S3 ({int(s3.sum())})")
    x0p = embedding.x0_point
    ax.scatter([x0p[0]], [x0p[1]], marker="D", s=150, c="white", edgecolors="red", linewidths=2.2, zorder=5,
               label="the face (x0)")
    x0_proj = np.flatnonzero((hood.kind == Kind.X0) & hood.projected)
    if x0_proj.size:
        q = pts[x0_proj[0]]
        ax.scatter([q[0]], [q[1]], marker="D", s=90, c="#3cff8f", edgecolors="red", linewidths=1.5, zorder=5,
                   label="x0 projected")
    for k, p in enumerate(found, start=1):
        ax.annotate("", xy=tuple(p.point), xytext=tuple(x0p),
                    arrowprops={"arrowstyle": "-|>", "color": _PREVIEW_COLOUR, "lw": 1.8, "shrinkA": 6})
        ax.scatter([p.point[0]], [p.point[1]], s=240, c=_PREVIEW_COLOUR, edgecolors="black", zorder=6,
                   clip_on=False)
        ax.text(p.point[0], p.point[1], str(k), ha="center", va="center", fontsize=10, weight="bold", zorder=7,
                clip_on=False)
    ax.set_xlim(u0, u1)
    ax.set_ylim(v0, v1)
    ax.set_xlabel("latent u")
    ax.set_ylabel("latent v")
    ax.legend(loc="lower left", fontsize=8, framealpha=0.85)


def _draw_previews(fig: Any, grid: Any, embedding: Embedding, found: list[Preview], thumbs: np.ndarray) -> None:
    """One row per face (x0, then each preview): its thumbnail, its distance and what changes most."""
    hood = embedding.neighbourhood
    x0_dist = float(embedding.map_at(embedding.x0_point))
    rows = [("x0", hood.x0, x0_dist, _x0_text(hood.x0))]
    rows += [(str(k), p.weights, p.distance, _changes_text(p)) for k, p in enumerate(found, start=1)]
    for r, (tag, _, dist, text) in enumerate(rows):
        tax = fig.add_subplot(grid[r, 1])
        tax.imshow(thumbs[r])
        tax.set_xticks([])
        tax.set_yticks([])
        tax.set_ylabel(tag, rotation=0, labelpad=14, fontsize=12, weight="bold", va="center")
        lax = fig.add_subplot(grid[r, 2])
        lax.axis("off")
        lax.text(0.0, 0.95, f"distance {dist:.3f}", fontsize=9, weight="bold", va="top", transform=lax.transAxes)
        lax.text(0.0, 0.75, text, fontsize=8.5, va="top", family="monospace", transform=lax.transAxes)


def _changes_text(p: Preview, top: int = 5) -> str:
    if not p.changes:
        return "no change"
    return "\n".join(f"{c.name:<20}{c.delta:+.2f}" for c in p.changes[:top])


def _x0_text(x0: np.ndarray, top: int = 5) -> str:
    order = np.argsort(-x0, kind="stable")[:top]
    return "\n".join(f"{ARKIT_NAMES[i]:<20}{x0[i]:.2f}" for i in order if x0[i] > 0.01) or "neutral"


def show(face: np.ndarray, out: str | Path, manifold: Any, *, title: str, size: int = 30, seed: int = 0,
         bookmarks: np.ndarray | None = None, thumb_size: int = 160, use_renderer: bool = True) -> Path:
    """Embed the neighbourhood of ``face`` (52,) and write the picture to ``out`` (PNG)."""
    import GPy  # noqa: F401 - imported before the embedding, so the time in the title is the embedding's own

    from onmodel.refine.embedding import EmbedConfig, embed
    from onmodel.refine.previews import previews
    from onmodel.refine.thumbnails import Thumbnailer

    emb = embed(face, manifold, EmbedConfig(size=size, seed=seed), bookmarks=bookmarks)
    found = previews(emb)
    thumbnailer = Thumbnailer(thumb_size, use_renderer=use_renderer)
    try:
        thumbs = thumbnailer.images(np.vstack([emb.x0[None, :], [p.weights for p in found]]))
        kind = thumbnailer.kind
    finally:
        thumbnailer.close()
    active = ", ".join(ARKIT_NAMES[i] for i in emb.neighbourhood.active[:6])
    more = len(emb.neighbourhood.active) - 6
    full_title = (f"{title}\nmodel {emb.model_version} · {len(emb.neighbourhood)} faces · active: {active}"
                  f"{f' +{more}' if more > 0 else ''} · embedded in {emb.timings.total:.2f} s")
    fig = draw(emb, found, thumbs, kind, full_title)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    from matplotlib import pyplot as plt

    plt.close(fig)
    log.info("wrote %s", out)
    return out
