"""Whole studies as the CLI and the demo run them: numbers, figures and report sections."""

from __future__ import annotations

from collections.abc import Callable
from contextlib import AbstractContextManager
from pathlib import Path
from typing import Any

import numpy as np

from visloc.engine import Executor
from visloc.errors import Interrupted, OptionError
from visloc.eval import plots
from visloc.eval.loo import LOO_SCORES, evaluate_loo, pairwise_counts, per_place_table
from visloc.eval.queries import QueryReport, run_queries
from visloc.eval.report import Section
from visloc.features.sift import descriptors_for_matching
from visloc.io.layouts import Query
from visloc.methods import ConfiguredMethod
from visloc.methods.node_matching import NodeMatchingOptions
from visloc.session import MapSession
from visloc.store import MapData

Progress = Callable[[int, int], None]


def _sample(map_data: MapData, max_images: int | None) -> list[int]:
    """Evenly spaced image positions (all of them when max_images is None or large enough)."""
    n = len(map_data.images)
    if max_images is None or max_images >= n:
        return list(range(n))
    return sorted({round(v) for v in np.linspace(0, n - 1, max_images)})


def node_matching_method(method: ConfiguredMethod[Any], study: str) -> NodeMatchingOptions:
    """The options of a node-matching method; other methods are refused by name."""
    if not isinstance(method.options, NodeMatchingOptions):
        raise OptionError(
            f"{study} compares node-matching scores (every map image against every other): "
            f"method {method.name!r} is not a node-matching method; use thesis-sift or "
            "visloc-exhaustive"
        )
    return method.options


def _loo_inputs(
    map_data: MapData, options: NodeMatchingOptions, chosen: list[int], budget: int | None
) -> tuple[list[str], list[np.ndarray], np.ndarray]:
    names = [p.name for p in map_data.places]
    index_of = {p.id: k for k, p in enumerate(map_data.places)}
    images = [map_data.images[k] for k in chosen]
    descriptors = [
        descriptors_for_matching(
            map_data.features[i.id].subset(budget).descriptors, options.matching.rootsift
        )
        for i in images
    ]
    place_index = np.array([index_of[i.place_id] for i in images])
    return names, descriptors, place_index


def loo_study(
    map_data: MapData,
    method: ConfiguredMethod[Any],
    executor: Executor,
    out_dir: Path,
    *,
    max_images: int | None = None,
    progress: Progress | None = None,
) -> tuple[dict[str, Any], Section]:
    """Leave-one-out with the sum, max and 2·min scores: per-place tables, ROC, accuracy."""
    options = node_matching_method(method, "eval loo")
    chosen = _sample(map_data, max_images)
    names, descriptors, place_index = _loo_inputs(map_data, options, chosen, None)
    counts = pairwise_counts(descriptors, options.matching, executor, progress)
    results = {s: evaluate_loo(counts, place_index, len(names), s) for s in LOO_SCORES}
    tables = {s: per_place_table(r, names) for s, r in results.items()}
    roc = plots.roc_plot(
        {s: (r.fpr.tolist(), r.tpr.tolist(), r.auc) for s, r in results.items()},
        out_dir / "loo_roc.png",
    )
    accuracy = plots.bar_plot(
        {s: r.accuracy for s, r in results.items()},
        out_dir / "loo_accuracy.png",
        ylabel="accuracy",
        title=f"Leave-one-out accuracy ({len(chosen)} images)",
    )
    metrics = {
        "map": map_data.info.name,
        "method": method.name,
        "images": len(chosen),
        "places": len(set(place_index.tolist())),
        "pairs_seconds": round(counts.seconds, 3),
        "scores": {
            s: {
                "accuracy": r.accuracy,
                "error_pct": 100.0 * (1 - r.accuracy),
                "auc": r.auc,
                "per_place": tables[s],
            }
            for s, r in results.items()
        },
    }
    section = Section(
        title=f"Leave-one-out on map '{map_data.info.name}' ({method.name})",
        text=(
            f"{len(chosen)} images in {metrics['places']} places: each held out in turn and "
            "classified by the place with the highest score."
        ),
        tables=[(f"score {s}: per-place errors", tables[s]) for s in LOO_SCORES],
        figures=[roc, accuracy],
    )
    return metrics, section


def mapsize_study(
    map_data: MapData,
    method: ConfiguredMethod[Any],
    executor: Executor,
    out_dir: Path,
    *,
    budgets: list[int],
    max_images: int | None = None,
    progress: Progress | None = None,
) -> tuple[dict[str, Any], Section]:
    """Error rate and matching time per query as the features kept per image grow, scored
    with the method's own image score."""
    options = node_matching_method(method, "eval mapsize")
    score = options.decision.score
    chosen = _sample(map_data, max_images)
    rows = []
    for step, budget in enumerate(sorted(budgets), start=1):
        names, descriptors, place_index = _loo_inputs(map_data, options, chosen, budget)
        counts = pairwise_counts(descriptors, options.matching, executor)
        result = evaluate_loo(counts, place_index, len(names), score)
        per_place = np.bincount(place_index, weights=[len(d) for d in descriptors])
        rows.append(
            {
                "features_per_image": budget,
                "mean_features_per_place": float(per_place[per_place > 0].mean()),
                "error_pct": 100.0 * (1.0 - result.accuracy),
                "ms_per_query": 1000.0 * 2.0 * counts.seconds / len(chosen),
            }
        )
        if progress is not None:
            progress(step, len(budgets))
    x = [r["mean_features_per_place"] for r in rows]
    error_png = plots.line_plot(
        x,
        {score: [r["error_pct"] for r in rows]},
        out_dir / "mapsize_error.png",
        xlabel="average features per place",
        ylabel="leave-one-out error (%)",
        title="Error rate against map size",
        logx=True,
    )
    time_png = plots.line_plot(
        x,
        {"matching": [r["ms_per_query"] for r in rows]},
        out_dir / "mapsize_time.png",
        xlabel="average features per place",
        ylabel="matching time per query (ms)",
        title="Localization time against map size",
        logx=True,
    )
    metrics = {
        "map": map_data.info.name,
        "method": method.name,
        "score": score,
        "images": len(chosen),
        "rows": rows,
    }
    section = Section(
        title=f"Accuracy and time against map size ('{map_data.info.name}', {method.name})",
        text=(
            "Each image keeps only its k strongest features; leave-one-out error with the "
            f"{score} score and the matching time one query would take."
        ),
        tables=[("per feature budget", rows)],
        figures=[error_png, time_png],
    )
    return metrics, section


def run_methods(
    session: MapSession,
    queries: list[Query],
    configs: list[ConfiguredMethod[Any]],
    progress: Callable[[str], AbstractContextManager[Progress]],
    focal: float | None = None,
) -> list[QueryReport]:
    """Each method prepared on the session's map and run on every query, then released;
    ``progress(label)`` gives a (done, total) callback for each run; ``focal``: the queries'
    camera (pixels)."""
    reports = []
    for config in configs:
        localizer = session.prepare(config)
        try:
            with progress(f"{config.name}: {len(queries)} queries") as bar:
                reports.append(run_queries(localizer, session.data, queries, bar, focal))
        except Interrupted as stop:  # the runs done, and the one stopped, for the caller
            done = [*reports, *([stop.partial] if stop.partial is not None else [])]
            raise Interrupted.of(stop, partial=done) from None
        finally:
            session.release(localizer)
    return reports


def queries_section(
    reports: list[QueryReport], out_dir: Path, label: str, map_data: MapData | None = None
) -> Section:
    """The report section of one or more query-set runs (one per method).

    Where the map has poses it adds the Place graph over the trajectory (top view) and a
    histogram of the distance from each query's true position to its returned view.
    """
    slug = "".join(c if c.isalnum() else "-" for c in label)
    figures = [
        plots.pr_plot(
            {r.method: (r.pr_curve["recall"], r.pr_curve["precision"]) for r in reports},
            out_dir / f"pr_{slug}.png",
        )
    ]
    errors = {
        r.method: [o.position_error_m for o in r.outcomes if o.position_error_m is not None]
        for r in reports
    }
    if any(errors.values()):
        figures.append(
            plots.histogram_plot(
                errors,
                out_dir / f"position_error_{slug}.png",
                xlabel="distance from the true position to the returned view (m)",
                title="Position error of the returned view",
            )
        )
    if map_data is not None and all(i.pose is not None for i in map_data.images):
        figures.append(place_graph_figure(map_data, out_dir / f"places_{slug}.png"))
    rows = [{"method": r.method, **dict(r.metrics)} for r in reports]
    return Section(
        title=f"Query set: {label}",
        text=(
            "recall@k counts a query when a correct map image is among the top k answers; "
            "right_or_adjacent_at_1 also when the first answer's place is one edge of the "
            "map's place graph from a true place. A confident wrong answer "
            "(false_positive_rate) is split into one naming a place next to a true one "
            "(false_positive_adjacent_rate) and one elsewhere (false_positive_elsewhere_rate)."
        ),
        tables=[("metrics", rows)],
        figures=figures,
    )


def place_graph_figure(map_data: MapData, path: Path) -> Path:
    """The map's Places and edges drawn over its camera trajectory, top view."""
    index_of = {p.id: k for k, p in enumerate(map_data.places)}
    positions = np.stack([i.pose[:3, 3] for i in map_data.images if i.pose is not None])
    place_index = np.array([index_of[i.place_id] for i in map_data.images])
    edges = [(index_of[a], index_of[b]) for a, b, _ in map_data.edges]
    return plots.place_graph_plot(
        positions,
        place_index,
        edges,
        path,
        title=f"{map_data.info.name}: {len(map_data.places)} Places over the trajectory",
    )
