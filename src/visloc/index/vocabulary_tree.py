"""A two-level vocabulary tree (Nistér & Stewénius): k-means of k-means.

``branching`` top words split the descriptor space; each top word's descriptors are split
again into up to ``branching`` leaf words, so a 256-branching tree has up to 65,536 words.
Assigning a descriptor costs 2 x ``branching`` distance evaluations instead of one per word,
which is what makes a large vocabulary affordable at build time (millions of descriptors) and
at query time. The top level doubles as a coarse partition: descriptors whose nearest
neighbour is another one are almost always in the same or a neighbouring top cell.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass

import faiss
import numpy as np

from visloc.index.vocabulary import train_vocabulary


def tree_branching(n_descriptors: int, features_per_word: float, max_branching: int) -> int:
    """Branching for a descriptor set: about one leaf word per ``features_per_word``
    descriptors, at least 2 and at most ``max_branching``."""
    words = n_descriptors / max(features_per_word, 1e-9)
    return int(min(max_branching, max(2, math.ceil(math.sqrt(max(words, 1.0))))))


#: Descriptors assigned at once by :meth:`VocabularyTree.assign_each` (32 MiB of RootSIFT).
BATCH_ROWS = 65_536


def _flat_index(words: np.ndarray) -> faiss.IndexFlatL2:
    index = faiss.IndexFlatL2(words.shape[1])
    index.add(np.ascontiguousarray(words, dtype=np.float32))
    return index


@dataclass
class TwoLevelTree:
    """Top words, and the leaf words of each top word (rows ``leaf_starts[c]`` to
    ``leaf_starts[c + 1]`` of ``leaves``); a word's id is its leaf row. What both trees share:
    the descent, batches, arrays; a kind of tree says how its rows are compared."""

    top: np.ndarray  # (B, D)
    leaves: np.ndarray  # (W, D)
    leaf_starts: np.ndarray  # (B + 1,) int64

    @property
    def n_words(self) -> int:
        """Leaf words in the tree."""
        return len(self.leaves)

    def _rows(self, descriptors: np.ndarray) -> np.ndarray:
        """Descriptors as this tree compares them."""
        raise NotImplementedError

    def _nearest_top(self, rows: np.ndarray, count: int) -> np.ndarray:
        """(N, count) nearest top words of each row, nearest first."""
        raise NotImplementedError

    def _nearest_leaf(self, cell: int, rows: np.ndarray) -> np.ndarray:
        """(N,) the nearest of top word ``cell``'s leaves (its position among them)."""
        raise NotImplementedError

    def top_cells(self, descriptors: np.ndarray, count: int = 1) -> np.ndarray:
        """The ``count`` nearest top words of each descriptor, nearest first: (N, count)."""
        if len(descriptors) == 0:
            return np.zeros((0, count), np.int64)
        return self._nearest_top(self._rows(descriptors), min(count, len(self.top)))

    def assign(self, descriptors: np.ndarray, cells: np.ndarray | None = None) -> np.ndarray:
        """The leaf word of each descriptor (int64), through its nearest top word (or the
        given ``cells``)."""
        data = self._rows(descriptors)
        if cells is None:
            cells = self.top_cells(data)[:, 0]
        words = np.zeros(len(data), np.int64)
        order = np.argsort(cells, kind="stable")
        present, starts = np.unique(cells[order], return_index=True)
        bounds = np.append(starts, len(order))
        # One small search per top cell in use (at most ``branching`` of them).
        for cell, a, b in zip(present, bounds[:-1], bounds[1:], strict=True):
            rows = order[a:b]
            words[rows] = self.leaf_starts[cell] + self._nearest_leaf(int(cell), data[rows])
        return words

    def assign_each(
        self, descriptor_sets: Iterable[np.ndarray], *, batch_rows: int = BATCH_ROWS
    ) -> Iterator[np.ndarray]:
        """The leaf words of each descriptor set in turn, as :meth:`assign` gives them, from
        batches of about ``batch_rows`` descriptors: one small search per top cell costs the
        same for 10 rows as for 1,000, so a build's images are assigned together (3x faster
        than one by one on ie-tower's; docs/benchmarks.md) in bounded memory."""
        pending: list[np.ndarray] = []
        rows = 0
        for descriptors in descriptor_sets:
            pending.append(self._rows(descriptors))
            rows += len(descriptors)
            if rows >= batch_rows:
                yield from self._assign_batch(pending)
                pending, rows = [], 0
        if pending:
            yield from self._assign_batch(pending)

    def _assign_batch(self, sets: list[np.ndarray]) -> list[np.ndarray]:
        words = self.assign(np.concatenate(sets))
        return np.split(words, np.cumsum([len(d) for d in sets])[:-1])

    def to_arrays(self, prefix: str = "") -> dict[str, np.ndarray]:
        """The tree as raw arrays."""
        return {
            f"{prefix}top": self.top,
            f"{prefix}leaves": self.leaves,
            f"{prefix}leaf_starts": self.leaf_starts.astype(np.int64),
        }


@dataclass
class VocabularyTree(TwoLevelTree):
    """The tree of float words (k-means), searched by faiss' exact L2 indexes."""

    def __post_init__(self) -> None:
        self._top_index = _flat_index(self.top)
        self._leaf_indexes = [
            _flat_index(self.leaves[a:b])
            for a, b in zip(self.leaf_starts[:-1], self.leaf_starts[1:], strict=True)
        ]

    def _rows(self, descriptors: np.ndarray) -> np.ndarray:
        return np.ascontiguousarray(descriptors, np.float32)

    def _nearest_top(self, rows: np.ndarray, count: int) -> np.ndarray:
        _, cells = self._top_index.search(rows, count)
        return cells.astype(np.int64)

    def _nearest_leaf(self, cell: int, rows: np.ndarray) -> np.ndarray:
        _, leaf = self._leaf_indexes[cell].search(rows, 1)
        return leaf[:, 0]

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray], prefix: str = "") -> VocabularyTree:
        """The tree stored by :meth:`to_arrays`."""
        return cls(
            arrays[f"{prefix}top"], arrays[f"{prefix}leaves"], arrays[f"{prefix}leaf_starts"]
        )


def train_tree(
    descriptors: np.ndarray,
    branching: int,
    *,
    sample: int = 300_000,
    seed: int = 0,
    iterations: int = 12,
) -> VocabularyTree:
    """A tree trained on (a random sample of) descriptors: k-means for the top words, then
    k-means of each top word's share of the sample for its leaves."""

    def nearest_top(top: np.ndarray, data: np.ndarray) -> np.ndarray:
        return _flat_index(top).search(data, 1)[1][:, 0]

    top, leaves, starts = two_level_words(
        np.ascontiguousarray(descriptors, np.float32),
        branching,
        train_vocabulary,
        nearest_top,
        sample=sample,
        seed=seed,
        iterations=iterations,
    )
    return VocabularyTree(top.astype(np.float32), leaves.astype(np.float32), starts)


def two_level_words(
    data: np.ndarray,
    branching: int,
    train: Callable[[np.ndarray, int, int, int], np.ndarray],
    nearest_top: Callable[[np.ndarray, np.ndarray], np.ndarray],
    *,
    sample: int,
    seed: int,
    iterations: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A tree's words from (a random sample of) ``data``: ``train(rows, k, seed, iterations)``
    for the top words, then for each top word's share (``nearest_top``) its leaves; the top
    words, the leaves and each top word's first leaf."""
    rng = np.random.default_rng(seed)
    if len(data) > sample:
        data = data[np.sort(rng.choice(len(data), sample, replace=False))]
    top = train(data, min(branching, len(data)), seed, iterations)
    cells = nearest_top(top, data)
    leaves, starts = [], [0]
    for cell in range(len(top)):
        members = data[cells == cell]
        if len(members) == 0:  # an empty top word keeps itself as its one leaf
            words = top[cell : cell + 1]
        else:
            words = train(members, min(branching, len(members)), seed + cell, iterations)
        leaves.append(words)
        starts.append(starts[-1] + len(words))
    return (
        np.ascontiguousarray(top),
        np.ascontiguousarray(np.concatenate(leaves)),
        np.asarray(starts, np.int64),
    )
