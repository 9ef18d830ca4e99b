"""The default's decision: a verdict (status, reason, the contending places) from the evidence
the earlier stages gathered. The answer is built once from it."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from visloc.methods.placevote.options import DecisionOptions
from visloc.types import PlaceScore

Decision = Literal["localized", "ambiguous", "not_found"]


def shows_scene(evidence_inliers: int, options: DecisionOptions) -> bool:
    """The not-found rule: the scene is in the map at all only where some verified image has
    at least ``decision.min_inliers`` inliers, the chance-level floor (docs/results.md §8).
    A pose is estimated, and a followed frame accepted, only past it."""
    return evidence_inliers >= options.min_inliers


def decide(
    score: float, rival: float, view_inliers: int, evidence_inliers: int, options: DecisionOptions
) -> Decision:
    """The answer's status from its evidence: the best place's score and the best competing
    place's, the view's verified inliers and the most any verified image has."""
    if not shows_scene(evidence_inliers, options):
        return "not_found"
    if (
        score < options.min_votes
        or view_inliers < options.min_inliers
        or rival * options.place_ratio > score
    ):
        return "ambiguous"
    return "localized"


@dataclass(frozen=True)
class Evidence:
    """What the decision weighs, over the shortlist's candidate places (index j)."""

    #: Each candidate place's name, score (its neighbourhood's votes) and rival score (the
    #: votes the winner's neighbourhood cannot claim); the best competing place's rival score.
    names: list[str]
    scores: np.ndarray
    rival_scores: np.ndarray
    rival: float
    #: Which candidate places compete with the winner.
    competes: np.ndarray
    winner: int
    #: The view's verified inliers, and the most any verified image has.
    view_inliers: int
    evidence_inliers: int
    #: (candidate place, inliers) of each verified image, in the order they were verified.
    verified: list[tuple[int, int]]


@dataclass(frozen=True)
class Verdict:
    """The decision: a status, why it is not ``localized``, and the contenders when
    ``ambiguous``."""

    status: Decision
    reason: str | None = None
    contenders: list[PlaceScore] | None = None


def judge(evidence: Evidence, options: DecisionOptions) -> Verdict:
    """The verdict on the evidence (:func:`decide`), with its reason and contenders."""
    winner = evidence.winner
    best = float(evidence.scores[winner])
    status = decide(best, evidence.rival, evidence.view_inliers, evidence.evidence_inliers, options)
    if status == "not_found":
        return Verdict(
            status,
            f"nothing in this map agrees with the image: the best view has "
            f"{evidence.evidence_inliers} verified matches (needs {options.min_inliers})",
        )
    if status == "localized":
        return Verdict(status)
    close = [PlaceScore(evidence.names[winner], best)]
    close += [
        PlaceScore(evidence.names[k], float(evidence.rival_scores[k]))
        for k in np.argsort(-evidence.rival_scores, kind="stable")
        if evidence.competes[k] and evidence.rival_scores[k] * options.place_ratio > best
    ]
    # Places whose images verify strongly although no feature told them apart.
    seen = {p.place for p in close}
    for place, inliers in sorted(evidence.verified, key=lambda v: -v[1]):
        name = evidence.names[place]
        if inliers >= options.min_inliers and name not in seen:
            close.append(PlaceScore(name, float(evidence.scores[place])))
            seen.add(name)
    close.sort(key=lambda p: -p.score)  # best first (stable: the winner leads its ties)
    reason = "ambiguous between " + ", ".join(f"{p.place} ({p.score:.1f})" for p in close)
    return Verdict(status, reason, close)
