import pytest

from visloc.eval.queries import QueryOutcome, summarise


def _outcome(status, score, correct, latency=10.0):
    return QueryOutcome("q", status, score, correct, "p", "i", latency)


def test_recall_precision_and_shares():
    outcomes = [
        _outcome("localized", 50, [True, False]),
        _outcome("localized", 40, [False, True, True]),
        _outcome("uncertain", 10, [True]),
        _outcome("insufficient_features", 0, [], latency=2.0),
    ]
    metrics, curve = summarise(outcomes)
    assert metrics["recall_at_1"] == 0.5
    assert metrics["recall_at_5"] == 0.75
    assert metrics["uncertain_share"] == 0.25
    assert metrics["insufficient_features_share"] == 0.25
    assert metrics["precision_when_localized"] == 0.5
    assert metrics["median_latency_ms"] == 10.0
    assert curve["threshold"] == [50, 40, 10, 0]
    assert curve["precision"] == pytest.approx([1.0, 0.5, 2 / 3, 0.5])
    assert curve["recall"] == pytest.approx([0.25, 0.25, 0.5, 0.5])
