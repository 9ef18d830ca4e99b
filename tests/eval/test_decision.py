from visloc.eval.decision import sweep
from visloc.eval.queries import QueryOutcome


def _outcome(right, score, rival, view, evidence):
    return QueryOutcome(
        "q",
        "localized",
        score,
        [right],
        "p",
        "i",
        1.0,
        evidence={
            "score": score,
            "rival_score": rival,
            "view_inliers": view,
            "evidence_inliers": evidence,
        },
    )


def test_the_sweep_applies_the_localizers_rule_at_each_threshold():
    outcomes = [
        _outcome(True, 40.0, 5.0, 60, 60),  # clear and right
        _outcome(True, 20.0, 12.0, 25, 25),  # right, a close rival (ratio 1.67)
        _outcome(False, 30.0, 20.0, 14, 40),  # wrong, close rival, a weak view
        _outcome(False, 8.0, 1.0, 9, 9),  # wrong, little evidence
    ]
    strangers = [_outcome(False, 6.0, 5.0, 10, 10), _outcome(False, 9.0, 1.0, 30, 30)]
    rows = sweep(outcomes, [1.0, 2.0], [0, 12], distractors=strangers)
    by = {(r["place_ratio"], r["min_inliers"]): r for r in rows}
    # Everything that reaches a decision is confident with no thresholds.
    assert by[1.0, 0]["localized_share"] == 1.0 and by[1.0, 0]["precision"] == 0.5
    assert by[1.0, 0]["distractors_confident_share"] == 1.0
    # An inlier floor of 12 drops the fourth query and the first stranger.
    assert by[1.0, 12]["localized_share"] == 0.75
    assert by[1.0, 12]["confident_wrong_share"] == 0.25
    assert by[1.0, 12]["distractors_confident_share"] == 0.5
    # Place ratio 2 drops the close rivals (queries 2 and 3): only the clear answer is left.
    assert by[2.0, 12]["localized_share"] == 0.25 and by[2.0, 12]["precision"] == 1.0
    assert by[2.0, 12]["recall"] == 0.25 and by[2.0, 12]["confident_wrong_share"] == 0.0
    assert by[2.0, 12]["distractors_confident_share"] == 0.5  # 9 > 2 x 1, 30 inliers


def test_answers_without_evidence_are_never_confident():
    bare = QueryOutcome("q", "not_found", 0.0, [], None, None, 1.0)
    (row,) = sweep([bare], [1.0], [0])
    assert row["localized_share"] == 0.0 and row["precision"] is None
