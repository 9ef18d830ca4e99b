import numpy as np

from visloc.engine import LocalExecutor
from visloc.eval.loo import PairwiseCounts, evaluate_loo, pairwise_counts, per_place_table
from visloc.matching.nn import match_counts
from visloc.matching.options import MatchOptions


def test_classification_by_each_score():
    # Three images: 0 and 1 in place 0, 2 in place 1.
    forward = np.array([[0, 10, 12], [1, 0, 0], [3, 0, 0]])
    counts = PairwiseCounts(forward, np.zeros_like(forward), 0.0)
    places = np.array([0, 0, 1])
    # image 0: vs 1 (place 0) f=10 r=1; vs 2 (place 1) f=12 r=3.
    two_min = evaluate_loo(counts, places, 2, "2min")
    assert two_min.place_scores[0].tolist() == [2, 6]
    assert two_min.predicted.tolist() == [1, 0, 0]
    total = evaluate_loo(counts, places, 2, "sum")
    assert total.place_scores[0].tolist() == [11, 15]
    biggest = evaluate_loo(counts, places, 2, "max")
    assert biggest.place_scores[1].tolist() == [10, 0]
    table = per_place_table(two_min, ["a", "b"])
    assert table == [
        {"place": "a", "images": 2, "misclassified": 1, "error_pct": 50.0},
        {"place": "b", "images": 1, "misclassified": 1, "error_pct": 100.0},
        {"place": "all", "images": 3, "misclassified": 2, "error_pct": 66.67},
    ]
    assert two_min.accuracy == 1 / 3


def test_pairwise_counts_match_direct_matching():
    rng = np.random.default_rng(0)
    base = rng.uniform(0, 200, (60, 128)).astype(np.float32)
    descriptors = [base + rng.normal(0, s, base.shape).astype(np.float32) for s in (1, 20, 60)]
    options = MatchOptions(matcher="brute")
    with LocalExecutor(2) as executor:
        counts = pairwise_counts(descriptors, options, executor)
    for i in range(3):
        for j in range(3):
            if i != j:
                direct = match_counts(descriptors[i], descriptors[j], options)
                assert counts.forward[i, j] == direct.forward
                assert counts.forward[j, i] == direct.reverse
                assert counts.mutual[i, j] == direct.mutual
    assert np.all(np.diag(counts.forward) == 0)
