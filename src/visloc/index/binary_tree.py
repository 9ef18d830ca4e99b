"""A two-level vocabulary tree of bit vectors, for binary descriptors (as DBoW2 builds one for
ORB): k-majority of k-majority — words are the per-bit majority of their members, and
descriptors go to the nearest word by Hamming distance — over the packed bits as stored, so a
binary feature is never unpacked to find its words. The same interface and the same arrays as
:class:`visloc.index.vocabulary_tree.VocabularyTree` (uint8 rows where that has float32), which
:func:`stored_tree` tells apart.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from visloc.features.bits import as_words, hamming_distances
from visloc.features.registry import UnitRows
from visloc.index.vocabulary_tree import TwoLevelTree, VocabularyTree, two_level_words

#: At most this many distances (int32) at once when rows are assigned to words.
NEAREST_ENTRIES = 4_000_000


def _packed(rows: np.ndarray) -> np.ndarray:
    """Packed descriptors as the kernels take them; anything else (unit rows) is refused."""
    if rows.dtype != np.uint8:
        raise TypeError(f"a tree of bits takes packed uint8 descriptors, not {rows.dtype}")
    return np.ascontiguousarray(rows)


def _nearest(words: np.ndarray, rows: np.ndarray, count: int = 1) -> np.ndarray:
    """The ``count`` nearest words of each row (Hamming; the first word of equal ones), from
    one popcount distance matrix (a few words a search: faiss' index search costs more in
    thread start-up than in work)."""
    rows = _packed(rows)
    found = np.empty((len(rows), count), np.int64)
    step = max(1, NEAREST_ENTRIES // max(len(words), 1))  # bounded memory while training
    for start in range(0, len(rows), step):
        distances = hamming_distances(rows[start : start + step], words)
        if count == 1:
            found[start : start + step, 0] = distances.argmin(axis=1)
        else:
            # Ordered by (distance, word) as a stable argsort would, without sorting every
            # word: each entry one integer key, the count smallest partitioned out, then sorted.
            n_words = len(words)
            keys = distances.astype(np.int64) * n_words + np.arange(n_words)
            smallest = np.partition(keys, count - 1, axis=1)[:, :count]
            smallest.sort(axis=1)
            found[start : start + step] = smallest % n_words
    return found


@dataclass
class BinaryVocabularyTree(TwoLevelTree):
    """The tree of bit-vector words (k-majority): packed uint8 rows, compared by popcount."""

    def __post_init__(self) -> None:
        self._leaf_words = [
            np.ascontiguousarray(self.leaves[a:b])
            for a, b in zip(self.leaf_starts[:-1], self.leaf_starts[1:], strict=True)
        ]

    def _rows(self, descriptors: np.ndarray) -> np.ndarray:
        return _packed(descriptors)

    def _nearest_top(self, rows: np.ndarray, count: int) -> np.ndarray:
        return _nearest(self.top, rows, count)

    def _nearest_leaf(self, cell: int, rows: np.ndarray) -> np.ndarray:
        return _nearest(self._leaf_words[cell], rows)[:, 0]


#: Either tree: they answer the same calls.
WordTree = TwoLevelTree


def tree_rows(tree: WordTree, descriptors: np.ndarray, unit_rows: UnitRows) -> np.ndarray:
    """Stored descriptors as ``tree`` descends on them: packed bits for a tree of bits, unit
    rows for a tree of floats."""
    if isinstance(tree, BinaryVocabularyTree):
        return np.ascontiguousarray(descriptors, np.uint8)
    return unit_rows(descriptors, 1.0)


def stored_tree(arrays: dict[str, np.ndarray], prefix: str = "") -> WordTree:
    """The tree stored under ``prefix``: of bits where its words are uint8, else of floats
    (every map indexed before binary trees has one of those, and keeps it)."""
    top, leaves = arrays[f"{prefix}top"], arrays[f"{prefix}leaves"]
    starts = arrays[f"{prefix}leaf_starts"]
    if top.dtype == np.uint8:
        return BinaryVocabularyTree(top, leaves, starts)
    return VocabularyTree(top, leaves, starts)


#: k-majority's seeding looks at most this many rows (a random sample of larger sets)...
SEEDING_ROWS = 20_000
#: ...and up to this many, reads their distances from one table (int16: 32 MiB at most).
SEEDING_TABLE = 4096


def _seed_words(unique: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
    """k distinct rows chosen as k-means++ chooses (each next one with probability in
    proportion to its squared Hamming distance to the nearest chosen): far apart, so that
    no cluster starts with two words and another with none."""
    pool = unique
    if len(pool) > SEEDING_ROWS:
        pool = pool[np.sort(rng.choice(len(pool), SEEDING_ROWS, replace=False))]
    # Small pools: every distance at once (one popcount matrix), each pick a row of it.
    table = hamming_distances(pool, pool).astype(np.int16) if len(pool) <= SEEDING_TABLE else None
    words = as_words(pool)

    def distances(row: int) -> np.ndarray:
        if table is not None:
            return table[row].astype(np.int64)
        return np.bitwise_count(words ^ words[row]).sum(axis=1, dtype=np.int64)

    chosen = [int(rng.integers(len(pool)))]
    nearest = distances(chosen[0])
    for _ in range(1, k):
        weights = nearest.astype(np.float64) ** 2
        total = weights.sum()
        if total > 0:
            # rng.choice(len(pool), p=weights / total), without its checks of p each time.
            cdf = np.cumsum(weights / total)
            cdf /= cdf[-1]
            pick = int(cdf.searchsorted(rng.random(), side="right"))
        else:
            pick = len(chosen)
        chosen.append(pick)
        np.minimum(nearest, distances(pick), out=nearest)
    return pool[chosen].copy()


def bit_sums(columns: np.ndarray, labels: np.ndarray, k: int) -> np.ndarray:
    """(k, bits) how many rows of each cluster have each bit set, from the rows' byte
    columns (B, N): per column, a histogram of (cluster, byte value) pairs read bit by bit —
    32 counting passes over a large TEBLID sample instead of a copy of its every bit (a
    small one's bits are summed as they are)."""
    n_bytes, n_rows = columns.shape
    if n_rows < 64 * k:  # fewer rows than the histograms have entries: count the bits
        order = np.argsort(labels, kind="stable")
        present, starts = np.unique(labels[order], return_index=True)
        sums_present = np.add.reduceat(
            np.unpackbits(columns.T[order], axis=1), starts, axis=0, dtype=np.int32
        )
        counted = np.zeros((k, 8 * n_bytes), np.int64)
        counted[present] = sums_present
        return counted
    histograms = np.empty((n_bytes, k * 256), np.int64)
    base = labels.astype(np.int64) * 256
    key = np.empty_like(base)
    for column in range(n_bytes):  # a loop over the 32 byte columns, not over the rows
        np.add(base, columns[column], out=key)
        histograms[column] = np.bincount(key, minlength=k * 256)
    # Bit 7 of a byte value is set in the upper half of the 256 values; folding the halves
    # together leaves the values of the lower 7 bits, whose upper half has bit 6, and so on.
    folded = histograms.reshape(n_bytes, k, 256)
    sums = np.empty((n_bytes, k, 8), np.int64)
    for bit in range(8):  # most significant first, as np.unpackbits orders them
        half = folded.shape[-1] // 2
        sums[..., bit] = folded[..., half:].sum(axis=-1)
        folded = folded[..., :half] + folded[..., half:]
    return sums.transpose(1, 0, 2).reshape(k, 8 * n_bytes)


def k_majority(data: np.ndarray, k: int, seed: int = 0, iterations: int = 10) -> np.ndarray:
    """``k`` words of packed rows: seeded as k-means++ seeds, then every row assigned to its
    nearest word (Hamming) and each word made its members' per-bit majority, ``iterations``
    times or until no word changes (a word left without members keeps its bits)."""
    data = np.ascontiguousarray(data, np.uint8)
    # Distinct rows, each row one opaque item (np.unique over axis 0 sorts column by column).
    items = np.unique(data.view(np.dtype((np.void, data.shape[1]))).ravel())
    unique = items.view(np.uint8).reshape(len(items), data.shape[1])
    k = min(k, len(unique))
    words = _seed_words(unique, k, np.random.default_rng(seed))
    columns = np.ascontiguousarray(data.T)
    for _ in range(iterations):
        labels = _nearest(words, data)[:, 0]
        counts = np.bincount(labels, minlength=k)
        present = np.flatnonzero(counts)
        sums = bit_sums(columns, labels, k)[present]
        majority = np.packbits((2 * sums > counts[present, None]).astype(np.uint8), axis=1)
        if np.array_equal(words[present], majority):
            break
        words[present] = majority
    return words


def train_binary_tree(
    descriptors: np.ndarray,
    branching: int,
    *,
    sample: int = 300_000,
    seed: int = 0,
    iterations: int = 10,
) -> BinaryVocabularyTree:
    """A tree of bits trained on (a random sample of) packed descriptors: k-majority for the
    top words, then k-majority of each top word's share of the sample for its leaves."""

    def nearest_top(top: np.ndarray, data: np.ndarray) -> np.ndarray:
        return _nearest(top, data)[:, 0]

    top, leaves, starts = two_level_words(
        _packed(np.asarray(descriptors)),
        branching,
        k_majority,
        nearest_top,
        sample=sample,
        seed=seed,
        iterations=iterations,
    )
    return BinaryVocabularyTree(top, leaves, starts)
