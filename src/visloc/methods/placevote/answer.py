"""The default's answer, built once from what a path gathered: the search over the whole map
and a followed frame both end in an :class:`Outcome`, and :func:`build_answer` turns either into
the :class:`~visloc.types.Localization` (and :func:`search_evidence` / :func:`followed_evidence`
into what a tracker weighs)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from visloc.geometry.places import assign_to_places
from visloc.methods.base import view_of
from visloc.methods.placevote.decision import Verdict
from visloc.methods.placevote.prepared import PreparedMap
from visloc.methods.placevote.search import ImageMatches
from visloc.methods.placevote.voting import Voted, image_share_of_votes
from visloc.types import CameraPose, Candidate, FrameEvidence, Localization, PlaceScore


@dataclass(frozen=True)
class Verified:
    """One verified image: its position among the images considered and its matches."""

    position: int
    matches: ImageMatches

    @property
    def inliers(self) -> np.ndarray:
        """Which mutual matches agree with the two-view model."""
        return self.matches.inliers

    @property
    def count(self) -> int:
        """How many inliers it has."""
        return int(self.matches.inliers.sum())


@dataclass(frozen=True)
class Outcome:
    """What one path found, ready to be answered: the verdict, the images it considered (by
    position) with the score each ranks by, the verified ones and the view among them, the
    answer's place (its number), score, scored places and pose, and the path's details."""

    verdict: Verdict
    ids: np.ndarray
    image_scores: np.ndarray
    verified: list[Verified]
    view: Verified
    place: int
    score: float
    places: list[PlaceScore]
    camera_pose: CameraPose | None
    details: dict[str, Any] = field(default_factory=dict)

    @property
    def view_id(self) -> int:
        """The view's map image id."""
        return int(self.ids[self.view.position])


@dataclass(frozen=True)
class Region:
    """Verification of the winning place's neighbourhood: its images by votes, each
    shortlisted image's votes, the verified images with their inliers (by position), and the
    view among them."""

    by_votes: np.ndarray
    image_votes: np.ndarray
    verified: list[Verified]
    inliers: dict[int, int]
    view: Verified

    @property
    def evidence(self) -> int:
        """Evidence that the scene is in the map at all: the best verified image anywhere."""
        return max(self.inliers.values())


def pose_place(prepared: PreparedMap, camera_pose: CameraPose | None) -> int | None:
    """For places made from poses, the place whose centre is nearest the camera pose; None
    without a pose or such places."""
    if camera_pose is None or prepared.centres is None:
        return None
    pose = np.asarray(camera_pose.camera_to_world, np.float64)[None]
    return int(assign_to_places(pose, prepared.centres, prepared.heading_weight)[0])


def inside_map(prepared: PreparedMap, camera_pose: CameraPose) -> bool:
    """Whether the camera stands within the box of the map's camera positions (widened by a
    near view's distance)."""
    if prepared.bounds is None:
        return False
    where = np.asarray(camera_pose.position, np.float64)
    return bool(np.all(where >= prepared.bounds[0]) and np.all(where <= prepared.bounds[1]))


def decide_place(
    prepared: PreparedMap,
    scored: int,
    view_id: int,
    camera_pose: CameraPose | None,
    scored_by: str = "vote",
    among_neighbours: bool = False,
) -> tuple[int, dict[str, Any]]:
    """The answer's place and what its details say of it: the best-scored place (``scored_by``
    "vote", or a followed frame's "view"); its neighbour holding the best-verified view where
    ``among_neighbours`` (neighbours do not compete in the vote, so the verification tells
    them apart); unless the pose is verified, stands inside the map and is nearest another
    place (the view can sit just across a place boundary). ``place_from`` says which decided
    ("vote", "view", "verification" or "pose"); where another disagrees, ``scored_place`` or
    ``pose_place`` names it and ``place_note`` says why; ``view_place`` names the view's place
    where it is not the answer's."""
    names = prepared.place_names
    view_place = prepared.place_of[view_id]
    place, said = scored, {"place_from": scored_by}
    if among_neighbours and view_place != scored:
        place, said = (
            view_place,
            {
                "place_from": "verification",
                "scored_place": names[scored],
                "place_note": f"the {scored_by} scored the neighbourhood of {names[scored]} best; "
                f"its best-verified view is in {names[view_place]}",
            },
        )
    at = pose_place(prepared, camera_pose)
    if at is not None and at != place and camera_pose is not None:
        if inside_map(prepared, camera_pose):
            said = {
                "place_from": "pose",
                "scored_place": names[scored],
                "place_note": f"the camera's pose stands in {names[at]}; the {scored_by} "
                f"scored {names[scored]} best",
            }
            place = at
        else:
            said |= {
                "pose_place": names[at],
                "place_note": "the pose lies outside the map's camera positions: the "
                f"{said['place_from']}'s place is answered",
            }
    if view_place != place:
        said["view_place"] = names[view_place]
    return place, said


def ranked_candidates(
    prepared: PreparedMap,
    ids: np.ndarray,
    image_scores: np.ndarray,
    verified: list[Verified],
    view: int,
) -> list[Candidate]:
    """The images considered, ranked: the view, then by score (the best place's images have
    votes), verified images before the others."""
    checked = {v.position: v for v in verified}
    order = sorted(
        range(len(ids)),
        key=lambda k: (k != view, -image_scores[k], k not in checked, k),
    )
    out = []
    for k in order:
        image_id = int(ids[k])
        entry = checked.get(k)
        out.append(
            Candidate(
                image_id=image_id,
                image=prepared.images[image_id].name,
                place=prepared.place_names[prepared.place_of[image_id]],
                score=float(image_scores[k]),
                mutual=None if entry is None else len(entry.matches.query_rows),
                inliers=None if entry is None else entry.count,
            )
        )
    return out


def build_answer(
    outcome: Outcome,
    prepared: PreparedMap,
    *,
    method: str,
    n_features: int,
    top_k: int,
    timings: dict[str, float],
) -> Localization:
    """The answer, built once from the outcome: place, view and pose only where the verdict
    is ``localized`` (the others' best match is their first candidate); the contenders of an
    ambiguous verdict as its places."""
    verdict = outcome.verdict
    candidates = ranked_candidates(
        prepared, outcome.ids, outcome.image_scores, outcome.verified, outcome.view.position
    )
    view_id = outcome.view_id
    view = next(c for c in candidates if c.image_id == view_id)
    localized = verdict.status == "localized"
    return Localization(
        status=verdict.status,
        method=method,
        n_features=n_features,
        place=prepared.place_names[outcome.place] if localized else None,
        score=outcome.score,
        view=view_of(view, prepared.images[view_id].pose) if localized else None,
        camera_pose=outcome.camera_pose if localized else None,
        candidates=candidates[:top_k],
        places=verdict.contenders if verdict.contenders is not None else outcome.places,
        reason=verdict.reason,
        timings=timings,
        details=outcome.details,
    )


def verified_details(
    prepared: PreparedMap, voted: Voted, verified: list[Verified]
) -> list[dict[str, Any]]:
    """Each verified image of a search: its name, place, inliers and its place's score."""
    rows = []
    for v in verified:
        image_id = int(voted.ids[v.position])
        rows.append(
            {
                "image": prepared.images[image_id].name,
                "place": prepared.place_names[prepared.place_of[image_id]],
                "inliers": v.count,
                "place_score": float(voted.scores[voted.image_place[v.position]]),
            }
        )
    return rows


def search_evidence(
    voted: Voted, inliers: dict[int, int], floor: int, outcome: Outcome
) -> FrameEvidence:
    """What a tracker weighs of a search over the map, per shortlisted image, and the
    outcome's view and pose."""
    return FrameEvidence(
        image_ids=voted.ids,
        votes=image_share_of_votes(voted),
        neighbourhood=voted.scores[voted.image_place],
        inliers=np.array([inliers.get(k, -1) for k in range(len(voted.ids))], np.int64),
        inlier_floor=floor,
        view_id=outcome.view_id,
        camera_pose=outcome.camera_pose,
    )


def followed_evidence(counts: np.ndarray, floor: int, outcome: Outcome) -> FrameEvidence:
    """What a tracker weighs of a followed frame: the expected images' inliers, no votes."""
    nothing = np.zeros(len(outcome.ids))
    return FrameEvidence(
        outcome.ids, nothing, nothing, counts, floor, True, outcome.view_id, outcome.camera_pose
    )


def searched_outcome(
    prepared: PreparedMap,
    voted: Voted,
    region: Region,
    verdict: Verdict,
    similarity: np.ndarray,
    camera_pose: CameraPose | None,
    hops: int,
    pose_note: str | None = None,
) -> Outcome:
    """A search's outcome: the verdict on the vote and the verified region, the five best
    places by their neighbourhood's votes; ``pose_note`` says why there is no pose where the
    pose was wanted (details "pose")."""
    names = prepared.place_names
    winner = int(voted.places[voted.winner])
    view_id = int(voted.ids[region.view.position])
    nearby = bool(voted.near[voted.winner][voted.image_place[region.view.position]])
    place, said = decide_place(prepared, winner, view_id, camera_pose, among_neighbours=nearby)
    return Outcome(
        verdict=verdict,
        ids=voted.ids,
        image_scores=region.image_votes,
        verified=region.verified,
        view=region.view,
        place=place,
        score=float(voted.scores[voted.winner]),
        places=[
            PlaceScore(names[int(voted.places[k])], float(voted.scores[k]))
            for k in voted.ranked[:5]
        ],
        camera_pose=camera_pose,
        details={
            "shortlist": len(voted.ids),
            "hops": hops,
            "voters": int((voted.votes.voter_place >= 0).sum()),
            "view_inliers": region.inliers[region.view.position],
            "evidence_inliers": region.evidence,
            "verified": verified_details(prepared, voted, region.verified),
            "rival_score": voted.rival,
            "retrieval_top_similarity": float(similarity[0]) if len(similarity) else 0.0,
        }
        | said
        | ({"pose": pose_note} if pose_note else {}),
    )


def followed_outcome(
    prepared: PreparedMap,
    ids: np.ndarray,
    counts: np.ndarray,
    view: Verified,
    verified: list[Verified],
    camera_pose: CameraPose | None,
    matched_by: str = "verification",
) -> Outcome:
    """A followed frame's outcome: localized at the view, scored by its inliers; its details
    say how the expected images were matched ("verification" or "projection")."""
    view_id = int(ids[view.position])
    seen_in = prepared.place_of[view_id]
    place, said = decide_place(prepared, seen_in, view_id, camera_pose, "view")
    score = float(counts[view.position])
    return Outcome(
        verdict=Verdict("localized"),
        ids=ids,
        image_scores=counts,
        verified=verified,
        view=view,
        place=place,
        score=score,
        places=[PlaceScore(prepared.place_names[seen_in], score)],
        camera_pose=camera_pose,
        details={
            "followed": len(ids),
            "matched_by": matched_by,
            "shortlist": len(ids),
            "view_inliers": int(counts[view.position]),
            "evidence_inliers": int(counts[view.position]),
        }
        | said,
    )
