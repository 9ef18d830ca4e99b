"""The Python API on a real SQLite map: build, open, iterate, locate (array, file, bytes),
add, remove, index — the README's example, run."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

import visloc.api as visloc
from tests.synthetic import (
    random_homography,
    textured_scene,
    warped_view,
    write_image,
    write_places,
)
from visloc.errors import ImageError, OptionError


def test_the_api_round_trip(tmp_path):
    write_places(tmp_path / "data", n_places=3, views=3)
    db = str(tmp_path / "map.db")
    summary = visloc.build(tmp_path / "data", db, name="rooms")
    assert (summary.places, summary.images) == (3, 9)
    scene = textured_scene(101)
    query = warped_view(scene, random_homography(5, scene.shape[:2]))
    write_image(tmp_path / "q.png", query)
    with visloc.Map.open(db) as rooms:
        assert rooms.name == "rooms"
        assert [p.name for p in rooms.places] == ["room-0", "room-1", "room-2"]
        assert [i.name for i in rooms.images_of("room-1")] == [
            "room-1/view-0.png",
            "room-1/view-1.png",
            "room-1/view-2.png",
        ]
        from_array = rooms.locate(query)
        from_file = rooms.locate(tmp_path / "q.png")
        from_bytes = rooms.locate(cv2.imencode(".png", query[:, :, ::-1])[1].tobytes())
        assert {a.place for a in (from_array, from_file, from_bytes)} == {"room-1"}
        assert rooms.locate(query, method="thesis-sift").method == "thesis-sift"
        with pytest.raises(OptionError, match="RGB uint8"):
            rooms.locate(query.astype(np.float32))
        with pytest.raises(ImageError, match="empty image"):
            rooms.locate(np.zeros((0, 0, 3), np.uint8))
        thin = rooms.locate(np.full((1, 2048, 3), 128, np.uint8))  # a thin image answers
        assert thin.status == "insufficient_features"
        # A new place, then the old room-1 removed: the answer follows the map.
        write_places(tmp_path / "more", n_places=2, views=3)
        done = rooms.add(tmp_path / "more" / "room-1", layout="sequence", place="room-9")
        assert done["added_images"] == 3 and len(rooms.images) == 12
        rooms.remove(places=["room-1"])
        assert "room-1" not in [p.name for p in rooms.places]
        assert rooms.locate(query).place == "room-9"
        made = rooms.index("hierarchical")
        assert made["images"] == 9
        assert rooms.locate(query, method="hierarchical-global").place == "room-9"
