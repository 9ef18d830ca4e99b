"""An inverted file of visual words: tf-idf image retrieval that touches only the query's words.

Each image is the vector of its words' counts, square-rooted (a word repeated on a
repetitive texture counts less than its raw count: "burstiness"), weighted by
``idf = log(n_images / images containing the word)`` and scaled to unit length; a query is
scored against every image by one sparse product over the words it holds. Images can be added
and removed: the counts are kept, and the idf and norms are recomputed from them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import sparse


def count_matrix(word_lists: list[np.ndarray], n_words: int) -> sparse.csr_matrix:
    """(n_images, n_words) word counts of each image (int32 CSR)."""
    rows = np.concatenate(
        [np.full(len(w), j, np.int64) for j, w in enumerate(word_lists)] or [np.zeros(0, np.int64)]
    )
    cols = np.concatenate([np.asarray(w, np.int64) for w in word_lists] or [np.zeros(0, np.int64)])
    counts = sparse.csr_matrix(
        (np.ones(len(cols), np.int32), (rows, cols)), shape=(len(word_lists), n_words)
    )
    counts.sum_duplicates()
    return counts


def top_k(ids: np.ndarray, scores: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """The ``k`` highest scores and their ids, best first, ties broken by the lower id: the
    same choice whichever way the candidates were split (an exact, O(n) selection)."""
    k = min(k, len(scores))
    if k == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.float32)
    kth = np.partition(scores, len(scores) - k)[len(scores) - k]
    above = np.flatnonzero(scores > kth)
    tied = np.flatnonzero(scores == kth)
    tied = tied[np.argsort(ids[tied], kind="stable")][: k - len(above)]
    chosen = np.concatenate([above, tied])
    chosen = chosen[np.lexsort((ids[chosen], -scores[chosen]))]
    return np.asarray(ids[chosen], np.int64), scores[chosen]


@dataclass
class InvertedFile:
    """Word counts per image, and the weighted word -> image index built from them."""

    counts: sparse.csr_matrix  # (n_images, n_words) int32
    image_ids: np.ndarray  # (n_images,) int64
    #: The idf of a larger collection this file is a share of (None: its own images' idf).
    shared_idf: np.ndarray | None = None

    def __post_init__(self) -> None:
        self._weights()

    @classmethod
    def build(
        cls, word_lists: list[np.ndarray], image_ids: np.ndarray, n_words: int
    ) -> InvertedFile:
        """The index of images given the word of each of their features."""
        return cls(count_matrix(word_lists, n_words), np.asarray(image_ids, np.int64))

    @property
    def n_words(self) -> int:
        """Vocabulary size."""
        return int(self.counts.shape[1])

    def _weights(self) -> None:
        counts = self.counts.tocsr()
        if self.shared_idf is not None:
            self.idf = np.asarray(self.shared_idf, np.float32)
        else:
            n_images = max(counts.shape[0], 1)
            document_frequency = np.bincount(counts.indices, minlength=counts.shape[1])
            self.idf = np.log(n_images / np.maximum(document_frequency, 1)).astype(np.float32)
        vectors = self._weighted(counts)
        norms = np.sqrt(np.asarray(vectors.multiply(vectors).sum(axis=1)).ravel())
        inverse = np.where(norms > 0, 1.0 / np.maximum(norms, 1e-30), 0.0).astype(np.float32)
        self._inverse_norm = inverse
        self._inverted = (sparse.diags(inverse) @ vectors).T.tocsr()  # (n_words, n_images)

    def scores(self, words: np.ndarray) -> np.ndarray:
        """Cosine similarity of a query (its features' words) to every indexed image."""
        present, counts = np.unique(np.asarray(words, np.int64), return_counts=True)
        if len(present) == 0 or len(self.image_ids) == 0:
            return np.zeros(len(self.image_ids), np.float32)
        query = np.sqrt(counts).astype(np.float32) * self.idf[present]
        norm = float(np.sqrt((query**2).sum()))
        if norm == 0.0:
            return np.zeros(len(self.image_ids), np.float32)
        # Only the rows (words) the query holds are touched: the inverted-file lookup.
        return np.asarray(self._inverted[present].T @ (query / norm)).ravel()

    def pair_similarity(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Cosine similarity of the images at rows ``a[k]`` and ``b[k]`` of this file (the
        score one would get as the other's query), for every k."""
        a, b = np.asarray(a, np.int64), np.asarray(b, np.int64)
        if len(a) == 0:
            return np.zeros(0, np.float32)
        rows_a, rows_b = self._weighted(self.counts[a]), self._weighted(self.counts[b])
        dots = np.asarray(rows_a.multiply(rows_b).sum(axis=1)).ravel()
        return (dots * self._inverse_norm[a] * self._inverse_norm[b]).astype(np.float32)

    def unit_vectors(self) -> sparse.csr_matrix:
        """Every image's tf-idf vector at unit length (rows as ``image_ids``): the dot product
        of two rows is their :meth:`pair_similarity`."""
        return self._weighted(self.counts).multiply(self._inverse_norm[:, None]).tocsr()

    def _weighted(self, counts: sparse.csr_matrix) -> sparse.csr_matrix:
        """Rows of word counts as unnormalised tf-idf vectors: sqrt(count) x idf."""
        vectors = counts.astype(np.float32)
        vectors.data = np.sqrt(vectors.data)
        return vectors.multiply(self.idf[None, :]).tocsr()

    def top(self, words: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        """The ``k`` best images (ids) and their scores, best first (ties: lower id first)."""
        return top_k(self.image_ids, self.scores(words), k)

    def subset(self, image_ids: np.ndarray) -> InvertedFile:
        """The rows of some images, scored exactly as here (this file's idf; an image's norm
        is its own): a shard's top images merged with the others' are this file's top."""
        rows = np.flatnonzero(np.isin(self.image_ids, np.asarray(image_ids, np.int64)))
        return InvertedFile(self.counts[rows].tocsr(), self.image_ids[rows], self.idf.copy())

    def add(self, word_lists: list[np.ndarray], image_ids: np.ndarray) -> None:
        """Index more images with the same vocabulary (idf and norms recomputed)."""
        known = set(self.image_ids.tolist())
        clash = [int(i) for i in image_ids if int(i) in known]
        if clash:
            raise ValueError(f"image {clash[0]} is indexed already")
        more = count_matrix(word_lists, self.n_words)
        self.counts = sparse.vstack([self.counts, more]).tocsr()
        self.image_ids = np.concatenate([self.image_ids, np.asarray(image_ids, np.int64)])
        self._weights()

    def remove(self, image_ids: np.ndarray) -> None:
        """Drop images from the index (idf and norms recomputed)."""
        keep = ~np.isin(self.image_ids, np.asarray(image_ids, np.int64))
        self.counts = self.counts[np.flatnonzero(keep)].tocsr()
        self.image_ids = self.image_ids[keep]
        self._weights()

    def to_arrays(self, prefix: str = "") -> dict[str, np.ndarray]:
        """The counts (CSR) and image ids as raw arrays."""
        counts = self.counts.tocsr()
        return {
            f"{prefix}indptr": counts.indptr.astype(np.int64),
            f"{prefix}words": counts.indices.astype(np.int32),
            f"{prefix}counts": counts.data.astype(np.int32),
            f"{prefix}image_ids": self.image_ids.astype(np.int64),
            f"{prefix}n_words": np.array([counts.shape[1]], np.int64),
        }

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray], prefix: str = "") -> InvertedFile:
        """The inverted file stored by :meth:`to_arrays`."""
        image_ids = arrays[f"{prefix}image_ids"]
        counts = sparse.csr_matrix(
            (arrays[f"{prefix}counts"], arrays[f"{prefix}words"], arrays[f"{prefix}indptr"]),
            shape=(len(image_ids), int(arrays[f"{prefix}n_words"][0])),
        )
        return cls(counts, image_ids)
