"""Right or adjacent: a wrong answer one edge of the place graph from a true place."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from visloc.eval.adjacency import PlaceGraph
from visloc.eval.queries import QueryOutcome, adjacency_metrics
from visloc.io.layouts import Query
from visloc.store.records import MapData, StoredImage, StoredPlace
from visloc.types import MapInfo


def _image(k: int, place: int, x: float | None = None) -> StoredImage:
    pose = None if x is None else np.diag([1.0, 1.0, 1.0, 1.0])
    if pose is not None:
        pose[0, 3] = x
    return StoredImage(k, place, f"seq/{k}.jpg", f"/d/{k}.jpg", k, 64, 48, 10, pose, None)


def _chain(posed: bool = False) -> MapData:
    """Places a - b - c - d in a chain, two images each (posed 1 m apart along x)."""
    info = MapInfo(1, "m", "sequence", 4, 3, 8, 80, {}, "", {})
    places = [StoredPlace(k, name, "", {}) for k, name in enumerate("abcd")]
    images = [_image(k, k // 2, float(k) if posed else None) for k in range(8)]
    return MapData(info, places, [(0, 1, 1.0), (1, 2, 1.0), (2, 3, 1.0)], images)


def test_a_place_one_edge_from_the_truth_is_adjacent_and_two_are_not():
    graph = PlaceGraph.of(_chain())
    assert graph.neighbours["b"] == {"a", "c"}
    query = Query("q", Path("q.jpg"), truth_place="b")
    assert [graph.is_adjacent(p, query) for p in ("b", "a", "c", "d", None)] == [
        True, True, True, False, False,
    ]  # fmt: skip


def test_the_true_places_of_image_lists_and_poses():
    graph = PlaceGraph.of(_chain(posed=True))
    # Images 4 and 5 are place c (by their path in the map, or their file name).
    by_images = Query("q", Path("q.jpg"), truth_images=frozenset({"seq/4.jpg", "5.jpg"}))
    assert graph.true_places(by_images) == {"c"}
    assert graph.is_adjacent("d", by_images) and not graph.is_adjacent("a", by_images)
    # A true pose at x = 6.2: only image 6 (place d) is within a near view's 0.5 m.
    pose = np.eye(4)
    pose[0, 3] = 6.2
    assert graph.true_places(Query("q", Path("q.jpg"), pose=pose)) == {"d"}
    assert graph.true_places(Query("q", Path("q.jpg"))) == frozenset()


def _outcome(status: str, right: bool, adjacent: bool | None) -> QueryOutcome:
    return QueryOutcome("q", status, 1.0, [right], None, None, 1.0, right_or_adjacent=adjacent)


def test_confident_wrong_answers_split_into_adjacent_and_elsewhere():
    outcomes = [
        _outcome("localized", True, True),
        _outcome("localized", False, True),
        _outcome("localized", False, False),
        _outcome("ambiguous", False, True),
    ]
    wrong = np.array([False, True, True, False])
    assert adjacency_metrics(outcomes, wrong) == {
        "right_or_adjacent_at_1": 0.75,
        "false_positive_adjacent_rate": 0.25,
        "false_positive_elsewhere_rate": 0.25,
    }
    # Not scored (no graph): no such metrics.
    assert adjacency_metrics([*outcomes, _outcome("localized", True, None)], wrong) == {}
