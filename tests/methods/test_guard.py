"""The structure guard behind the seed methods' own rules: random pixels on a map that every
method can serve are ``not_found`` with it, and ``localized`` by the papers' rules without it;
a real view passes it."""

from __future__ import annotations

import numpy as np
import pytest

from tests.methods.test_asift3d import MAP_POSES
from tests.synthetic import look_pose, render_wall, wall_texture, write_rgbd_frames
from visloc.actions.maps import index_request
from visloc.engine import LocalExecutor
from visloc.io.layouts import read_dataset
from visloc.mapping.build import build_map, default_indexes
from visloc.methods import configure
from visloc.store import MapStore

GUARDED = ("hierarchical", "hierarchical-global", "compact-topological")


@pytest.fixture(scope="module")
def wall_with_indexes(tmp_path_factory):
    root = tmp_path_factory.mktemp("guard")
    scene = write_rgbd_frames(root / "scene", MAP_POSES)
    indexes = default_indexes() + [index_request(m, []) for m in GUARDED[::2]]
    with MapStore.open(str(root / "m.db"), create=True) as store, LocalExecutor(2) as ex:
        build_map(read_dataset("7scenes", scene), store, ex, name="wall", indexes=indexes)
        return store.load_map()


def _locate(map_data, method, settings, rgb):
    localizer = configure(method, settings).create()
    localizer.prepare(map_data)
    try:
        return localizer.locate(rgb)
    finally:
        localizer.close()


@pytest.mark.parametrize("method", GUARDED)
def test_noise_is_not_found_behind_the_guard_and_localized_without_it(wall_with_indexes, method):
    noise = np.random.default_rng(7).integers(0, 256, (1080, 1920, 3), dtype=np.uint8)
    guarded = _locate(wall_with_indexes, method, [], noise)
    assert guarded.status == "not_found" and guarded.place is None and guarded.view is None
    assert "fewer than chance allows (12)" in guarded.reason
    assert guarded.candidates  # the method's ranking is still reported
    papers = _locate(wall_with_indexes, method, ["guard.enabled=false"], noise)
    assert papers.status == "localized"
    assert papers.candidates[0].image_id == guarded.candidates[0].image_id


@pytest.mark.parametrize("method", [*GUARDED, "thesis-sift", "visloc-exhaustive"])
def test_a_real_view_passes_the_guard(wall_with_indexes, method):
    rgb, _ = render_wall(wall_texture(), look_pose((0.1, 0.05, 0.15), 1.5))
    answer = _locate(wall_with_indexes, method, [], rgb)
    assert answer.status == "localized", answer.reason
    # An impossible floor sends the same view to not_found: the guard reads real inliers.
    strict = _locate(wall_with_indexes, method, ["guard.min_inliers=100000"], rgb)
    assert strict.status == "not_found" and "fewer than chance allows (100000)" in strict.reason
