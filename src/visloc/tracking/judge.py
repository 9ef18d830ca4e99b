"""The tracker's judgements as pure functions beside :mod:`visloc.tracking.belief`: whether a
frame's own search supports the tracked image, the stream's status, whether the frame's own
answer agrees with the tracked one (and so lends it its pose), and the state after a fold."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from visloc.geometry.places import NEAR_METRES
from visloc.tracking.belief import Estimate, TrackingOptions, background, image_rows, scores
from visloc.tracking.state import TrackState, TrackStatus
from visloc.types import CameraPose, FrameEvidence, Localization


def supports(
    evidence: FrameEvidence, positions: dict[int, int], position: int, options: TrackingOptions
) -> bool:
    """Whether the frame's own search verified an image within the answer's window
    (``position`` in capture order) with at least the chance-level floor of inliers, or scored
    one more than ``support_votes`` above the shortlist's background."""
    rows = image_rows(evidence, positions)
    near = (rows >= 0) & (np.abs(rows - position) <= options.window)
    level = background(evidence, options) + options.support_votes
    standing = scores(evidence, options) > level
    return bool((near & (evidence.verified | standing)).any())


def behind_one_image(found: Estimate, options: TrackingOptions) -> bool:
    """Whether the belief stands behind one image (and not off the map)."""
    return found.mass >= options.localized_mass and found.off_map < 0.5


def judge(
    state: TrackState, found: Estimate, unsupported: int, options: TrackingOptions
) -> tuple[TrackStatus, bool, int]:
    """The status, whether the stream has had its fix, and frames in a row without one."""
    recent = options.support_frames == 0 or unsupported < options.support_frames
    behind = behind_one_image(found, options) and recent
    if not state.fixed:
        return ("localized", True, 0) if behind else ("initializing", False, 0)
    if behind:
        return "localized", True, 0
    below = state.below + 1
    lost = below >= options.lost_after or found.off_map >= 0.5
    return ("lost" if lost else "ambiguous"), True, below


def near_view(own_pose: CameraPose | None, view_pose: np.ndarray | None) -> bool:
    """Whether the frame's own pose lies within :data:`NEAR_METRES` of the tracked view's
    (the distance of :func:`~visloc.geometry.places.view_is_near` alone: a pose whose heading
    differs from the view's still agrees with the tracked place)."""
    if own_pose is None or view_pose is None:
        return False
    where = np.asarray(own_pose.position, np.float64)
    return float(np.linalg.norm(where - np.asarray(view_pose)[:3, 3])) <= NEAR_METRES


@dataclass(frozen=True)
class OwnMatch:
    """The frame's own best match, whatever its answer's status: the answer's place (None
    unless localized), the view's row in capture order (-1: none, or not a map image) and the
    pose estimated from it."""

    place: str | None
    row: int
    pose: CameraPose | None


def own_match(
    answer: Localization, evidence: FrameEvidence | None, positions: dict[int, int]
) -> OwnMatch:
    """The frame's own best match from its evidence (which keeps the view and pose of an
    answer that is not localized), else its answer."""
    view_id = evidence.view_id if evidence is not None else None
    if view_id is None and answer.view is not None:
        view_id = answer.view.image_id
    pose = evidence.camera_pose if evidence is not None else answer.camera_pose
    row = -1 if view_id is None else positions.get(view_id, -1)
    return OwnMatch(answer.place, row, pose)


def agrees(
    own: OwnMatch,
    tracked_place: str,
    tracked_row: int,
    view_pose: np.ndarray | None,
    window: int,
) -> bool:
    """Whether the frame's own best match agrees with the tracked image (at ``tracked_row`` in
    capture order): the same place, a view within the window, or a pose near the tracked
    view."""
    return own.row >= 0 and (
        own.place == tracked_place
        or abs(own.row - tracked_row) <= window
        or near_view(own.pose, view_pose)
    )


def folded(
    state: TrackState,
    belief: np.ndarray,
    off_map: float,
    judged: tuple[TrackStatus, bool, int],
    *,
    timestamp: float | None,
    unsupported: int,
    evidence: FrameEvidence | None,
) -> TrackState:
    """The state after one frame was folded in."""
    _status, fixed, below = judged
    verified = evidence is not None and bool(evidence.verified.any())
    return replace(
        state,
        belief=belief.astype(np.float32),  # the state's stated size: 4 bytes an entry
        off_map=off_map,
        frames=state.frames + 1,
        fixed=fixed,
        below=below,
        timestamp=timestamp if timestamp is not None else state.timestamp,
        unsupported=unsupported,
        verified_frames=state.verified_frames + int(verified),
        observed_frames=state.observed_frames + int(evidence is not None),
    )


def unposed_reason(answer: Localization, own: OwnMatch) -> str:
    """Why a localized frame of a map with 3-D has no pose: its own search found none (its
    details' or answer's reason), or its pose belongs to another view than the tracked one."""
    if own.pose is None:
        why = answer.details.get("pose") or answer.reason or "no pose fits its matches"
        return f"the frame's own search gave no pose: {why}"
    return "the frame's own pose is of another part of the map than the tracked view"
