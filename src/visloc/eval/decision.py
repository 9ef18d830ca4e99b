"""How the default's decision thresholds trade confident answers for precision.

One run of a query set with the thresholds relaxed (``decision.min_inliers=0``,
``decision.min_votes=0``, ``decision.place_ratio=1``: every answer that reaches a decision is
``localized``) records each answer's evidence; :func:`sweep` then applies the localizer's own
rule (:func:`visloc.methods.placevote.decision.decide`) at every pair of thresholds, without
locating anything again. Queries of other buildings (``distractors``) give the share that would
be answered confidently although the image is not of the map.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Sequence
from typing import Any

from visloc.eval.queries import QueryOutcome
from visloc.methods.placevote.decision import decide
from visloc.methods.placevote.options import DecisionOptions

#: The thresholds relaxed for the recording run (as ``--set`` overrides).
RELAXED = ("decision.min_inliers=0", "decision.min_votes=0", "decision.place_ratio=1")


def _confident(outcome: QueryOutcome, options: DecisionOptions) -> bool:
    e = outcome.evidence
    if not e:
        return False
    status = decide(
        e["score"], e["rival_score"], int(e["view_inliers"]), int(e["evidence_inliers"]), options
    )
    return status == "localized"


def sweep(
    outcomes: Sequence[QueryOutcome],
    place_ratios: Iterable[float],
    min_inliers: Iterable[int],
    *,
    distractors: Sequence[QueryOutcome] = (),
    base: DecisionOptions | None = None,
) -> list[dict[str, Any]]:
    """For each (place_ratio, min_inliers): the share of queries answered confidently, the
    precision of those answers, the confident-and-wrong share of all queries, and the share
    of ``distractors`` answered confidently. ``outcomes`` come from a relaxed run."""
    base = base or DecisionOptions()
    inliers = list(min_inliers)
    n = len(outcomes)
    rows = []
    for ratio in place_ratios:
        for floor in inliers:
            options = dataclasses.replace(base, place_ratio=ratio, min_inliers=floor)
            confident = [o for o in outcomes if _confident(o, options)]
            right = sum(o.right_at_1 for o in confident)
            row: dict[str, Any] = {
                "place_ratio": ratio,
                "min_inliers": floor,
                "localized_share": len(confident) / n if n else 0.0,
                # Confident and right, of all queries: the recall of a precision/recall curve.
                "recall": right / n if n else 0.0,
                "precision": right / len(confident) if confident else None,
                "confident_wrong_share": (len(confident) - right) / n if n else 0.0,
            }
            if distractors:
                row["distractors_confident_share"] = sum(
                    _confident(o, options) for o in distractors
                ) / len(distractors)
            rows.append(row)
    return rows
