"""``onmodel eval``: how well a manifold does on the corpus blocks its training held out.

Four measures (issue 2; the paper's figures in brackets):

1. natural faces: how far projection moves held-out frames (paper: 0.24 mean move in its 31-D space);
2. denoising: held-out frames corrupted by Gaussian noise (sigma 0.25, clipped to [0, 1]) and by conflicting
   activations (2-4 inactive channels set to 0.5-1.0); mean L2 to the clean frame for the raw input, a PCA
   projection with the same latent size per region (the paper's baseline, its Fig. 8) and the manifold;
3. random faces uniform in [0, 1]^52: mean distance moved, and the share whose nearest held-out natural frame is no
   farther than the 95th percentile of natural frames' own nearest-neighbour distance (paper Table 1: random 8 %
   natural, projected 87 %);
4. sparsity: mean number of channels above 0.05, raw vs projected (paper Table 3);

and, with bookmarks (``--bookmarks``, or the database a ``--with-bookmarks`` model was trained with), each bookmark's
distance to the manifold under a baseline model and under this one (issue 6: are they on the manifold now?).

Distances are Euclidean over the 52 channels. Corruptions touch the projected channels only, and the nearest-neighbour
and sparsity measures use the projected channels only: gaze passes through every method unchanged, so including it
would add the same amount to all of them. The run-time :class:`~onmodel.projector.manifold.Manifold` does the
projection, exactly as the daemon would.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from onmodel.errors import BundleError, ConfigError
from onmodel.projector.balance import balance
from onmodel.projector.manifold import Manifold
from onmodel.projector.split import Block, split_frames
from onmodel.schema import N_CHANNELS
from onmodel.takes import read_take

if TYPE_CHECKING:
    from onmodel.projector.bookmark_eval import BookmarkDistances

log = logging.getLogger(__name__)

REPORT_FILE = "report.md"
METRICS_FILE = "metrics.json"


@dataclass(frozen=True)
class EvalConfig:
    seed: int = 0
    noise_std: float = 0.25
    conflict_count: tuple[int, int] = (2, 4)  # inclusive range of extra channels switched on
    conflict_value: tuple[float, float] = (0.5, 1.0)
    active: float = 0.05  # a channel counts as active above this weight
    random_faces: int = 2000
    percentile: float = 95.0
    # Own nearest-neighbour distances of natural frames skip their temporal neighbours (1 s at 30 fps), which are
    # near-duplicates and would make every natural frame look infinitely typical.
    exclude_frames: int = 30


@dataclass
class HeldOut:
    """Held-out natural frames (m, 52), the take and frame index of each (m,), and the training frames (n, 52)."""

    frames: np.ndarray
    take: np.ndarray
    index: np.ndarray
    train: np.ndarray


@dataclass
class Samples:
    """The arrays behind a report, for its figures: held-out frames, their corruptions, random faces."""

    held_out: HeldOut
    corrupted: dict[str, np.ndarray]
    faces: np.ndarray
    channels: np.ndarray  # the projected channels' indices
    manifold: Manifold
    pca: PCABaseline


@dataclass
class Report:
    model: str
    version: str
    frames: int
    latent: dict[str, int]
    natural: dict[str, float]
    denoising: dict[str, dict[str, float]]
    random: dict[str, float]
    sparsity: dict[str, dict[str, float]]
    config: EvalConfig
    extra_frames: int = 0  # bookmarked faces the model was trained with
    bookmarks_db: str | None = None  # the database of the bookmarks measured, when they were
    bookmarks: BookmarkDistances | None = field(default=None, repr=False)
    samples: Samples | None = field(default=None, repr=False)

    def margin(self, case: str) -> float:
        """How much lower the manifold's error is than PCA's on a denoising case, as a fraction of PCA's."""
        d = self.denoising[case]
        return (d["pca"] - d["manifold"]) / d["pca"]

    def summary(self) -> str:
        lines = [f"model {self.version} on {self.frames} held-out frames"]
        lines.append(f"natural: mean move {self.natural['manifold']:.3f} (PCA {self.natural['pca']:.3f})")
        for case, d in self.denoising.items():
            lines.append(f"{case}: raw {d['raw']:.3f}  PCA {d['pca']:.3f}  manifold {d['manifold']:.3f}  "
                         f"(manifold {100 * self.margin(case):.1f} % below PCA)")
        r = self.random
        lines.append(f"random faces: mean move {r['move_manifold']:.3f}; natural share raw "
                     f"{100 * r['natural_raw']:.1f} %, PCA {100 * r['natural_pca']:.1f} %, "
                     f"manifold {100 * r['natural_manifold']:.1f} %")
        s = self.sparsity
        lines.append(f"active channels (> {self.config.active:.2f}): " + "; ".join(
            f"{k} raw {v['raw']:.1f} -> manifold {v['manifold']:.1f}" for k, v in s.items()))
        if self.bookmarks is not None:
            b, a = (self.bookmarks.to_json()[k] for k in ("before", "after"))
            lines.append(f"bookmarks ({len(self.bookmarks.names)}): mean distance {b['mean']:.3f} under the baseline "
                         f"{b['model_version']} -> {a['mean']:.3f}; on the manifold {b['on_manifold']} -> "
                         f"{a['on_manifold']}")
        return "\n".join(lines)

    def to_json(self) -> dict[str, Any]:
        d = asdict(dataclasses.replace(self, samples=None, bookmarks=None))
        del d["samples"]
        d["bookmarks"] = None if self.bookmarks is None else self.bookmarks.to_json()
        d["margins"] = {case: self.margin(case) for case in self.denoising}
        return d


# --- data ------------------------------------------------------------------------------------------------------------

def held_out(manifest: dict[str, Any], corpus: Sequence[Path]) -> HeldOut:
    """The frames the model's training held out, read from ``corpus`` files matched by name and sha256."""
    by_name = {p.name: p for p in corpus}
    training = manifest.get("training", {})
    if not training.get("holdout"):
        raise BundleError("the model's manifest records no held-out blocks (training.holdout); cannot evaluate")
    frames = []
    for entry in manifest["corpus"]:
        path = by_name.get(entry["file"])
        if path is None:
            raise BundleError(f"take {entry['file']!r} the model was trained on is not in the corpus given "
                              f"({', '.join(sorted(by_name)) or 'none'}); pass it with --corpus")
        if entry.get("sha256") and hashlib.sha256(path.read_bytes()).hexdigest() != entry["sha256"]:
            raise BundleError(f"{path}: sha256 differs from the take the model was trained on")
        frames.append(read_take(path).weights)
    blocks = [Block.from_json(b) for b in training["holdout"]]
    guard = int(training["split"]["guard_frames"])
    train, val = split_frames(frames, blocks, guard)
    take = np.concatenate([np.full(b.stop - b.start, b.take) for b in sorted(blocks, key=lambda b: (b.take, b.start))])
    index = np.concatenate([np.arange(b.start, b.stop) for b in sorted(blocks, key=lambda b: (b.take, b.start))])
    return HeldOut(val, take, index, train)


def gaussian_noise(x: np.ndarray, channels: np.ndarray, std: float, rng: np.random.Generator) -> np.ndarray:
    """``x`` (n, 52) with Gaussian noise on ``channels``, clipped to [0, 1]."""
    y = x.copy()
    y[:, channels] = np.clip(x[:, channels] + std * rng.standard_normal((len(x), len(channels))), 0.0, 1.0)
    return y.astype(np.float32)


def conflicting(x: np.ndarray, channels: np.ndarray, config: EvalConfig, rng: np.random.Generator) -> np.ndarray:
    """``x`` (n, 52) with 2-4 of its inactive ``channels`` per frame switched on to 0.5-1.0 (the least active ones
    when a frame has too few inactive)."""
    y = x.copy()
    lo, hi = config.conflict_count
    for i in range(len(x)):
        k = int(rng.integers(lo, hi + 1))
        inactive = channels[x[i, channels] < config.active]
        pool = inactive if len(inactive) >= k else channels[np.argsort(x[i, channels])[:k]]
        pick = rng.choice(pool, size=k, replace=False)
        y[i, pick] = rng.uniform(*config.conflict_value, size=k)
    return y.astype(np.float32)


# --- the PCA baseline ------------------------------------------------------------------------------------------------

class PCABaseline:
    """Per region, PCA with the manifold's latent size, fitted on the same balanced training set as the manifold."""

    def __init__(self, manifold: Manifold, train: np.ndarray, training: dict[str, Any]) -> None:
        from sklearn.decomposition import PCA

        self.parts = []
        for region in manifold.regions:
            idx = manifold.region_indices(region)
            xb = balance(train[:, idx], int(training["samples"]), int(training["clusters"]), int(training["seed"])).x
            self.parts.append((idx, PCA(n_components=manifold.latent_dim(region)).fit(xb)))

    def project(self, x: np.ndarray) -> np.ndarray:
        """(n, 52) -> (n, 52): each region through its principal subspace, clipped to [0, 1]; gaze unchanged."""
        y = x.copy()
        for idx, pca in self.parts:
            y[:, idx] = np.clip(pca.inverse_transform(pca.transform(x[:, idx])), 0.0, 1.0)
        return y


# --- the measures ----------------------------------------------------------------------------------------------------

def mean_l2(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.linalg.norm(a - b, axis=1).mean())


def nearest_distance(queries: np.ndarray, refs: np.ndarray) -> np.ndarray:
    """(q,) Euclidean distance from each query (q, d) to its nearest reference (r, d)."""
    from scipy.spatial import cKDTree

    return cKDTree(refs).query(queries, k=1)[0]


def own_nearest_distance(h: HeldOut, channels: np.ndarray, exclude: int) -> np.ndarray:
    """(m,) distance from each held-out frame to its nearest held-out frame that is not a temporal neighbour."""
    x = h.frames[:, channels].astype(np.float64)
    d2 = (x * x).sum(1)[:, None] + (x * x).sum(1)[None, :] - 2.0 * x @ x.T
    near = (h.take[:, None] == h.take[None, :]) & (np.abs(h.index[:, None] - h.index[None, :]) <= exclude)
    d2[near] = np.inf
    return np.sqrt(np.maximum(d2.min(1), 0.0))


def active_count(x: np.ndarray, channels: np.ndarray, threshold: float) -> float:
    return float((x[:, channels] > threshold).sum(1).mean())


def measure_bookmarks(manifold: Manifold, db: str | Path | None, baseline: str | Path | None,
                      reference: np.ndarray) -> tuple[BookmarkDistances, Path] | None:
    """The distances of the bookmarks in ``db`` under ``baseline`` (None: the bundled model) and ``manifold``, with
    ``reference`` (m, 52) natural frames setting the on-manifold threshold; and the database's path.

    ``db``: a database, ``""`` for the user's default one, None for the one the model was trained with
    (``training.bookmarks_db``) if it still exists; None back when there is nothing to measure.
    """
    recorded = manifold.manifest["training"].get("bookmarks_db")
    if db is None and (not recorded or not Path(recorded).exists()):
        if recorded:
            log.warning("the model was trained with the bookmarks in %s, which is gone: not measuring them", recorded)
        return None
    from onmodel.bookmarks import DEFAULT_DB
    from onmodel.projector.bookmark_eval import bookmark_distances
    path = Path(recorded if db is None else db or DEFAULT_DB)
    if not path.is_file():
        raise ConfigError(f"--bookmarks: no bookmark database at {path}")
    result = bookmark_distances(manifold, path, baseline=baseline, reference=reference)
    if not result.names:
        if db is None:
            log.warning("no bookmarks left in %s, which the model was trained with", path)
            return None
        raise ConfigError(f"--bookmarks: no bookmarks in {path}")
    return result, path.resolve()


def evaluate(model: str | Path | None, corpus: Sequence[Path], config: EvalConfig = EvalConfig(),
             bookmarks: str | Path | None = None, baseline: str | Path | None = None) -> Report:
    """Run the four measures on ``model``'s held-out blocks of ``corpus``; deterministic for ``config.seed``.

    ``bookmarks`` and ``baseline``: see :func:`measure_bookmarks` (the held-out frames are its reference).
    """
    manifold = Manifold.load(model)
    h = held_out(manifold.manifest, corpus)
    marks = measure_bookmarks(manifold, bookmarks, baseline, h.frames)  # first: a bad database fails fast
    proj = np.concatenate([manifold.region_indices(r) for r in manifold.regions])
    pca = PCABaseline(manifold, h.train, manifold.manifest["training"])
    rng = np.random.default_rng(config.seed)
    clean = h.frames

    natural = {"manifold": mean_l2(manifold.project(clean), clean), "pca": mean_l2(pca.project(clean), clean)}
    natural.update({f"manifold_{r}": float(d) for r, d in zip(manifold.regions, manifold.distance(clean).mean(0),
                                                               strict=True)})
    corrupted = {"gaussian": gaussian_noise(clean, proj, config.noise_std, rng),
                 "conflicting": conflicting(clean, proj, config, rng)}
    denoising = {case: {"raw": mean_l2(x, clean), "pca": mean_l2(pca.project(x), clean),
                        "manifold": mean_l2(manifold.project(x), clean)} for case, x in corrupted.items()}

    faces = rng.uniform(0.0, 1.0, (config.random_faces, N_CHANNELS)).astype(np.float32)
    projected = manifold.project(faces)
    threshold = float(np.percentile(own_nearest_distance(h, proj, config.exclude_frames), config.percentile))
    refs = clean[:, proj]

    def natural_share(x: np.ndarray) -> float:
        return float((nearest_distance(x[:, proj], refs) <= threshold).mean())

    random = {"move_manifold": mean_l2(projected, faces), "move_pca": mean_l2(pca.project(faces), faces),
              "nn_threshold": threshold, "natural_raw": natural_share(faces),
              "natural_pca": natural_share(pca.project(faces)), "natural_manifold": natural_share(projected)}

    sparsity = {name: {"raw": active_count(x, proj, config.active),
                       "manifold": active_count(manifold.project(x), proj, config.active),
                       "pca": active_count(pca.project(x), proj, config.active)}
                for name, x in (("natural", clean), ("gaussian", corrupted["gaussian"]), ("random", faces))}
    return Report(model=str(manifold.path), version=manifold.version, frames=len(clean),
                  latent={r: manifold.latent_dim(r) for r in manifold.regions}, natural=natural,
                  denoising=denoising, random=random, sparsity=sparsity, config=config,
                  extra_frames=int(manifold.manifest["training"].get("extra_frames", 0)),
                  bookmarks_db=None if marks is None else str(marks[1]), bookmarks=None if marks is None else marks[0],
                  samples=Samples(h, corrupted, faces, proj, manifold, pca))


# --- the report ------------------------------------------------------------------------------------------------------

def write_report(report: Report, out_dir: str | Path) -> Path:
    """Write ``report.md``, ``metrics.json`` and the PNG figures into ``out_dir``; returns the report's path."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    figures = plot_figures(report, out) if report.samples is not None else []
    (out / METRICS_FILE).write_text(json.dumps(report.to_json(), indent=2) + "\n", encoding="utf-8")
    (out / REPORT_FILE).write_text(markdown(report, figures), encoding="utf-8")
    return out / REPORT_FILE


def markdown(report: Report, figures: Sequence[str]) -> str:
    c, r, s = report.config, report.random, report.sparsity
    latent = ", ".join(f"{k} {v}" for k, v in report.latent.items())
    lines = [
        f"# Manifold evaluation: model {report.version}",
        "",
        f"Model `{report.model}`; {report.frames} held-out natural frames (the time blocks its training held out). "
        f"Latent sizes: {latent}; the PCA baseline has the same size per region and is fitted on the same balanced "
        "training set. Distances are Euclidean over the 52 channels; corruptions touch only the projected channels "
        f"(gaze passes through every method). Seed {c.seed}.",
        "",
        "The same blocks chose the model's hidden widths and restart (validation loss), so these figures lean "
        "slightly optimistic; the corruptions and random faces here were never seen in training."
        + (f" The model was trained with {report.extra_frames} bookmarked faces, which the PCA baseline lacks."
           if report.extra_frames else ""),
        "",
        "## 1. Natural faces",
        "",
        "| | mean move of held-out frames |",
        "|---|---|",
        f"| manifold | {report.natural['manifold']:.3f} |",
        f"| PCA | {report.natural['pca']:.3f} |",
        "",
        "Per region (manifold): " + ", ".join(f"{k.removeprefix('manifold_')} {v:.3f}"
                                            for k, v in report.natural.items() if k.startswith("manifold_"))
        + ". The L1 term of the loss shrinks weak activations, so part of the move is the intended sparsification.",
        "",
        "## 2. Denoising (mean L2 to the clean frame)",
        "",
        "| corruption | raw | PCA | manifold | manifold vs PCA |",
        "|---|---|---|---|---|",
    ]
    names = {"gaussian": f"Gaussian sigma {c.noise_std}, clipped to [0, 1]",
             "conflicting": f"{c.conflict_count[0]}-{c.conflict_count[1]} inactive channels set to "
                            f"{c.conflict_value[0]}-{c.conflict_value[1]}"}
    for case, d in report.denoising.items():
        lines.append(f"| {names[case]} | {d['raw']:.3f} | {d['pca']:.3f} | {d['manifold']:.3f} | "
                     f"{100 * report.margin(case):.1f} % lower |")
    lines += [
        "",
        f"## 3. Random faces ({c.random_faces} uniform in [0, 1]^52)",
        "",
        f"Mean distance moved by projection: manifold {r['move_manifold']:.3f}, PCA {r['move_pca']:.3f}.",
        "",
        f"Natural share: faces whose nearest held-out natural frame (projected channels) is within "
        f"{r['nn_threshold']:.3f}, the {c.percentile:g}th percentile of natural frames' own nearest-neighbour "
        f"distance (temporal neighbours within {c.exclude_frames} frames excluded).",
        "",
        "| | natural share |",
        "|---|---|",
        f"| raw random faces | {100 * r['natural_raw']:.1f} % |",
        f"| PCA-projected | {100 * r['natural_pca']:.1f} % |",
        f"| manifold-projected | {100 * r['natural_manifold']:.1f} % |",
        "",
        f"## 4. Sparsity (mean number of projected channels above {c.active})",
        "",
        "| input | raw | PCA | manifold |",
        "|---|---|---|---|",
    ]
    lines += [f"| {k} | {v['raw']:.1f} | {v['pca']:.1f} | {v['manifold']:.1f} |" for k, v in s.items()]
    if report.bookmarks is not None:
        b, a = report.bookmarks.before, report.bookmarks.after
        lines += ["", report.bookmarks.markdown().rstrip(), "",
                  f"Bookmarks from `{report.bookmarks_db}`. A distance is the L2 norm of the projector's per-region "
                  f"distances; each model's on-manifold threshold comes from its own distances of the held-out frames: "
                  f"{b.threshold:.3f} for the baseline, {a.threshold:.3f} for this model."]
    lines += ["", "## Figures", ""] + [f"![{f}]({f})" for f in figures]
    return "\n".join(lines) + "\n"


def plot_figures(report: Report, out: Path) -> list[str]:
    """Denoising bars, nearest-neighbour histograms, per-channel errors and example faces; returns the file names."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    s = report.samples
    assert s is not None
    clean, proj = s.held_out.frames, s.channels
    saved = []

    def save(fig: Any, name: str) -> None:
        fig.tight_layout()
        fig.savefig(out / name, dpi=80)
        plt.close(fig)
        saved.append(name)

    fig, ax = plt.subplots(figsize=(6, 3.5))
    cases = {"natural": {"raw": 0.0, "pca": report.natural["pca"], "manifold": report.natural["manifold"]},
             **report.denoising}
    for j, method in enumerate(("raw", "pca", "manifold")):
        vals = [cases[c][method] for c in cases]
        ax.bar(np.arange(len(cases)) + 0.27 * (j - 1), vals, 0.27, label=method)
    ax.set(xticks=range(len(cases)), xticklabels=list(cases), ylabel="mean L2 to the clean frame",
           title="held-out frames: error after each method")
    ax.legend()
    save(fig, "denoising.png")

    fig, ax = plt.subplots(figsize=(6, 3.5))
    refs = clean[:, proj]
    dists = {"natural (own)": own_nearest_distance(s.held_out, proj, report.config.exclude_frames)}
    for label, x in (("random raw", s.faces), ("random, PCA", s.pca.project(s.faces)),
                     ("random, manifold", s.manifold.project(s.faces))):
        dists[label] = nearest_distance(x[:, proj], refs)
    bins = np.linspace(0.0, max(float(d.max()) for d in dists.values()), 80).tolist()
    for label, d in dists.items():
        ax.hist(d, bins, alpha=0.55, density=True, label=label)
    ax.axvline(report.random["nn_threshold"], color="k", ls="--", lw=1, label=f"{report.config.percentile:g}th pct")
    ax.set(xlabel="distance to the nearest held-out natural frame", ylabel="density")
    ax.legend(fontsize=7)
    save(fig, "nearest_neighbour.png")

    from onmodel.schema import ARKIT_NAMES

    fig, ax = plt.subplots(figsize=(11, 3.5))
    noisy = s.corrupted["gaussian"]
    for j, (label, y) in enumerate((("PCA", s.pca.project(noisy)), ("manifold", s.manifold.project(noisy)))):
        ax.bar(np.arange(len(proj)) + 0.4 * (j - 0.5), np.abs(y - clean)[:, proj].mean(0), 0.4, label=label)
    ax.set(xticks=range(len(proj)), ylabel="mean |error|", title=f"Gaussian sigma {report.config.noise_std}: "
           "error per channel")
    ax.set_xticklabels([ARKIT_NAMES[i] for i in proj], rotation=90, fontsize=6)
    ax.legend()
    save(fig, "channel_error.png")

    picks = np.linspace(0, len(clean) - 1, 3).astype(int)
    fig, axes = plt.subplots(len(picks), 1, figsize=(11, 2.2 * len(picks)), sharex=True)
    for ax, i in zip(axes, picks, strict=True):
        ax.plot(clean[i, proj], "k-", lw=2, label="clean")
        ax.plot(noisy[i, proj], ":", color="grey", label="noisy")
        ax.plot(s.pca.project(noisy[i:i + 1])[0, proj], label="PCA")
        ax.plot(s.manifold.project(noisy[i])[proj], label="manifold")
        ax.set(ylim=(0, 1), ylabel=f"frame {i}")
    axes[0].legend(fontsize=7, ncol=4)
    axes[-1].set_xticks(range(len(proj)))
    axes[-1].set_xticklabels([ARKIT_NAMES[i] for i in proj], rotation=90, fontsize=6)
    save(fig, "examples.png")
    return saved
