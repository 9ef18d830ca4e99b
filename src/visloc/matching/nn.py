"""Two-nearest-neighbour search (FLANN k-d trees or exact brute force) and match counting.

Everything here works on whole descriptor arrays: one matrix product or one k-d tree query per
image pair, never a Python loop over descriptors.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from visloc.matching.options import MatchOptions

#: Below this many distance evaluations (n_a * n_b) the exact matrix product beats building and
#: querying k-d trees on this class of machine; measured by ``bench/matching.py``
#: (docs/benchmarks.md).
AUTO_BRUTE_MAX_PRODUCT = 4_000_000

_FLANN_KDTREE = 1


@dataclass(frozen=True)
class Neighbours:
    """For each query row: its nearest neighbour's index and the two smallest squared distances."""

    index: np.ndarray  # int64 (N,)
    sqdist: np.ndarray  # float32 (N, 2)


@dataclass(frozen=True)
class MatchCounts:
    """Matches between a query A and an image B that pass the ratio test."""

    forward: int  # A -> B
    reverse: int  # B -> A
    mutual: int  # both directions agree and both pass


class KdTreeIndex:
    """A FLANN randomised k-d tree forest over one descriptor set, kept for repeated queries."""

    def __init__(self, descriptors: np.ndarray, options: MatchOptions) -> None:
        self.size = len(descriptors)
        self._checks = options.flann_checks
        self._index = cv2.flann_Index(  # type: ignore[attr-defined]  # not in cv2 stubs
            np.ascontiguousarray(descriptors, dtype=np.float32),
            {"algorithm": _FLANN_KDTREE, "trees": options.flann_trees},
        )

    def two_nearest(self, queries: np.ndarray) -> Neighbours:
        """Approximate two nearest neighbours of each query row (squared L2 distances)."""
        index, sqdist = self._index.knnSearch(
            np.ascontiguousarray(queries, dtype=np.float32), 2, params={"checks": self._checks}
        )
        return Neighbours(index[:, 0].astype(np.int64), sqdist.astype(np.float32))


#: Entries of the row blocks :func:`squared_distances` finishes at a time (256 KiB of float32).
_BLOCK_ENTRIES = 65_536


def squared_distances(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Exact squared Euclidean distances between rows of a (N, D) and b (M, D): (N, M),
    computed as ``|a|² + |b|² - 2 a·b`` in that order."""
    a = a.astype(np.float32, copy=False)
    b = b.astype(np.float32, copy=False)
    distances = a @ b.T
    a_norms = np.einsum("ij,ij->i", a, a)
    b_norms = np.einsum("ij,ij->i", b, b)
    # Finished in place a block of rows at a time: a second (N, M) temporary is a fresh
    # allocation of megabytes, page-faulted in on every call, and cost twice the product.
    block = max(1, _BLOCK_ENTRIES // max(len(b), 1))
    sums = np.empty((min(block, len(a)), len(b)), np.float32)
    for start in range(0, len(a), block):
        rows = distances[start : start + block]
        norm_sums = sums[: len(rows)]
        np.add(a_norms[start : start + block, None], b_norms[None, :], out=norm_sums)
        rows *= 2.0
        np.subtract(norm_sums, rows, out=rows)
    np.maximum(distances, 0.0, out=distances)
    return distances


def two_nearest(distances: np.ndarray, axis: int) -> Neighbours:
    """Nearest and second-nearest entries along ``axis`` of a distance matrix (>= 2 long).

    axis=1 gives each row's neighbours among the columns, axis=0 each column's among the rows.
    The best entry is masked in place and restored, which is much faster than a partial sort.
    """
    best = distances.argmin(axis=axis)
    others = np.arange(distances.shape[1 - axis])
    at = (others, best) if axis == 1 else (best, others)
    best_sqdist = distances[at].copy()
    distances[at] = np.inf
    second_sqdist = distances.min(axis=axis)
    distances[at] = best_sqdist
    return Neighbours(best.astype(np.int64), np.stack([best_sqdist, second_sqdist], axis=1))


def ratio_test(neighbours: Neighbours, ratio_squared: float) -> np.ndarray:
    """Boolean mask of rows whose (d_best / d_second)^2 < ratio_squared."""
    return neighbours.sqdist[:, 0] < ratio_squared * neighbours.sqdist[:, 1]


def use_brute_force(n_a: int, n_b: int, options: MatchOptions) -> bool:
    """Whether a pair of this size is matched by matrix product rather than k-d trees."""
    if options.matcher == "auto":
        return n_a * n_b <= AUTO_BRUTE_MAX_PRODUCT
    return options.matcher == "brute"


def mutual_mask(forward: Neighbours, reverse: Neighbours, ratio_squared: float) -> np.ndarray:
    """Rows of A whose best match in B passes the ratio test both ways and points back."""
    best_in_b = forward.index
    # Row i of A and its best B agree when B's best neighbour in A is i again.
    agrees = reverse.index[best_in_b] == np.arange(len(best_in_b))
    return (
        ratio_test(forward, ratio_squared) & agrees & ratio_test(reverse, ratio_squared)[best_in_b]
    )


def count_from_neighbours(
    forward: Neighbours, reverse: Neighbours, ratio_squared: float
) -> MatchCounts:
    """Forward, reverse and mutual match counts from both directions' two nearest neighbours."""
    return MatchCounts(
        int(ratio_test(forward, ratio_squared).sum()),
        int(ratio_test(reverse, ratio_squared).sum()),
        int(mutual_mask(forward, reverse, ratio_squared).sum()),
    )


def neighbours_both_ways(
    a: np.ndarray,
    b: np.ndarray,
    options: MatchOptions,
    a_index: KdTreeIndex | None = None,
    b_index: KdTreeIndex | None = None,
) -> tuple[Neighbours, Neighbours]:
    """Two nearest neighbours from A in B (forward) and from B in A (reverse), both >= 2 rows.

    Brute force computes one distance matrix and reads both directions from it; FLANN queries
    a k-d tree built on each side (pass prebuilt trees to reuse them across pairs).
    """
    if use_brute_force(len(a), len(b), options):
        distances = squared_distances(a, b)
        return two_nearest(distances, axis=1), two_nearest(distances, axis=0)
    forward = (b_index or KdTreeIndex(b, options)).two_nearest(a)
    reverse = (a_index or KdTreeIndex(a, options)).two_nearest(b)
    return forward, reverse


def mutual_matches(
    a: np.ndarray, b: np.ndarray, options: MatchOptions
) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs (rows of a, rows of b) of the mutual ratio-test matches."""
    if len(a) < 2 or len(b) < 2:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    forward, reverse = neighbours_both_ways(a, b, options)
    rows = np.flatnonzero(mutual_mask(forward, reverse, options.ratio_squared))
    return rows, forward.index[rows]


def tree_if_needed(
    tree: KdTreeIndex | None, descriptors: np.ndarray, n_query: int, options: MatchOptions
) -> KdTreeIndex | None:
    """A descriptor set's cached k-d tree, built on first need (not when brute force is used)."""
    if tree is None and not use_brute_force(n_query, len(descriptors), options):
        return KdTreeIndex(descriptors, options)
    return tree


def match_counts(
    a: np.ndarray,
    b: np.ndarray,
    options: MatchOptions,
    a_index: KdTreeIndex | None = None,
    b_index: KdTreeIndex | None = None,
) -> MatchCounts:
    """Ratio-test matches from A to B (forward), from B to A (reverse) and mutual ones.

    ``a`` and ``b`` are float32 descriptor arrays; see :func:`neighbours_both_ways`.
    """
    if len(a) < 2 or len(b) < 2:
        return MatchCounts(0, 0, 0)
    forward, reverse = neighbours_both_ways(a, b, options, a_index, b_index)
    return count_from_neighbours(forward, reverse, options.ratio_squared)


def ratio_matches(
    a: np.ndarray, b: np.ndarray, options: MatchOptions, b_index: KdTreeIndex | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs (rows of a, rows of b) of the forward matches that pass the ratio test."""
    if len(a) == 0 or len(b) < 2:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    if use_brute_force(len(a), len(b), options):
        forward = two_nearest(squared_distances(a, b), axis=1)
    else:
        forward = (b_index or KdTreeIndex(b, options)).two_nearest(a)
    keep = np.flatnonzero(ratio_test(forward, options.ratio_squared))
    return keep, forward.index[keep]
