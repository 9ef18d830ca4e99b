"""The default's place-level vote over the shortlist: each query feature's nearest neighbour
in every shortlisted image votes for a place when its match there is clearly closer than in any
competing place; a place's score sums its neighbourhood's votes, and a rival place keeps only
the votes the winner's neighbourhood cannot claim."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from visloc.matching.places import PlaceVotes, competitors, place_votes

if TYPE_CHECKING:
    from scipy import sparse


@dataclass
class Voted:
    """Place-level voting over the shortlist (positions k; candidate places j)."""

    ids: np.ndarray  # the shortlist's image ids
    best: np.ndarray  # (query features, k) nearest distances
    votes: PlaceVotes
    places: np.ndarray  # j -> the map's place number
    image_place: np.ndarray  # k -> j
    competes: np.ndarray  # (j, j): the places compete
    near: np.ndarray  # (j, j): within each other's neighbourhood
    scores: np.ndarray  # j -> its neighbourhood's votes
    ranked: np.ndarray  # j by score
    winner: int
    rival_scores: np.ndarray  # j -> the votes the winner's neighbourhood cannot claim

    @property
    def rival(self) -> float:
        """The best competing place's rival score (0 without competitors)."""
        rivals = self.rival_scores[self.competes[self.winner]]
        return float(rivals.max()) if len(rivals) else 0.0


def vote(
    ids: np.ndarray,
    best: np.ndarray,
    map_places: np.ndarray,
    reach: sparse.csr_matrix,
    ratio_squared: float,
) -> Voted:
    """The vote from each query feature's nearest distance in each shortlisted image
    (``best``), the images' places (``map_places``) and which places reach each other."""
    places, image_place = np.unique(map_places, return_inverse=True)
    competes = competitors(places, reach)
    votes = place_votes(best, image_place, competes, ratio_squared)
    near = ~competes  # a place's neighbourhood among the candidates (itself included)
    scores = near.astype(np.float64) @ votes.votes
    ranked = np.argsort(-scores, kind="stable")
    winner = int(ranked[0])
    own = near[winner].astype(np.float64)
    rival_scores = near.astype(np.float64) @ (votes.votes * (1.0 - own))
    return Voted(
        ids, best, votes, places, image_place, competes, near, scores, ranked, winner, rival_scores
    )


def votes_per_image(voted: Voted, region: np.ndarray) -> np.ndarray:
    """Per shortlisted image: the voting features whose nearest image (within the place they
    voted for) is this one; 0 outside ``region`` (shortlist positions)."""
    voter_place, best, image_place = voted.votes.voter_place, voted.best, voted.image_place
    counts = np.zeros(best.shape[1])
    voting = np.flatnonzero(voter_place >= 0)
    if len(voting) == 0:
        return counts
    masked = np.where(image_place[None, :] == voter_place[voting, None], best[voting], np.inf)
    np.add.at(counts, masked.argmin(axis=1), 1.0)
    counts[np.setdiff1d(np.arange(len(counts)), region)] *= 0.0
    return counts


def image_share_of_votes(voted: Voted) -> np.ndarray:
    """Per shortlisted image: its place's own votes, shared among the place's images by where
    the voting features found their nearest match (what a tracker weighs per image)."""
    counts = votes_per_image(voted, np.arange(len(voted.ids)))
    per_place = np.bincount(voted.image_place, weights=counts, minlength=len(voted.places))
    share = counts / np.maximum(per_place[voted.image_place], 1.0)
    return voted.votes.votes[voted.image_place] * share
