"""The 3D-feature-map study (Hsiang et al.) on 7-Scenes: hit rate by overlap for ASIFT, SIFT
and a visual vocabulary on the same queries, metric errors of PnP and triangulation side by
side, per-stage times, map size, and the pictures (feature map, true vs estimated positions).

**Hit** (the paper: the returned scan and the query see an overlapping scene), measured with
the ground truth: the query's depth pixels (every 8th) are placed in the world with its true
pose and projected into the returned scan; a point counts when it lands inside the scan's
image, in front of it, within 0.1 m of the depth the scan measured there. The answer is a hit
when at least a quarter of the query's points count (:data:`HIT_OVERLAP`; the table also gives
0.1 and 0.5).

**Angle to the nearest map scan**: the smallest angle between the query's optical axis and
that of any map scan it overlaps by the same rule — how far the query's view is from every
view the map holds of its scene.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from contextlib import AbstractContextManager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from visloc.errors import DatasetError, IncompatibleMapError
from visloc.eval import plots
from visloc.eval.queries import QueryOutcome, QueryReport, pose_error, pose_error_summary
from visloc.eval.report import Section
from visloc.eval.scene_depth import (
    ANGLE_BINS,
    DEPTH_TOLERANCE_M,
    HIT_OVERLAP,
    SceneDepth,
    map_size,
    nearest_scan_angle,
    stratified_by_angle,
)
from visloc.eval.studies import Progress, run_methods
from visloc.io.layouts import Query
from visloc.mapping.build import IndexRequest
from visloc.mapping.index import compute_artefact
from visloc.methods import ConfiguredMethod, configure, get_method
from visloc.methods.hierarchical.index import KEY as HIERARCHICAL
from visloc.methods.hierarchical.index import HierarchicalIndexOptions
from visloc.methods.indexing import ARTEFACT_NAME
from visloc.session import MapSession
from visloc.store import MapData

HIT_OVERLAPS_REPORTED = (0.1, 0.25, 0.5)


def comparison_methods(overrides: list[str] | None = None) -> list[ConfiguredMethod[Any]]:
    """The paper's comparison on one map: ASIFT queries, SIFT queries (``sift-3d``: one view,
    the same matching, RANSAC and winner-take-all), and visual-vocabulary retrieval (the
    hierarchical method's tf-idf machinery on one global vocabulary). ``overrides`` apply to
    the two 3D methods."""
    return [
        configure("asift-3d", overrides),
        configure("sift-3d", overrides),
        configure("hierarchical-global"),
    ]


def with_global_vocabulary(map_data: MapData, progress: Progress | None = None) -> MapData:
    """The map with the hierarchical index (computed here, with the map's own places, when it
    was not built with ``--method hierarchical``)."""
    if (HIERARCHICAL, ARTEFACT_NAME) in map_data.artefacts:
        return map_data
    indexer = get_method("hierarchical-global").indexer
    assert indexer is not None
    artefact = compute_artefact(
        map_data,
        IndexRequest(indexer, HierarchicalIndexOptions(cluster_places=False)),
        progress,
    )
    found = dict(map_data.artefacts)
    found[(HIERARCHICAL, ARTEFACT_NAME)] = (artefact.options, artefact.to_arrays())
    return dataclasses.replace(map_data, artefacts=found)


def _bin_labels() -> list[str]:
    edges = ANGLE_BINS
    return [f"{edges[k]:g}-{edges[k + 1]:g}" for k in range(len(edges) - 1)]


#: The metric pose estimates reported side by side.
ESTIMATORS = ("PnP", "triangulation")


def _estimate(outcome: QueryOutcome, estimator: str) -> np.ndarray | None:
    """A query's pose by PnP (the answer's pose) or by the paper's triangulation."""
    return outcome.pose if estimator == "PnP" else outcome.other_poses.get("triangulated")


@dataclass(frozen=True)
class _Picked:
    """The queries chosen by angle: each with its overlap with every scan and its angle to
    the nearest overlapping scan; ``angles`` of every candidate."""

    queries: list[Query]
    overlaps: list[np.ndarray]
    picked_angles: np.ndarray
    angles: np.ndarray


def map3d_study(
    map_data: MapData,
    root: Path,
    queries: list[Query],
    out_dir: Path,
    *,
    max_queries: int = 40,
    methods: list[ConfiguredMethod[Any]] | None = None,
    progress: Callable[[str], AbstractContextManager[Progress]],
) -> tuple[dict[str, Any], Section]:
    """Select queries by angle, run every method on them, and score hits, poses and time."""
    if not any(f.points3d is not None for f in map_data.features.values()):
        raise IncompatibleMapError(
            f"map {map_data.info.name!r} has no 3-D points: build it from RGB-D frames "
            "(--layout 7scenes)"
        )
    scene = SceneDepth.of_map(map_data, root)
    picked = _pick_queries(scene, queries, max_queries, progress)
    configs = methods or comparison_methods()
    if any(c.spec.indexer is not None and c.spec.indexer.key == HIERARCHICAL for c in configs):
        with progress("colour signatures for the vocabulary") as bar:
            map_data = with_global_vocabulary(map_data, bar)
    with MapSession.over(map_data) as session:
        reports = run_methods(session, picked.queries, configs, progress)
    scan_index = {name: k for k, name in enumerate(scene.names)}

    def overlap_of(k: int, image: str | None) -> float:
        return float(picked.overlaps[k][scan_index[image]]) if image in scan_index else 0.0

    hit_rows, time_rows, pose_rows = [], [], []
    hits_by_method: dict[str, np.ndarray] = {}
    for report in reports:
        shares = np.array([overlap_of(k, o.image) for k, o in enumerate(report.outcomes)])
        hits_by_method[report.method] = shares >= HIT_OVERLAP
        hit_rows.append(_hit_row(report, shares))
        time_rows.append(_stage_row(report))
        pose_rows += _pose_rows(report, picked.queries)
    angle_rows = _angle_rows(picked.picked_angles, hits_by_method)
    size = map_size(map_data, scene)
    tables = {
        "hit_rate": hit_rows,
        "hit_rate_by_angle": angle_rows,
        "pose_errors": pose_rows,
        "stage_ms": time_rows,
    }
    metrics = {
        "map": map_data.info.name,
        "candidates": len(queries),
        "queries": len(picked.queries),
        "hit_overlap": HIT_OVERLAP,
        "depth_tolerance_m": DEPTH_TOLERANCE_M,
        "angle_to_nearest_scan_deg": {
            "median": float(np.median(picked.picked_angles)),
            "max": float(picked.picked_angles.max()),
            "candidates_max": float(np.nanmax(picked.angles)),
        },
        **tables,
        "map_size": size,
        "methods": {r.method: r.metrics for r in reports},
    }
    figures = _figures(map_data, scene, picked.queries, reports, angle_rows, out_dir)
    return metrics, _section(map_data, picked, len(queries), size, tables, figures)


def _pick_queries(
    scene: SceneDepth,
    queries: list[Query],
    max_queries: int,
    progress: Callable[[str], AbstractContextManager[Progress]],
) -> _Picked:
    """At most ``max_queries`` of the candidates, spread over the angle to the nearest
    overlapping map scan."""
    overlaps: list[np.ndarray] = []
    with progress(f"overlap of {len(queries)} candidate queries") as bar:
        for done, query in enumerate(queries, start=1):
            overlaps.append(scene.overlaps(query))
            bar(done, len(queries))
    angles = np.array(
        [
            nearest_scan_angle(np.asarray(q.pose), scene, o)
            for q, o in zip(queries, overlaps, strict=True)
        ]
    )
    chosen = stratified_by_angle(angles, max_queries)
    if len(chosen) == 0:
        raise DatasetError("no candidate query overlaps a map scan")
    return _Picked(
        [queries[k] for k in chosen], [overlaps[k] for k in chosen], angles[chosen], angles
    )


def _hit_row(report: QueryReport, shares: np.ndarray) -> dict[str, Any]:
    """A method's hit rates at each reported overlap, its view recall and latency."""
    row: dict[str, Any] = {"method": report.method, "queries": len(shares)}
    row.update(
        {f"hit_rate_overlap_{t:g}": float((shares >= t).mean()) for t in HIT_OVERLAPS_REPORTED}
    )
    row["view_recall_at_1"] = report.metrics["recall_at_1"]
    row["median_latency_ms"] = report.metrics["median_latency_ms"]
    return row


def _stage_row(report: QueryReport) -> dict[str, Any]:
    """A method's median time per stage."""
    stages = sorted({key for o in report.outcomes for key in o.timings})
    return {"method": report.method} | {
        stage: float(np.median([o.timings[stage] for o in report.outcomes if stage in o.timings]))
        for stage in stages
    }


def _pose_rows(report: QueryReport, picked: list[Query]) -> list[dict[str, Any]]:
    """A method's pose errors per estimator (PnP, triangulation) that gave any pose."""
    rows = []
    for estimator in ESTIMATORS:
        estimates = [_estimate(o, estimator) for o in report.outcomes]
        errors = [
            pose_error(pose, np.asarray(q.pose))
            for pose, q in zip(estimates, picked, strict=True)
            if pose is not None
        ]
        if errors:
            rows.append(
                {"method": report.method, "estimator": estimator}
                | pose_error_summary(errors, len(picked))
            )
    return rows


def _angle_rows(angles: np.ndarray, hits_by_method: dict[str, np.ndarray]) -> list[dict[str, Any]]:
    """Each method's hit rate in each band of the angle to the nearest map scan."""
    bins = np.digitize(angles, ANGLE_BINS[1:-1])
    rows = []
    for b, label in enumerate(_bin_labels()):
        inside = bins == b
        if inside.any():
            rows.append(
                {"angle_deg": label, "queries": int(inside.sum())}
                | {m: float(h[inside].mean()) for m, h in hits_by_method.items()}
            )
    return rows


def _section(
    map_data: MapData,
    picked: _Picked,
    candidates: int,
    size: dict[str, Any],
    tables: dict[str, list[dict[str, Any]]],
    figures: list[Path],
) -> Section:
    """The study's part of the report."""
    angles = picked.picked_angles
    return Section(
        title=f"3D feature map '{map_data.info.name}': ASIFT vs SIFT vs visual vocabulary",
        text=(
            f"{len(picked.queries)} queries chosen from {candidates} candidates, spread over "
            f"the angle to the nearest overlapping map scan (median {np.median(angles):.1f}°, "
            f"max {angles.max():.1f}°). A hit: the returned scan sees at least "
            f"{HIT_OVERLAP:.0%} of the query's depth points (true poses, depth within "
            f"{DEPTH_TOLERANCE_M} m). Pose errors: PnP and the paper's triangulation on the "
            "winning scan; a query without a pose counts outside every band. Map: "
            f"{size['dense_points']:,} dense depth points against {size['feature_points']:,} "
            "feature points."
        ),
        tables=[
            ("hit rate (Table 4)", tables["hit_rate"]),
            ("hit rate by angle to the nearest map scan", tables["hit_rate_by_angle"]),
            ("position and rotation error (Table 2)", tables["pose_errors"]),
            ("median time per stage, ms (Table 3)", tables["stage_ms"]),
            ("map size", [size]),
        ],
        figures=figures,
    )


def _figures(
    map_data: MapData,
    scene: SceneDepth,
    queries: list[Query],
    reports: list[QueryReport],
    angle_rows: list[dict[str, Any]],
    out_dir: Path,
) -> list[Path]:
    methods = [r.method for r in reports]
    figures = [
        plots.line_plot(
            [float(row["angle_deg"].split("-")[0]) for row in angle_rows],
            {m: [row[m] for row in angle_rows] for m in methods},
            out_dir / "map3d_hit_rate_by_angle.png",
            xlabel="angle to the nearest map scan (degrees, start of bin)",
            ylabel=f"hit rate (overlap ≥ {HIT_OVERLAP:g})",
            title="Hit rate against the query's angle to the map",
            ylim=(0.0, 1.05),
        )
    ]
    truth = np.stack([np.asarray(q.pose)[:3, 3] for q in queries])
    metric = [r for r in reports if any(o.pose is not None for o in r.outcomes)]
    if metric:
        first = metric[0]
        estimates = {
            f"{first.method} {name}": np.stack(
                [
                    np.full(3, np.nan) if pose is None else pose[:3, 3]
                    for pose in (_estimate(o, name) for o in first.outcomes)
                ]
            )
            for name in ESTIMATORS
        }
        figures.append(
            plots.positions_plot(
                scene.poses[:, :3, 3],
                truth,
                estimates,
                out_dir / "map3d_positions.png",
                title="True and estimated query positions (top view)",
            )
        )
        figures.append(
            plots.histogram_plot(
                {
                    name: np.linalg.norm(values - truth, axis=1)[
                        np.isfinite(values).all(axis=1)
                    ].tolist()
                    for name, values in estimates.items()
                },
                out_dir / "map3d_position_error.png",
                xlabel="position error (m)",
                title="Position error of the estimated pose",
            )
        )
    points, colours = [], []
    for image in map_data.images:
        features = map_data.features[image.id]
        if features.points3d is None or features.colours is None:
            continue
        valid = np.isfinite(features.points3d).all(axis=1)
        points.append(features.points3d[valid])
        colours.append(features.colours[valid])
    if points:
        figures.append(
            plots.feature_map_plot(
                np.concatenate(points).astype(np.float64),
                np.concatenate(colours).astype(np.float64),
                scene.poses[:, :3, 3],
                scene.poses[:, :3, 2],
                out_dir / "map3d_feature_points.png",
                title=f"{map_data.info.name}: feature points and scan poses (top view)",
            )
        )
    return figures
