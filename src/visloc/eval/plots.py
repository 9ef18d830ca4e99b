"""Matplotlib figures written as PNG files (headless)."""

from __future__ import annotations

from pathlib import Path

import matplotlib
import numpy as np

from visloc.geometry.places import top_view_basis

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from matplotlib.figure import Figure


def _save(fig: Figure, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def roc_plot(curves: dict[str, tuple[list[float], list[float], float]], path: Path) -> Path:
    """ROC curves, one per score: {name: (fpr, tpr, auc)}."""
    fig, ax = plt.subplots(figsize=(5.5, 5))
    for name, (fpr, tpr, auc) in curves.items():
        ax.plot(fpr, tpr, label=f"{name} (AUC {auc:.3f})")
    ax.plot([0, 1], [0, 1], color="grey", linestyle=":", linewidth=1)
    ax.set(
        xlabel="false positive rate (other places)",
        ylabel="true positive rate (own place)",
        title="Leave-one-out ROC: true place vs other places",
    )
    ax.legend(loc="lower right")
    return _save(fig, path)


def bar_plot(values: dict[str, float], path: Path, *, ylabel: str, title: str) -> Path:
    """One bar per named value."""
    fig, ax = plt.subplots(figsize=(5.5, 4))
    bars = ax.bar(list(values), list(values.values()), color="#4477aa")
    ax.bar_label(bars, fmt="%.3f")
    ax.set(ylabel=ylabel, title=title, ylim=(0, max(1.0, *values.values()) * 1.1))
    return _save(fig, path)


def pr_plot(
    curves: dict[str, tuple[list[float], list[float]]],
    path: Path,
    *,
    title: str = "Precision / recall as the score threshold moves",
) -> Path:
    """Precision/recall curves over a threshold: {name: (recall, precision)}."""
    fig, ax = plt.subplots(figsize=(5.5, 5))
    for name, (recall, precision) in curves.items():
        ax.plot(recall, precision, label=name)
    ax.set(
        xlabel="recall",
        ylabel="precision",
        xlim=(0, 1),
        ylim=(0, 1.02),
        title=title,
    )
    ax.legend(loc="lower left")
    return _save(fig, path)


def line_plot(
    x: list[float],
    series: dict[str, list[float]],
    path: Path,
    *,
    xlabel: str,
    ylabel: str,
    title: str,
    logx: bool = False,
    ylim: tuple[float, float] | None = None,
) -> Path:
    """Lines of y against a shared x."""
    fig, ax = plt.subplots(figsize=(5.5, 4))
    for name, y in series.items():
        ax.plot(x, y, marker="o", label=name)
    if logx:
        ax.set_xscale("log")
    if ylim is not None:
        ax.set_ylim(*ylim)
    ax.set(xlabel=xlabel, ylabel=ylabel, title=title)
    if len(series) > 1:
        ax.legend()
    ax.grid(alpha=0.3)
    return _save(fig, path)


def top_view(positions: np.ndarray) -> np.ndarray:
    """2-D top view of 3-D positions (see :func:`top_view_basis`)."""
    origin, axes = top_view_basis(positions)
    return (positions - origin) @ axes.T


def feature_map_plot(
    points: np.ndarray,
    colours: np.ndarray,
    scan_positions: np.ndarray,
    scan_directions: np.ndarray,
    path: Path,
    title: str,
) -> Path:
    """Top view of coloured 3-D feature points with each scan's pose as an arrow (its optical
    axis projected into the view)."""
    origin, axes = top_view_basis(scan_positions)
    xy = (points - origin) @ axes.T
    scans = (scan_positions - origin) @ axes.T
    arrows = scan_directions @ axes.T
    fig, ax = plt.subplots(figsize=(7, 6))
    ax.scatter(xy[:, 0], xy[:, 1], c=colours / 255.0, s=0.6, linewidths=0, rasterized=True)
    ax.quiver(
        scans[:, 0],
        scans[:, 1],
        arrows[:, 0],
        arrows[:, 1],
        color="red",
        angles="xy",
        scale_units="xy",
        scale=3.0,
        width=0.004,
    )
    ax.set(xlabel="m (main direction)", ylabel="m (second direction)", title=title)
    ax.set_aspect("equal", adjustable="datalim")
    return _save(fig, path)


def positions_plot(
    map_positions: np.ndarray,
    truth: np.ndarray,
    estimates: dict[str, np.ndarray],
    path: Path,
    title: str,
) -> Path:
    """Top view of the map's scan positions, the queries' true positions and each
    estimate (NaN rows are queries without one), joined to their truth."""
    origin, axes = top_view_basis(map_positions)
    fig, ax = plt.subplots(figsize=(7, 6))
    scans = (map_positions - origin) @ axes.T
    ax.scatter(scans[:, 0], scans[:, 1], marker="^", s=22, color="#bbbbbb", label="map scans")
    true_xy = (truth - origin) @ axes.T
    ax.scatter(true_xy[:, 0], true_xy[:, 1], s=14, color="black", label="true position", zorder=3)
    for (name, estimate), marker in zip(estimates.items(), "x+1234", strict=False):
        xy = (estimate - origin) @ axes.T
        found = np.isfinite(xy).all(axis=1)
        ax.scatter(xy[found, 0], xy[found, 1], marker=marker, s=30, label=name, zorder=4)
        for a, b in zip(true_xy[found], xy[found], strict=True):
            ax.plot([a[0], b[0]], [a[1], b[1]], color="grey", linewidth=0.6, zorder=2)
    ax.set(xlabel="m (main direction)", ylabel="m (second direction)", title=title)
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(fontsize=8)
    return _save(fig, path)


def place_graph_plot(
    positions: np.ndarray,
    place_index: np.ndarray,
    edges: list[tuple[int, int]],
    path: Path,
    title: str,
) -> Path:
    """Map views in top view coloured by Place, the trajectory, and the Place graph's edges."""
    xy = top_view(positions)
    fig, ax = plt.subplots(figsize=(6.5, 5.5))
    ax.plot(xy[:, 0], xy[:, 1], color="#cccccc", linewidth=0.8, zorder=1)
    cmap = plt.get_cmap("tab20")
    n_places = int(place_index.max()) + 1
    centres = np.array([xy[place_index == p].mean(axis=0) for p in range(n_places)])
    for a, b in edges:
        ax.plot(*centres[[a, b]].T, color="black", linewidth=1.0, alpha=0.6, zorder=2)
    ax.scatter(xy[:, 0], xy[:, 1], c=[cmap(p % 20) for p in place_index], s=14, zorder=3)
    ax.scatter(
        centres[:, 0],
        centres[:, 1],
        c=[cmap(p % 20) for p in range(n_places)],
        s=90,
        marker="s",
        edgecolors="black",
        zorder=4,
    )
    for p, (x, y) in enumerate(centres):
        ax.annotate(str(p), (x, y), ha="center", va="center", fontsize=6, zorder=5)
    ax.set(xlabel="m (main direction)", ylabel="m (second direction)", title=title)
    ax.set_aspect("equal", adjustable="datalim")
    return _save(fig, path)


def histogram_plot(
    values: dict[str, list[float]], path: Path, *, xlabel: str, title: str, bins: int = 30
) -> Path:
    """Overlaid histograms, one per named series."""
    fig, ax = plt.subplots(figsize=(5.5, 4))
    finite = [v for series in values.values() for v in series if np.isfinite(v)]
    edges = np.linspace(0, max(finite) if finite else 1.0, bins + 1)
    for name, series in values.items():
        ax.hist(series, bins=edges.tolist(), alpha=0.55, label=name)
    ax.set(xlabel=xlabel, ylabel="queries", title=title)
    ax.legend()
    return _save(fig, path)


def trail_plot(
    truth: np.ndarray | None,
    trails: dict[str, list[tuple[int, np.ndarray | int] | None]],
    path: Path,
    *,
    title: str,
) -> Path:
    """A tracked stream over the map. With 3-D positions (N, 3): the true trajectory (grey)
    and each run's estimated positions, top view. Without: each run's answered map image
    (capture order) against the frame, ``truth`` holding each frame's true image (or NaN)."""
    fig, ax = plt.subplots(figsize=(6.5, 5))
    runs: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    if truth is not None and truth.ndim == 2 and truth.shape[1] == 3:
        origin, axes = top_view_basis(truth)
        flat = (truth - origin) @ axes.T
        ax.plot(flat[:, 0], flat[:, 1], color="#999", linewidth=2, label="recorded")
        for name, points in trails.items():
            kept = np.array([p[1] for p in points if p is not None]).reshape(-1, 3)
            shown = (kept - origin) @ axes.T
            runs[name] = (shown[:, 0], shown[:, 1])
        ax.set(xlabel="m", ylabel="m")
        ax.set_aspect("equal", adjustable="datalim")
    else:
        if truth is not None:
            ax.plot(np.arange(len(truth)), truth, color="#999", linewidth=3, label="true image")
        for name, points in trails.items():
            answered = [p for p in points if p is not None]
            runs[name] = (
                np.array([p[0] for p in answered]),
                np.array([float(p[1]) for p in answered]),
            )
        ax.set(xlabel="frame", ylabel="map image (capture order)")
    # The first run is drawn last, as rings, so that runs which agree all show.
    styles = (("#d62728", "o", "none"), ("#1f77b4", ".", None), ("#2ca02c", ".", None))
    for (colour, marker, face), (name, (xs, ys)) in reversed(
        list(zip(styles, runs.items(), strict=False))
    ):
        ax.plot(xs, ys, marker, color=colour, markersize=5, label=name, markerfacecolor=face)
    ax.set_title(title)
    ax.legend(loc="best")
    return _save(fig, path)
