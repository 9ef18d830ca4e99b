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
    # Every answer that is not confident (uncertain and insufficient features) counts.
    assert metrics["uncertain_share"] == 0.5
    assert metrics["insufficient_features_share"] == 0.25
    assert metrics["precision_when_localized"] == 0.5
    assert metrics["median_latency_ms"] == 10.0
    assert curve["threshold"] == [50, 40, 10, 0]
    assert curve["precision"] == pytest.approx([1.0, 0.5, 2 / 3, 0.5])
    assert curve["recall"] == pytest.approx([0.25, 0.25, 0.5, 0.5])


def test_pose_metrics_count_missing_poses_as_outside():
    outcomes = [_outcome("localized", 9, [True]) for _ in range(4)]
    for o, (t, r) in zip(outcomes[:3], [(0.1, 1.0), (0.4, 4.0), (2.0, 8.0)], strict=True):
        o.pose_position_error_m, o.pose_rotation_error_deg = t, r
    metrics, _ = summarise(outcomes)
    assert metrics["pose_share"] == 0.75
    assert metrics["pose_within_0.25m_2deg"] == 0.25
    assert metrics["pose_within_0.5m_5deg"] == 0.5
    assert metrics["pose_within_5m_10deg"] == 0.75
    assert metrics["pose_position_error_median_m"] == pytest.approx(0.4)
    # evo's statistics of the posed queries' errors, the RMSE first.
    assert metrics["pose_position_error_rmse_m"] == pytest.approx(((0.01 + 0.16 + 4) / 3) ** 0.5)
    assert metrics["pose_position_error_max_m"] == pytest.approx(2.0)
    assert metrics["pose_rotation_error_mean_deg"] == pytest.approx(13 / 3)
    assert metrics["pose_rotation_error_rmse_deg"] == pytest.approx((81 / 3) ** 0.5)
    assert metrics["pose_rotation_error_max_deg"] == pytest.approx(8.0)
