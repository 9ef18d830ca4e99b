"""Query-set evaluation: recall@k, precision/recall over the score threshold, latency."""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from visloc.errors import STOPS, DatasetError, Interrupted, VislocError
from visloc.eval.adjacency import PlaceGraph
from visloc.geometry.places import assign_to_places, rotation_angle_deg, view_is_near
from visloc.io.images import centred_camera, load_image
from visloc.io.layouts import Query, get_reader
from visloc.methods import Localizer
from visloc.store import MapData
from visloc.types import LOCALIZED_STATUSES, NOT_CONFIDENT, Candidate, Localization


def load_queries(
    layout: str, root: Path, options: Any, truth: Path | None, map_data: MapData
) -> list[Query]:
    """A layout's queries for a map: images that are in the map are left out, and a query
    with a true pose but no true place gets the map place whose pose centre is nearest (the
    rule that made pose-derived places)."""
    queries = get_reader(layout).queries(root, options, truth)
    if any(q.pose is not None for q in queries):
        if not any(i.pose is not None for i in map_data.images):
            raise DatasetError(f"map {map_data.info.name!r} has no poses to score these queries")
        map_names = {Path(i.name).name for i in map_data.images}
        queries = [q for q in queries if Path(q.name).name not in map_names]
        if not queries:
            raise DatasetError("every chosen frame is in the map: pick another --stride/--offset")
        centres = [p.attributes.get("centre") for p in map_data.places]
        if all(c is not None for c in centres):
            weight = float(map_data.places[0].attributes.get("heading_weight", 1.0))
            posed = [q for q in queries if q.pose is not None]
            poses = np.stack([np.asarray(q.pose) for q in posed])
            nearest = assign_to_places(poses, np.array(centres), weight)
            truth_place = {
                q.name: map_data.places[k].name for q, k in zip(posed, nearest, strict=True)
            }
            queries = [
                q
                if q.truth_place is not None or q.name not in truth_place
                else dataclasses.replace(q, truth_place=truth_place[q.name])
                for q in queries
            ]
    if not queries:
        raise DatasetError(f"no queries found in {root}")
    return queries


#: The columns of a query run's table: recall and how wrong the wrong answers are.
QUERY_COLUMNS = [
    "recall_at_1",
    "right_or_adjacent_at_1",
    "recall_at_5",
    "uncertain_share",
    "precision_when_localized",
    "false_positive_rate",
    "false_positive_adjacent_rate",
    "median_latency_ms",
]


#: The answer details a decision rests on (the default method reports them).
EVIDENCE_KEYS = ("rival_score", "view_inliers", "evidence_inliers")


def decision_evidence(result: Localization) -> dict[str, float]:
    """The answer's score and the :data:`EVIDENCE_KEYS` of its details, where it has them."""
    if result.score is None or not all(k in result.details for k in EVIDENCE_KEYS):
        return {}
    return {"score": float(result.score), **{k: float(result.details[k]) for k in EVIDENCE_KEYS}}


def names_image(truth: frozenset[str], image: str) -> bool:
    """Whether a truth list names a map image: by its path in the map, or its file name."""
    return image in truth or Path(image).name in truth


def is_correct(query: Query, candidate: Candidate, poses: dict[str, np.ndarray | None]) -> bool:
    """Right when the candidate is an acceptable image (truth CSV), else a view near the
    query's true pose (7-Scenes), else in the query's true place."""
    if query.truth_images:
        return names_image(query.truth_images, candidate.image)
    if query.pose is not None:
        return view_is_near(query.pose, poses.get(candidate.image))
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
    place_correct: bool | None = None
    #: Errors of the estimated metric pose (methods that estimate one), against the truth.
    pose_position_error_m: float | None = None
    pose_rotation_error_deg: float | None = None
    error: str | None = None
    #: The estimated camera-to-world pose, and the other estimates the method reports beside
    #: it, by estimator (e.g. "triangulation").
    pose: np.ndarray | None = None
    other_poses: dict[str, np.ndarray] = field(default_factory=dict)
    timings: dict[str, float] = field(default_factory=dict)
    #: The query camera's focal length the method used or estimated (metric methods), and
    #: the matches the estimated pose explains.
    focal_px: float | None = None
    inliers: int | None = None
    #: What the default method's decision rests on (score, rival_score, view_inliers,
    #: evidence_inliers), so thresholds can be swept after one run (``visloc.eval.decision``).
    evidence: dict[str, float] = field(default_factory=dict)
    #: Why the answer is not ``localized`` (an ``ambiguous`` answer names its places).
    reason: str | None = None
    #: Whether the first candidate is right or its place one edge from a true place (None:
    #: not scored; :mod:`visloc.eval.adjacency`).
    right_or_adjacent: bool | None = None
    #: The recording's own time of the frame (a video's), where the stream knows it: the
    #: trajectory files' timestamp (:func:`visloc.eval.poses_out.trajectory_time`).
    timestamp: float | None = None

    @property
    def right_at_1(self) -> bool:
        """Whether the first candidate is correct (recall@1's count, the sweep's "right")."""
        return bool(self.correct_at[:1] and self.correct_at[0])


@dataclass
class QueryReport:
    """Aggregate metrics of a query-set run."""

    method: str
    outcomes: list[QueryOutcome]
    metrics: dict[str, Any] = field(default_factory=dict)
    pr_curve: dict[str, list[float]] = field(default_factory=dict)


def run_queries(
    localizer: Localizer[Any],
    map_data: MapData,
    queries: list[Query],
    progress: Callable[[int, int], None] | None = None,
    focal: float | None = None,
) -> QueryReport:
    """Locate every query through the real path (decode -> features -> match) and score it;
    ``focal`` (pixels): the queries' camera, else the method's default (the map's, scaled)."""
    poses = {i.name: i.pose for i in map_data.images}
    graph = PlaceGraph.of(map_data)
    outcomes: list[QueryOutcome] = []
    try:
        for done, query in enumerate(queries, start=1):
            started = time.perf_counter()
            try:
                rgb = load_image(query.path)
                camera = None if focal is None else centred_camera(focal, *rgb.shape[1::-1])
                result: Localization = localizer.locate(rgb, camera)
            except VislocError as exc:
                outcomes.append(
                    QueryOutcome(query.name, "error", 0.0, [], None, None, 0.0, error=str(exc))
                )
                continue
            latency = (time.perf_counter() - started) * 1000.0
            outcomes.append(answer_outcome(query, result, latency, poses, graph))
            if progress is not None:
                progress(done, len(queries))
    except STOPS as stop:  # the queries answered so far, for the caller to write
        done_so_far = query_report(localizer.name, outcomes) if outcomes else None
        raise Interrupted.of(stop, partial=done_so_far) from None
    return query_report(localizer.name, outcomes)


def query_report(method: str, outcomes: list[QueryOutcome]) -> QueryReport:
    """A run's report: its outcomes and their metrics (:func:`summarise`)."""
    report = QueryReport(method, outcomes)
    report.metrics, report.pr_curve = summarise(outcomes)
    return report


def answer_outcome(
    query: Query,
    result: Localization,
    latency: float,
    poses: dict[str, np.ndarray | None],
    graph: PlaceGraph | None = None,
) -> QueryOutcome:
    """One answer scored against the query's truth (and, given the map's place graph, whether
    its first candidate is right or adjacent)."""
    outcome = QueryOutcome(
        query=query.name,
        status=result.status,
        score=float(result.score or 0.0),
        correct_at=[is_correct(query, c, poses) for c in result.candidates],
        place=result.place,
        image=None if result.view is None else result.view.image,
        latency_ms=latency,
        pose=None if result.camera_pose is None else np.array(result.camera_pose.camera_to_world),
        other_poses={a.estimator: np.array(a.camera_to_world) for a in result.alternatives},
        timings=dict(result.timings),
        focal_px=None if result.camera_pose is None else result.camera_pose.focal_px,
        inliers=None if result.camera_pose is None else result.camera_pose.inliers,
        evidence=decision_evidence(result),
        reason=result.reason,
        timestamp=query.timestamp,
    )
    first = result.candidates[0].place if result.candidates else None
    return score_on_graph(score_errors(outcome, query, poses), query, graph, first)


def score_on_graph(
    outcome: QueryOutcome, query: Query, graph: PlaceGraph | None, first_place: str | None
) -> QueryOutcome:
    """With the map's place graph: whether the first answer (in ``first_place``) is right or
    adjacent, and ``place_correct`` where the query has no true place of its own but true
    images or a true pose — whether the answered place is one of theirs (the corridor's truth
    lists images; their places are the true places)."""
    if graph is None:
        return outcome
    truth = graph.true_places(query)
    outcome.right_or_adjacent = outcome.right_at_1 or graph.adjacent_to(first_place, truth)
    if outcome.place_correct is None and outcome.place is not None and truth:
        outcome.place_correct = outcome.place in truth
    return outcome


def score_errors(
    outcome: QueryOutcome, query: Query, poses: dict[str, np.ndarray | None]
) -> QueryOutcome:
    """The outcome with its errors against the truth filled in: the estimated pose's, the
    answered place's, and the returned view's distance from the true pose."""
    if query.pose is not None and outcome.pose is not None:
        outcome.pose_position_error_m, outcome.pose_rotation_error_deg = pose_error(
            outcome.pose, query.pose
        )
    if query.truth_place is not None and outcome.place is not None:
        outcome.place_correct = outcome.place == query.truth_place
    matched_pose = poses.get(outcome.image) if outcome.image else None
    if query.pose is not None and matched_pose is not None:
        outcome.position_error_m = float(np.linalg.norm(query.pose[:3, 3] - matched_pose[:3, 3]))
        outcome.rotation_error_deg = float(rotation_angle_deg(query.pose, matched_pose))
    return outcome


#: (metres, degrees) bands of the metric pose error, as localization benchmarks report them
#: ((5 cm, 5°): the standard one for 7-Scenes).
POSE_BANDS = ((0.05, 5.0), (0.25, 2.0), (0.5, 5.0), (5.0, 10.0))


def pose_error(estimate: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    """Position error (m) and rotation error (degrees) of a camera-to-world pose."""
    return (
        float(np.linalg.norm(estimate[:3, 3] - truth[:3, 3])),
        float(rotation_angle_deg(estimate, truth)),
    )


def pose_metrics(outcomes: list[QueryOutcome]) -> dict[str, Any]:
    """Metric pose errors over all queries (see :func:`pose_error_summary`)."""
    estimated = [o for o in outcomes if o.pose_position_error_m is not None]
    return pose_error_summary(
        [
            (float(o.pose_position_error_m or 0.0), float(o.pose_rotation_error_deg or 0.0))
            for o in estimated
        ],
        len(outcomes),
    )


def pose_error_summary(errors: list[tuple[float, float]], n_queries: int) -> dict[str, Any]:
    """RMSE, mean, std, median and max of (metres, degrees) errors (evo's statistics, its
    RMSE the headline of an APE), and the share of the ``n_queries`` within each band: a
    query without a pose counts as outside every band, so the shares are of all queries,
    not of the ones that got a pose."""
    if not errors:
        return {}
    t = np.array([e[0] for e in errors])
    r = np.array([e[1] for e in errors])
    metrics: dict[str, Any] = {"pose_share": len(errors) / n_queries}
    for name, values, unit in (("position", t, "m"), ("rotation", r, "deg")):
        metrics |= {
            f"pose_{name}_error_rmse_{unit}": float(np.sqrt(np.mean(values**2))),
            f"pose_{name}_error_mean_{unit}": float(values.mean()),
            f"pose_{name}_error_std_{unit}": float(values.std()),
            f"pose_{name}_error_median_{unit}": float(np.median(values)),
            f"pose_{name}_error_max_{unit}": float(values.max()),
        }
    for metres, degrees in POSE_BANDS:
        inside = int(((t <= metres) & (r <= degrees)).sum())
        metrics[f"pose_within_{metres:g}m_{degrees:g}deg"] = inside / n_queries
    return metrics


def adjacency_metrics(outcomes: list[QueryOutcome], wrong: np.ndarray) -> dict[str, float]:
    """Right-or-adjacent at 1 beside recall@1, and the confident wrong answers (``wrong``)
    split into those naming a place next to a true one and those elsewhere (where scored)."""
    if any(o.right_or_adjacent is None for o in outcomes):
        return {}
    near = np.array([bool(o.right_or_adjacent) for o in outcomes])
    return {
        "right_or_adjacent_at_1": float(near.mean()),
        "false_positive_adjacent_rate": float(np.mean(wrong & near)),
        "false_positive_elsewhere_rate": float(np.mean(wrong & ~near)),
    }


def summarise(outcomes: list[QueryOutcome]) -> tuple[dict[str, Any], dict[str, list[float]]]:
    """recall@1/@5, uncertain share, latency, and the precision/recall curve over the score."""
    n = len(outcomes)
    if n == 0:
        raise DatasetError("no queries to evaluate")
    top1 = np.array([o.right_at_1 for o in outcomes])
    top5 = np.array([any(o.correct_at[:5]) for o in outcomes])
    scores = np.array([o.score for o in outcomes])
    status = [o.status for o in outcomes]
    localized = np.array([s in LOCALIZED_STATUSES for s in status])
    latencies = [o.latency_ms for o in outcomes if o.status != "error"]
    metrics: dict[str, Any] = {
        "queries": n,
        "recall_at_1": float(top1.mean()),
        "recall_at_5": float(top5.mean()),
        "localized_share": float(localized.mean()),
        # Every answer that is not a confident one (the name is kept across versions).
        "uncertain_share": float(np.mean([s in NOT_CONFIDENT for s in status])),
        "insufficient_features_share": float(
            np.mean([s == "insufficient_features" for s in status])
        ),
        "errors": sum(s == "error" for s in status),
        "precision_when_localized": float(top1[localized].mean()) if localized.any() else None,
        # A confident wrong answer: localized, and the answer is not correct.
        "false_positive_rate": float(np.mean(localized & ~top1)),
        **adjacency_metrics(outcomes, localized & ~top1),
        "median_latency_ms": float(np.median(latencies)) if latencies else None,
    }
    metrics.update(pose_metrics(outcomes))
    focals = [o.focal_px for o in outcomes if o.focal_px is not None]
    if focals:
        metrics["focal_px_median"] = float(np.median(focals))
        metrics["focal_px_range"] = [float(min(focals)), float(max(focals))]
    places = [o.place_correct for o in outcomes if o.place_correct is not None]
    if places:
        metrics["place_recall_at_1"] = float(np.mean(places))
    errors = [o.position_error_m for o in outcomes if o.position_error_m is not None]
    if errors:
        rotations = [o.rotation_error_deg for o in outcomes if o.rotation_error_deg is not None]
        metrics.update(
            {
                # The returned view's distance from the true pose (not the estimated pose's
                # error, which is pose_position_error_*).
                "view_position_error_median_m": float(np.median(errors)),
                "view_position_error_mean_m": float(np.mean(errors)),
                "view_rotation_error_median_deg": float(np.median(rotations)),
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
