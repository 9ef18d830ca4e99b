import numpy as np
import pytest

from visloc.matching.nn import (
    KdTreeIndex,
    count_from_neighbours,
    match_counts,
    ratio_test,
    squared_distances,
    two_nearest,
)
from visloc.matching.options import MatchOptions
from visloc.matching.scores import image_scores


def _points(*rows: list[float]) -> np.ndarray:
    out = np.zeros((len(rows), 128), np.float32)
    for i, r in enumerate(rows):
        out[i, : len(r)] = r
    return out


def test_two_nearest_exact_on_hand_made_descriptors():
    a = _points([0, 0], [10, 0])
    b = _points([1, 0], [3, 0], [10, 2])
    d = squared_distances(a, b)
    assert np.array_equal(d, [[1, 9, 104], [81, 49, 4]])
    rows = two_nearest(d, axis=1)
    assert rows.index.tolist() == [0, 2]
    assert rows.sqdist.tolist() == [[1, 9], [4, 49]]
    cols = two_nearest(d, axis=0)
    assert cols.index.tolist() == [0, 0, 1]
    assert cols.sqdist.tolist() == [[1, 81], [9, 49], [4, 104]]
    assert np.array_equal(d, [[1, 9, 104], [81, 49, 4]]), "the matrix is restored"


@pytest.mark.parametrize(("n_a", "n_b"), [(0, 5), (5, 0), (1, 1), (700, 200), (3, 70_000)])
def test_squared_distances_in_blocks_are_the_plain_formula(n_a, n_b):
    # 700 x 200 is three row blocks (the last one short); 3 x 70,000 is one row per block.
    rng = np.random.default_rng(n_a + n_b)
    a = rng.integers(0, 256, (n_a, 16)).astype(np.uint8)
    b = rng.integers(0, 256, (n_b, 16)).astype(np.uint8)
    fa, fb = a.astype(np.float32), b.astype(np.float32)
    plain = (fa * fa).sum(1)[:, None] + (fb * fb).sum(1)[None, :]
    plain -= 2.0 * (fa @ fb.T)
    found = squared_distances(a, b)
    assert found.shape == (n_a, n_b) and found.dtype == np.float32
    np.testing.assert_array_equal(found, np.maximum(plain, 0.0))  # integers: exact


def test_ratio_test_is_strict_on_squared_distances():
    a = _points([0, 0])
    b = _points([7, 0], [10, 0])  # (7/10)^2 = 0.49 exactly: not kept
    nn = two_nearest(squared_distances(a, b), axis=1)
    assert not ratio_test(nn, 0.49)[0]
    assert ratio_test(nn, 0.4901)[0]


def test_forward_reverse_and_mutual_counts():
    a = _points([0, 0], [10, 0], [20, 0])
    b = _points([0.5, 0], [10.5, 0], [30, 0])
    counts = match_counts(a, b, MatchOptions(matcher="brute"))
    # a0->b0, a1->b1 pass; a2's nearest b2 at 10 vs b1 at 9.5: fails.
    # b0->a0, b1->a1 pass; b2->a2 (100 vs 400) passes: reverse = 3.
    assert (counts.forward, counts.reverse, counts.mutual) == (2, 3, 2)


def test_too_few_descriptors_give_no_matches():
    assert match_counts(_points([0]), _points([0], [1]), MatchOptions()).forward == 0


@pytest.mark.parametrize("n", [2, 7, 50])
def test_two_nearest_agrees_with_sorting(n):
    rng = np.random.default_rng(n)
    d = squared_distances(rng.normal(size=(40, 128)), rng.normal(size=(n, 128)))
    nn = two_nearest(d.copy(), axis=1)
    assert np.array_equal(nn.index, d.argmin(axis=1))
    assert np.allclose(nn.sqdist, np.sort(d, axis=1)[:, :2])


def test_flann_agrees_with_brute_force_on_separated_clusters():
    rng = np.random.default_rng(1)
    centres = rng.uniform(0, 255, (300, 128)).astype(np.float32)
    a = centres + rng.normal(0, 1, centres.shape).astype(np.float32)
    b = centres[::-1] + rng.normal(0, 1, centres.shape).astype(np.float32)
    options = MatchOptions(flann_checks=64)
    brute = match_counts(a, b, MatchOptions(matcher="brute"))
    flann = match_counts(
        a, b, MatchOptions(matcher="flann"), KdTreeIndex(a, options), KdTreeIndex(b, options)
    )
    assert brute.forward == brute.reverse == brute.mutual == 300
    assert flann.forward >= 290 and flann.mutual >= 285


def test_mutual_requires_both_directions():
    a = _points([0, 0], [1, 0])
    b = _points([0.4, 0], [50, 0])
    forward = two_nearest(squared_distances(a, b), axis=1)
    reverse = two_nearest(squared_distances(b, a), axis=1)
    counts = count_from_neighbours(forward, reverse, 0.49)
    # a0 and a1 both pick b0 first, but only a0 is b0's nearest and only a0 passes the ratio.
    assert counts.mutual == 1


def test_scores():
    f, r, m = np.array([10, 3, 0]), np.array([4, 8, 6]), np.array([2, 1, 0])
    assert image_scores(f, r, m, "2min").tolist() == [8, 6, 0]
    assert image_scores(f, r, m, "sum").tolist() == [14, 11, 6]
    assert image_scores(f, r, m, "max").tolist() == [10, 8, 6]
    assert image_scores(f, r, m, "mutual").tolist() == [2, 1, 0]
