"""Every answer consistent with itself: the invariants of :mod:`visloc.eval.consistency` on
small hand-made answers (each broken one named), then on every method's answers over maps of
every shared set (the corridor, the loop, the kitchen with 3-D, ie-tower a folder per level)
with queries of the set and of other buildings."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

import visloc.api as visloc
from visloc.errors import VislocError
from visloc.eval.consistency import answer_violations
from visloc.methods import methods

VIEW = {"image_id": 3, "image": "a.jpg", "place": "p1", "score": 9.0}


def localized(**changes):
    answer = {
        "status": "localized",
        "place": "p1",
        "score": 10.0,
        "view": dict(VIEW),
        "camera_pose": None,
        "places": [{"place": "p1", "score": 10.0}, {"place": "p2", "score": 4.0}],
        "details": {},
    }
    return answer | changes


def test_a_consistent_answer_breaks_nothing():
    assert answer_violations(localized()) == []
    assert answer_violations({"status": "ambiguous", "place": None, "view": None}) == []


def test_each_broken_invariant_is_named():
    assert answer_violations({"status": "ambiguous", "place": "p1", "view": VIEW}) == [
        "place set on a ambiguous answer",
        "view set on a ambiguous answer",
    ]
    assert answer_violations(localized(place=None)) == [
        "a localized answer without a place or a view"
    ]
    assert answer_violations(localized(place="p2", view=VIEW | {"place": "p2"})) == [
        "place p2 but the best-scored place is p1"
    ]
    assert answer_violations(localized(score=4.0)) == [
        "score 4.0 but the best-scored place's is 10.0"
    ]
    assert answer_violations(localized(view=VIEW | {"place": "p3"})) == [
        "place p1 but the view is taken in p3, not said"
    ]


def test_a_place_from_the_pose_says_so_and_names_the_scored_place():
    pose = {"position": [0, 0, 0]}
    said = {"place_from": "pose", "scored_place": "p1", "view_place": "p1"}
    assert answer_violations(localized(place="p2", camera_pose=pose, details=said)) == []
    unposed = localized(place="p2", details=said)
    assert answer_violations(unposed) == ["placed by the pose, without a pose"]
    wrong = localized(place="p2", camera_pose=pose, details=said | {"scored_place": "p2"})
    assert answer_violations(wrong) == ["placed by the pose, but the scored place is not p1"]


def _linked(folder: Path, sources: list[Path]) -> Path:
    folder.mkdir(parents=True)
    for source in sources:
        (folder / source.name).symlink_to(source)
    return folder


def _ie_tower_folders(root: Path, out: Path) -> tuple[Path, list[Path]]:
    """Four levels of ie-tower, a folder each (every 4th gallery frame), and 3 queries each."""
    rows = list(csv.DictReader((root / "metadata.csv").open()))
    queries = []
    for level in ("floor3", "floor4", "floor12", "basement2"):
        gallery = [r for r in rows if r["floor"] == level and r["split"] == "gallery"]
        asked = [r for r in rows if r["floor"] == level and r["split"] == "query"]
        _linked(out / level, [root / r["image"] for r in gallery[::4]])
        queries += [root / r["image"] for r in asked[:: max(1, len(asked) // 3)][:3]]
    return out, queries


@pytest.fixture(scope="module")
def shared_maps(shared_data, tmp_path_factory):
    """One database of the shared sets' maps, each with its queries and focal length."""
    tmp = tmp_path_factory.mktemp("consistency")
    db = str(tmp / "maps.db")
    others = sorted((shared_data / "distractors").glob("*.jpg"))[::1500]
    corridor = shared_data / "corridor"
    visloc.build(corridor / "ref", db, layout="sequence", name="corridor")
    samples = sorted((shared_data / "rtabmap-loop" / "samples").glob("*.jpg"), key=_number)
    loop = _linked(tmp / "loop", samples[:40])
    visloc.build(loop, db, layout="sequence", name="loop")
    kitchen = ["layout.stride=20", "layout.until=400", "layout.focal=525"]
    visloc.build(shared_data / "7scenes-redkitchen", db, layout="7scenes", name="kitchen",
                 settings=kitchen)  # fmt: skip
    levels, tower = _ie_tower_folders(shared_data / "ie-tower", tmp / "ie-tower")
    visloc.build(levels, db, layout="folders", name="ie-tower")
    frames = shared_data / "7scenes-redkitchen" / "frames"
    asked = {
        "corridor": (sorted((corridor / "query").glob("*.jpg"))[::14], None),
        "loop": (samples[40::7], None),
        "kitchen": ([frames / f"frame-{k:06d}.color.jpg" for k in range(410, 800, 80)], 525.0),
        "ie-tower": (tower, None),
    }
    for name in asked:
        with visloc.Map.open(db, name) as stored:
            stored.index("hierarchical")
            stored.index("compact-topological")
    return db, {name: (images + others, focal) for name, (images, focal) in asked.items()}


def _number(path: Path) -> int:
    return int(path.stem)


@pytest.mark.data
def test_every_methods_answers_are_consistent_on_every_shared_set(shared_maps):
    db, asked = shared_maps
    broken, answered, localized_count = [], 0, 0
    for name, (images, focal) in asked.items():
        with visloc.Map.open(db, name) as stored:
            for method in methods():
                shown = images[:2] if method == "asift-3d" else images
                for image in shown:
                    try:
                        answer = stored.locate(str(image), method=method, focal=focal).to_dict()
                    except VislocError:
                        break  # a method that cannot serve this map refuses every query
                    answered += 1
                    localized_count += answer["status"] == "localized"
                    broken += [
                        f"{name}/{method}/{image.name}: {v}" for v in answer_violations(answer)
                    ]
    assert broken == []
    # The answers checked are many and of both kinds.
    assert answered >= 150
    assert 0 < localized_count < answered
