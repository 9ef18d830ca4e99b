import numpy as np
import pytest

from visloc.index.vocabulary import (
    InvertedIndex,
    Quantizer,
    even_sample,
    presence_matrix,
    train_vocabulary,
    vocabulary_size,
    word_weights,
)


def test_presence_is_binary():
    z = presence_matrix([np.array([0, 0, 2]), np.array([1])], 3).toarray()
    assert z.tolist() == [[1, 0, 1], [0, 1, 0]]


def test_weights_paper_and_idf():
    df = np.array([2, 1, 0])
    assert word_weights(df, 10, 2, "paper") == pytest.approx([np.log(5), np.log(10), 0])
    assert word_weights(df, 10, 2, "idf") == pytest.approx([0, np.log(2), 0])


def test_cosine_through_the_inverted_index():
    # Three images over four words; N_i = 8 feature occurrences in the Place.
    words = [np.array([0, 1, 1]), np.array([1, 2]), np.array([3, 3, 0])]
    index = InvertedIndex.build(np.zeros((4, 2), np.float32), words, np.array([10, 11, 12]))
    assert index.document_frequency.tolist() == [2, 2, 1, 1]
    assert index.n_occurrences == 8
    weighted = index.weighted("paper")
    u = np.log(8 / np.array([2, 2, 1, 1]))
    vectors = np.array([[1, 1, 0, 0], [0, 1, 1, 0], [1, 0, 0, 1]]) * u
    query = np.array([1, 1, 0, 0]) * u  # a query holding words 0 and 1 (twice: still binary)
    expected = vectors @ query / np.linalg.norm(vectors, axis=1) / np.linalg.norm(query)
    assert weighted.cosine(np.array([1, 0, 1])) == pytest.approx(expected)
    assert weighted.cosine(np.array([], np.int64)).tolist() == [0, 0, 0]


def test_vocabulary_training_and_quantisation():
    rng = np.random.default_rng(0)
    centres = np.array([[0, 0], [10, 10], [-10, 10]], np.float32)
    data = np.concatenate([c + rng.normal(0, 0.3, (50, 2)) for c in centres]).astype(np.float32)
    words = train_vocabulary(data, 3, seed=1)
    assert sorted(np.round(words).tolist()) == sorted(centres.tolist())
    labels = Quantizer(words).assign(data)
    assert len(set(labels[:50])) == len(set(labels[50:100])) == 1
    assert len(set(labels.tolist())) == 3
    assert vocabulary_size(5400, 10, 50, 1000) == 540
    assert vocabulary_size(100, 10, 50, 1000) == 50
    assert vocabulary_size(30, 10, 50, 1000) == 30


def test_even_sample_bounds_the_rows_and_spreads_them_over_images():
    rng = np.random.default_rng(0)
    sets = [np.full((n, 2), k, np.float32) for k, n in enumerate([1000, 10, 500, 3])]
    assert even_sample(sets, 0, rng).shape == (1513, 2)  # 0: every row
    assert even_sample(sets, 2000, rng).shape == (1513, 2)  # under the limit: every row
    sample = even_sample(sets, 100, rng)  # at most ceil(100 / 4) = 25 rows of each image
    assert np.bincount(sample[:, 0].astype(int)).tolist() == [25, 10, 25, 3]
    rows = np.arange(1000, dtype=np.float32)[:, None]
    picked = even_sample([rows, rows[:1]], 100, np.random.default_rng(1))[:-1, 0]
    assert len(np.unique(picked)) == 50 and np.all(np.diff(picked) > 0)  # distinct, in order
    assert picked.min() < 100 and picked.max() > 900  # spread, not the first rows
