"""Maps grown and shrunk in place: the default's index follows, the others are dropped."""

import dataclasses
import shutil

import numpy as np
import pytest

from tests.synthetic import random_homography, textured_scene, warped_view, write_places
from visloc.engine import LocalExecutor
from visloc.errors import IncompatibleMapError, NotFoundError
from visloc.io.layouts import read_dataset
from visloc.mapping.build import IndexRequest, build_map, default_indexes
from visloc.mapping.update import add_images, remove_images
from visloc.methods import configure, get_method
from visloc.store import MapStore


def _query(room: int) -> np.ndarray:
    scene = textured_scene(100 + room)
    return warped_view(scene, random_homography(77 + room, scene.shape[:2], 1.5))


def _answers(map_data):
    localizer = configure("visloc").create()
    localizer.prepare(map_data)
    return [
        (r.status, r.place, r.view and r.view.image)
        for r in map(localizer.locate, map(_query, range(4)))
    ]


def test_a_map_grown_in_halves_answers_like_one_built_at_once(tmp_path):
    write_places(tmp_path / "all", n_places=4, views=3)
    for half, rooms in (("first", (0, 1)), ("second", (2, 3))):
        for room in rooms:
            shutil.copytree(tmp_path / "all" / f"room-{room}", tmp_path / half / f"room-{room}")
    hierarchical = get_method("hierarchical").indexer
    with MapStore.open(str(tmp_path / "m.db"), create=True) as store, LocalExecutor(2) as ex:
        build_map(read_dataset("folders", tmp_path / "all"), store, ex, name="whole")
        build_map(
            read_dataset("folders", tmp_path / "first"),
            store,
            ex,
            name="grown",
            indexes=[
                *default_indexes(),
                IndexRequest(
                    hierarchical, dataclasses.replace(hierarchical.options, cluster_places=False)
                ),
            ],
        )
        done = add_images(store, "grown", read_dataset("folders", tmp_path / "second"), ex)
        assert done["added_images"] == 6 and done["added_places"] == ["room-2", "room-3"]
        assert done["indexes_updated"] == ["visloc"] and done["indexes_dropped"] == ["hierarchical"]
        with pytest.raises(IncompatibleMapError, match="in the map already"):
            add_images(store, "grown", read_dataset("folders", tmp_path / "second"), ex)
        whole = store.load_map("whole", features="lazy")
        grown = store.load_map("grown", features="lazy")
    assert len(grown.images) == 12 and len(grown.places) == 4
    assert ("hierarchical", "index") not in grown.artefacts
    # Same places and views; the vocabulary was trained on half the map only.
    assert [a[:2] for a in _answers(grown)] == [a[:2] for a in _answers(whole)]
    assert all(status == "localized" for status, _, _ in _answers(grown))


def test_removing_a_place_takes_its_images_and_index_entries(tmp_path):
    write_places(tmp_path / "data", n_places=4, views=3)
    with MapStore.open(str(tmp_path / "m.db"), create=True) as store, LocalExecutor(2) as ex:
        build_map(read_dataset("folders", tmp_path / "data"), store, ex, name="rooms")
        done = remove_images(store, "rooms", places=["room-3"], images=["room-0/view-0.png"])
        assert done["removed_images"] == 4 and done["indexes_updated"] == ["visloc"]
        with pytest.raises(NotFoundError, match="room-9"):
            remove_images(store, "rooms", places=["room-9"])
        smaller = store.load_map("rooms", features="lazy")
    assert sorted(p.name for p in smaller.places) == ["room-0", "room-1", "room-2"]
    assert len(smaller.images) == 8
    answers = _answers(smaller)
    assert answers[3][0] in ("not_found", "ambiguous") and answers[3][1] != "room-3"
    assert answers[0][:2] == ("localized", "room-0") and answers[0][2] != "room-0/view-0.png"
