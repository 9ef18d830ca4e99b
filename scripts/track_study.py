"""The tracker's settings compared on one stream: every frame observed once over the whole map,
then folded under each setting (recall, answered share, precision, confident-wrong share, the
kidnap splice and, with ``--distractors DIR``, 30 frames of other buildings inserted).

Run: python scripts/track_study.py DB MAP LAYOUT QUERIES [--truth CSV] [--stride N]
[--offset N] [--index FILE --place-column COL] [--per-sequence] [--distractors DIR]
[--grid '[{}, {"vote_weight": 0.5}, ...]']; prints a markdown table, a row per setting
(docs/results.md §12).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

from study_args import study_parser, study_queries

from visloc.eval.track import (
    fold_stream,
    fold_streams,
    kidnap_metrics,
    observe_other_buildings,
    observe_stream,
    off_map_metrics,
    other_building_frames,
    sequences,
    stream_metrics,
)
from visloc.session import MapSession
from visloc.tracking import open_tracker

COLUMNS = (
    "recall_at_1",
    "localized_share",
    "precision_when_localized",
    "false_positive_rate",
    "place_recall_at_1",
    "kidnap_recovery_frames",
    "kidnap_wrong_localized",
    "off_map_localized",
)


def main() -> None:
    parser = study_parser()
    parser.add_argument("--per-sequence", action="store_true")
    parser.add_argument("--distractors", type=Path)
    parser.add_argument("--grid", default="[{}]", help="JSON list of tracking option changes.")
    args = parser.parse_args()
    grid = json.loads(args.grid)
    with MapSession(args.db, args.map) as session:
        tracker = open_tracker(session)
        poses = {i.name: i.pose for i in session.data.images}
        stream, _ = observe_stream(tracker, study_queries(args, session.data), poses)
        paths = [] if args.distractors is None else other_building_frames(args.distractors)
        others = observe_other_buildings(tracker, paths)
        defaults = tracker.options
        print("| setting | " + " | ".join(COLUMNS) + " |")
        print("|---" * (len(COLUMNS) + 1) + "|")
        for change in grid:
            tracker.options = dataclasses.replace(defaults, **change)
            if args.per_sequence:
                metrics = stream_metrics(fold_streams(tracker, sequences(stream), poses))
            else:
                metrics = stream_metrics(fold_stream(tracker, stream, poses))
                metrics |= kidnap_metrics(tracker, stream, poses)
                if others:
                    metrics |= off_map_metrics(tracker, stream, others, poses)
            cells = [metrics.get(k) for k in COLUMNS]
            shown = [
                "" if v is None else f"{v:.3f}" if isinstance(v, float) else str(v) for v in cells
            ]
            setting = json.dumps(change) if change else "defaults"
            print(f"| {setting} | " + " | ".join(shown) + " |")


if __name__ == "__main__":
    main()
