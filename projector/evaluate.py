"""``onmodel eval``: how well a manifold does on the corpus blocks its training held out.

The measures (the paper's figures in brackets):

1. natural faces: how far projection moves held-out frames (paper: 0.24 mean move in its 31-D space), and
   idempotence: how far a second projection moves a projected frame;
2. denoising: held-out frames corrupted by Gaussian noise (sigma 0.25, clipped to [0, 1]) and by conflicting
   activations (2-4 inactive channels set to 0.5-1.0); mean L2 to the clean frame for the raw input, a PCA
   projection with the same latent size per region (the paper's baseline, its Fig. 8) and the manifold;
3. random faces uniform in [0, 1]^52: mean distance moved, and the share whose nearest held-out natural frame is no
   farther than the 95th percentile of natural frames' own nearest-neighbour distance (paper Table 1: random 8 %
   natural, projected 87 %);
4. sparsity: mean number of channels above 0.05, raw vs projected (paper Table 3);
5. intent and completion: each channel alone at its corpus level, set as a device sets it, and named extreme
   faces (:mod:`onmodel.projector.intent`): does the projection keep what a device drives, and does the rest of the
   face follow as the corpus's faces do (the completion ratio, next to PCA and kNN-5)?
6. operators: the same rows for the autoencoders alone and for the trust region's variants, on the same weights;
7. optionally (``--cross-take``), a model retrained on one take and evaluated on the other, both ways;

and, with bookmarks (``--bookmarks``, or the database a ``--with-bookmarks`` model was trained with), each bookmark's
distance to the manifold under a baseline model and under this one (are they on the manifold now?).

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
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from onmodel.errors import BundleError, ConfigError
from onmodel.projector.balance import balance
from onmodel.projector.bundle import GATES
from onmodel.projector.intent import Project, completion, extremes, intent, intent_levels
from onmodel.projector.manifold import Manifold
from onmodel.projector.split import Block, split_frames
from onmodel.schema import INDEX, N_CHANNELS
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
    neighbours: int = 5  # the kNN baseline averages this many nearest training frames per region
    percentile: float = 95.0
    # Own nearest-neighbour distances of natural frames skip their temporal neighbours (1 s at 30 fps), which are
    # near-duplicates and would make every natural frame look infinitely typical.
    exclude_frames: int = 30
    intent_percentile: float = 90.0  # a lone channel's level: this percentile of it over the frames it is active in
    tongue_level: float = 0.8  # corpus frames with tongueOut above this: does the tongue survive projection?


@dataclass
class HeldOut:
    """Held-out natural frames (m, 52), the take and frame index of each (m,), and the training frames (n, 52)."""

    frames: np.ndarray
    take: np.ndarray
    index: np.ndarray
    train: np.ndarray


@dataclass
class Probe:
    """The faces every operator is measured on, and the natural-frame threshold that judges them."""

    clean: np.ndarray                    # held-out natural frames (m, 52)
    corrupted: dict[str, np.ndarray]     # the denoising cases, each (m, 52)
    faces: np.ndarray                    # random faces (r, 52)
    channels: np.ndarray                 # the projected channels' indices
    threshold: float                     # nearest-neighbour distance of a natural face (random-faces measure)
    levels: np.ndarray                   # intent level of each projected channel
    tongue: np.ndarray                   # corpus frames with the tongue out (t, 52)
    reference: np.ndarray                # the real frames completions are measured against (f, 52)
    regions: list[np.ndarray]            # channel indices of each projected region
    band_natural: Callable[[np.ndarray], np.ndarray]  # (n, 52) -> (n,) bool: within the model's natural band

    def natural(self, x: np.ndarray) -> np.ndarray:
        """(n,) bool: the nearest held-out natural frame of each face (n, 52) is within the threshold."""
        return nearest_distance(x[:, self.channels], self.clean[:, self.channels]) <= self.threshold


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
    idempotence: float = 0.0  # mean move of P(P(x)) from P(x) on held-out frames
    completion: dict[str, dict[str, float]] = field(default_factory=dict)  # per method: ratio, natural, kept
    intent: dict[str, Any] = field(default_factory=dict)
    extremes: dict[str, dict[str, float]] = field(default_factory=dict)
    tongue: dict[str, float] = field(default_factory=dict)
    operators: dict[str, dict[str, Any]] = field(default_factory=dict)  # one row per operator, same probes
    projection: dict[str, Any] | None = None  # the manifest's trust region
    cross_take: list[dict[str, Any]] | None = None
    extra_frames: int = 0  # bookmarked faces the model was trained with
    bookmarks_db: str | None = None  # the database of the bookmarks measured, when they were
    bookmarks: BookmarkDistances | None = field(default=None, repr=False)
    samples: Samples | None = field(default=None, repr=False)

    def margin(self, case: str) -> float:
        """How much lower the manifold's error is than PCA's on a denoising case, as a fraction of PCA's."""
        d = self.denoising[case]
        return (d["pca"] - d["manifold"]) / d["pca"]

    def margin_best(self, case: str) -> float:
        """How much lower the manifold's error is than the better of PCA and kNN, as a fraction of that one's."""
        d = self.denoising[case]
        best = min(d["pca"], d["knn"])
        return (best - d["manifold"]) / best

    def summary(self) -> str:
        lines = [f"model {self.version} on {self.frames} held-out frames"]
        lines.append(f"natural: mean move {self.natural['manifold']:.3f} (PCA {self.natural['pca']:.3f}); "
                     f"idempotence {self.idempotence:.3f}")
        for case, d in self.denoising.items():
            lines.append(f"{case}: raw {d['raw']:.3f}  PCA {d['pca']:.3f}  kNN {d['knn']:.3f}  manifold "
                         f"{d['manifold']:.3f}  (manifold {100 * self.margin(case):.1f} % below PCA, "
                         f"{100 * self.margin_best(case):.1f} % below the better of PCA and kNN)")
        r = self.random
        lines.append(f"random faces: mean move {r['move_manifold']:.3f}; natural share raw "
                     f"{100 * r['natural_raw']:.1f} %, PCA {100 * r['natural_pca']:.1f} %, "
                     f"manifold {100 * r['natural_manifold']:.1f} %")
        s = self.sparsity
        lines.append(f"active channels (> {self.config.active:.2f}): " + "; ".join(
            f"{k} raw {v['raw']:.1f} -> manifold {v['manifold']:.1f}" for k, v in s.items()))
        i = self.intent
        lines.append(f"intent: mean share kept {i['mean_kept']:.2f}, {100 * i['losing_half']:.0f} % of channels lose "
                     f"more than half, {100 * i['natural']:.0f} % of completed faces natural")
        lines.append("completion of lone channels (ratio, lower is better; completed natural by the band): "
                     + "; ".join(f"{k} {v['ratio']:.2f} ({100 * v['natural_band']:.0f} %)"
                                 for k, v in self.completion.items()))
        lines.append("extremes: " + "; ".join(f"{case} " + " ".join(f"{v:.2f}" for v in out.values())
                                             for case, out in self.extremes.items())
                     + f"; corpus tongue frames {self.tongue['output']:.2f}")
        for row in self.cross_take or []:
            lines.append(f"cross-take {row['train']} -> {row['test']}: natural move {row['natural_move']:.3f} "
                         f"(PCA {row['natural_move_pca']:.3f}), gaussian {row['gaussian']:.3f} (PCA "
                         f"{row['gaussian_pca']:.3f}), conflicting {row['conflicting']:.3f} (PCA "
                         f"{row['conflicting_pca']:.3f}), intent kept {row['intent_kept']:.2f}, completion "
                         f"{row['completion']:.2f} (PCA {row['completion_pca']:.2f}, kNN {row['completion_knn']:.2f})")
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
        d["margins_best"] = {case: self.margin_best(case) for case in self.denoising}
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

    def project(self, x: np.ndarray, set_channels: np.ndarray | None = None) -> np.ndarray:
        """(n, 52) -> (n, 52): each region through its principal subspace, clipped to [0, 1]; gaze unchanged. PCA
        knows nothing of set channels (``set_channels`` is ignored)."""
        y = x.copy()
        for idx, pca in self.parts:
            y[:, idx] = np.clip(pca.inverse_transform(pca.transform(x[:, idx])), 0.0, 1.0)
        return y


class KNNBaseline:
    """Per region, the mean of the ``k`` nearest training frames: the plainest "nearest natural face"."""

    def __init__(self, manifold: Manifold, train: np.ndarray, k: int) -> None:
        from scipy.spatial import cKDTree

        self.k = k
        self.parts = [(idx, train[:, idx], cKDTree(train[:, idx]))
                      for idx in (manifold.region_indices(r) for r in manifold.regions)]

    def project(self, x: np.ndarray, set_channels: np.ndarray | None = None) -> np.ndarray:
        """(n, 52) -> (n, 52): each region replaced by the mean of its k nearest training frames; gaze unchanged.
        ``set_channels`` is ignored."""
        y = x.copy()
        for idx, frames, tree in self.parts:
            near = tree.query(x[:, idx], k=self.k)[1]
            y[:, idx] = frames[near].mean(axis=1)
        return y


def manifold_operator(manifold: Manifold) -> Project:
    """``manifold``'s projection as an evaluated operator: faces and their set channels."""
    return lambda x, set_channels=None: manifold.project(x, set_channels=set_channels)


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


def operator_row(project: Project, probe: Probe) -> dict[str, Any]:
    """Every measure of one projection operator ((n, 52), set channels or None) -> (n, 52) on ``probe``: natural
    move, idempotence, denoising errors, random faces' natural share, intent, completion, extremes and the corpus
    tongue frames. Natural, corrupted and random faces are estimated ones (nothing set)."""
    once = project(probe.clean, None)
    tongue = project(probe.tongue, None)[:, INDEX["tongueOut"]] if len(probe.tongue) else np.zeros(0)
    kept = intent(project, probe.natural, probe.levels, probe.channels)
    banded = intent(project, probe.band_natural, probe.levels, probe.channels)
    return {"natural_move": mean_l2(once, probe.clean), "idempotence": mean_l2(project(once, None), once),
            **{case: mean_l2(project(x, None), probe.clean) for case, x in probe.corrupted.items()},
            "random_natural": float(probe.natural(project(probe.faces, None)).mean()),
            "random_natural_band": float(probe.band_natural(project(probe.faces, None)).mean()),
            "intent_kept": kept["mean_kept"], "intent_losing_half": kept["losing_half"],
            "intent_natural": kept["natural"], "intent_natural_band": banded["natural"],
            "completion": completion(project, probe.levels, probe.channels, probe.regions, probe.reference),
            "extremes": extremes(project),
            "tongue_frames": float(tongue.mean()) if len(tongue) else float("nan")}


def band_judge(manifold: Manifold) -> Callable[[np.ndarray], np.ndarray]:
    """(n, 52) -> (n,) bool: within ``manifold``'s natural band in every region (all False without a band)."""
    return lambda y: manifold.is_natural(manifold.distance(y))


def operator_variants(manifold: Manifold) -> dict[str, Project]:
    """The operators measured side by side on the same weights: the model as it is, the autoencoders alone (set
    channels ignored) and, for a trust region, the other gate, a single pass for far faces and fewer or more
    completion passes."""
    variants = {"model (as committed)": manifold_operator(manifold)}
    section = manifold.manifest.get("projection")
    if section:
        variants["autoencoders alone (P)"] = lambda x, set_channels=None: manifold.project_raw(x)
        for gate in GATES:
            if gate != section["gate"]:
                variants[f"{gate} gate"] = manifold_operator(manifold.with_projection({**section, "gate": gate}))
        if section["far_passes"] > 1:
            variants["one pass for far faces"] = manifold_operator(manifold.with_projection({**section,
                                                                                           "far_passes": 1}))
        passes = manifold.trust.complete_passes if manifold.trust is not None else 0
        for n in (1, 2 * passes):
            if n != passes:
                variants[f"{n} completion pass{'es' if n > 1 else ''}"] = manifold_operator(
                    manifold.with_projection({**section, "complete_passes": n}))
    return variants


def evaluate(model: str | Path | None, corpus: Sequence[Path], config: EvalConfig = EvalConfig(),
             bookmarks: str | Path | None = None, baseline: str | Path | None = None,
             cross_take: bool = False) -> Report:
    """Run the measures on ``model``'s held-out blocks of ``corpus``; deterministic for ``config.seed``.

    ``bookmarks`` and ``baseline``: see :func:`measure_bookmarks` (the held-out frames are its reference).
    ``cross_take``: also retrain the model's recipe on each take and evaluate it on the other (minutes).
    """
    manifold = Manifold.load(model)
    h = held_out(manifold.manifest, corpus)
    marks = measure_bookmarks(manifold, bookmarks, baseline, h.frames)  # first: a bad database fails fast
    proj = np.concatenate([manifold.region_indices(r) for r in manifold.regions])
    pca = PCABaseline(manifold, h.train, manifold.manifest["training"])
    rng = np.random.default_rng(config.seed)
    clean = h.frames
    corrupted = {"gaussian": gaussian_noise(clean, proj, config.noise_std, rng),
                 "conflicting": conflicting(clean, proj, config, rng)}
    faces = rng.uniform(0.0, 1.0, (config.random_faces, N_CHANNELS)).astype(np.float32)
    threshold = float(np.percentile(own_nearest_distance(h, proj, config.exclude_frames), config.percentile))
    every = np.concatenate([h.train, clean])
    knn = KNNBaseline(manifold, h.train, config.neighbours)
    probe = Probe(clean, corrupted, faces, proj, threshold,
                  intent_levels(every, proj, config.active, config.intent_percentile),
                  every[every[:, INDEX["tongueOut"]] > config.tongue_level], every,
                  [manifold.region_indices(r) for r in manifold.regions], band_judge(manifold))

    rows = {name: operator_row(op, probe) for name, op in operator_variants(manifold).items()}
    rows["PCA baseline"] = operator_row(pca.project, probe)
    rows[f"kNN-{config.neighbours} baseline"] = operator_row(knn.project, probe)
    mine, base, near = rows["model (as committed)"], rows["PCA baseline"], rows[f"kNN-{config.neighbours} baseline"]
    natural = {"manifold": mine["natural_move"], "pca": base["natural_move"]}
    natural.update({f"manifold_{r}": float(d) for r, d in zip(manifold.regions, manifold.distance(clean).mean(0),
                                                               strict=True)})
    denoising = {case: {"raw": mean_l2(x, clean), "pca": base[case], "knn": near[case], "manifold": mine[case]}
                 for case, x in corrupted.items()}
    completed = {name: {"ratio": row["completion"], "natural_band": row["intent_natural_band"],
                        "kept": row["intent_kept"]}
                 for name, row in (("manifold", mine), ("pca", base), ("knn", near))}
    projected = manifold.project(faces)
    random = {"move_manifold": mean_l2(projected, faces), "move_pca": mean_l2(pca.project(faces), faces),
              "nn_threshold": threshold, "natural_raw": float(probe.natural(faces).mean()),
              "natural_pca": base["random_natural"], "natural_manifold": mine["random_natural"]}
    sparsity = {name: {"raw": active_count(x, proj, config.active),
                       "manifold": active_count(manifold.project(x), proj, config.active),
                       "pca": active_count(pca.project(x), proj, config.active)}
                for name, x in (("natural", clean), ("gaussian", corrupted["gaussian"]), ("random", faces))}
    lone = intent(manifold_operator(manifold), probe.natural, probe.levels, proj)
    if manifold.trust is not None:  # the same completions judged by the model's own natural band
        lone["natural_band"] = mine["intent_natural_band"]
    tongue_out = manifold.project(probe.tongue)[:, INDEX["tongueOut"]] if len(probe.tongue) else np.zeros(0)
    return Report(model=str(manifold.path), version=manifold.version, frames=len(clean),
                  latent={r: manifold.latent_dim(r) for r in manifold.regions}, natural=natural,
                  denoising=denoising, random=random, sparsity=sparsity, config=config,
                  idempotence=mine["idempotence"], completion=completed, intent=lone, extremes=mine["extremes"],
                  tongue={"frames": len(probe.tongue), "level": config.tongue_level,
                          "input": float(probe.tongue[:, INDEX["tongueOut"]].mean()) if len(probe.tongue) else 0.0,
                          "output": float(tongue_out.mean()) if len(tongue_out) else float("nan")},
                  operators=rows, projection=manifold.manifest.get("projection"),
                  cross_take=cross_take_rows(manifold, corpus, config) if cross_take else None,
                  extra_frames=int(manifold.manifest["training"].get("extra_frames", 0)),
                  bookmarks_db=None if marks is None else str(marks[1]), bookmarks=None if marks is None else marks[0],
                  samples=Samples(h, corrupted, faces, proj, manifold, pca))


def cross_take_rows(manifold: Manifold, corpus: Sequence[Path], config: EvalConfig) -> list[dict[str, Any]]:
    """The model's recipe retrained on each take of its corpus and measured on the other (:mod:`cross_take`):
    natural move, Gaussian and conflicting denoising (each against PCA fitted on the training take), intent."""
    from onmodel.projector.cross_take import cross_take, recorded_config

    by_name = {p.name: p for p in corpus}
    takes = [read_take(by_name[entry["file"]]) for entry in manifold.manifest["corpus"]]
    training = manifold.manifest["training"]

    def measure(m: Manifold, train: np.ndarray, test: np.ndarray) -> dict[str, Any]:
        rng = np.random.default_rng(config.seed)
        proj = np.concatenate([m.region_indices(r) for r in m.regions])
        pca = PCABaseline(m, train, training)
        cases = {"gaussian": gaussian_noise(test, proj, config.noise_std, rng),
                 "conflicting": conflicting(test, proj, config, rng)}
        knn = KNNBaseline(m, train, config.neighbours)
        levels = intent_levels(np.concatenate([train, test]), proj, config.active, config.intent_percentile)
        regions = [m.region_indices(r) for r in m.regions]
        mine = manifold_operator(m)
        row = {"frames": len(test), "natural_move": mean_l2(m.project(test), test),
               "natural_move_pca": mean_l2(pca.project(test), test),
               "intent_kept": intent(mine, lambda y: np.ones(len(y), bool), levels, proj)["mean_kept"],
               "completed_natural": intent(mine, band_judge(m), levels, proj)["natural"]}
        # Completion against the other take's frames: faces the model never saw.
        for key, op in (("completion", mine), ("completion_pca", pca.project), ("completion_knn", knn.project)):
            row[key] = completion(op, levels, proj, regions, test)
        for case, x in cases.items():
            row[case], row[f"{case}_pca"] = mean_l2(m.project(x), test), mean_l2(pca.project(x), test)
            row[f"{case}_knn"] = mean_l2(knn.project(x), test)
        return row

    return cross_take(takes, recorded_config(manifold.manifest), measure)


# --- the report ------------------------------------------------------------------------------------------------------

def write_report(report: Report, out_dir: str | Path) -> Path:
    """Write ``report.md``, ``metrics.json`` and the PNG figures into ``out_dir``; returns the report's path."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    from onmodel.projector.eval_figures import plot_figures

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
        f"Idempotence: projecting the projected frames again moves them {report.idempotence:.3f} on average.",
        "",
        "Distance to the manifold per region (the autoencoders alone, ‖x − P(x)‖): "
        + ", ".join(f"{k.removeprefix('manifold_')} {v:.3f}" for k, v in report.natural.items()
                    if k.startswith("manifold_")) + ".",
        "",
        "## 2. Denoising (mean L2 to the clean frame)",
        "",
        "| corruption | raw | PCA | kNN | manifold | manifold vs PCA | vs the better of PCA and kNN |",
        "|---|---|---|---|---|---|---|",
    ]
    names = {"gaussian": f"Gaussian sigma {c.noise_std}, clipped to [0, 1]",
             "conflicting": f"{c.conflict_count[0]}-{c.conflict_count[1]} inactive channels set to "
                            f"{c.conflict_value[0]}-{c.conflict_value[1]}"}
    for case, d in report.denoising.items():
        lines.append(f"| {names[case]} | {d['raw']:.3f} | {d['pca']:.3f} | {d['knn']:.3f} | {d['manifold']:.3f} | "
                     f"{100 * report.margin(case):.1f} % lower | {100 * report.margin_best(case):.1f} % lower |")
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
    lines += intent_markdown(report) + operators_markdown(report) + cross_take_markdown(report)
    if report.bookmarks is not None:
        b, a = report.bookmarks.before, report.bookmarks.after
        lines += ["", report.bookmarks.markdown().rstrip(), "",
                  f"Bookmarks from `{report.bookmarks_db}`. A distance is the L2 norm of the projector's per-region "
                  f"distances; each model's on-manifold threshold comes from its own distances of the held-out frames: "
                  f"{b.threshold:.3f} for the baseline, {a.threshold:.3f} for this model."]
    lines += ["", "## Figures", ""] + [f"![{f}]({f})" for f in figures]
    return "\n".join(lines) + "\n"


def intent_markdown(report: Report) -> list[str]:
    """Section 5: lone channels and the named extremes."""
    c, i = report.config, report.intent
    lines = [
        "", "## 5. Intent: lone channels and extreme faces", "",
        f"Each projected channel alone (everything else 0) at the {c.intent_percentile:g}th percentile of its values "
        f"over the corpus frames where it is above {c.active}: what a slider or gamepad axis sends.", "",
        "| | |", "|---|---|",
        f"| mean share of the value kept | {i['mean_kept']:.2f} |",
        f"| channels losing more than half | {100 * i['losing_half']:.0f} % |",
        f"| completed faces natural (nearest held-out frame within {report.random['nn_threshold']:.3f}) | "
        f"{100 * i['natural']:.0f} % |",
    ]
    if "natural_band" in i:
        lines.append(f"| completed faces natural (within the model's natural band) | {100 * i['natural_band']:.0f} % |")
    worst = sorted(((n, v) for n, v in i["channels"].items() if v["kept"] < 0.99), key=lambda kv: kv[1]["kept"])
    lines += ["", ("Channels keeping the least: " + ", ".join(f"{n} {v['level']:.2f} -> {v['output']:.2f}"
                                                         for n, v in worst[:8]) + "." if worst
                   else "Every channel keeps at least 99 % of its value."), ""]
    lines += completion_markdown(report)
    lines += ["", "Extreme faces, each with the channels its device sets (a gamepad's wink drives both eyes, one at 0; "
              "the smiles are a camera's full faces, nothing set; the unknown wink is left to the guess):", "",
              "| extreme face | output |", "|---|---|"]
    lines += [f"| {case} | " + ", ".join(f"{ch} {v:.2f}" for ch, v in out.items()) + " |"
              for case, out in report.extremes.items()]
    t = report.tongue
    lines.append(f"| corpus frames with tongueOut > {t['level']} ({t['frames']}, mean {t['input']:.2f}) | "
                 f"tongueOut {t['output']:.2f} |")
    return lines


def completion_markdown(report: Report) -> list[str]:
    """The completion row: ratio, completed faces natural by the band and intent kept, next to PCA and kNN."""
    names = {"manifold": "manifold", "pca": "PCA", "knn": f"kNN-{report.config.neighbours}"}
    lines = ["The completion ratio: per lone channel, the distance in its region from the completed face to the "
             "nearest corpus frame whose channel is within 0.1 of the asked value, summed over channels and divided "
             "by the same sum for the raw input (1: nothing completed; 0: a real face).", "",
             "| method | completion ratio | completed natural (model's band) | set value kept |", "|---|---|---|---|"]
    lines += [f"| {names[k]} | {v['ratio']:.2f} | {100 * v['natural_band']:.0f} % | {v['kept']:.2f} |"
              for k, v in report.completion.items()]
    return lines


OPERATOR_COLUMNS = (("natural_move", "natural move", "{:.3f}"), ("idempotence", "idempotence", "{:.3f}"),
                    ("gaussian", "Gaussian error", "{:.3f}"), ("conflicting", "conflicting error", "{:.3f}"),
                    ("random_natural", "random → natural", "{:.1%}"),
                    ("random_natural_band", "random → natural (band)", "{:.1%}"),
                    ("intent_kept", "intent kept", "{:.2f}"), ("completion", "completion ratio", "{:.2f}"),
                    ("intent_natural_band", "completed natural (band)", "{:.0%}"),
                    ("intent_losing_half", "losing half", "{:.0%}"), ("intent_natural", "completed natural",
                                                                     "{:.0%}"),
                    ("tongue_frames", "corpus tongue", "{:.2f}"))


def operators_markdown(report: Report) -> list[str]:
    """Section 6: the trust region, and every operator's rows side by side on the same weights."""
    lines = ["", "## 6. Operators on the same weights", ""]
    p = report.projection
    if p:
        band = ", ".join(f"{r} {v:.3f}" for r, v in p["natural_band"].items())
        far = ", ".join(f"{r} {v:.3f}" for r, v in p["far"].items())
        lines += [f"Trust region: gate `{p['gate']}`, natural band {band} (the "
                  f"{p['calibration']['band_percentile']:g}th percentile of held-out frames' distances), far beyond "
                  f"{far} ({p['far_passes']} passes)." + (f" Decision: {p['decision']}" if p.get("decision") else ""),
                  ""]
    else:
        lines += ["This model has no trust region: it projects with the autoencoders alone.", ""]
    lines += ["| operator | " + " | ".join(h for _, h, _ in OPERATOR_COLUMNS) + " |",
              "|---" * (len(OPERATOR_COLUMNS) + 1) + "|"]
    for name, row in report.operators.items():
        lines.append(f"| {name} | " + " | ".join(f.format(row[k]) for k, _, f in OPERATOR_COLUMNS) + " |")
    names = list(next(iter(report.operators.values()))["extremes"])
    lines += ["", "| operator | " + " | ".join(names) + " |", "|---" * (len(names) + 1) + "|"]
    for name, row in report.operators.items():
        lines.append(f"| {name} | " + " | ".join("/".join(f"{v:.2f}" for v in row["extremes"][n].values())
                                                 for n in names) + " |")
    return lines


def cross_take_markdown(report: Report) -> list[str]:
    """Section 7: the recipe retrained on one take, measured on the other."""
    if not report.cross_take:
        return []
    lines = ["", "## 7. Cross-take", "",
             "The model's recipe (its widths, one restart) retrained on one take and measured on every frame of the "
             "other; PCA fitted on the training take.", "",
             "| train → test | frames | natural move (PCA) | Gaussian (PCA / kNN) | conflicting (PCA / kNN) | "
             "intent kept | completion (PCA / kNN) | completed natural |",
             "|---|---|---|---|---|---|---|---|"]
    for r in report.cross_take:
        lines.append(f"| {r['train']} → {r['test']} | {r['frames']} | {r['natural_move']:.3f} "
                     f"({r['natural_move_pca']:.3f}) | {r['gaussian']:.3f} ({r['gaussian_pca']:.3f} / "
                     f"{r['gaussian_knn']:.3f}) | {r['conflicting']:.3f} ({r['conflicting_pca']:.3f} / "
                     f"{r['conflicting_knn']:.3f}) | {r['intent_kept']:.2f} | {r['completion']:.2f} "
                     f"({r['completion_pca']:.2f} / {r['completion_knn']:.2f}) | "
                     f"{100 * r['completed_natural']:.0f} % |")
    return lines

