"""Training of the face manifold (paper, section Manifold learning): one denoising autoencoder per region.

Reads top to bottom: the config, the model, then ``train`` = split the corpus by time blocks -> per region, balance
the training part -> for each hidden-width candidate (and a few seeds of each), fit a denoising autoencoder and score
it on the held-out blocks -> keep the best -> export the weights as numpy (in, out) matrices for the run time's
``x @ W + b``.
torch is imported here only; the run time never needs it.
"""

from __future__ import annotations

import hashlib
import logging
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from onmodel.errors import ConfigError
from onmodel.projector.balance import DEFAULT_CLUSTERS, DEFAULT_SAMPLES, balance
from onmodel.projector.bundle import RegionSpec, save_bundle
from onmodel.projector.split import Block, SplitConfig, holdout_blocks, split_frames
from onmodel.schema import DEFAULT_REGIONS, INDEX, N_CHANNELS, PASSTHROUGH_REGIONS
from onmodel.takes import Take

log = logging.getLogger(__name__)

Widths = tuple[int, ...]
#: Hidden-width candidates per region (paper: top 7-4-7 for its 10 inputs, bottom 12-7-12 for 21; ours are 15 and 29).
#: Wide outer layers with the paper-sized bottleneck: on the bundled corpus they denoise conflicts better than
#: 12-6-12 / 20-10-20 (``onmodel eval``: 0.44 vs 0.52 mean L2) at the same latent size; a wider bottleneck
#: (16-8-16 / 24-12-24) gained nothing.
DEFAULT_GRID: Mapping[str, tuple[Widths, ...]] = {"top": ((32, 6, 32),), "bottom": ((48, 10, 48),)}
#: The latent code is the activation after this many layers (the middle hidden layer).
ENCODER_LAYERS = 2
#: Weights of the corruption kinds (TrainConfig.corruption).
CORRUPTIONS = ("clean", "gaussian", "mask", "conflict")
DEFAULT_CORRUPTION: Mapping[str, float] = {"clean": 0.1, "gaussian": 0.5, "mask": 0.25, "conflict": 0.15}
#: Conflicts: how many inactive channels (below this weight) are switched on, and to what.
CONFLICT_COUNT = (1, 3)
CONFLICT_VALUE = (0.3, 1.0)
INACTIVE = 0.05


@dataclass(frozen=True)
class TrainConfig:
    epochs: int = 150
    samples: int = DEFAULT_SAMPLES  # balanced training samples per region
    clusters: int = DEFAULT_CLUSTERS
    batch_size: int = 256  # large batches keep the Python loop short: 40 steps an epoch
    learning_rate: float = 3e-3
    final_lr_ratio: float = 0.05  # cosine decay of the learning rate to this fraction of it by the last epoch
    # Input corruption. Each training face gets one kind, drawn with these weights (normalised): left clean (the
    # identity a natural face deserves), Gaussian noise (clipped to [0, 1], as every real face is), masking (a random
    # subset of channels zeroed, each kept with a probability drawn per face: the few channels a device drives), or
    # conflicts (1-3 inactive channels switched on to 0.3-1.0). The target is always the whole clean face.
    corruption: Mapping[str, float] = field(default_factory=lambda: dict(DEFAULT_CORRUPTION))
    noise_std: float = 0.3  # above the evaluation's 0.25: the autoencoder then denoises 0.25 better
    dropout: float = 0.0
    # Where dropout acts: "input" (scaled masking of the input, on top of the corruption) or "hidden" (after every
    # hidden ReLU).
    dropout_at: Literal["input", "hidden"] = "input"
    # Weight of the L1 norm of the output (the paper's sparse faces). It damps every active channel, which the trust
    # region and the partial faces then have to undo; at 0 the autoencoders denoise best.
    lambda_l1: float = 0.0
    seed: int = 0
    # Fits per width, each from its own seed; the lowest validation loss wins. With the mixed corruption the two seeds
    # of the default widths differ by 0.2 % in validation loss, and the one it prefers lost on `onmodel eval` (wink,
    # Gaussian denoising), so the default fits once.
    restarts: int = 1
    threads: int = 1  # tiny matmuls: more threads only add synchronisation
    split: SplitConfig = field(default_factory=SplitConfig)
    grid: Mapping[str, tuple[Widths, ...]] = field(default_factory=lambda: dict(DEFAULT_GRID))
    extra_share: float = 0.1  # share of the balanced set given to extra (bookmarked) faces, when there are any
    # The neutral face (all channels 0) added to every region's balanced set, as this share of its samples: no corpus
    # frame is that still, yet an idle gamepad, a neutral slider board and a reset send it, and it must read natural.
    neutral_share: float = 0.05
    trust: TrustConfig = field(default_factory=lambda: TrustConfig())


@dataclass(frozen=True)
class TrustConfig:
    """The run-time operator's trust region (manifold.TrustRegion), calibrated on the held-out natural frames."""

    gate: str = "ramp"  # bundle.GATES
    band_percentile: float = 90.0  # the natural band: this percentile of held-out frames' distances, per region
    far_factor: float = 3.0  # "far" from the manifold: beyond this many bands
    far_passes: int = 3  # passes of P that make the target of a far face (random faces: 73 % natural, 68 % with 2)
    full: float = 2.0  # the ramp gate corrects fully from this many bands on
    # When nobody says which channels are set: regions with one to sparse[0] active channels (soft count, active from
    # 0.02 to 0.08) are a device's partial face whose active channels are taken as set; from sparse[1] on, estimated
    # faces. None: every face is estimated unless told.
    sparse: tuple[float, float] | None = (2.0, 4.0)
    active: tuple[float, float] = (0.02, 0.08)
    complete_passes: int = 3  # passes of (P, write the set channels back) that complete a face around them


# --- the model -------------------------------------------------------------------------------------------------------

class RegionDAE(nn.Module):
    """Denoising autoencoder of one region: dropout, ``len(hidden)`` ReLU layers, a sigmoid output.

    forward: (batch, n_in) -> (batch, n_in) in (0, 1).
    """

    def __init__(self, n_in: int, hidden: Widths, dropout: float, dropout_at: str = "input") -> None:
        super().__init__()
        if dropout_at not in ("input", "hidden"):
            raise ValueError(f"dropout_at must be 'input' or 'hidden', got {dropout_at!r}")
        self.dropout_at = dropout_at
        widths = (n_in, *hidden)
        self.hidden = nn.ModuleList(nn.Linear(a, b) for a, b in zip(widths[:-1], widths[1:], strict=True))
        self.out = nn.Linear(widths[-1], n_in)
        self.dropout = nn.Dropout(dropout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.dropout_at == "input":
            x = self.dropout(x)
        for layer in self.hidden:
            x = torch.relu(layer(x))
            if self.dropout_at == "hidden":
                x = self.dropout(x)
        return torch.sigmoid(self.out(x))

    def export(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """[(W (in, out) float32, b (out,) float32)] per layer, so the run time computes ``x @ W + b``."""
        return [(layer.weight.detach().T.contiguous().numpy().copy(), layer.bias.detach().numpy().copy())
                for layer in (*self.hidden, self.out)]


def objective(y: torch.Tensor, target: torch.Tensor, lambda_l1: float) -> torch.Tensor:
    """Mean squared reconstruction error + lambda * mean L1 norm of the output (paper's loss, per element)."""
    return torch.mean((y - target) ** 2) + lambda_l1 * torch.mean(torch.abs(y))


def learning_rate(epoch: int, config: TrainConfig) -> float:
    """Cosine decay from ``learning_rate`` at the first epoch to ``final_lr_ratio`` times it at the last."""
    progress = epoch / max(1, config.epochs - 1)
    ratio = config.final_lr_ratio + (1.0 - config.final_lr_ratio) * 0.5 * (1.0 + math.cos(math.pi * progress))
    return config.learning_rate * ratio


def corrupt(x: torch.Tensor, config: TrainConfig, gen: torch.Generator) -> torch.Tensor:
    """One corruption per face of (n, d) clean faces, drawn by ``config.corruption``'s weights (see TrainConfig)."""
    n, d = x.shape
    weights = torch.tensor([float(config.corruption.get(k, 0.0)) for k in CORRUPTIONS])
    kind = torch.multinomial(weights / weights.sum(), n, replacement=True, generator=gen)
    y = x.clone()
    noisy = (x + config.noise_std * torch.randn(x.shape, generator=gen)).clamp_(0.0, 1.0)
    pick = kind == CORRUPTIONS.index("gaussian")
    y[pick] = noisy[pick]
    # Masking: per face, the probability that a channel stays, and one active channel always stays (a device drives
    # something; an all-zero input would otherwise learn to become the mean face).
    keep = torch.rand(x.shape, generator=gen) < torch.rand(n, 1, generator=gen)
    driven = torch.rand(x.shape, generator=gen).masked_fill_(x < INACTIVE, -1.0).argmax(dim=1)
    keep[torch.arange(n), driven] = True
    masked = torch.where(keep, x, torch.zeros(()))
    pick = kind == CORRUPTIONS.index("mask")
    y[pick] = masked[pick]
    # Conflicts: rank the inactive channels of each face at random and switch on its first k.
    score = torch.rand(x.shape, generator=gen).masked_fill_(x >= INACTIVE, -1.0)
    rank = score.argsort(dim=1, descending=True).argsort(dim=1)
    k = torch.randint(CONFLICT_COUNT[0], CONFLICT_COUNT[1] + 1, (n, 1), generator=gen)
    on = (rank < k) & (score >= 0.0)
    value = CONFLICT_VALUE[0] + (CONFLICT_VALUE[1] - CONFLICT_VALUE[0]) * torch.rand(x.shape, generator=gen)
    pick = (kind == CORRUPTIONS.index("conflict"))[:, None] & on
    y[pick] = value[pick]
    # The neutral face (every channel 0: only TrainConfig.neutral_share adds it) stays clean: it teaches P(0) = 0,
    # while a noisy near-zero face going to 0 would teach the autoencoder to erase what a device drives.
    y[x.amax(dim=1) <= 0.0] = 0.0
    return y


# --- one fit ---------------------------------------------------------------------------------------------------------

@dataclass
class Fit:
    """One trained candidate: the model, its per-epoch losses and its final validation loss."""

    hidden: Widths
    restart: int
    model: RegionDAE
    train_loss: list[float]
    val_loss: list[float]
    seconds: float

    @property
    def label(self) -> str:
        return width_label(self.hidden)


def width_label(hidden: Widths) -> str:
    return "-".join(str(w) for w in hidden)


def estimate_loss(model: RegionDAE, noisy: torch.Tensor, clean: torch.Tensor, lambda_l1: float) -> float:
    """The objective on fixed corrupted validation faces, dropout off."""
    model.eval()
    with torch.no_grad():
        loss = float(objective(model(noisy), clean, lambda_l1))
    model.train()
    return loss


def fit_seed(config: TrainConfig, restart: int) -> int:
    return config.seed * 1000 + restart


def fit_region(x_train: torch.Tensor, val_noisy: torch.Tensor, val_clean: torch.Tensor, hidden: Widths,
               config: TrainConfig, restart: int = 0, progress: tqdm | None = None) -> Fit:
    """Fit one autoencoder on balanced training faces (n, d); seeded from ``config.seed`` and ``restart`` alone, so
    each candidate is reproducible whatever was trained before it."""
    seed = fit_seed(config, restart)
    torch.manual_seed(seed)  # initial weights and dropout masks
    gen = torch.Generator().manual_seed(seed)  # epoch order and input corruption
    model = RegionDAE(x_train.shape[1], hidden, config.dropout, config.dropout_at)
    opt = torch.optim.Adam(model.parameters(), lr=config.learning_rate)
    n, bs = len(x_train), config.batch_size
    train_curve, val_curve = [], []
    start = time.perf_counter()
    for epoch in range(config.epochs):
        for group in opt.param_groups:
            group["lr"] = learning_rate(epoch, config)
        order = torch.randperm(n, generator=gen)
        clean = x_train[order]
        noisy = corrupt(clean, config, gen)
        total = torch.zeros(())
        for i in range(0, n, bs):
            loss = objective(model(noisy[i:i + bs]), clean[i:i + bs], config.lambda_l1)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            total += loss.detach() * len(clean[i:i + bs])
        train_curve.append(float(total) / n)
        val_curve.append(estimate_loss(model, val_noisy, val_clean, config.lambda_l1))
        if progress is not None:
            progress.update(1)
            progress.set_postfix(val=f"{val_curve[-1]:.4f}")
    model.eval()
    return Fit(hidden, restart, model, train_curve, val_curve, time.perf_counter() - start)


# --- the whole training ----------------------------------------------------------------------------------------------

@dataclass
class RegionResult:
    name: str
    channels: tuple[str, ...]
    fits: list[Fit]  # one per grid point and restart, in grid order
    best: Fit
    cluster_sizes: list[int]
    balance_seconds: float


@dataclass
class TrainResult:
    config: TrainConfig
    regions: list[RegionResult]
    passthrough: tuple[str, ...]
    holdout: list[Block]
    train_frames: int
    val_frames: int
    extra_frames: int
    corpus: list[dict]
    extra_source: str | None = None  # the bookmark database the extra faces came from, so eval can measure them
    held_out: np.ndarray | None = field(default=None, repr=False)  # the held-out frames (m, 52), for calibration

    @property
    def weights(self) -> dict[str, list[tuple[np.ndarray, np.ndarray]]]:
        return {r.name: r.best.model.export() for r in self.regions}

    def training_section(self) -> dict:
        """The manifest's ``training`` record: settings, the split, the grid with every point's loss, the choice."""
        c = self.config
        return {
            "seed": c.seed, "epochs": c.epochs, "samples": c.samples, "clusters": c.clusters,
            "batch_size": c.batch_size, "learning_rate": c.learning_rate, "optimizer": "adam",
            "corruption": dict(c.corruption), "noise_std": c.noise_std, "dropout": c.dropout,
            "dropout_at": c.dropout_at, "lambda_l1": c.lambda_l1,
            "loss": "mean squared error + lambda_l1 * mean |output|",
            "split": {**asdict(c.split), "train_frames": self.train_frames, "validation_frames": self.val_frames},
            "holdout": [b.to_json() for b in self.holdout],
            "extra_frames": self.extra_frames, "extra_share": c.extra_share if self.extra_frames else 0.0,
            "neutral_share": c.neutral_share,
            **({"bookmarks_db": self.extra_source} if self.extra_source else {}),
            "restarts": c.restarts,
            "width_grid": {r.name: [list(w) for w in c.grid[r.name]] for r in self.regions},
            "validation_loss": {r.name: {width_label(w): round(min(f.val_loss[-1] for f in r.fits if f.hidden == w), 6)
                                         for w in c.grid[r.name]} for r in self.regions},
            "restart_validation_loss": {r.name: {width_label(w): [round(f.val_loss[-1], 6) for f in r.fits
                                                                  if f.hidden == w] for w in c.grid[r.name]}
                                        for r in self.regions},
            "chosen": {r.name: list(r.best.hidden) for r in self.regions},
            "chosen_restart": {r.name: r.best.restart for r in self.regions},
            "cluster_sizes": {r.name: r.cluster_sizes for r in self.regions},
            "seconds": {r.name: {"balance": round(r.balance_seconds, 2),
                                 "fits": round(sum(f.seconds for f in r.fits), 2)} for r in self.regions},
        }


def projected_regions() -> dict[str, tuple[str, ...]]:
    """The default regions that get an autoencoder (gaze passes through)."""
    return {k: v for k, v in DEFAULT_REGIONS.items() if k not in PASSTHROUGH_REGIONS}


def passthrough_channels() -> tuple[str, ...]:
    return tuple(n for k in DEFAULT_REGIONS if k in PASSTHROUGH_REGIONS for n in DEFAULT_REGIONS[k])


def take_name(take: Take, i: int) -> str:
    return take.path.name if take.path is not None else f"take{i}"


def corpus_record(takes: Sequence[Take]) -> list[dict]:
    """The manifest's ``corpus`` list: file name, sha256 of the file (None for in-memory takes), frame count."""
    return [{"file": take_name(t, i), "sha256": file_sha256(t.path) if t.path is not None else None,
             "frames": t.n_frames} for i, t in enumerate(takes)]


def file_sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def train(takes: Sequence[Take], config: TrainConfig = TrainConfig(), extra: np.ndarray | None = None,
          progress: bool = True) -> TrainResult:
    """Train the manifold on ``takes`` (their ``weights`` (n_t, 52) float32).

    ``extra`` (m, 52): hand-picked faces (bookmarks) added to the training set with ``config.extra_share`` of every
    region's balanced samples, however few they are. Deterministic for a given config.
    """
    torch.set_num_threads(config.threads)
    torch.use_deterministic_algorithms(True)
    frames = [np.asarray(t.weights, dtype=np.float32) for t in takes]
    names = [take_name(t, i) for i, t in enumerate(takes)]
    blocks = holdout_blocks([len(x) for x in frames], names, config.split)
    x_train, x_val = split_frames(frames, blocks, config.split.guard_frames)
    log.info("split: %d training frames, %d held out in %d blocks", len(x_train), len(x_val), len(blocks))
    regions = projected_regions()
    for name in regions:
        if name not in config.grid or not config.grid[name]:
            raise ConfigError(f"no hidden-width candidates for region {name!r}")
    if extra is not None and (extra.ndim != 2 or extra.shape[1] != N_CHANNELS):
        raise ValueError(f"extra faces must be (m, {N_CHANNELS}), got {extra.shape}")
    if config.restarts < 1:
        raise ConfigError(f"restarts must be >= 1, got {config.restarts}")
    total = config.epochs * config.restarts * sum(len(config.grid[r]) for r in regions)
    with tqdm(total=total, desc="training", unit="epoch", disable=not progress) as bar:
        results = [train_one_region(name, channels, x_train, x_val, extra, config, bar)
                   for name, channels in regions.items()]
    return TrainResult(config, results, passthrough_channels(), blocks, len(x_train), len(x_val),
                       0 if extra is None else len(extra), corpus_record(takes), held_out=x_val)


def train_one_region(name: str, channels: tuple[str, ...], x_train: np.ndarray, x_val: np.ndarray,
                     extra: np.ndarray | None, config: TrainConfig, bar: tqdm) -> RegionResult:
    """Balance the region's training frames, fit every grid candidate and restart, keep the lowest validation loss."""
    idx = [INDEX[n] for n in channels]
    start = time.perf_counter()
    balanced = balance(x_train[:, idx], config.samples, config.clusters, config.seed,
                       extra=None if extra is None else extra[:, idx], extra_share=config.extra_share)
    balance_seconds = time.perf_counter() - start
    neutral = np.zeros((round(config.neutral_share * config.samples), len(idx)), np.float32)
    xb = torch.from_numpy(np.concatenate([balanced.x, neutral]))
    val_clean = torch.from_numpy(np.ascontiguousarray(x_val[:, idx]))
    val_noisy = corrupt(val_clean, config, torch.Generator().manual_seed(config.seed + 1))
    fits = []
    for hidden in config.grid[name]:
        for restart in range(config.restarts):
            bar.set_description(f"{name} {width_label(hidden)} #{restart}")
            fits.append(fit_region(xb, val_noisy, val_clean, tuple(hidden), config, restart, bar))
    best = min(fits, key=lambda f: f.val_loss[-1])
    log.info("%s: chose %s #%d (validation loss %.5f)", name, best.label, best.restart, best.val_loss[-1])
    return RegionResult(name, channels, fits, best, balanced.cluster_sizes.tolist(), balance_seconds)


# --- saving ----------------------------------------------------------------------------------------------------------

CURVE_FILE = "training_curve.png"


def validation_metrics(result: TrainResult) -> dict:
    """The manifest's ``metrics``: per region, the chosen model's final validation loss (corrupted held-out input)."""
    return {"validation_loss": {r.name: round(r.best.val_loss[-1], 6) for r in result.regions}}


def region_specs(result: TrainResult) -> list[RegionSpec]:
    return [RegionSpec(r.name, r.channels, r.best.hidden, encoder_layers=ENCODER_LAYERS) for r in result.regions]


def projection_section(result: TrainResult) -> dict:
    """The manifest's ``projection`` record: the trust region, calibrated on the held-out natural frames' distances
    to the manifold (``‖x_R − P_R(x)‖`` per region, the autoencoders alone)."""
    from onmodel.projector.bundle import GATES
    from onmodel.projector.manifold import Manifold

    t = result.config.trust
    if t.gate not in GATES:
        raise ConfigError(f"trust region gate must be one of {', '.join(GATES)}, got {t.gate!r}")
    if result.held_out is None or not len(result.held_out):
        raise ConfigError("calibrating the trust region needs held-out frames")
    specs = region_specs(result)
    bare = Manifold({"regions": [s.to_manifest() for s in specs], "weights_sha256": "uncalibrated"}, result.weights)
    d = bare.distance(result.held_out)
    band = {r: float(np.percentile(d[:, j], t.band_percentile)) for j, r in enumerate(bare.regions)}
    return {"operator": "trust_region", "gate": t.gate, "natural_band": band,
            "far": {r: t.far_factor * v for r, v in band.items()}, "far_passes": t.far_passes, "full": t.full,
            "complete_passes": t.complete_passes,
            **({"partial": {"sparse": list(t.sparse), "active": list(t.active)}} if t.sparse is not None else {}),
            "calibration": {"band_percentile": t.band_percentile, "far_factor": t.far_factor,
                            "held_out_frames": len(result.held_out)}}


#: Why the default recipe and operator, recorded in the manifest of a model trained with the defaults (the
#: comparison behind it: `onmodel eval`'s operator rows and docs/manifold.md).
DEFAULT_DECISION = (
    "Autoencoders on mixed corruption (clean, Gaussian sigma 0.3, masking, conflicts; no L1) with wide outer layers "
    "and a clean neutral block (5 %), under a trust region for estimated faces: natural faces (within the band) pass "
    "untouched, the ramp gate corrects fully from twice the band, faces beyond three bands take three passes. "
    "Regions holding set channels (or, when nobody says, a partial face's few active channels) are completed by "
    "three passes of the autoencoder with the set values written back: they hold exactly and the rest of the region "
    "becomes the natural face that agrees (completion ratio 0.23 against PCA 0.75 and kNN 0.67). A latent fit "
    "completed less; without the neutral block the all-zero face read unnatural; a corrupted neutral block weakened "
    "the completion.")


def save_model(result: TrainResult, out_dir: str | Path) -> Path:
    """Write the bundle (manifest.json, weights.npz) and the training-curve PNG into ``out_dir``."""
    projection = projection_section(result)
    if result.config == TrainConfig():
        projection["decision"] = DEFAULT_DECISION
    path = save_bundle(out_dir, region_specs(result), result.weights, result.passthrough, result.corpus,
                       result.training_section(), validation_metrics(result), projection=projection)
    plot_curves(result, path / CURVE_FILE)
    return path


def plot_curves(result: TrainResult, path: Path) -> None:
    """Validation loss per epoch of every candidate and the chosen one's training loss, one panel per region."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    fig, axes = plt.subplots(1, len(result.regions), figsize=(5 * len(result.regions), 3.6), squeeze=False)
    for ax, r in zip(axes[0], result.regions, strict=True):
        for f in r.fits:
            chosen = f is r.best
            line, = ax.plot(f.val_loss, lw=2.0 if chosen else 0.8, label=f"{f.label} #{f.restart} val "
                            f"{f.val_loss[-1]:.4f}" + (" (chosen)" if chosen else ""))
            if chosen:
                ax.plot(f.train_loss, ls="--", lw=1.0, color=line.get_color(), label="its training loss")
        ax.set(title=f"{r.name} ({len(r.channels)} channels)", xlabel="epoch", ylabel="MSE + λ·L1", yscale="log")
        ax.legend(fontsize=7)
    fig.suptitle("denoising autoencoders: held-out validation loss of every candidate (solid), training loss of the "
                 "chosen one (dashed, with dropout on)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
