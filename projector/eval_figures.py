"""The figures of an ``onmodel eval`` report, one function per figure; each writes a PNG and returns its file name.

matplotlib (Agg) is imported when a figure is drawn, not when the evaluation runs.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from onmodel.schema import ARKIT_NAMES

if TYPE_CHECKING:
    from onmodel.projector.evaluate import Report, Samples


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    return plt


def _save(fig: Any, out: Path, name: str) -> str:
    plt = _pyplot()
    fig.tight_layout()
    fig.savefig(out / name, dpi=80)
    plt.close(fig)
    return name


def _samples(report: Report) -> Samples:
    if report.samples is None:
        raise ValueError("the report carries no samples to plot")
    return report.samples


def denoising(report: Report, out: Path) -> str:
    """Bars: mean L2 to the clean frame of natural and corrupted held-out frames, raw / PCA / manifold."""
    fig, ax = _pyplot().subplots(figsize=(6, 3.5))
    cases = {"natural": {"raw": 0.0, "pca": report.natural["pca"], "manifold": report.natural["manifold"]},
             **report.denoising}
    for j, method in enumerate(("raw", "pca", "manifold")):
        ax.bar(np.arange(len(cases)) + 0.27 * (j - 1), [cases[c][method] for c in cases], 0.27, label=method)
    ax.set(xticks=range(len(cases)), xticklabels=list(cases), ylabel="mean L2 to the clean frame",
           title="held-out frames: error after each method")
    ax.legend()
    return _save(fig, out, "denoising.png")


def nearest_neighbour(report: Report, out: Path) -> str:
    """Histograms of the distance to the nearest held-out natural frame: natural, random, projected random."""
    from onmodel.projector.evaluate import nearest_distance, own_nearest_distance

    s = _samples(report)
    proj = s.channels
    refs = s.held_out.frames[:, proj]
    dists = {"natural (own)": own_nearest_distance(s.held_out, proj, report.config.exclude_frames)}
    for label, x in (("random raw", s.faces), ("random, PCA", s.pca.project(s.faces)),
                     ("random, manifold", s.manifold.project(s.faces))):
        dists[label] = nearest_distance(x[:, proj], refs)
    fig, ax = _pyplot().subplots(figsize=(6, 3.5))
    bins = np.linspace(0.0, max(float(d.max()) for d in dists.values()), 80).tolist()
    for label, d in dists.items():
        ax.hist(d, bins, alpha=0.55, density=True, label=label)
    ax.axvline(report.random["nn_threshold"], color="k", ls="--", lw=1, label=f"{report.config.percentile:g}th pct")
    ax.set(xlabel="distance to the nearest held-out natural frame", ylabel="density")
    ax.legend(fontsize=7)
    return _save(fig, out, "nearest_neighbour.png")


def channel_error(report: Report, out: Path) -> str:
    """Bars: mean absolute error per channel after PCA and the manifold on Gaussian-noisy frames."""
    s = _samples(report)
    clean, proj, noisy = s.held_out.frames, s.channels, s.corrupted["gaussian"]
    fig, ax = _pyplot().subplots(figsize=(11, 3.5))
    for j, (label, y) in enumerate((("PCA", s.pca.project(noisy)), ("manifold", s.manifold.project(noisy)))):
        ax.bar(np.arange(len(proj)) + 0.4 * (j - 0.5), np.abs(y - clean)[:, proj].mean(0), 0.4, label=label)
    ax.set(xticks=range(len(proj)), ylabel="mean |error|",
           title=f"Gaussian sigma {report.config.noise_std}: error per channel")
    ax.set_xticklabels([ARKIT_NAMES[i] for i in proj], rotation=90, fontsize=6)
    ax.legend()
    return _save(fig, out, "channel_error.png")


def examples(report: Report, out: Path) -> str:
    """Three held-out frames: clean, noisy, and their PCA and manifold corrections, channel by channel."""
    s = _samples(report)
    clean, proj, noisy = s.held_out.frames, s.channels, s.corrupted["gaussian"]
    picks = np.linspace(0, len(clean) - 1, 3).astype(int)
    fig, axes = _pyplot().subplots(len(picks), 1, figsize=(11, 2.2 * len(picks)), sharex=True)
    for ax, i in zip(axes, picks, strict=True):
        ax.plot(clean[i, proj], "k-", lw=2, label="clean")
        ax.plot(noisy[i, proj], ":", color="grey", label="noisy")
        ax.plot(s.pca.project(noisy[i:i + 1])[0, proj], label="PCA")
        ax.plot(s.manifold.project(noisy[i])[proj], label="manifold")
        ax.set(ylim=(0, 1), ylabel=f"frame {i}")
    axes[0].legend(fontsize=7, ncol=4)
    axes[-1].set_xticks(range(len(proj)))
    axes[-1].set_xticklabels([ARKIT_NAMES[i] for i in proj], rotation=90, fontsize=6)
    return _save(fig, out, "examples.png")


def intent(report: Report, out: Path) -> str:
    """Bars: the share of a lone channel's value each operator keeps, channel by channel."""
    s = _samples(report)
    rows = {"model": report.intent["channels"]}
    from onmodel.projector.intent import intent as lone

    variants = {"autoencoders alone": lambda x, set_channels=None: s.manifold.project_raw(x), "PCA": s.pca.project}
    levels = np.array([c["level"] for c in report.intent["channels"].values()], np.float32)
    for label, project in variants.items():
        rows[label] = lone(project, lambda y: np.ones(len(y), bool), levels, s.channels)["channels"]
    names = list(report.intent["channels"])
    fig, ax = _pyplot().subplots(figsize=(11, 3.5))
    width = 0.8 / len(rows)
    for j, (label, chans) in enumerate(rows.items()):
        ax.bar(np.arange(len(names)) + width * (j - (len(rows) - 1) / 2), [chans[n]["kept"] for n in names], width,
               label=label)
    ax.axhline(0.5, color="k", ls=":", lw=1)
    ax.set(xticks=range(len(names)), ylim=(0, 1.05), ylabel="share kept",
           title=f"each channel alone at its {report.config.intent_percentile:g}th-percentile level")
    ax.set_xticklabels(names, rotation=90, fontsize=6)
    ax.legend(fontsize=7)
    return _save(fig, out, "intent.png")


FIGURES: tuple[Callable[[Report, Path], str], ...] = (denoising, nearest_neighbour, channel_error, examples, intent)


def plot_figures(report: Report, out: Path) -> list[str]:
    """Every figure of :data:`FIGURES` into ``out``; returns the file names."""
    return [figure(report, out) for figure in FIGURES]
