"""Guided matching, as ORB-SLAM's tracking does it: the map points a predicted pose expects
are projected into the query, and each is compared only with the query features within a
window around its projection — a few candidates a point instead of every query feature, and
no two-view model, since the window has already done what the model's check would.

Distances are on the unit rows' scale for both kinds of feature (a binary feature's packed
bits by popcount, ``4 H / bits``; a float feature's unit rows by their squared distance), so
one ratio test and one ceiling serve both.
"""

from __future__ import annotations

import numpy as np

from visloc.features.bits import as_words
from visloc.matching.hamming import unit_sqdist
from visloc.matching.places import MAX_SQDIST

#: The ceiling on a guided match's distance: ORB-SLAM's TH_HIGH, 100 of 256 bits, over the
#: chance level of 128 bits — 0.78 of :data:`MAX_SQDIST` on the unit rows' scale.
GUIDED_MAX_SQDIST = MAX_SQDIST * 100.0 / 128.0
#: At most this many candidate pairs a window search (~20 bytes each while it runs): a real
#: frame's are ~150,000; a query whose features crowd where every map point falls gets none,
#: and its frame is searched the bounded ways instead.
MAX_WINDOW_CANDIDATES = 2_000_000


def window_pairs(
    projected: np.ndarray, keypoints: np.ndarray, radius_px: float
) -> tuple[np.ndarray, np.ndarray]:
    """Every (point, keypoint) pair whose pixels (N, 2) and (M, 2) lie within
    ``radius_px``, grouped by point in order (NaN points, and points farther than that
    outside the keypoints' box, pair with nothing).

    The keypoints are binned on a grid of ``radius_px`` cells; a point's candidates are the
    keypoints of the 3 x 3 cells around its own, then the distance decides. More candidates
    than :data:`MAX_WINDOW_CANDIDATES`: no pairs (the cost stays bounded)."""
    if len(keypoints) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    low, high = keypoints.min(axis=0) - radius_px, keypoints.max(axis=0) + radius_px
    inside = np.isfinite(projected).all(axis=1)
    inside[inside] &= ((projected[inside] >= low) & (projected[inside] <= high)).all(axis=1)
    finite = np.flatnonzero(inside)
    if len(finite) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    # A margin of one cell around the box of points kept: every neighbour is on the grid.
    origin = low - radius_px
    key_cell = ((keypoints - origin) // radius_px).astype(np.intp)
    columns, rows = (int(v) + 2 for v in (high - origin) // radius_px)
    key_index = key_cell[:, 1] * columns + key_cell[:, 0]
    by_cell = np.argsort(key_index, kind="stable")
    bounds = np.searchsorted(key_index[by_cell], np.arange(rows * columns + 1))
    cell = ((projected[finite] - origin) // radius_px).astype(np.intp)
    # The 3 x 3 cells around each point: every point lies inside the grid's margin, so all
    # nine are on it.
    around = (np.arange(-1, 2)[:, None] * columns + np.arange(-1, 2)[None, :]).ravel()
    neighbour = (cell[:, 1] * columns + cell[:, 0])[:, None] + around[None, :]
    start = bounds[neighbour].ravel()
    count = bounds[neighbour + 1].ravel() - start
    total = int(count.sum())
    if total == 0 or total > MAX_WINDOW_CANDIDATES:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    # Each (point, cell) range of the sorted keypoints, expanded in place.
    offsets = np.arange(total) - np.repeat(np.cumsum(count) - count, count)
    candidate = by_cell[np.repeat(start, count) + offsets]
    point = np.repeat(np.repeat(finite, 9), count)
    # Coordinates gathered from contiguous columns: a fraction of a gather of (n, 2) rows.
    px, py, kx, ky = (np.ascontiguousarray(c) for c in (*projected.T, *keypoints.T))
    gap_x = px[point] - kx[candidate]
    gap_y = py[point] - ky[candidate]
    near = gap_x * gap_x + gap_y * gap_y <= radius_px * radius_px
    return point[near], candidate[near]


def pair_sqdist(
    map_rows: np.ndarray, query_rows: np.ndarray, points: np.ndarray, columns: np.ndarray
) -> np.ndarray:
    """Distances of the pairs (map row ``points[k]``, query row ``columns[k]``) on the unit
    rows' scale: packed uint8 rows by popcount, float unit rows by squared distance."""
    if map_rows.dtype == np.uint8:
        n_bytes = map_rows.shape[1]
        map_rows, query_rows = as_words(map_rows), as_words(query_rows)
        bits = np.zeros(len(points), np.int32)
        for word in range(map_rows.shape[1]):  # 4 words of TEBLID-256, not the descriptors
            bits += np.bitwise_count(map_rows[points, word] ^ query_rows[columns, word])
        return unit_sqdist(bits, n_bytes)
    difference = map_rows[points].astype(np.float32) - query_rows[columns].astype(np.float32)
    return np.einsum("ij,ij->i", difference, difference)


def guided_matches(
    projected: np.ndarray,
    map_rows: np.ndarray,
    keypoints: np.ndarray,
    query_rows: np.ndarray,
    *,
    radius_px: float,
    ratio_squared: float,
    max_sqdist: float = GUIDED_MAX_SQDIST,
) -> tuple[np.ndarray, np.ndarray]:
    """(map row, query row) matches: each projected map point's nearest query feature within
    ``radius_px`` of its projection, kept when it is under ``max_sqdist`` and passes the ratio
    test against the second nearest in the window (where there is one); a query feature
    claimed by several points goes to the nearest (the first of equals)."""
    points, columns = window_pairs(projected, keypoints[:, :2], radius_px)
    if len(points) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    distance = pair_sqdist(map_rows, query_rows, points, columns)
    # Pairs come grouped by point: each group's nearest and second nearest by reductions,
    # no sort (the first of equal distances in the group's order wins).
    first = np.flatnonzero(np.r_[True, points[1:] != points[:-1]])
    size = np.diff(np.r_[first, len(points)])
    best = np.minimum.reduceat(distance, first)
    at_best = np.flatnonzero(distance == np.repeat(best, size))
    winner = at_best[np.searchsorted(at_best, first)]
    others = distance.copy()
    others[winner] = np.inf
    second = np.minimum.reduceat(others, first)
    keep = (best <= max_sqdist) & (best < ratio_squared * second)
    chosen_points, chosen_columns, chosen = points[winner][keep], columns[winner][keep], best[keep]
    # One map point per query feature: the nearest.
    by_column = np.lexsort((chosen, chosen_columns))
    chosen_points, chosen_columns = chosen_points[by_column], chosen_columns[by_column]
    unique = np.r_[True, chosen_columns[1:] != chosen_columns[:-1]]
    return chosen_points[unique], chosen_columns[unique]
