import numpy as np

from visloc.index.vocabulary_tree import VocabularyTree, train_tree, tree_branching


def _clusters(seed=0, per=40, dim=16):
    """Four far-apart groups of three tight clusters each: labels 0..11."""
    rng = np.random.default_rng(seed)
    groups = rng.uniform(0, 100, (4, dim))
    centres = np.repeat(groups, 3, axis=0) + rng.uniform(-3, 3, (12, dim))
    labels = np.repeat(np.arange(12), per)
    points = centres[labels] + rng.normal(0, 0.05, (len(labels), dim))
    return points.astype(np.float32), labels


def test_tree_words_follow_the_clusters():
    points, labels = _clusters()
    tree = train_tree(points, branching=4, seed=0)
    assert len(tree.top) == 4 and tree.n_words <= 16
    words = tree.assign(points)
    # The top words are the groups and no leaf word mixes two clusters.
    for word in np.unique(words):
        assert len(set(labels[words == word].tolist())) == 1
    # A word's id lies in its top cell's leaf range.
    cells = tree.top_cells(points)[:, 0]
    assert np.all(words >= tree.leaf_starts[cells]) and np.all(words < tree.leaf_starts[cells + 1])
    again = VocabularyTree.from_arrays(tree.to_arrays("t."), "t.")
    np.testing.assert_array_equal(again.assign(points), words)


def test_branching_grows_with_the_map_and_is_capped():
    assert tree_branching(100, 8.0, 256) == 4
    assert tree_branching(1_000_000, 8.0, 256) == 256
    assert tree_branching(0, 8.0, 256) == 2


def test_sets_assigned_in_batches_get_the_words_of_one_by_one():
    points, _ = _clusters(seed=2)
    tree = train_tree(points, branching=4, seed=0)
    sets = [points[:7], points[7:7], points[7:100], points[100:101], points[101:]]
    for batch_rows in (1, 50, 10_000):  # every set alone, some together, all at once
        found = list(tree.assign_each(iter(sets), batch_rows=batch_rows))
        assert [len(w) for w in found] == [len(s) for s in sets]
        for words, descriptors in zip(found, sets, strict=True):
            np.testing.assert_array_equal(words, tree.assign(descriptors))
    assert list(tree.assign_each([])) == []
