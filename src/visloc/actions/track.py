"""``visloc track``: a stream of frames (a folder in order, a video, a 7-Scenes or TUM
sequence, a ROS bag's image topic) tracked through a map, one answer per frame."""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager
from pathlib import Path
from typing import Any

import numpy as np

from visloc.errors import STOPS, DatasetError, Interrupted, OptionError, VislocError
from visloc.io.layouts import Query, get_reader
from visloc.io.layouts.base import image_files, require_folder
from visloc.io.layouts.video import VideoOptions, chosen_frames
from visloc.results import Outcome, Table
from visloc.session import MapSession
from visloc.tracking import TrackedFrame, open_tracker

Progress = Callable[[int, int], None]


#: One frame of a stream: its name, the image (a path or RGB pixels), its time (s) and whether
#: that is the recording's own (a video's or a bag's; else the frame's position).
StreamItem = tuple[str, Path | np.ndarray, float, bool]


def stream_frames(
    source: Path, layout: str, layout_options: Any, fps: float | None = None
) -> tuple[Iterator[StreamItem], int]:
    """The frames of a stream in capture order, and how many there are (about, for a
    video): a folder's images by name (numbers by value), a video's frames (every 1/``fps``
    s), or a layout's own frames (7-Scenes, TUM: by time; a ROS bag's image topic)."""
    if layout == "video":
        return video_stream(source, layout_options, fps)
    if fps is not None:
        raise OptionError("--fps subsamples a video (--layout video)")
    if layout == "sequence":
        files = image_files(require_folder(source))
        if not files:
            raise DatasetError(f"no images in {source}")
        queries = [Query(p.name, p) for p in files]
    else:
        queries = get_reader(layout).queries(source, layout_options, None)
    stamped = (
        (q.name, q.path, q.timestamp, True)
        if q.timestamp is not None
        else (q.name, q.path, float(k), False)
        for k, q in enumerate(queries)
    )
    return stamped, len(queries)


def video_stream(
    source: Path, options: VideoOptions | None, fps: float | None
) -> tuple[Iterator[StreamItem], int]:
    """A video's frames as a stream, chosen as a video map's are
    (:func:`~visloc.io.layouts.video.chosen_frames`), decoded as they are tracked."""
    _, frames, expected = chosen_frames(source, options or VideoOptions(), fps)
    return ((f.name, f.rgb, f.timestamp, True) for f in frames), expected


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
    fps: float | None = None,
) -> Outcome:
    """Track every frame of ``source`` in capture order; per-frame answers into ``out`` as
    frames.jsonl, and queries.csv/.jsonl, poses.tum, images.txt as ``eval queries`` writes
    them. A frame that cannot be read answers its error; the stream goes on."""
    from visloc.eval.poses_out import time_source, write_poses
    from visloc.eval.track import tracked_outcome

    answers: list[dict[str, Any]] = []
    outcomes = []
    stopped: BaseException | None = None
    with MapSession(db, map_name) as session:
        tracker = open_tracker(session, overrides)
        frames, expected = stream_frames(source, layout, layout_options, fps)
        out.mkdir(parents=True, exist_ok=True)
        with progress(f"{expected or '?'} frames") as bar, (out / "frames.jsonl").open("w") as log:
            try:
                for k, (name, image, stamp, recorded) in enumerate(frames):
                    try:
                        frame = tracker.update(image, timestamp=stamp)
                    except VislocError as exc:
                        frame = TrackedFrame(None, stamp, "error", error=str(exc))
                    answer = frame.to_dict() | {"image": name}
                    log.write(json.dumps(answer, default=str) + "\n")  # as it goes
                    log.flush()
                    answers.append(answer)
                    outcome = tracked_outcome(name, frame, None, {})
                    outcome.timestamp = stamp if recorded else None
                    outcomes.append(outcome)
                    bar(k + 1, max(expected, k + 1))
            except STOPS as stop:  # Ctrl-C or SIGTERM: keep the frames done
                stopped = stop
        state_bytes = tracker.state.nbytes
    write_poses(outcomes, out)
    timestamps = time_source(outcomes)
    if stopped is not None:
        raise Interrupted.of(
            stopped,
            kept=f"{len(answers)} frames tracked before the stop, in {out}: frames.jsonl, "
            "queries.csv, queries.jsonl, poses.tum",
        ) from None
    counts = Counter(a["status"] for a in answers)
    data = {
        "frames": len(answers),
        "statuses": dict(counts),
        "state_bytes": state_bytes,
        "out": str(out),
        "timestamps": timestamps,
        "answers": answers,
    }
    table = Table(["status", "frames"], [[s, n] for s, n in counts.most_common()])
    said = f"{len(answers)} frames tracked; answers in {out} (poses.tum timed by {timestamps})"
    return Outcome(data, lines=[said], tables=[table])
