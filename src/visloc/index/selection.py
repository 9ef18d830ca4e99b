"""The compact topological map's feature stages (the COLD-database study).

* **Outlier removal** per place: k-means over the place's keypoint descriptors with
  ``k = N / max(n_images, 2 (s + 1))`` (N keypoints, s the small-cluster size), so a stable
  scene point seen once per image forms a cluster of about ``max(n_images, 2 (s + 1))``
  members; keypoints in clusters of at most s (5) members — reflections, passing objects —
  are dropped.
* **Entropy-based selection**: Ψ feature categories by k-means over all training keypoints;
  for category f_i the posterior ``P(o_k | f_i)`` from the counts of place o_k's keypoints in it
  and ``H(O | f_i) = - Σ_k P(o_k | f_i) log2 P(o_k | f_i)``. Low entropy means the category
  occurs in few places: informative. Categories are kept from the lowest entropy up until the
  kept keypoints reach the wanted fraction; the rest are dropped.
"""

from __future__ import annotations

import numpy as np

from visloc.index.vocabulary import Quantizer, train_vocabulary


def outlier_cluster_count(n_keypoints: int, n_images: int, small_cluster: int) -> int:
    """k for a place's outlier clustering (see the module docstring)."""
    expected_size = max(n_images, 2 * (small_cluster + 1))
    return int(max(1, min(n_keypoints, round(n_keypoints / expected_size))))


def small_cluster_mask(labels: np.ndarray, small_cluster: int) -> np.ndarray:
    """True for points whose cluster has more than ``small_cluster`` members (they are kept)."""
    sizes = np.bincount(labels)
    return sizes[labels] > small_cluster


def outlier_mask(
    descriptors: np.ndarray, n_images: int, small_cluster: int = 5, seed: int = 0
) -> np.ndarray:
    """Keep-mask over one place's keypoints after k-means outlier removal."""
    k = outlier_cluster_count(len(descriptors), n_images, small_cluster)
    words = train_vocabulary(descriptors, k, seed=seed)
    return small_cluster_mask(Quantizer(words).assign(descriptors), small_cluster)


def category_entropy(
    categories: np.ndarray, places: np.ndarray, n_categories: int, n_places: int
) -> tuple[np.ndarray, np.ndarray]:
    """H(O | f_i) in bits for each category, and each category's keypoint count.

    Empty categories get the maximum entropy log2(n_places): nothing says they are
    informative.
    """
    counts = np.zeros((n_categories, n_places))
    np.add.at(counts, (categories, places), 1.0)
    totals = counts.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        posterior = counts / totals[:, None]
        terms = np.where(posterior > 0, posterior * np.log2(posterior), 0.0)
    entropy = -terms.sum(axis=1)
    entropy[totals == 0] = np.log2(max(n_places, 1))
    return entropy, totals.astype(np.int64)


def select_categories(entropy: np.ndarray, counts: np.ndarray, keep_fraction: float) -> np.ndarray:
    """Categories kept, lowest entropy first, until they hold ``keep_fraction`` of keypoints."""
    order = np.argsort(entropy, kind="stable")
    held = np.cumsum(counts[order])
    wanted = keep_fraction * counts.sum()
    n_kept = int(np.searchsorted(held, wanted, side="left")) + 1 if keep_fraction > 0 else 0
    keep = np.zeros(len(entropy), dtype=bool)
    keep[order[: min(n_kept, len(order))]] = True
    return keep
