"""Stream evaluation: a query sequence tracked frame by frame, beside the same frames judged
one by one, and the kidnapped-camera protocol.

Every frame is observed once (its single-frame answer and evidence do not depend on the
belief); the streams are then folded from those observations:
- ``stream``: the frames in order;
- ``kidnap``: the first third of the frames, then the last third (the camera carried from
  one part of the map to a distant one): how many frames until the tracker answers right
  again, and how many frames in between it answered ``localized`` in the wrong place;
- ``off_map``: frames of other buildings inserted in the middle of the stream: none may be
  answered ``localized``.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from visloc.errors import VislocError
from visloc.eval.queries import QueryOutcome, is_correct, score_errors, summarise
from visloc.io.images import IMAGE_SUFFIXES
from visloc.io.layouts import Query
from visloc.tracking.tracker import Observed, TrackedFrame, Tracker
from visloc.types import Candidate

#: Name of the tracked run beside the single-frame one (the method's own name).
TRACKED_SUFFIX = "-track"
#: Frames of other buildings the off-map protocol inserts.
OFF_MAP_FRAMES = 30
#: A frame-to-frame jump of the tracked pose larger than this counts as a jump.
JUMP_METRES = 0.10


@dataclass
class TrackRun:
    """One stream's tracked answers and how they score."""

    frames: list[TrackedFrame]
    outcomes: list[QueryOutcome]


def observe_all(
    tracker: Tracker, paths: list[Path], progress: Callable[[int, int], None] | None = None
) -> list[Observed | str]:
    """Each frame's observation, or its error's message (the frame answers its error)."""
    seen: list[Observed | str] = []
    for done, path in enumerate(paths, start=1):
        try:
            seen.append(tracker.observe(path))
        except VislocError as exc:
            seen.append(str(exc))
        if progress is not None:
            progress(done, len(paths))
    return seen


def fold_stream(
    tracker: Tracker,
    queries: list[Query | None],
    seen: list[Observed | str],
    poses: dict[str, np.ndarray | None],
) -> TrackRun:
    """Fold observations into a fresh belief in order; a None query is a frame without
    truth (off the map)."""
    tracker.reset()
    frames, outcomes = [], []
    for k, (query, observed) in enumerate(zip(queries, seen, strict=True)):
        name = query.name if query is not None else f"off-map-{k}"
        if isinstance(observed, str):
            frame = TrackedFrame(k, float(k), "error", error=observed)
        else:
            frame = tracker.fold(observed, timestamp=float(k))
        frames.append(frame)
        outcomes.append(tracked_outcome(name, frame, query, poses))
    return TrackRun(frames, outcomes)


def tracked_outcome(
    name: str, frame: TrackedFrame, query: Query | None, poses: dict[str, np.ndarray | None]
) -> QueryOutcome:
    """A tracked frame scored as a query: the tracked view is its one candidate."""
    correct = []
    if frame.view is not None and query is not None:
        candidate = Candidate(0, frame.view, frame.place or "", frame.mass)
        correct = [is_correct(query, candidate, poses)]
    pose = frame.camera_pose
    outcome = QueryOutcome(
        query=name,
        status=frame.status,
        score=frame.mass,
        correct_at=correct,
        place=frame.place,
        image=frame.view,
        latency_ms=frame.timings.get("frame_ms", 0.0),
        pose=None if pose is None else np.array(pose.camera_to_world),
        timings=dict(frame.timings),
        focal_px=None if pose is None else pose.focal_px,
        inliers=None if pose is None else pose.inliers,
        error=frame.error,
    )
    return outcome if query is None else score_errors(outcome, query, poses)


def stream_metrics(run: TrackRun) -> dict[str, Any]:
    """The query metrics of a tracked stream and its own: frames to the first fix, pose
    share after it, frame-to-frame pose jumps, latency against extraction."""
    metrics, _ = summarise(run.outcomes)
    statuses = [f.status for f in run.frames]
    first = next((k for k, s in enumerate(statuses) if s == "localized"), None)
    metrics["frames_to_first_fix"] = None if first is None else first + 1
    for status in ("localized", "ambiguous", "lost", "initializing", "error"):
        metrics[f"{status}_frames"] = statuses.count(status)
    if first is not None:
        after = run.outcomes[first:]
        metrics["pose_share_after_fix"] = float(np.mean([o.pose is not None for o in after]))
    metrics |= jump_metrics([o.pose for o in run.outcomes])
    extraction = [f.timings["features_ms"] for f in run.frames if "features_ms" in f.timings]
    latency = [f.timings["frame_ms"] for f in run.frames if "frame_ms" in f.timings]
    if extraction and latency:
        metrics["median_extraction_ms"] = float(np.median(extraction))
        metrics["tracked_latency_over_extraction"] = float(
            np.median(latency) / max(np.median(extraction), 1e-9)
        )
    return metrics


def jump_metrics(poses: list[np.ndarray | None]) -> dict[str, Any]:
    """Between consecutive frames that both have a pose: the median step and the share of
    steps over :data:`JUMP_METRES`."""
    steps = [
        float(np.linalg.norm(a[:3, 3] - b[:3, 3]))
        for a, b in itertools.pairwise(poses)
        if a is not None and b is not None
    ]
    if not steps:
        return {}
    return {
        "pose_step_median_m": float(np.median(steps)),
        f"pose_jumps_over_{JUMP_METRES:g}m_share": float(np.mean(np.array(steps) > JUMP_METRES)),
    }


def kidnap_metrics(
    tracker: Tracker,
    queries: list[Query],
    seen: list[Observed | str],
    poses: dict[str, np.ndarray | None],
) -> dict[str, Any]:
    """The first third of the stream, then its last third: frames until a right
    ``localized`` answer after the splice, and wrong ``localized`` answers before it."""
    third = len(queries) // 3
    if third < 2:
        return {}
    order = [*range(third), *range(len(queries) - third, len(queries))]
    run = fold_stream(tracker, [queries[k] for k in order], [seen[k] for k in order], poses)
    after = run.outcomes[third:]
    fix = next((k for k, o in enumerate(after) if o.status == "localized" and o.right_at_1), None)
    before = after if fix is None else after[:fix]
    return {
        "kidnap_recovery_frames": None if fix is None else fix + 1,
        "kidnap_wrong_localized": sum(o.status == "localized" for o in before),
        "kidnap_lost_frames": sum(f.status == "lost" for f in run.frames[third:]),
    }


def off_map_metrics(
    tracker: Tracker,
    queries: list[Query],
    seen: list[Observed | str],
    others: list[Observed | str],
    poses: dict[str, np.ndarray | None],
) -> dict[str, Any]:
    """Frames of other buildings inserted in the middle of the stream: how many of them are
    answered ``localized``, and the stream's recall around them."""
    middle = len(queries) // 2
    stream: list[Query | None] = [*queries[:middle], *[None] * len(others), *queries[middle:]]
    observed = [*seen[:middle], *others, *seen[middle:]]
    run = fold_stream(tracker, stream, observed, poses)
    inserted = run.frames[middle : middle + len(others)]
    rest = run.outcomes[:middle] + run.outcomes[middle + len(others) :]
    return {
        "off_map_frames": len(others),
        "off_map_localized": sum(f.status == "localized" for f in inserted),
        "off_map_stream_recall_at_1": float(np.mean([o.right_at_1 for o in rest])),
    }


def other_building_frames(folder: Path, count: int = OFF_MAP_FRAMES) -> list[Path]:
    """``count`` images of ``folder`` spread over it (name order), for the off-map stream."""
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    if not files:
        return []
    picks = np.linspace(0, len(files) - 1, min(count, len(files))).round().astype(int)
    return [files[k] for k in dict.fromkeys(picks.tolist())]
