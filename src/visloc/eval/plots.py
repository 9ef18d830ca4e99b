"""Matplotlib figures written as PNG files (headless)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt


def _save(fig: plt.Figure, path: Path) -> Path:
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


def pr_plot(curves: dict[str, tuple[list[float], list[float]]], path: Path) -> Path:
    """Precision/recall curves over the score threshold: {name: (recall, precision)}."""
    fig, ax = plt.subplots(figsize=(5.5, 5))
    for name, (recall, precision) in curves.items():
        ax.plot(recall, precision, label=name)
    ax.set(
        xlabel="recall",
        ylabel="precision",
        xlim=(0, 1),
        ylim=(0, 1.02),
        title="Precision / recall as the score threshold moves",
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
) -> Path:
    """Lines of y against a shared x."""
    fig, ax = plt.subplots(figsize=(5.5, 4))
    for name, y in series.items():
        ax.plot(x, y, marker="o", label=name)
    if logx:
        ax.set_xscale("log")
    ax.set(xlabel=xlabel, ylabel=ylabel, title=title)
    if len(series) > 1:
        ax.legend()
    ax.grid(alpha=0.3)
    return _save(fig, path)
