import numpy as np

from visloc.index.inverted_file import InvertedFile


def test_scores_are_tf_idf_cosines():
    words = [np.array([0, 1, 1]), np.array([1, 2]), np.array([3])]
    index = InvertedFile.build(words, np.array([10, 11, 12]), n_words=4)
    idf = np.log(3 / np.array([1, 2, 1, 1]))
    np.testing.assert_allclose(index.idf, idf, rtol=1e-6)
    # Image 10 as a vector: sqrt(counts) * idf, unit length; the query [0] hits word 0 only.
    v10 = np.array([1.0, np.sqrt(2), 0, 0]) * idf
    expected = v10[0] / np.linalg.norm(v10)
    np.testing.assert_allclose(index.scores(np.array([0])), [expected, 0, 0], rtol=1e-6)
    ids, scores = index.top(np.array([3, 3]), 2)
    assert ids[0] == 12 and scores[0] > 0.999


def test_adding_and_removing_images_equals_building_from_scratch():
    rng = np.random.default_rng(1)
    words = [rng.integers(0, 50, rng.integers(5, 30)) for _ in range(8)]
    ids = np.arange(100, 108)
    whole = InvertedFile.build(words, ids, 50)
    grown = InvertedFile.build(words[:5], ids[:5], 50)
    grown.add(words[5:], ids[5:])
    query = rng.integers(0, 50, 20)
    np.testing.assert_allclose(grown.scores(query), whole.scores(query), rtol=1e-5)
    grown.remove(np.array([101, 106]))
    keep = [k for k in range(8) if ids[k] not in (101, 106)]
    rebuilt = InvertedFile.build([words[k] for k in keep], ids[keep], 50)
    np.testing.assert_allclose(grown.scores(query), rebuilt.scores(query), rtol=1e-5)
    again = InvertedFile.from_arrays(grown.to_arrays("x."), "x.")
    np.testing.assert_array_equal(again.image_ids, rebuilt.image_ids)
    np.testing.assert_allclose(again.scores(query), rebuilt.scores(query), rtol=1e-6)


def test_top_k_is_exact_with_ties_broken_by_id():
    from visloc.index.inverted_file import top_k

    ids = np.array([40, 10, 30, 20, 50])
    scores = np.array([0.5, 0.0, 0.5, 0.5, 0.9], np.float32)
    got_ids, got_scores = top_k(ids, scores, 3)
    assert got_ids.tolist() == [50, 20, 30]
    np.testing.assert_array_equal(got_scores, np.array([0.9, 0.5, 0.5], np.float32))
    assert top_k(ids, scores, 10)[0].tolist() == [50, 20, 30, 40, 10]
    assert top_k(ids, scores, 0)[0].tolist() == []


def test_a_subset_scores_its_images_exactly_as_the_whole():
    rng = np.random.default_rng(3)
    words = [rng.integers(0, 64, rng.integers(5, 60)) for _ in range(30)]
    whole = InvertedFile.build(words, np.arange(100, 130), 64)
    query = rng.integers(0, 64, 40)
    parts = [whole.subset(np.arange(100, 130)[k::3]) for k in range(3)]
    full = dict(zip(whole.image_ids.tolist(), whole.scores(query).tolist(), strict=True))
    for part in parts:
        np.testing.assert_array_equal(part.idf, whole.idf)
        for image_id, score in zip(part.image_ids, part.scores(query), strict=True):
            assert score == full[int(image_id)]  # bit-identical, not approximately


def test_pair_similarity_is_the_score_of_one_image_as_the_others_query():
    rng = np.random.default_rng(4)
    words = [rng.integers(0, 40, rng.integers(3, 25)) for _ in range(6)]
    index = InvertedFile.build(words, np.arange(200, 206), 40)
    a, b = np.array([0, 1, 2, 5, 3]), np.array([3, 1, 4, 0, 3])
    expected = [index.scores(words[i])[j] for i, j in zip(a, b, strict=True)]
    np.testing.assert_allclose(index.pair_similarity(a, b), expected, rtol=1e-5)
    np.testing.assert_allclose(index.pair_similarity(np.array([4]), np.array([4])), [1.0])
    assert index.pair_similarity(np.zeros(0), np.zeros(0)).shape == (0,)
