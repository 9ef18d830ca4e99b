"""What each metric of ``visloc eval`` means, in one place: the HTML report's glossary and the
README's metrics section say the same (a test checks that every metric a run reports is
explained in both)."""

from __future__ import annotations

import re

#: "Right": a map image the truth list accepts (the corridor, the loop), else a view within
#: 0.5 m and 30° of the query's true pose (7-Scenes), else the query's true place.
RIGHT = (
    "right (a map image its truth list accepts, else a view within 0.5 m and 30 degrees of "
    "its true pose, else its true place)"
)

#: Metric name (or pattern, ``{...}`` one part) -> its meaning.
GLOSSARY: dict[str, str] = {
    "queries": "queries (or frames) scored",
    "recall_at_1": f"share of queries whose first answer is {RIGHT}, whatever its status",
    "recall_at_5": "share of queries with a right answer among the first five candidates",
    "right_or_adjacent_at_1": "share whose first answer is right or names a place one edge of "
    "the map's place graph from a true place",
    "localized_share": "share answered localized (a tracked frame: localized, with or without "
    "a pose)",
    "uncertain_share": "share not answered confidently: ambiguous, uncertain, not found or too "
    "few features",
    "insufficient_features_share": "share with too few features to search",
    "errors": "queries that could not be read",
    "precision_when_localized": "of the localized answers, the share that is right",
    "false_positive_rate": "confident wrong answers: localized and not right, as a share of all "
    "queries (7-Scenes: localized with a view farther than 0.5 m or 30 degrees from the true "
    "pose, although its place may be right)",
    "false_positive_adjacent_rate": "confident wrong answers naming a place next to a true one",
    "false_positive_elsewhere_rate": "confident wrong answers naming a place farther away",
    "median_latency_ms": "median milliseconds per query, decoding included",
    "place_recall_at_1": "of the answers that name a place, the share naming a true place",
    "view_position_error_{stat}_m": "distance from the query's true position to where the "
    "returned view was taken (how near the matched image is; not the estimated pose's error)",
    "view_rotation_error_median_deg": "angle between the query's true orientation and the "
    "returned view's",
    "pose_share": "share of queries with an estimated metric pose",
    "pose_position_error_{stat}_m": "the estimated pose's position error against the truth "
    "(rmse, mean, std, median, max: evo's APE statistics; the RMSE is evo's headline)",
    "pose_rotation_error_{stat}_deg": "the estimated pose's rotation error against the truth",
    "pose_within_{m}m_{deg}deg": "share of all queries whose estimated pose lies within that "
    "many metres and degrees of the truth (a query without a pose counts as outside)",
    "focal_px_median": "median focal length the poses used or estimated (pixels)",
    "focal_px_range": "smallest and largest such focal length",
    "map_bytes": "bytes of the map the method reads",
    "{status}_frames": "tracked frames answered with that status",
    "streams": "streams tracked (one per clip with --per-sequence)",
    "streams_never_fixed": "streams never localized",
    "frames_to_first_fix": "median frames until a stream's first localized answer",
    "pose_share_after_fix": "share of the frames after the first fix with a pose",
    "pose_step_median_m": "median step of the tracked pose between consecutive frames",
    "pose_jumps_over_{m}m_share": "share of those steps longer than that (jumps)",
    "median_extraction_ms": "median milliseconds of feature extraction per frame",
    "tracked_latency_over_extraction": "a tracked frame's median time over its extraction's",
    "followed_share": "share of frames answered where the belief is, without a whole-map search",
    "followed_latency_over_extraction": "such a frame's median time over its extraction's",
    "kidnap_recovery_frames": "frames after the kidnap splice until a right localized answer",
    "kidnap_wrong_localized": "wrong localized answers before that",
    "kidnap_lost_frames": "frames answered lost after the splice",
    "off_map_frames": "photos of other buildings inserted mid-stream",
    "off_map_localized": "of those, frames answered localized (should be 0)",
    "off_map_stream_recall_at_1": "the stream's recall@1 around the inserted photos",
    "state_bytes": "bytes a tracked stream carries from frame to frame",
}

_PATTERNS = [
    (re.compile("^" + re.sub(r"\\\{[a-z]+\\\}", ".+", re.escape(key)) + "$"), text)
    for key, text in GLOSSARY.items()
    if "{" in key
]


def explain(metric: str) -> str | None:
    """What ``metric`` means, None where the glossary does not say."""
    if metric in GLOSSARY:
        return GLOSSARY[metric]
    return next((text for pattern, text in _PATTERNS if pattern.match(metric)), None)


def glossary_rows(metrics: list[str]) -> list[dict[str, str]]:
    """A table of the glossary's entries for these metrics, each once, in order."""
    rows: dict[str, str] = {}
    for metric in metrics:
        text = explain(metric)
        if text is not None:
            rows.setdefault(metric, text)
    return [{"metric": k, "meaning": v} for k, v in rows.items()]
