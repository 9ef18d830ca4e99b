"""Binary descriptors matched as bits: Hamming distances by popcount (faiss' SIMD kernels) on
the packed uint8 rows as they are stored — 32 bytes a TEBLID-256 descriptor, where its unit
rows (:func:`visloc.features.orb.binary_unit_rows`) take 1 KiB and a float matrix product.

Every distance is given back on the unit rows' scale, ``4 H / bits`` — exactly the squared
distance of the ±1/√bits rows, without their float rounding — so the place-level ratio test,
the mutual ratio test and :data:`visloc.matching.places.MAX_SQDIST` (chance level, half the
bits differing) keep their meaning for a binary feature. Integer distances: the same image
gives the same distances in any block, any shard.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from visloc.features.bits import hamming_distances
from visloc.matching.cells import CellRows, cell_arena, image_blocks, search_cells
from visloc.matching.nn import Neighbours, mutual_mask
from visloc.matching.places import MAX_SQDIST

#: At most this many distance entries (int32) at once.
BLOCK_ENTRIES = 4_000_000


def unit_sqdist(distances: np.ndarray, n_bytes: int) -> np.ndarray:
    """Hamming distances as the unit rows' squared distances, ``4 H / bits`` (float32)."""
    return np.multiply(distances, np.float32(4.0 / (8 * n_bytes)), dtype=np.float32)


def nearest_in_images(
    query: np.ndarray, images: Sequence[np.ndarray], *, block: int = 40_000
) -> np.ndarray:
    """Each packed query row's smallest distance to every image's packed rows, on the unit
    rows' scale: (N, K), ``MAX_SQDIST`` for an empty image (as
    :func:`visloc.matching.places.nearest_in_images` for float rows)."""
    best = np.full((len(query), len(images)), -1, np.int32)
    for present, offsets in image_blocks(images, block):
        if len(query):
            distances = hamming_distances(query, np.concatenate([images[j] for j in present]))
            best[:, present] = np.minimum.reduceat(distances, offsets, axis=1)
    return _with_empty(best, query.shape[1])


def nearest_in_images_by_cells(
    query: np.ndarray, query_cells: np.ndarray, images: Sequence[CellRows]
) -> np.ndarray:
    """Like :func:`nearest_in_images`, but each query row is compared only with the map rows
    in one of its ``query_cells`` (N, m) (as the float path's
    :func:`visloc.matching.places.nearest_in_images_by_cells`)."""
    n, k = len(query), len(images)
    if n == 0 or k == 0 or not any(len(image.rows) for image in images):
        return np.full((n, k), MAX_SQDIST, np.float32)
    best = search_cells(
        query, query_cells, cell_arena(images), k, hamming_distances, np.minimum, _smallest
    )
    return _with_empty(best, query.shape[1])


def _smallest(per_entry: np.ndarray) -> np.ndarray:
    """Each query row's smallest distance over its m cells (-1, nothing compared, counts as
    the worst; -1 where no cell compared anything)."""
    worst = np.iinfo(np.int32).max
    best = np.where(per_entry < 0, worst, per_entry).min(axis=1)
    return np.where(best == worst, -1, best)


def _with_empty(best: np.ndarray, n_bytes: int) -> np.ndarray:
    """Smallest Hamming distances on the unit rows' scale, at most ``MAX_SQDIST``: nothing
    compared (-1), and anything past chance level (more than half the bits differ), is
    chance level — as the float path gives it."""
    unit = np.minimum(unit_sqdist(best, n_bytes), np.float32(MAX_SQDIST))
    return np.where(best < 0, np.float32(MAX_SQDIST), unit).astype(np.float32)


def mutual_matches(
    a: np.ndarray, b: np.ndarray, ratio_squared: float
) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs (rows of a, rows of b) of the mutual ratio-test matches of packed rows:
    ``ratio_squared`` a threshold on the unit rows' squared distances, as the float path's."""
    if len(a) < 2 or len(b) < 2:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    # Each direction searched along the rows of its own distance matrix: numpy's argmin down
    # the columns of one matrix costs more than a second popcount matrix (1.8x on 1000 x 3000).
    n_bytes = a.shape[1]
    forward = _two_nearest(hamming_distances(a, b), n_bytes)
    reverse = _two_nearest(hamming_distances(b, a), n_bytes)
    rows = np.flatnonzero(mutual_mask(forward, reverse, ratio_squared))
    return rows, forward.index[rows]


def _two_nearest(distances: np.ndarray, n_bytes: int) -> Neighbours:
    """Each row's nearest and second-nearest entries of an integer Hamming distance matrix
    (the first of equal ones, as :func:`visloc.matching.nn.two_nearest` takes it), their
    distances on the unit rows' scale."""
    best = distances.argmin(axis=1)
    rows = np.arange(len(distances))
    best_distance = distances[rows, best].copy()
    distances[rows, best] = np.iinfo(distances.dtype).max
    second = distances.min(axis=1)
    distances[rows, best] = best_distance
    pair = unit_sqdist(np.stack([best_distance, second], axis=1), n_bytes)
    return Neighbours(best.astype(np.int64), pair)
