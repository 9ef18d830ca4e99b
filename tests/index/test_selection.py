import numpy as np
import pytest

from visloc.index.codebook import place_codebook, stack_codebooks, unit_rows
from visloc.index.selection import (
    category_entropy,
    outlier_cluster_count,
    outlier_mask,
    select_categories,
    small_cluster_mask,
)
from visloc.matching.cosine import CosineIndex, similarity_to_cosine


def test_entropy_of_hand_made_counts():
    # Category 0: only place 0 (H = 0). Category 1: places 0 and 1 equally (H = 1 bit).
    # Category 2: places 0, 1, 2, 3 equally (H = 2 bits). Category 3: empty.
    categories = np.array([0, 0, 0, 1, 1, 2, 2, 2, 2])
    places = np.array([0, 0, 0, 0, 1, 0, 1, 2, 3])
    entropy, counts = category_entropy(categories, places, 4, 4)
    assert entropy == pytest.approx([0.0, 1.0, 2.0, 2.0])
    assert counts.tolist() == [3, 2, 4, 0]
    # Three quarters of one place, a quarter of another: -(.75 log2 .75 + .25 log2 .25).
    e, _ = category_entropy(np.zeros(4, int), np.array([0, 0, 0, 1]), 1, 2)
    assert e[0] == pytest.approx(0.8112781)


def test_selection_keeps_lowest_entropy_until_the_fraction():
    entropy = np.array([2.0, 0.0, 1.0, 0.5])
    counts = np.array([40, 30, 20, 10])
    assert select_categories(entropy, counts, 0.30).tolist() == [False, True, False, False]
    assert select_categories(entropy, counts, 0.35).tolist() == [False, True, False, True]
    assert select_categories(entropy, counts, 0.60).tolist() == [False, True, True, True]
    assert select_categories(entropy, counts, 0.0).tolist() == [False] * 4
    assert select_categories(entropy, counts, 1.0).all()


def test_outlier_rule():
    labels = np.array([0, 0, 0, 0, 0, 0, 1, 1, 2, 2, 2, 2, 2])
    # Cluster sizes 6, 2, 5: clusters of at most 5 members are outliers.
    assert small_cluster_mask(labels, 5).tolist() == [True] * 6 + [False] * 7
    assert outlier_cluster_count(1200, 20, 5) == 60  # expected cluster size: 20 images
    assert outlier_cluster_count(1200, 4, 5) == 100  # at least 2 (5 + 1) = 12 members


def test_outlier_mask_drops_rare_descriptors():
    rng = np.random.default_rng(0)
    stable = rng.uniform(0, 255, (10, 128))
    # Ten scene points seen in each of 12 images, plus 8 one-off reflections.
    views = np.concatenate([stable + rng.normal(0, 1, stable.shape) for _ in range(12)])
    noise = rng.uniform(0, 255, (8, 128))
    keep = outlier_mask(np.concatenate([views, noise]).astype(np.float32), 12)
    # k = 128 / 12 = 11 clusters: some one-offs join a stable cluster, the others are dropped;
    # no view of a stable point is ever dropped.
    assert keep[:120].all()
    assert (~keep[120:]).sum() >= 3


def test_similarity_to_cosine():
    assert similarity_to_cosine(0.6) == pytest.approx(np.cos(np.radians(36)))
    assert similarity_to_cosine(0.5) == pytest.approx(np.sqrt(0.5))
    assert similarity_to_cosine(1.0) == pytest.approx(1.0)


def test_cosine_index_and_codebook():
    db = np.array([[1, 0, 0], [0, 1, 0], [1, 1, 0]], np.float32)
    cosine, index = CosineIndex(db).best(np.array([[2, 0.1, 0], [1, 1.2, 0]], np.float32))
    assert index.tolist() == [0, 2]
    assert cosine[1] == pytest.approx(2.2 / np.sqrt(2) / np.sqrt(2.44))
    rng = np.random.default_rng(1)
    centres = unit_rows(rng.uniform(0, 1, (3, 16)))
    members = np.concatenate([c + rng.normal(0, 0.01, (6, 16)) for c in centres])
    words, refs = place_codebook(members.astype(np.float32), np.arange(18) % 3, 3, 6.0)
    assert len(words) == 3 and np.allclose(np.linalg.norm(words, axis=1), 1)
    assert refs.sum() == 18 and refs.toarray().sum(axis=1).tolist() == [6, 6, 6]
    book = stack_codebooks([(words, refs), (words[:1], refs[:1])])
    assert book.places.tolist() == [0, 0, 0, 1]
