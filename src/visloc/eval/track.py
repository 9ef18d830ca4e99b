"""Stream evaluation: a query sequence tracked frame by frame, beside the same frames judged
one by one, and the kidnapped-camera protocol.

Every frame is observed once over the whole map (its single-frame answer and evidence do not
depend on the belief; a frame the tracker follows where its belief is, with
``tracking.local_images``, is observed again that way); the streams are then folded from
those observations:
- ``stream``: the frames in order (or, ``--per-sequence``, each run of frames named alike
  but for a number from a fresh belief: ie-tower's clips);
- ``kidnap``: the first third of the frames, then the last third (the camera carried from
  one part of the map to a distant one): how many frames until the tracker answers right
  again, and how many frames in between it answered ``localized`` in the wrong place;
- ``off_map``: frames of other buildings inserted in the middle of the stream: none may be
  answered ``localized``.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from visloc.errors import STOPS, Interrupted, VislocError
from visloc.eval.adjacency import PlaceGraph
from visloc.eval.queries import (
    QueryOutcome,
    QueryReport,
    answer_outcome,
    is_correct,
    score_errors,
    score_on_graph,
    summarise,
)
from visloc.io.layouts import Query
from visloc.io.layouts.base import image_files, require_folder
from visloc.mapping.overlap import recording_key
from visloc.store import MapData
from visloc.tracking import Observed, TrackedFrame, Tracker
from visloc.types import LOCALIZED_STATUSES, Candidate

#: Name of the tracked run beside the single-frame one (the method's own name).
TRACKED_SUFFIX = "-track"
#: The columns of a tracked run's table.
TRACK_COLUMNS = [
    "recall_at_1",
    "right_or_adjacent_at_1",
    "localized_share",
    "precision_when_localized",
    "false_positive_rate",
    "false_positive_adjacent_rate",
    "frames_to_first_fix",
    "pose_share",
    "pose_position_error_median_m",
    "pose_position_error_rmse_m",
    "median_latency_ms",
]
#: Frames of other buildings the off-map protocol inserts.
OFF_MAP_FRAMES = 30
#: A frame-to-frame jump of the tracked pose larger than this counts as a jump.
JUMP_METRES = 0.10


@dataclass
class TrackRun:
    """Tracked answers and how they score: one stream, or several one after another (each
    from a fresh belief, starting at ``starts``)."""

    frames: list[TrackedFrame]
    outcomes: list[QueryOutcome]
    starts: list[int] = field(default_factory=lambda: [0])

    def streams(self) -> list[range]:
        """The frames of each stream."""
        ends = [*self.starts[1:], len(self.frames)]
        return [range(a, b) for a, b in zip(self.starts, ends, strict=True)]


def observe_all(
    tracker: Tracker, paths: list[Path], progress: Callable[[int, int], None] | None = None
) -> list[Observed | str]:
    """Each frame's observation, or its error's message (the frame answers its error)."""
    seen: list[Observed | str] = []
    try:
        for done, path in enumerate(paths, start=1):
            try:
                seen.append(tracker.observe(path))
            except VislocError as exc:
                seen.append(str(exc))
            if progress is not None:
                progress(done, len(paths))
    except STOPS as stop:  # the frames observed so far, for the caller
        raise Interrupted.of(stop, partial=seen) from None
    return seen


@dataclass(frozen=True)
class StreamFrame:
    """One frame of an evaluated stream: its truth (None: a frame off the map), its file, and
    its observation over the whole map (or the error reading it gave)."""

    query: Query | None
    path: Path
    seen: Observed | str


def observe_stream(
    tracker: Tracker,
    queries: list[Query],
    poses: dict[str, np.ndarray | None],
    progress: Callable[[int, int], None] | None = None,
) -> tuple[list[StreamFrame], list[QueryOutcome]]:
    """Each query frame observed once over the whole map: the stream to fold, and the same
    frames judged one by one (a frame that cannot be read is in the stream as its error);
    stopped (Ctrl-C, SIGTERM), the frames observed so far, as its ``partial``."""
    stopped: Interrupted | None = None
    try:
        seen = observe_all(tracker, [q.path for q in queries], progress)
    except Interrupted as stop:
        stopped, seen = stop, stop.partial
    stream = [StreamFrame(q, q.path, s) for q, s in zip(queries, seen, strict=False)]
    graph = PlaceGraph.of(tracker.data)
    single = [
        answer_outcome(q, s.answer, s.elapsed_ms, poses, graph)
        for q, s in zip(queries, seen, strict=False)
        if isinstance(s, Observed)
    ]
    if stopped is not None:  # the frames observed, as a shorter stream, for the caller
        raise Interrupted.of(stopped, partial=(stream, single))
    return stream, single


def observe_other_buildings(
    tracker: Tracker, paths: list[Path], progress: Callable[[int, int], None] | None = None
) -> list[StreamFrame]:
    """Frames of other buildings observed once, as frames without truth to insert."""
    seen = observe_all(tracker, paths, progress)
    return [StreamFrame(None, p, s) for p, s in zip(paths, seen, strict=True)]


def stream_reports(
    method: str, single: list[QueryOutcome], run: TrackRun, tracked: dict[str, Any]
) -> list[QueryReport]:
    """The single-frame run and the tracked one (its ``tracked`` metrics) as query reports."""
    alone = QueryReport(method, single)
    alone.metrics, alone.pr_curve = summarise(single)
    followed = QueryReport(method + TRACKED_SUFFIX, run.outcomes, tracked)
    _, followed.pr_curve = summarise(run.outcomes)
    return [alone, followed]


def fold_stream(
    tracker: Tracker, stream: list[StreamFrame], poses: dict[str, np.ndarray | None]
) -> TrackRun:
    """The frames folded into a fresh belief in order; a frame the tracker follows where
    its belief is (``tracking.local_images``) is observed afresh, the others reuse their
    observation over the whole map."""
    tracker.reset()
    graph = PlaceGraph.of(tracker.data)
    frames, outcomes = [], []
    for k, item in enumerate(stream):
        name = item.query.name if item.query is not None else f"off-map-{k}"
        observed = item.seen
        plan = tracker.plan(timestamp=float(k))
        if plan.within is not None and not isinstance(observed, str):
            try:
                observed = tracker.observe(item.path, within=plan.within, predicted=plan.predicted)
            except VislocError as exc:
                observed = str(exc)
        if isinstance(observed, str):
            frame = TrackedFrame(None, float(k), "error", error=observed)
        else:
            frame = tracker.fold(observed, plan)
        frames.append(frame)
        outcomes.append(tracked_outcome(name, frame, item.query, poses, graph))
    return TrackRun(frames, outcomes)


def tracked_outcome(
    name: str,
    frame: TrackedFrame,
    query: Query | None,
    poses: dict[str, np.ndarray | None],
    graph: PlaceGraph | None = None,
) -> QueryOutcome:
    """A tracked frame scored as a query: the tracked view is its one candidate (and, given
    the map's place graph, whether it is right or adjacent)."""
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
        timestamp=None if query is None else query.timestamp,
    )
    if query is None:
        return outcome
    return score_on_graph(score_errors(outcome, query, poses), query, graph, frame.place)


def stream_metrics(run: TrackRun) -> dict[str, Any]:
    """The query metrics of a tracked stream and its own: frames to the first fix, pose
    share after it, frame-to-frame pose jumps, latency against extraction."""
    metrics, _ = summarise(run.outcomes)
    statuses: list[str] = [f.status for f in run.frames]
    for status in (*LOCALIZED_STATUSES, "ambiguous", "lost", "initializing", "error"):
        metrics[f"{status}_frames"] = statuses.count(status)
    fixes, after, steps = [], [], []
    for frames in run.streams():
        first = next((k for k in frames if run.frames[k].localized), None)
        fixes.append(None if first is None else first - frames.start + 1)
        after += (
            []
            if first is None
            else [run.outcomes[k].pose is not None for k in frames if k >= first]
        )
        steps += pose_steps([run.outcomes[k].pose for k in frames])
    fixed = [f for f in fixes if f is not None]
    metrics["streams"] = len(fixes)
    metrics["frames_to_first_fix"] = float(np.median(fixed)) if fixed else None
    metrics["streams_never_fixed"] = len(fixes) - len(fixed)
    if after:
        metrics["pose_share_after_fix"] = float(np.mean(after))
    if steps:
        metrics["pose_step_median_m"] = float(np.median(steps))
        metrics[f"pose_jumps_over_{JUMP_METRES:g}m_share"] = float(
            np.mean(np.array(steps) > JUMP_METRES)
        )
    extraction = [f.timings["features_ms"] for f in run.frames if "features_ms" in f.timings]
    latency = [f.timings["frame_ms"] for f in run.frames if "frame_ms" in f.timings]
    if extraction and latency:
        metrics["median_extraction_ms"] = float(np.median(extraction))
        metrics["tracked_latency_over_extraction"] = float(
            np.median(latency) / max(np.median(extraction), 1e-9)
        )
    followed = [f for f in run.frames if f.followed and "frame_ms" in f.timings]
    metrics["followed_share"] = len(followed) / max(len(run.frames), 1)
    if followed:
        # The frames a tracker answered where the belief is: what following costs.
        metrics["followed_latency_over_extraction"] = float(
            np.median([f.timings["frame_ms"] for f in followed])
            / max(np.median([f.timings["features_ms"] for f in followed]), 1e-9)
        )
    return metrics


def pose_steps(poses: list[np.ndarray | None]) -> list[float]:
    """The camera's step (metres) between consecutive frames that both have a pose."""
    return [
        float(np.linalg.norm(a[:3, 3] - b[:3, 3]))
        for a, b in itertools.pairwise(poses)
        if a is not None and b is not None
    ]


def sequences(stream: list[StreamFrame]) -> list[list[StreamFrame]]:
    """The stream cut where the frames' names stop differing only in their last number
    (``clip_c030_frame_000006`` and ``clip_c030_frame_000011`` are one sequence)."""
    runs: list[list[StreamFrame]] = []
    last = None
    for item in stream:
        recording = recording_key(Path(item.path).name)
        key = Path(item.path).name if recording is None else recording[0]
        if key != last:
            runs.append([])
            last = key
        runs[-1].append(item)
    return runs


def fold_streams(
    tracker: Tracker, streams: list[list[StreamFrame]], poses: dict[str, np.ndarray | None]
) -> TrackRun:
    """Each stream from a fresh belief, one after another, as one run."""
    run = TrackRun([], [], [])
    for stream in streams:
        one = fold_stream(tracker, stream, poses)
        run.starts.append(len(run.frames))
        run.frames += one.frames
        run.outcomes += one.outcomes
    return run


def kidnap_metrics(
    tracker: Tracker, stream: list[StreamFrame], poses: dict[str, np.ndarray | None]
) -> dict[str, Any]:
    """The first third of the stream, then its last third: frames until a right
    ``localized`` answer after the splice, and wrong ``localized`` answers before it."""
    third = len(stream) // 3
    if third < 2:
        return {}
    run = fold_stream(tracker, [*stream[:third], *stream[len(stream) - third :]], poses)
    after = run.outcomes[third:]
    fixed = [o.status in LOCALIZED_STATUSES and o.right_at_1 for o in after]
    fix = fixed.index(True) if True in fixed else None
    before = after if fix is None else after[:fix]
    return {
        "kidnap_recovery_frames": None if fix is None else fix + 1,
        "kidnap_wrong_localized": sum(o.status in LOCALIZED_STATUSES for o in before),
        "kidnap_lost_frames": sum(f.status == "lost" for f in run.frames[third:]),
    }


def off_map_metrics(
    tracker: Tracker,
    stream: list[StreamFrame],
    others: list[StreamFrame],
    poses: dict[str, np.ndarray | None],
) -> dict[str, Any]:
    """Frames of other buildings inserted in the middle of the stream: how many of them are
    answered ``localized``, and the stream's recall around them."""
    middle = len(stream) // 2
    run = fold_stream(tracker, [*stream[:middle], *others, *stream[middle:]], poses)
    inserted = run.frames[middle : middle + len(others)]
    rest = run.outcomes[:middle] + run.outcomes[middle + len(others) :]
    return {
        "off_map_frames": len(others),
        "off_map_localized": sum(f.localized for f in inserted),
        "off_map_stream_recall_at_1": float(np.mean([o.right_at_1 for o in rest])),
    }


def other_building_frames(folder: Path, count: int = OFF_MAP_FRAMES) -> list[Path]:
    """``count`` images of ``folder`` spread over it (name order), for the off-map stream."""
    files = image_files(require_folder(folder))
    if not files:
        return []
    picks = np.linspace(0, len(files) - 1, min(count, len(files))).round().astype(int)
    return [files[k] for k in dict.fromkeys(picks.tolist())]


def trail_figure(
    runs: dict[str, list[QueryOutcome]],
    queries: list[Query],
    map_data: MapData,
    path: Path,
    title: str,
) -> Path:
    """Each run's answers along the stream (:func:`visloc.eval.plots.trail_plot`): estimated
    positions over the recorded trajectory where the frames have true poses, else the
    answered map image against the frame."""
    from visloc.eval.plots import trail_plot

    if queries and all(q.pose is not None for q in queries):
        truth = np.stack([np.asarray(q.pose)[:3, 3] for q in queries])
        trails: dict[str, list[tuple[int, np.ndarray | int] | None]] = {
            name: [None if o.pose is None else (k, o.pose[:3, 3]) for k, o in enumerate(run)]
            for name, run in runs.items()
        }
        return trail_plot(truth, trails, path, title=title)
    order = {i.name: k for k, i in enumerate(sorted(map_data.images, key=lambda i: i.id))}
    by_file = {Path(name).name: k for name, k in order.items()}
    true_rows = [
        [by_file[Path(t).name] for t in q.truth_images if Path(t).name in by_file] for q in queries
    ]
    truth = np.array([np.mean(rows) if rows else np.nan for rows in true_rows])
    trails = {
        name: [None if o.image not in order else (k, order[o.image]) for k, o in enumerate(run)]
        for name, run in runs.items()
    }
    return trail_plot(truth, trails, path, title=title)
