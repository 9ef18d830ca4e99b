import numpy as np
import pytest

from tests.synthetic import (
    random_homography,
    seed_build_options,
    textured_scene,
    warped_view,
    write_places,
)
from visloc.engine import LocalExecutor
from visloc.io.layouts import read_dataset
from visloc.mapping.build import build_map
from visloc.methods import configure
from visloc.store import MapStore


@pytest.fixture(scope="module")
def rooms_map(tmp_path_factory):
    root = tmp_path_factory.mktemp("rooms")
    write_places(root / "data", n_places=4, views=3)
    with MapStore.open(str(root / "m.db"), create=True) as store, LocalExecutor(2) as ex:
        build_map(
            read_dataset("folders", root / "data"),
            store,
            ex,
            name="rooms",
            options=seed_build_options(),
        )
        return store.load_map()


@pytest.mark.parametrize("method", ["thesis-sift", "visloc-exhaustive"])
@pytest.mark.parametrize("matcher", ["brute", "flann"])
def test_a_new_view_is_placed_in_its_room(rooms_map, method, matcher):
    localizer = configure(method, [f'matching.matcher="{matcher}"']).create()
    localizer.prepare(rooms_map)
    try:
        for room in range(4):
            scene = textured_scene(100 + room)
            query = warped_view(scene, random_homography(77 + room, scene.shape[:2], 1.5))
            result = localizer.locate(query)
            assert result.status == "localized"
            assert result.place == f"room-{room}"
            assert len(result.candidates) == 5
            assert result.candidates[0].place == result.place
            scores = [c.score for c in result.candidates]
            assert scores == sorted(scores, reverse=True)
            best = result.candidates[0]
            if method == "thesis-sift":
                assert best.score == 2 * min(best.forward, best.reverse)
            else:
                assert best.score == best.mutual
            assert result.view.image == best.image and result.view.place == result.place
            assert result.camera_pose is None
            assert set(result.timings) == {"features_ms", "matching_ms", "decision_ms"}
    finally:
        localizer.close()


def test_unknown_scene_is_uncertain(rooms_map):
    localizer = configure("thesis-sift").create()
    localizer.prepare(rooms_map)
    try:
        result = localizer.locate(textured_scene(999))
    finally:
        localizer.close()
    assert result.status == "uncertain"
    assert result.score < 20
    assert "below 20" in result.reason


def test_blank_query_has_insufficient_features(rooms_map):
    localizer = configure("thesis-sift").create()
    localizer.prepare(rooms_map)
    try:
        result = localizer.locate(np.full((240, 320, 3), 128, np.uint8))
    finally:
        localizer.close()
    assert result.status == "insufficient_features"
    assert result.n_features == 0 and result.place is None
    assert result.to_dict()["status"] == "insufficient_features"
