import numpy as np
import pytest

from tests.synthetic import random_homography, textured_scene, warped_view, write_places
from visloc.config import get_method
from visloc.engine import LocalExecutor
from visloc.errors import OptionError
from visloc.io.datasets import read_folders
from visloc.mapping.build import build_map
from visloc.methods import create_localizer
from visloc.store import MapStore


@pytest.fixture(scope="module")
def rooms_map(tmp_path_factory):
    root = tmp_path_factory.mktemp("rooms")
    write_places(root / "data", n_places=4, views=3)
    with MapStore.open(str(root / "m.db"), create=True) as store, LocalExecutor(2) as ex:
        build_map(read_folders(root / "data"), store, ex, name="rooms")
        return store.load_map()


@pytest.mark.parametrize("method", ["thesis-sift", "visloc"])
@pytest.mark.parametrize("matcher", ["brute", "flann"])
def test_a_new_view_is_placed_in_its_room(rooms_map, method, matcher):
    localizer = create_localizer(get_method(method, [f'matching.matcher="{matcher}"']))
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
            if method == "thesis-sift":
                best = result.candidates[0]
                assert best.score == 2 * min(best.forward, best.reverse)
            assert set(result.timings) == {"features_ms", "matching_ms", "decision_ms"}
    finally:
        localizer.close()


def test_unknown_scene_is_uncertain(rooms_map):
    localizer = create_localizer(get_method("thesis-sift"))
    localizer.prepare(rooms_map)
    try:
        result = localizer.locate(textured_scene(999))
    finally:
        localizer.close()
    assert result.status == "uncertain"
    assert result.score < 20
    assert "below 20" in result.reason


def test_blank_query_has_insufficient_features(rooms_map):
    localizer = create_localizer(get_method("thesis-sift"))
    localizer.prepare(rooms_map)
    try:
        result = localizer.locate(np.full((240, 320, 3), 128, np.uint8))
    finally:
        localizer.close()
    assert result.status == "insufficient_features"
    assert result.n_features == 0 and result.place is None
    assert result.to_dict()["status"] == "insufficient_features"


def test_method_overrides_are_typed():
    config = get_method("thesis-sift", ["matching.ratio_squared=0.64", "decision.top_k=3"])
    assert config.matching.ratio_squared == 0.64 and config.decision.top_k == 3
    for bad in ["matching.nope=1", "nosection.x=1", "matching.rootsift=3", "decision.score"]:
        with pytest.raises(OptionError):
            get_method("thesis-sift", [bad])
    with pytest.raises(OptionError, match="unknown method"):
        get_method("nope")
