"""Visual codebook: each place's selected keypoints clustered, one codeword per cluster.

A codeword is its cluster's centroid (unit-normalised, as matching is by cosine) and keeps
references to the images its members came from, so a codeword vote can also rank images.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import sparse

from visloc.index.vocabulary import Quantizer, train_vocabulary


@dataclass(frozen=True)
class Codebook:
    """Codewords of one or more places, with their place and image references."""

    codewords: np.ndarray  # (C, D) float32, unit rows
    places: np.ndarray  # (C,) place index of each codeword
    references: sparse.csr_matrix  # (C, n_images) member counts per image


def unit_rows(x: np.ndarray) -> np.ndarray:
    """Rows scaled to unit L2 norm (zero rows stay zero), float32."""
    x = np.asarray(x, dtype=np.float32)
    norms = np.linalg.norm(x, axis=1, keepdims=True)
    return x / np.maximum(norms, 1e-12)


def place_codebook(
    descriptors: np.ndarray,
    image_index: np.ndarray,
    n_images: int,
    features_per_codeword: float,
    seed: int = 0,
) -> tuple[np.ndarray, sparse.csr_matrix]:
    """Codewords of one place and their (codeword x image) member counts."""
    k = int(max(1, min(len(descriptors), round(len(descriptors) / features_per_codeword))))
    unit = unit_rows(descriptors)
    centres = train_vocabulary(unit, k, seed=seed)
    labels = Quantizer(centres).assign(unit)
    refs = sparse.csr_matrix(
        (np.ones(len(labels), np.float32), (labels, image_index)), shape=(len(centres), n_images)
    )
    return unit_rows(centres), refs


def stack_codebooks(parts: list[tuple[np.ndarray, sparse.csr_matrix]]) -> Codebook:
    """One codebook from per-place parts (in place order)."""
    codewords = np.concatenate([c for c, _ in parts])
    places = np.concatenate([np.full(len(c), p) for p, (c, _) in enumerate(parts)])
    return Codebook(codewords, places, sparse.vstack([r for _, r in parts]).tocsr())
