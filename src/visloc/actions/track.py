"""``visloc track``: a stream of frames (a folder in order, a 7-Scenes or TUM sequence)
tracked through a map, one answer per frame."""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Callable
from contextlib import AbstractContextManager
from pathlib import Path
from typing import Any

from visloc.errors import DatasetError, VislocError
from visloc.io.layouts import Query, get_reader
from visloc.io.layouts.base import image_files, require_folder
from visloc.results import Outcome, Table
from visloc.session import MapSession
from visloc.tracking.tracker import TrackedFrame

Progress = Callable[[int, int], None]


def stream_frames(source: Path, layout: str, layout_options: Any) -> list[Query]:
    """The frames of a stream in capture order: a folder's images by name (numbers by
    value), or a layout's own frames (7-Scenes, TUM: by time)."""
    if layout == "sequence":
        files = image_files(require_folder(source))
        if not files:
            raise DatasetError(f"no images in {source}")
        return [Query(p.name, p) for p in files]
    return get_reader(layout).queries(source, layout_options, None)


def track(
    source: Path,
    db: str,
    map_name: str | None,
    layout: str,
    layout_options: Any,
    out: Path,
    *,
    overrides: list[str] | None,
    progress: Callable[[str], AbstractContextManager[Progress]],
) -> Outcome:
    """Track every frame of ``source`` in capture order; per-frame answers into ``out`` as
    frames.jsonl, and queries.csv/.jsonl, poses.tum, images.txt as ``eval queries`` writes
    them. A frame that cannot be read answers its error; the stream goes on."""
    from visloc.eval.poses_out import write_poses
    from visloc.eval.track import tracked_outcome

    answers: list[TrackedFrame] = []
    with MapSession(db, map_name) as session:
        tracker = session.tracker(overrides)
        frames = stream_frames(source, layout, layout_options)
        with progress(f"{len(frames)} frames") as bar:
            for k, frame in enumerate(frames):
                try:
                    answers.append(tracker.update(frame.path, timestamp=float(k)))
                except VislocError as exc:
                    answers.append(TrackedFrame(k, float(k), "error", error=str(exc)))
                bar(k + 1, len(frames))
        state_bytes = tracker.state.nbytes
    out.mkdir(parents=True, exist_ok=True)
    (out / "frames.jsonl").write_text(
        "".join(json.dumps(a.to_dict(), default=str) + "\n" for a in answers)
    )
    outcomes = [tracked_outcome(f.name, a, None, {}) for f, a in zip(frames, answers, strict=True)]
    write_poses(outcomes, out)
    counts = Counter(a.status for a in answers)
    data = {
        "frames": len(answers),
        "statuses": dict(counts),
        "state_bytes": state_bytes,
        "out": str(out),
        "answers": [a.to_dict() for a in answers],
    }
    table = Table(["status", "frames"], [[s, n] for s, n in counts.most_common()])
    return Outcome(data, lines=[f"{len(answers)} frames tracked; answers in {out}"], tables=[table])
