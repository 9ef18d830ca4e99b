"""Best match by cosine similarity (exact, faiss inner product on unit vectors).

The compact-topological study states thresholds as "similarity 60 %". SIFT descriptors are
non-negative, so the angle between two lies in [0°, 90°]; a similarity p is read as the angle
being within (1 - p) of a right angle: ``cos θ >= cos((1 - p) · 90°)``. 60 % gives cos ≥ 0.809
(θ ≤ 36°), 50 % gives cos ≥ 0.707 (θ ≤ 45°). A literal cosine of 0.6 would accept almost any
pair: unrelated SIFT descriptors already have a median cosine near 0.5.
"""

from __future__ import annotations

import faiss
import numpy as np

from visloc.index.codebook import unit_rows


def similarity_to_cosine(similarity: float) -> float:
    """The cosine threshold of a "similarity p" (see the module docstring)."""
    if not 0.0 <= similarity <= 1.0:
        raise ValueError(f"similarity must be in [0, 1], got {similarity}")
    return float(np.cos(np.radians((1.0 - similarity) * 90.0)))


class CosineIndex:
    """Exact maximum-cosine search over fixed unit-normalised database rows."""

    def __init__(self, database: np.ndarray) -> None:
        self.size = len(database)
        self._index = faiss.IndexFlatIP(database.shape[1])
        self._index.add(unit_rows(database))

    def best(self, queries: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(cosine, index) of each query's best database row."""
        if len(queries) == 0 or self.size == 0:
            return np.zeros(0, np.float32), np.zeros(0, np.int64)
        cosine, index = self._index.search(unit_rows(queries), 1)
        return cosine[:, 0], index[:, 0].astype(np.int64)
