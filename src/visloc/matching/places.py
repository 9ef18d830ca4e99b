"""Place-level matching: each query feature's nearest neighbour in every candidate image,
then a ratio test between places rather than between two descriptors.

A query feature votes for place p only when its best match in p is clearly closer than its
best match in any *competing* place: ``d_p² < ratio² x d_other²``. Repeated architecture — the
same exit sign, door and lift on every floor of a tower — matches well in several places and
so votes for none; what is unique to one place (signage, posters, furniture) votes for it. A
vote weighs ``log(d_other² / d_p²)``: a feature that tells the places apart by a wide margin
counts more than one that barely passes.

Places that are neighbours in the map (within a few hops of the place graph: the next image
of a corridor, the next pose cluster of a room) do not compete: they show the same scene.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from visloc.features.registry import UnitRows
from visloc.matching.cells import (
    SCALE,
    CellRows,
    cell_arena,
    image_blocks,
    search_cells,
)

if TYPE_CHECKING:
    from scipy import sparse

#: The squared distance of two orthogonal unit rows: the largest between two RootSIFT
#: descriptors (non-negative), and a binary descriptor's chance level (half its bits differ).
#: Also what an image with nothing to compare gives.
MAX_SQDIST = 2.0

_SIMILARITY_PER_UNIT = np.float32(1.0 / SCALE**2)


def quantize(unit: np.ndarray) -> np.ndarray:
    """Unit descriptor rows (RootSIFT's, or a binary descriptor's ±1/√bits) as the
    integer-valued float32 rows matched here."""
    scaled = np.multiply(unit, np.float32(SCALE), dtype=np.float32)
    return np.rint(scaled, out=scaled)


def matchable_rows(descriptors: np.ndarray, unit_rows: UnitRows) -> np.ndarray:
    """Stored descriptors as the rows matched here: :func:`quantize` of their unit rows, with
    the scale folded into the normalisation (a map image's rows on a cache miss)."""
    scaled = unit_rows(descriptors, SCALE)
    return np.rint(scaled, out=scaled)


def matchable_unit(descriptors: np.ndarray, unit_rows: UnitRows) -> np.ndarray:
    """Stored descriptors as unit rows rounded exactly as :func:`matchable_rows` rounds them
    (the values :meth:`CellRows.in_feature_order` gives back), in feature order."""
    rows = matchable_rows(descriptors, unit_rows)
    return np.divide(rows, np.float32(SCALE), out=rows)


def _sqdist(products: np.ndarray) -> np.ndarray:
    """Squared distances from the largest integer products (-1: nothing compared)."""
    similarity = products * _SIMILARITY_PER_UNIT
    return np.where(products < 0, MAX_SQDIST, np.maximum(2.0 - 2.0 * similarity, 0.0)).astype(
        np.float32
    )


def nearest_in_images(
    query: np.ndarray, images: Sequence[np.ndarray], *, block: int = 40_000
) -> np.ndarray:
    """Each row of ``query`` (unit descriptors)'s smallest squared distance to every image's
    rows (from :func:`quantize`): (N, K), with ``MAX_SQDIST`` for an empty image.

    Unit descriptors: ``|a - b|² = 2 - 2 a·b``, so one matrix product per block of images
    gives every distance, and one segmented maximum gives each image's nearest.
    """
    best = np.full((len(query), len(images)), -1.0, np.float32)
    q = quantize(query)
    for present, offsets in image_blocks(images, block):
        if len(q):
            products = q @ np.concatenate([images[j] for j in present], dtype=np.float32).T
            best[:, present] = np.maximum.reduceat(products, offsets, axis=1)
    return _sqdist(best)


def nearest_in_images_by_cells(
    query: np.ndarray, query_cells: np.ndarray, images: Sequence[CellRows]
) -> np.ndarray:
    """Like :func:`nearest_in_images` (the (N, K) smallest squared distances), but each query
    row is compared only with the map rows in one of its ``query_cells`` (N, m): the m nearest
    top words of a vocabulary tree, whose partition keeps almost every true nearest neighbour
    in one of them. One small matrix product per cell instead of one over every row; an
    image's best row in the cell is a running maximum over the cell's levels
    (:class:`CellArena`), each a contiguous block."""
    n, k = len(query), len(images)
    if n == 0 or k == 0 or not any(len(image.rows) for image in images):
        return np.full((n, k), MAX_SQDIST, np.float32)
    products = search_cells(
        quantize(query), query_cells, cell_arena(images), k, _products, np.maximum, _largest
    )
    return _sqdist(products)


def _products(cell_rows: np.ndarray, q: np.ndarray) -> np.ndarray:
    return cell_rows.astype(np.float32) @ q.T  # exact (see SCALE)


def _largest(per_entry: np.ndarray) -> np.ndarray:
    """Each query row's largest product over its m cells (-1: none there)."""
    return per_entry.max(axis=1)


@dataclass(frozen=True)
class PlaceVotes:
    """The outcome of place-level matching for one query."""

    #: Weighted votes per place (the candidates' places, numbered 0..P-1).
    votes: np.ndarray
    #: The place each query feature voted for (-1: it voted for none).
    voter_place: np.ndarray
    #: Each query feature's best squared distance in its voted place (NaN if none).
    best_sqdist: np.ndarray


def place_votes(
    best: np.ndarray,
    image_place: np.ndarray,
    competes: np.ndarray,
    ratio_squared: float,
) -> PlaceVotes:
    """Votes of query features for places.

    ``best`` (N, K): each feature's smallest squared distance in each candidate image;
    ``image_place`` (K,): the place (0..P-1) of each candidate; ``competes`` (P, P): whether
    place j competes with place i (False on the diagonal and for map neighbours).
    """
    n_places = len(competes)
    per_place = np.full((len(best), n_places), MAX_SQDIST, np.float32)
    for place in range(n_places):
        columns = np.flatnonzero(image_place == place)
        if len(columns):
            per_place[:, place] = best[:, columns].min(axis=1)
    winner = per_place.argmin(axis=1)
    nearest = per_place[np.arange(len(best)), winner]
    rivals = np.where(competes[winner], per_place, np.inf).min(axis=1)
    rivals = np.minimum(rivals, MAX_SQDIST)
    passed = nearest < ratio_squared * rivals
    weight = np.log(rivals[passed] / np.maximum(nearest[passed], 1e-6))
    votes = np.bincount(winner[passed], weights=weight, minlength=n_places)
    voter = np.where(passed, winner, -1)
    return PlaceVotes(votes, voter, np.where(passed, nearest, np.nan))


#: Place pairs within reach (both ways, each place with itself) a neighbourhood may hold:
#: a densely linked graph has up to n² of them.
MAX_REACH_PAIRS = 2_000_000


def reach_steps(
    n_places: int, edges: list[tuple[int, int]], *, max_pairs: int = MAX_REACH_PAIRS
) -> Iterator[sparse.csr_matrix]:
    """The places within 1, 2, ... edges of each place (itself included), as 0/1 sparse
    matrices: one sparse product of the whole graph per step, the same matrix again once
    nothing new is reached (take as many as wanted). Ends where the next would hold more than
    ``max_pairs`` entries (a densely linked graph has up to n² of them)."""
    from scipy import sparse

    a, b = np.asarray(edges, np.int64).reshape(-1, 2).T
    step = sparse.coo_matrix(
        (
            np.ones(2 * len(a) + n_places, np.int32),
            (np.r_[a, b, :n_places], np.r_[b, a, :n_places]),
        ),
        shape=(n_places, n_places),
    ).tocsr()
    step.data[:] = 1
    reach = sparse.identity(n_places, dtype=np.int32, format="csr")
    while True:
        wider = reach @ step
        wider.data[:] = 1
        if wider.nnz > max_pairs:
            return
        if wider.nnz == reach.nnz:  # the whole graph is covered: no further step changes it
            yield from itertools.repeat(wider)
        reach = wider
        yield reach


def place_reach(
    n_places: int, edges: list[tuple[int, int]], hops: int, *, max_pairs: int = MAX_REACH_PAIRS
) -> tuple[sparse.csr_matrix, int]:
    """Which places lie within ``hops`` edges of each other (itself included): an (n, n) 0/1
    sparse matrix, and the hops it covers — fewer than asked where reaching further would
    hold more than ``max_pairs`` entries."""
    from scipy import sparse

    reach = sparse.identity(n_places, dtype=np.int32, format="csr")
    covered = 0
    for wider in itertools.islice(reach_steps(n_places, edges, max_pairs=max_pairs), hops):
        reach, covered = wider, covered + 1
    return reach, covered


def place_distances(
    n_places: int,
    edges: list[tuple[int, int]],
    max_hops: int,
    *,
    max_pairs: int = MAX_REACH_PAIRS,
) -> list[tuple[np.ndarray, np.ndarray]]:
    """The place pairs (a, b), a < b, exactly h edges apart, for h = 1, 2, ... (entry h - 1).
    Stops before ``max_hops`` (fewer entries) where the pairs within reach, both ways and
    each place with itself, would exceed ``max_pairs``, and where nothing is further."""
    from scipy import sparse

    found = []
    reach = sparse.identity(n_places, dtype=np.int32, format="csr")
    steps = reach_steps(n_places, edges, max_pairs=max_pairs)
    for wider in itertools.islice(steps, max_hops):
        if wider.nnz == reach.nnz:
            break  # nothing is further away
        new = (wider - reach).tocoo()
        keep = (new.data > 0) & (new.row < new.col)
        found.append((new.row[keep].astype(np.int64), new.col[keep].astype(np.int64)))
        reach = wider
    return found


def competitors(places: np.ndarray, reach: sparse.csr_matrix) -> np.ndarray:
    """(P, P) bool for candidate places (distinct map place numbers ``places``): True where
    place j competes with place i, i.e. is not within reach of i (:func:`place_reach`)."""
    return reach[places][:, places].toarray() == 0
