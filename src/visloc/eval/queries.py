"""Query-set evaluation: recall@k, precision/recall over the score threshold, latency."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from visloc.errors import DatasetError, VislocError
from visloc.geometry.places import assign_to_places, rotation_angle_deg
from visloc.io.datasets import (
    SevenScenesOptions,
    _image_files,
    read_truth_csv,
    seven_scenes_records,
)
from visloc.io.images import load_image
from visloc.methods import Localizer
from visloc.store import MapData
from visloc.types import Candidate, Localization

#: A returned view is "near" the query when within these of its true pose (every method uses it).
NEAR_METRES = 0.5
NEAR_DEGREES = 30.0


@dataclass(frozen=True)
class Query:
    """A query image and its ground truth: acceptable map images, or a true place and pose."""

    name: str
    path: Path
    truth_images: frozenset[str] = frozenset()
    truth_place: str | None = None
    pose: np.ndarray | None = None


def queries_from_truth_csv(folder: Path, truth_file: Path) -> list[Query]:
    """Queries listed in a ``query,matching_refs`` CSV, found in ``folder``."""
    truth = read_truth_csv(truth_file)
    files = {p.name: p for p in _image_files(folder)} if folder.is_dir() else {}
    if not files:
        raise DatasetError(f"{folder} holds no query images")
    missing = sorted(set(truth) - set(files))
    if missing:
        raise DatasetError(
            f"{len(missing)} queries in {truth_file} are not in {folder}: "
            f"{', '.join(missing[:3])}..."
        )
    return [Query(name, files[name], frozenset(refs)) for name, refs in truth.items()]


def queries_from_7scenes(root: Path, options: SevenScenesOptions, map_data: MapData) -> list[Query]:
    """7-Scenes frames as queries; the true place is the map place whose pose centre is nearest."""
    centres = [p.attributes.get("centre") for p in map_data.places]
    if any(c is None for c in centres):
        raise DatasetError(
            f"map {map_data.info.name!r} has no pose-derived places to score against"
        )
    weight = float(map_data.places[0].attributes.get("heading_weight", 1.0))
    map_names = {Path(i.name).name for i in map_data.images}
    records = [r for r in seven_scenes_records(root, options) if Path(r.name).name not in map_names]
    if not records:
        raise DatasetError("every chosen frame is in the map: pick another --stride/--offset")
    poses = np.stack([r.pose for r in records])
    labels = assign_to_places(poses, np.array(centres), weight)
    return [
        Query(r.name, r.path, truth_place=map_data.places[k].name, pose=r.pose)
        for r, k in zip(records, labels, strict=True)
    ]


def is_correct(query: Query, candidate: Candidate) -> bool:
    """A candidate is right when it is an acceptable image, or else in the query's true place."""
    if query.truth_images:
        return Path(candidate.image).name in query.truth_images
    return candidate.place == query.truth_place


@dataclass
class QueryOutcome:
    """One query's answer and how it scores against the truth."""

    query: str
    status: str
    score: float
    correct_at: list[bool]
    place: str | None
    image: str | None
    latency_ms: float
    position_error_m: float | None = None
    rotation_error_deg: float | None = None
    error: str | None = None


@dataclass
class QueryReport:
    """Aggregate metrics of a query-set run."""

    method: str
    outcomes: list[QueryOutcome]
    metrics: dict[str, Any] = field(default_factory=dict)
    pr_curve: dict[str, list[float]] = field(default_factory=dict)


def run_queries(
    localizer: Localizer,
    map_data: MapData,
    queries: list[Query],
    progress: Callable[[int, int], None] | None = None,
) -> QueryReport:
    """Locate every query through the real path (decode -> features -> match) and score it."""
    poses = {i.name: i.pose for i in map_data.images}
    outcomes: list[QueryOutcome] = []
    for done, query in enumerate(queries, start=1):
        started = time.perf_counter()
        try:
            result: Localization = localizer.locate(load_image(query.path))
        except VislocError as exc:
            outcomes.append(
                QueryOutcome(query.name, "error", 0.0, [], None, None, 0.0, error=str(exc))
            )
            continue
        latency = (time.perf_counter() - started) * 1000.0
        outcome = QueryOutcome(
            query=query.name,
            status=result.status,
            score=float(result.score or 0.0),
            correct_at=[is_correct(query, c) for c in result.candidates],
            place=result.place,
            image=result.image,
            latency_ms=latency,
        )
        matched_pose = poses.get(result.image) if result.image else None
        if query.pose is not None and matched_pose is not None:
            outcome.position_error_m = float(
                np.linalg.norm(query.pose[:3, 3] - matched_pose[:3, 3])
            )
            outcome.rotation_error_deg = float(rotation_angle_deg(query.pose, matched_pose))
        outcomes.append(outcome)
        if progress is not None:
            progress(done, len(queries))
    report = QueryReport(localizer.config.name, outcomes)
    report.metrics, report.pr_curve = summarise(outcomes)
    return report


def summarise(outcomes: list[QueryOutcome]) -> tuple[dict[str, Any], dict[str, list[float]]]:
    """recall@1/@5, uncertain share, latency, and the precision/recall curve over the score."""
    n = len(outcomes)
    if n == 0:
        raise DatasetError("no queries to evaluate")
    top1 = np.array([bool(o.correct_at[:1] and o.correct_at[0]) for o in outcomes])
    top5 = np.array([any(o.correct_at[:5]) for o in outcomes])
    scores = np.array([o.score for o in outcomes])
    status = [o.status for o in outcomes]
    localized = np.array([s == "localized" for s in status])
    latencies = [o.latency_ms for o in outcomes if o.status != "error"]
    metrics: dict[str, Any] = {
        "queries": n,
        "recall_at_1": float(top1.mean()),
        "recall_at_5": float(top5.mean()),
        "localized_share": float(localized.mean()),
        "uncertain_share": float(np.mean([s == "uncertain" for s in status])),
        "insufficient_features_share": float(
            np.mean([s == "insufficient_features" for s in status])
        ),
        "errors": sum(s == "error" for s in status),
        "precision_when_localized": float(top1[localized].mean()) if localized.any() else None,
        "median_latency_ms": float(np.median(latencies)) if latencies else None,
    }
    errors = [o.position_error_m for o in outcomes if o.position_error_m is not None]
    if errors:
        rotations = [o.rotation_error_deg for o in outcomes if o.rotation_error_deg is not None]
        near = [
            o.position_error_m <= NEAR_METRES and (o.rotation_error_deg or 0.0) <= NEAR_DEGREES
            for o in outcomes
            if o.position_error_m is not None
        ]
        metrics.update(
            {
                "median_position_error_m": float(np.median(errors)),
                "mean_position_error_m": float(np.mean(errors)),
                "median_rotation_error_deg": float(np.median(rotations)),
                f"view_within_{NEAR_METRES}m_{NEAR_DEGREES:g}deg": float(np.mean(near)),
            }
        )
    order = np.argsort(-scores, kind="stable")
    hits = np.cumsum(top1[order])
    answered = np.arange(1, n + 1)
    curve = {
        "threshold": scores[order].tolist(),
        "precision": (hits / answered).tolist(),
        "recall": (hits / n).tolist(),
    }
    return metrics, curve
