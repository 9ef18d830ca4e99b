"""``eval track``'s protocol on one query sequence: every frame observed once, folded as a
stream (or as one stream per clip), the kidnapped-camera splice and frames of other buildings
inserted (:mod:`visloc.eval.track`); stopped by Ctrl-C or SIGTERM while observing, the frames
observed so far are tracked and scored without the splice and the insertion."""

from __future__ import annotations

from collections.abc import Callable
from contextlib import AbstractContextManager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from visloc.errors import Interrupted
from visloc.eval.queries import QueryOutcome
from visloc.eval.track import (
    StreamFrame,
    TrackRun,
    fold_stream,
    fold_streams,
    kidnap_metrics,
    observe_other_buildings,
    observe_stream,
    off_map_metrics,
    sequences,
    stream_metrics,
)
from visloc.io.layouts import Query
from visloc.tracking import Tracker

Progress = Callable[[int, int], None]


@dataclass
class StreamEvaluation:
    """What the protocol found: the stream observed, its frames judged one by one, the
    tracked run and its metrics, and the stop that cut it short (None: it ran to the end)."""

    stream: list[StreamFrame]
    single: list[QueryOutcome]
    run: TrackRun
    tracked: dict[str, Any]
    stopped: Interrupted | None = None


def evaluate_stream(
    tracker: Tracker,
    queries: list[Query],
    poses: dict[str, np.ndarray | None],
    other_buildings: list[Path],
    progress: Callable[[str], AbstractContextManager[Progress]],
    *,
    kidnap: bool,
    per_sequence: bool,
) -> StreamEvaluation:
    """The protocol (the module docstring) on ``queries`` as one stream."""
    stopped: Interrupted | None = None
    try:
        with progress(f"{len(queries)} frames") as bar:
            stream, single = observe_stream(tracker, queries, poses, bar)
    except Interrupted as stop:  # the frames observed: tracked, scored and written
        stopped, (stream, single) = stop, stop.partial
        if not single:
            raise Interrupted.of(
                stop, kept="stopped before the first frame: nothing written"
            ) from None
        other_buildings, kidnap = [], False
    others = []
    if other_buildings:
        with progress(f"{len(other_buildings)} frames of other buildings") as bar:
            others = observe_other_buildings(tracker, other_buildings, bar)
    with progress("the stream, tracked") as bar:
        if per_sequence:
            run = fold_streams(tracker, sequences(stream), poses)
        else:
            run = fold_stream(tracker, stream, poses)
        bar(1, 1)
    tracked = stream_metrics(run)
    if kidnap and not per_sequence:
        tracked |= kidnap_metrics(tracker, stream, poses)
    if others and not per_sequence:
        tracked |= off_map_metrics(tracker, stream, others, poses)
    return StreamEvaluation(stream, single, run, tracked, stopped)
