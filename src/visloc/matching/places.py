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

from dataclasses import dataclass

import numpy as np

#: The largest squared distance between two RootSIFT descriptors (unit, non-negative).
MAX_SQDIST = 2.0


def nearest_in_images(
    query: np.ndarray, images: list[np.ndarray], *, block: int = 40_000
) -> np.ndarray:
    """Each query row's smallest squared distance to every image's rows: (N, K), with
    ``MAX_SQDIST`` for an empty image.

    Unit descriptors (RootSIFT): ``|a - b|² = 2 - 2 a·b``, so one matrix product per block of
    images gives every distance, and one segmented maximum gives each image's nearest.
    """
    n, k = len(query), len(images)
    similarity = np.full((n, k), -1.0, np.float32)
    q = np.ascontiguousarray(query, np.float32)
    sizes = np.array([len(i) for i in images], np.int64)
    start = 0
    while start < k:
        stop, columns = start, 0
        while stop < k and (stop == start or columns + sizes[stop] <= block):
            columns += sizes[stop]
            stop += 1
        present = [j for j in range(start, stop) if sizes[j]]
        if present and n:
            products = q @ np.concatenate([images[j] for j in present]).T
            offsets = np.concatenate([[0], np.cumsum(sizes[present])[:-1]])
            similarity[:, present] = np.maximum.reduceat(products, offsets, axis=1)
        start = stop
    return np.where(similarity < -0.5, MAX_SQDIST, np.maximum(2.0 - 2.0 * similarity, 0.0))


def nearest_in_images_by_cells(
    query: np.ndarray,
    query_cells: np.ndarray,
    images: list[np.ndarray],
    image_cells: list[np.ndarray],
) -> np.ndarray:
    """Like :func:`nearest_in_images` (the (N, K) smallest squared distances), but each query
    row is compared only with the map rows in one of its ``query_cells`` (N, m): the m nearest
    top words of a vocabulary tree, whose partition keeps almost every true nearest neighbour
    in one of them. One small matrix product per cell instead of one over every row."""
    n, k = len(query), len(images)
    if n == 0 or k == 0 or not any(len(i) for i in images):
        return np.full((n, k), MAX_SQDIST, np.float32)
    rows = np.concatenate(images).astype(np.float32, copy=False)
    row_image = np.repeat(np.arange(k), [len(i) for i in images])
    row_cell = np.concatenate([np.asarray(c, np.int64) for c in image_cells])
    # Map rows grouped by cell, and within a cell by image: segments of one (cell, image).
    order = np.lexsort((row_image, row_cell))
    row_cell, row_image, rows = row_cell[order], row_image[order], rows[order]
    change = np.flatnonzero((np.diff(row_cell) != 0) | (np.diff(row_image) != 0)) + 1
    segment_starts = np.concatenate([[0], change])
    segment_cell = row_cell[segment_starts]
    segment_image = row_image[segment_starts]
    cell_first = np.searchsorted(segment_cell, np.arange(segment_cell.max() + 2))
    # Query rows grouped by the cells they search.
    m = query_cells.shape[1]
    flat_rows = np.repeat(np.arange(n), m)
    flat_cells = query_cells.ravel()
    by_cell = np.argsort(flat_cells, kind="stable")
    flat_rows, flat_cells = flat_rows[by_cell], flat_cells[by_cell]
    q_bounds = np.searchsorted(flat_cells, np.arange(segment_cell.max() + 2))
    # Products in float64, rounded to float32 after: each distance then does not depend on
    # which other images share its block (BLAS picks kernels by shape, and float32 sums in
    # another order differ in the last bit), so map shards reproduce one process exactly.
    q = np.asarray(query, np.float64)
    out_rows, out_images, out_values = [], [], []
    for cell in np.unique(segment_cell):
        qa, qb = q_bounds[cell], q_bounds[cell + 1]
        if qa == qb:
            continue
        members = flat_rows[qa:qb]
        sa, sb = cell_first[cell], cell_first[cell + 1]
        starts = segment_starts[sa:sb]
        end = segment_starts[sb] if sb < len(segment_starts) else len(rows)
        block = q[members] @ rows[starts[0] : end].astype(np.float64).T  # (|Q_c|, |M_c|)
        nearest = np.maximum.reduceat(block, starts - starts[0], axis=1)
        out_values.append(nearest.astype(np.float32).ravel())
        out_rows.append(np.repeat(members, sb - sa))
        out_images.append(np.tile(segment_image[sa:sb], len(members)))
    similarity = np.full(n * k, -1.0, np.float32)
    if out_values:
        flat = np.concatenate(out_rows) * k + np.concatenate(out_images)
        np.maximum.at(similarity, flat, np.concatenate(out_values))
    similarity = similarity.reshape(n, k)
    return np.where(similarity < -0.5, MAX_SQDIST, np.maximum(2.0 - 2.0 * similarity, 0.0))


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


def neighbourhoods(n_places: int, edges: list[tuple[int, int]], hops: int) -> list[frozenset[int]]:
    """For each place, the places within ``hops`` edges of it (itself included)."""
    adjacent: list[set[int]] = [set() for _ in range(n_places)]
    for a, b in edges:
        adjacent[a].add(b)
        adjacent[b].add(a)
    found = []
    for place in range(n_places):
        reached, frontier = {place}, {place}
        for _ in range(hops):
            frontier = {n for p in frontier for n in adjacent[p]} - reached
            reached |= frontier
        found.append(frozenset(reached))
    return found


def competitors(places: np.ndarray, near: list[frozenset[int]]) -> np.ndarray:
    """(P, P) bool for candidate places (map place numbers ``places``): True where place j
    competes with place i, i.e. is not within i's neighbourhood."""
    return np.array([[int(b) not in near[int(a)] for b in places] for a in places], dtype=bool)
