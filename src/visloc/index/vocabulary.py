"""Visual vocabularies (Lloyd's k-means), binary word vectors, tf-idf weights, inverted index.

Image j of a Place becomes the binary vector z_j (z_jk = 1 when word k occurs in it), weighted by
u_k. Two weightings:

* ``paper`` (Tseng et al.): ``u_k = log(N_i / N_k)``, N_i the number of feature occurrences in
  the Place, N_k the number of the Place's images that contain word k;
* ``idf``: the standard ``u_k = log(n_images / N_k)``.

The inverted index (word -> images) is a sparse matrix; the query's cosine similarity to every
image is one sparse product over the words it contains.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import faiss
import numpy as np
from scipy import sparse

from visloc.config import bounded


@dataclass(frozen=True)
class VocabularyOptions:
    """Visual vocabularies by Lloyd's k-means (per Place and global)."""

    features_per_word: float = bounded(10.0, 0.001, 1e9)
    min_words: int = bounded(50, 1, 10_000_000)
    max_words: int = bounded(1000, 1, 10_000_000)
    global_max_words: int = bounded(4096, 1, 10_000_000)
    iterations: int = bounded(20, 1, 1000)
    #: Each vocabulary is trained on at most this many features, drawn evenly over its
    #: images (0: every feature); every feature is still assigned a word. Lloyd's iterations
    #: cost features x words, and the global vocabulary of a building has millions of each.
    training_sample: int = bounded(300_000, 0, 100_000_000)
    seed: int = 0


Weighting = Literal["paper", "idf"]


def vocabulary_size(
    n_descriptors: int, features_per_word: float, min_words: int, max_words: int
) -> int:
    """Words for a descriptor set: one per ``features_per_word`` features, clamped."""
    k = round(n_descriptors / max(features_per_word, 1e-9))
    return int(max(1, min(n_descriptors, max(min_words, min(max_words, k)))))


def training_rows(n_rows: int, per_image: int, rng: np.random.Generator) -> np.ndarray:
    """Up to ``per_image`` row indices of one image, spread at random."""
    if n_rows <= per_image:
        return np.arange(n_rows)
    return np.sort(rng.choice(n_rows, per_image, replace=False))


def even_sample(
    descriptor_sets: list[np.ndarray], limit: int, rng: np.random.Generator
) -> np.ndarray:
    """Every image's rows stacked, or — past ``limit`` rows (0: no limit) — at most
    ``ceil(limit / images)`` of each image's, so that a vocabulary's training cost is bounded
    and no image dominates it."""
    total = sum(len(d) for d in descriptor_sets)
    if limit <= 0 or total <= limit:
        return np.concatenate(descriptor_sets)
    per_image = max(1, math.ceil(limit / max(len(descriptor_sets), 1)))
    return np.concatenate([d[training_rows(len(d), per_image, rng)] for d in descriptor_sets])


#: k-means++ seeding looks at most this many descriptors (a random sample of larger sets).
SEEDING_SAMPLE = 50_000


def kmeans_plusplus_seeds(data: np.ndarray, n_seeds: int, seed: int = 0) -> np.ndarray:
    """k-means++ seeds (Arthur & Vassilvitskii) with one candidate per seed.

    The same draws and arithmetic as scikit-learn's ``kmeans_plusplus(..., random_state=seed,
    n_local_trials=1)`` — squared distances computed in float64 and kept in float32, the
    next seed drawn from their running sum — so it picks the same seeds, without its
    per-seed validation and re-upcasting of the whole sample (which dominated the build of
    maps with many small Places).
    """
    rng = np.random.RandomState(seed)
    values = np.asarray(data, dtype=np.float64)
    norms = np.einsum("ij,ij->i", values, values)
    n = len(values)
    chosen = np.empty(n_seeds, dtype=np.int64)
    chosen[0] = rng.choice(n, p=np.full(n, 1.0 / n, dtype=np.float32) / np.float32(1.0))

    ones = np.ones(n, dtype=np.float32)

    def squared_distances(index: int) -> np.ndarray:
        row = -2.0 * (values[index][None, :] @ values.T)[0]
        row += norms[index]
        row += norms
        return np.maximum(row.astype(np.float32), np.float32(0.0))

    closest = squared_distances(int(chosen[0]))
    potential = closest @ ones
    for k in range(1, n_seeds):
        target = rng.uniform(size=1) * potential
        candidate = int(min(np.searchsorted(np.cumsum(closest), target)[0], n - 1))
        closest = np.minimum(closest, squared_distances(candidate))
        potential = closest @ ones
        chosen[k] = candidate
    return np.ascontiguousarray(data[chosen], dtype=np.float32)


def train_vocabulary(
    descriptors: np.ndarray, n_words: int, seed: int = 0, iterations: int = 20
) -> np.ndarray:
    """(n_words, D) float32 word centres: k-means++ seeding, then Lloyd's iterations (faiss).

    faiss alone seeds with random points, which can leave two true clusters under one word;
    k-means++ spreads the seeds first.
    """
    data = np.ascontiguousarray(descriptors, dtype=np.float32)
    if n_words >= len(data):
        return data.copy()
    rng = np.random.default_rng(seed)
    sample = (
        data
        if len(data) <= SEEDING_SAMPLE
        else data[rng.choice(len(data), SEEDING_SAMPLE, replace=False)]
    )
    # One candidate per seed (no greedy trials): k-means++ spread at O(sample x words) cost.
    seeds = kmeans_plusplus_seeds(sample, n_words, seed)
    kmeans = faiss.Kmeans(
        data.shape[1],
        n_words,
        niter=iterations,
        seed=seed,
        max_points_per_centroid=1_000_000,
        min_points_per_centroid=1,  # small Places are meant to have few features per word
        verbose=False,
    )
    kmeans.train(data, init_centroids=np.ascontiguousarray(seeds, dtype=np.float32))
    return np.ascontiguousarray(kmeans.centroids, dtype=np.float32)


class Quantizer:
    """Nearest-word assignment against a fixed vocabulary (exact, faiss flat L2)."""

    def __init__(self, words: np.ndarray) -> None:
        self.n_words = len(words)
        self._index = faiss.IndexFlatL2(words.shape[1])
        self._index.add(np.ascontiguousarray(words, dtype=np.float32))

    def assign(self, descriptors: np.ndarray) -> np.ndarray:
        """Word index of each descriptor (int64)."""
        if len(descriptors) == 0:
            return np.zeros(0, np.int64)
        _, index = self._index.search(np.ascontiguousarray(descriptors, dtype=np.float32), 1)
        return index[:, 0].astype(np.int64)


def presence_matrix(word_lists: list[np.ndarray], n_words: int) -> sparse.csr_matrix:
    """Binary (n_images, n_words) matrix Z: z_jk = 1 when image j contains word k."""
    rows = np.concatenate(
        [np.full(len(w), j) for j, w in enumerate(word_lists)] or [np.zeros(0, np.int64)]
    )
    cols = np.concatenate(word_lists or [np.zeros(0, np.int64)])
    z = sparse.csr_matrix(
        (np.ones(len(cols), np.float32), (rows, cols)), shape=(len(word_lists), n_words)
    )
    z.data[:] = 1.0  # duplicates summed by the constructor: presence, not counts
    return z


def word_weights(
    document_frequency: np.ndarray, n_occurrences: int, n_images: int, weighting: Weighting
) -> np.ndarray:
    """u_k per word; words no image contains get 0."""
    df = document_frequency.astype(np.float64)
    total = float(n_occurrences if weighting == "paper" else n_images)
    with np.errstate(divide="ignore"):
        weights = np.where(df > 0, np.log(total / np.maximum(df, 1.0)), 0.0)
    return weights.astype(np.float32)


@dataclass
class InvertedIndex:
    """A Place's (or the whole map's) vocabulary, word statistics and weighted image vectors."""

    words: np.ndarray  # (K, D) float32
    document_frequency: np.ndarray  # (K,) images containing each word
    n_occurrences: int  # feature occurrences in the indexed images
    presence: sparse.csr_matrix  # (n_images, K) binary
    image_ids: np.ndarray  # (n_images,) map image ids

    @classmethod
    def build(
        cls, words: np.ndarray, word_lists: list[np.ndarray], image_ids: np.ndarray
    ) -> InvertedIndex:
        """Index images given the word of each of their features."""
        presence = presence_matrix(word_lists, len(words))
        df = np.asarray(presence.sum(axis=0)).ravel().astype(np.int64)
        n_occurrences = int(sum(len(w) for w in word_lists))
        return cls(words, df, n_occurrences, presence, np.asarray(image_ids, np.int64))

    def weighted(self, weighting: Weighting) -> WeightedIndex:
        """Image vectors u ⊙ z_j with unit norms, ready for cosine queries."""
        weights = word_weights(
            self.document_frequency, self.n_occurrences, len(self.image_ids), weighting
        )
        vectors = self.presence.multiply(weights[None, :]).tocsr()
        norms = np.sqrt(np.asarray(vectors.multiply(vectors).sum(axis=1)).ravel())
        inverse = np.where(norms > 0, 1.0 / np.maximum(norms, 1e-30), 0.0)
        unit = sparse.diags(inverse.astype(np.float32)) @ vectors
        return WeightedIndex(weights, unit.T.tocsr(), self.image_ids)


@dataclass
class WeightedIndex:
    """Word weights and the word -> image inverted index of unit-norm image vectors."""

    weights: np.ndarray  # (K,)
    inverted: sparse.csr_matrix  # (K, n_images): row k lists the images holding word k
    image_ids: np.ndarray

    def cosine(self, query_words: np.ndarray) -> np.ndarray:
        """Cosine similarity of a query (its features' words) to every indexed image."""
        present = np.unique(query_words)
        query = self.weights[present].astype(np.float64)
        norm = float(np.sqrt((query**2).sum()))
        if norm == 0.0:
            return np.zeros(len(self.image_ids))
        # Only the rows (words) the query holds are touched: the inverted-index lookup.
        return np.asarray(self.inverted[present].T @ (query / norm)).ravel()
