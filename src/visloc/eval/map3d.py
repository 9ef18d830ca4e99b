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
from visloc.eval.studies import Progress, run_methods
from visloc.geometry.rgbd import depth_points, to_world, viewing_angle_deg, visible_shares
from visloc.io.images import load_depth
from visloc.io.layouts import Query, read_matrix
from visloc.io.layouts.sevenscenes import depth_path as seven_scenes_depth_path
from visloc.mapping.build import IndexRequest
from visloc.mapping.index import compute_artefact
from visloc.methods import ConfiguredMethod, configure, get_method
from visloc.methods.base import ARTEFACT_NAME
from visloc.methods.hierarchical.index import KEY as HIERARCHICAL
from visloc.methods.hierarchical.index import HierarchicalIndexOptions
from visloc.session import MapSession
from visloc.store import MapData

#: Share of the query's depth points the returned scan must see for a hit.
HIT_OVERLAP = 0.25
HIT_OVERLAPS_REPORTED = (0.1, 0.25, 0.5)
DEPTH_TOLERANCE_M = 0.1
DEPTH_STEP = 8
#: Bins of the angle to the nearest map scan (degrees) for the hit-rate curve.
ANGLE_BINS = (0.0, 5.0, 10.0, 15.0, 20.0, 30.0, 180.0)


@dataclass(frozen=True)
class SceneDepth:
    """The map scans' depth images and poses, and the depth camera's K."""

    names: list[str]
    poses: np.ndarray  # (S, 4, 4)
    depths: np.ndarray  # (S, H, W) raw Kinect depth
    K: np.ndarray

    @classmethod
    def of_map(cls, map_data: MapData, root: Path) -> SceneDepth:
        """Depth of every map scan, read beside its colour frame; K from the dataset."""
        scans = [i for i in map_data.images if i.pose is not None]
        if not scans:
            raise DatasetError(f"map {map_data.info.name!r} has no poses to measure overlap")
        missing = [i.name for i in scans if not seven_scenes_depth_path(Path(i.path)).is_file()]
        if missing:
            raise DatasetError(f"no depth image beside {missing[0]} (and {len(missing) - 1} more)")
        return cls(
            [i.name for i in scans],
            np.stack([i.pose for i in scans]),
            np.stack([load_depth(seven_scenes_depth_path(Path(i.path))) for i in scans]),
            read_matrix(root / "camera-intrinsics.txt", (3, 3)),
        )

    def overlaps(self, query: Query) -> np.ndarray:
        """Share of the query's depth points each scan sees (S,), from its true pose."""
        if query.pose is None:
            raise DatasetError(f"query {query.name} has no true pose")
        depth = load_depth(seven_scenes_depth_path(query.path))
        points = to_world(depth_points(depth, self.K, step=DEPTH_STEP), query.pose)
        return visible_shares(
            points, self.poses, self.depths, self.K, tolerance_m=DEPTH_TOLERANCE_M
        )


def nearest_scan_angle(query_pose: np.ndarray, scene: SceneDepth, overlaps: np.ndarray) -> float:
    """The smallest optical-axis angle to a scan that overlaps the query (NaN: none does)."""
    seen = overlaps >= HIT_OVERLAP
    if not seen.any():
        return float("nan")
    return float(viewing_angle_deg(query_pose, scene.poses[seen]).min())


def stratified_by_angle(angles: np.ndarray, count: int) -> np.ndarray:
    """Up to ``count`` query positions spread over the angle bins (equal shares, the rest to
    fuller bins), evenly spaced in sequence order within each bin: the rare far queries are
    all kept instead of being drowned by the many near ones."""
    finite = np.flatnonzero(np.isfinite(angles))
    if count >= len(finite):
        return finite
    bins = np.digitize(angles[finite], ANGLE_BINS[1:-1])
    members = [finite[bins == b] for b in range(len(ANGLE_BINS) - 1)]
    quota = np.zeros(len(members), dtype=int)
    left = count
    while left > 0:
        open_bins = [b for b, m in enumerate(members) if quota[b] < len(m)]
        share = max(1, left // len(open_bins))
        for b in open_bins:
            take = min(share, len(members[b]) - quota[b], left)
            quota[b] += take
            left -= take
            if left == 0:
                break
    chosen = [
        m[np.unique(np.linspace(0, len(m) - 1, q).round().astype(int))]
        for m, q in zip(members, quota, strict=True)
        if q > 0
    ]
    return np.sort(np.concatenate(chosen))


def comparison_methods(overrides: list[str] | None = None) -> list[ConfiguredMethod]:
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


def map_size(map_data: MapData, scene: SceneDepth) -> dict[str, Any]:
    """Dense points (every valid depth pixel of every scan) against the stored feature points."""
    dense = int((scene.depths > 0).sum())
    features = [map_data.features[i.id] for i in map_data.images]
    with_points = sum(
        int(np.isfinite(f.points3d).all(axis=1).sum()) for f in features if f.points3d is not None
    )
    return {
        "scans": len(features),
        "dense_points": dense,
        "feature_points": with_points,
        "keypoints": sum(len(f) for f in features),
        "reduction": dense / max(with_points, 1),
    }


def _bin_labels() -> list[str]:
    edges = ANGLE_BINS
    return [f"{edges[k]:g}-{edges[k + 1]:g}" for k in range(len(edges) - 1)]


#: The metric pose estimates reported side by side.
ESTIMATORS = ("PnP", "triangulation")


def _estimate(outcome: QueryOutcome, estimator: str) -> np.ndarray | None:
    """A query's pose by PnP (the answer's pose) or by the paper's triangulation."""
    return outcome.pose if estimator == "PnP" else outcome.other_poses.get("triangulated")


def map3d_study(
    map_data: MapData,
    root: Path,
    queries: list[Query],
    out_dir: Path,
    *,
    max_queries: int = 40,
    methods: list[ConfiguredMethod] | None = None,
    progress: Callable[[str], AbstractContextManager[Progress]],
) -> tuple[dict[str, Any], Section]:
    """Select queries by angle, run every method on them, and score hits, poses and time."""
    if not any(f.points3d is not None for f in map_data.features.values()):
        raise IncompatibleMapError(
            f"map {map_data.info.name!r} has no 3-D points: build it from RGB-D frames "
            "(--layout 7scenes)"
        )
    scene = SceneDepth.of_map(map_data, root)
    scan_index = {name: k for k, name in enumerate(scene.names)}
    overlaps: list[np.ndarray] = []
    with progress(f"overlap of {len(queries)} candidate queries") as bar:
        for done, query in enumerate(queries, start=1):
            overlaps.append(scene.overlaps(query))
            bar(done, len(queries))
    angles = np.array(
        [nearest_scan_angle(q.pose, scene, o) for q, o in zip(queries, overlaps, strict=True)]
    )
    chosen = stratified_by_angle(angles, max_queries)
    if len(chosen) == 0:
        raise DatasetError("no candidate query overlaps a map scan")
    picked = [queries[k] for k in chosen]
    picked_overlaps = [overlaps[k] for k in chosen]
    picked_angles = angles[chosen]
    configs = methods or comparison_methods()
    if any(c.spec.indexer is not None and c.spec.indexer.key == HIERARCHICAL for c in configs):
        with progress("colour signatures for the vocabulary") as bar:
            map_data = with_global_vocabulary(map_data, bar)
    with MapSession.over(map_data) as session:
        reports = run_methods(session, picked, configs, progress)

    def overlap_of(k: int, image: str | None) -> float:
        return float(picked_overlaps[k][scan_index[image]]) if image in scan_index else 0.0

    bins = np.digitize(picked_angles, ANGLE_BINS[1:-1])
    hit_rows, angle_rows, time_rows, pose_rows = [], [], [], []
    hits_by_method: dict[str, np.ndarray] = {}
    for report in reports:
        shares = np.array([overlap_of(k, o.image) for k, o in enumerate(report.outcomes)])
        hits = shares >= HIT_OVERLAP
        hits_by_method[report.method] = hits
        row: dict[str, Any] = {"method": report.method, "queries": len(hits)}
        row.update(
            {f"hit_rate_overlap_{t:g}": float((shares >= t).mean()) for t in HIT_OVERLAPS_REPORTED}
        )
        row["view_recall_at_1"] = report.metrics["recall_at_1"]
        row["median_latency_ms"] = report.metrics["median_latency_ms"]
        hit_rows.append(row)
        stages = sorted({key for o in report.outcomes for key in o.timings})
        time_rows.append(
            {"method": report.method}
            | {
                stage: float(
                    np.median([o.timings[stage] for o in report.outcomes if stage in o.timings])
                )
                for stage in stages
            }
        )
        for estimator in ESTIMATORS:
            estimates = [_estimate(o, estimator) for o in report.outcomes]
            errors = [
                pose_error(pose, q.pose)
                for pose, q in zip(estimates, picked, strict=True)
                if pose is not None
            ]
            if errors:
                pose_rows.append(
                    {"method": report.method, "estimator": estimator}
                    | pose_error_summary(errors, len(picked))
                )
    for b, label in enumerate(_bin_labels()):
        inside = bins == b
        if inside.any():
            angle_rows.append(
                {"angle_deg": label, "queries": int(inside.sum())}
                | {m: float(h[inside].mean()) for m, h in hits_by_method.items()}
            )
    size = map_size(map_data, scene)
    figures = _figures(map_data, scene, picked, reports, angle_rows, out_dir)
    metrics = {
        "map": map_data.info.name,
        "candidates": len(queries),
        "queries": len(picked),
        "hit_overlap": HIT_OVERLAP,
        "depth_tolerance_m": DEPTH_TOLERANCE_M,
        "angle_to_nearest_scan_deg": {
            "median": float(np.median(picked_angles)),
            "max": float(picked_angles.max()),
            "candidates_max": float(np.nanmax(angles)),
        },
        "hit_rate": hit_rows,
        "hit_rate_by_angle": angle_rows,
        "pose_errors": pose_rows,
        "stage_ms": time_rows,
        "map_size": size,
        "methods": {r.method: r.metrics for r in reports},
    }
    section = Section(
        title=f"3D feature map '{map_data.info.name}': ASIFT vs SIFT vs visual vocabulary",
        text=(
            f"{len(picked)} queries chosen from {len(queries)} candidates, spread over the angle "
            f"to the nearest overlapping map scan (median {np.median(picked_angles):.1f}°, max "
            f"{picked_angles.max():.1f}°). A hit: the returned scan sees at least "
            f"{HIT_OVERLAP:.0%} of the query's depth points (true poses, depth within "
            f"{DEPTH_TOLERANCE_M} m). Pose errors: PnP and the paper's triangulation on the "
            "winning scan; a query without a pose counts outside every band. Map: "
            f"{size['dense_points']:,} dense depth points against {size['feature_points']:,} "
            "feature points."
        ),
        tables=[
            ("hit rate (Table 4)", hit_rows),
            ("hit rate by angle to the nearest map scan", angle_rows),
            ("position and rotation error (Table 2)", pose_rows),
            ("median time per stage, ms (Table 3)", time_rows),
            ("map size", [size]),
        ],
        figures=figures,
    )
    return metrics, section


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
    truth = np.stack([q.pose[:3, 3] for q in queries])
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
