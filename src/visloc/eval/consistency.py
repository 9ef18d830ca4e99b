"""Whether an answer is consistent with itself: its place, view, score, scored places and pose
come from one decision. Checked on the JSON form (``Localization.to_dict()``, or an HTTP
answer), so that any method's answers, stored or served, are checked the same way.

The invariants:

- ``place``, ``view`` and ``camera_pose`` are set only on a ``localized`` answer, and a
  ``localized`` answer has a place and a view;
- a localized answer's place is its best-scored place (``places[0]``) and its ``score`` that
  place's score, unless ``details.place_from`` says "pose" (the camera's pose stands in
  another place) or "verification" (the best-verified view is in a neighbour of it, which
  the vote does not tell apart), and ``details.scored_place`` names the best-scored one;
- the view is taken in the answer's place, unless ``details.view_place`` names the other
  place it is taken in (the vote pooled a neighbour's images, or the pose chose the place).
"""

from __future__ import annotations

from typing import Any

#: Scores are compared to this many decimals (they travel as floats through JSON).
SCORE_TOLERANCE = 1e-6


def answer_violations(answer: dict[str, Any]) -> list[str]:
    """The invariants (the module docstring) that ``answer`` breaks, one line each; empty
    when it is consistent with itself."""
    status = answer.get("status")
    place, view, pose = answer.get("place"), answer.get("view"), answer.get("camera_pose")
    if status != "localized":
        return [
            f"{field} set on a {status} answer"
            for field, value in (("place", place), ("view", view), ("camera_pose", pose))
            if value is not None
        ]
    if place is None or view is None:
        return ["a localized answer without a place or a view"]
    return _scored_place_violations(answer) + _view_violations(answer)


def _scored_place_violations(answer: dict[str, Any]) -> list[str]:
    """A localized answer's place against its best-scored place and its score."""
    details = answer.get("details") or {}
    places = answer.get("places") or []
    if not places:
        return []
    best = places[0]
    found = []
    placed_by = details.get("place_from")
    if placed_by in ("pose", "verification"):
        if details.get("scored_place") != best["place"]:
            found.append(f"placed by the {placed_by}, but the scored place is not {best['place']}")
        if placed_by == "pose" and answer.get("camera_pose") is None:
            found.append("placed by the pose, without a pose")
    elif answer["place"] != best["place"]:
        found.append(f"place {answer['place']} but the best-scored place is {best['place']}")
    score = answer.get("score")
    if score is not None and abs(float(score) - float(best["score"])) > SCORE_TOLERANCE:
        found.append(f"score {score} but the best-scored place's is {best['score']}")
    return found


def _view_violations(answer: dict[str, Any]) -> list[str]:
    """A localized answer's view against its place."""
    details = answer.get("details") or {}
    taken_in = answer["view"].get("place")
    if taken_in == answer["place"] or taken_in == details.get("view_place"):
        return []
    return [f"place {answer['place']} but the view is taken in {taken_in}, not said"]
