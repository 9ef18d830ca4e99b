"""The vocabulary tree of bits: k-majority words on generated bit vectors, Hamming descent,
and the stored arrays telling the two trees apart."""

from __future__ import annotations

import numpy as np
import pytest

from visloc.features.bits import hamming_distances
from visloc.index.binary_tree import (
    BinaryVocabularyTree,
    _nearest,
    bit_sums,
    k_majority,
    stored_tree,
    train_binary_tree,
    tree_rows,
)
from visloc.index.vocabulary_tree import VocabularyTree, train_tree


def _clusters(rng: np.random.Generator, centres: int, each: int, flip: float = 0.04):
    """Noisy copies of ``centres`` random 256-bit words: the rows and their true centre."""
    words = rng.integers(0, 256, (centres, 32), dtype=np.uint8)
    labels = np.repeat(np.arange(centres), each)
    bits = np.unpackbits(words[labels], axis=1)
    bits[rng.random(bits.shape) < flip] ^= 1
    return words, np.packbits(bits, axis=1), labels


@pytest.mark.parametrize(("n", "k"), [(5000, 7), (100, 3), (300, 64), (4097, 64), (1, 1)])
def test_bit_sums_count_each_clusters_set_bits_exactly(n, k):
    # Both ways of counting (histograms of byte values for many rows, the bits themselves
    # for few) against adding up the unpacked bits one row at a time.
    rng = np.random.default_rng(n)
    data = rng.integers(0, 256, (n, 32), dtype=np.uint8)
    labels = rng.integers(0, k, n)
    expected = np.zeros((k, 256), np.int64)
    np.add.at(expected, labels, np.unpackbits(data, axis=1))
    assert np.array_equal(bit_sums(np.ascontiguousarray(data.T), labels, k), expected)


@pytest.mark.parametrize(("n_words", "count"), [(256, 8), (7, 7), (40, 1), (3, 2)])
def test_the_nearest_words_come_in_order_of_distance_then_word(n_words, count):
    rng = np.random.default_rng(n_words)
    words = rng.integers(0, 256, (n_words, 32), dtype=np.uint8)
    rows = rng.integers(0, 256, (300, 32), dtype=np.uint8)
    rows[: min(10, n_words)] = words[: min(10, n_words)]  # exact hits
    words[-1] = words[0]  # a tie: the first word wins
    expected = np.argsort(hamming_distances(rows, words), axis=1, kind="stable")[:, :count]
    assert np.array_equal(_nearest(words, rows, count), expected)


def test_k_majority_finds_the_words_behind_noisy_copies():
    rng = np.random.default_rng(0)
    words, rows, _ = _clusters(rng, 6, 200)
    found = k_majority(rows, 6, seed=1, iterations=20)
    # Each true word is recovered exactly: the per-bit majority of 200 copies with 4 % of
    # their bits flipped is the word itself.
    for word in words:
        assert any(np.array_equal(word, f) for f in found)
    # A word is its members' majority, bit by bit.
    distances = np.unpackbits(rows[:, None, :] ^ found[None, :, :], axis=2).sum(axis=2)
    nearest = distances.argmin(axis=1)
    for k in range(len(found)):
        members = np.unpackbits(rows[nearest == k], axis=1)
        assert np.array_equal(np.packbits(2 * members.sum(axis=0) > len(members)), found[k])
    assert len(k_majority(rows[:3], 10)) == 3  # no more words than distinct rows


def test_a_tree_of_bits_descends_by_hamming_distance_and_round_trips():
    rng = np.random.default_rng(1)
    _, rows, labels = _clusters(rng, 8, 100)
    tree = train_binary_tree(rows, 4, seed=0)
    assert isinstance(tree, BinaryVocabularyTree) and tree.top.dtype == np.uint8
    words = tree.assign(rows)
    cells = tree.top_cells(rows, 2)

    # The leaf word is the nearest leaf of the nearest top word, by Hamming distance.
    def hamming(a, b):
        return np.unpackbits(a[:, None, :] ^ b[None, :, :], axis=2).sum(axis=2)

    top = hamming(rows, tree.top)
    assert np.array_equal(top.min(axis=1), top[np.arange(len(rows)), cells[:, 0]])
    for row, word in enumerate(words[:50]):
        cell = cells[row, 0]
        leaves = tree.leaves[tree.leaf_starts[cell] : tree.leaf_starts[cell + 1]]
        assert tree.leaf_starts[cell] <= word < tree.leaf_starts[cell + 1]
        assert (
            hamming(rows[row : row + 1], leaves).min()
            == hamming(rows[row : row + 1], tree.leaves[word : word + 1])[0, 0]
        )
    # Copies of one word share few words: the tree keeps the clusters apart.
    assert all(len(set(words[labels == k].tolist())) <= 4 for k in range(8))
    again = stored_tree(tree.to_arrays("tree."), "tree.")
    assert isinstance(again, BinaryVocabularyTree)
    assert np.array_equal(again.assign(rows), words)
    assert [len(w) for w in again.assign_each([rows[:5], rows[5:9]], batch_rows=3)] == [5, 4]
    with pytest.raises(TypeError, match="packed uint8"):
        tree.assign(rows.astype(np.float32))


def test_a_stored_float_tree_stays_a_float_tree():
    rng = np.random.default_rng(2)
    rows = rng.standard_normal((300, 16)).astype(np.float32)
    tree = train_tree(rows, 4)
    assert isinstance(stored_tree(tree.to_arrays()), VocabularyTree)
    packed = rng.integers(0, 256, (3, 32), dtype=np.uint8)
    as_bits = tree_rows(train_binary_tree(packed, 2), packed, lambda d, s: d.astype(np.float32))
    assert as_bits.dtype == np.uint8
    assert tree_rows(tree, packed, lambda d, s: d.astype(np.float32)).dtype == np.float32
